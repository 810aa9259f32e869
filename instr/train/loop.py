"""Training loop: single process, or DistributedDataParallel under torchrun (gloo on CPU, nccl on GPU).

    instr train --data ROOT --out runs/lite --steps 20000           # one process
    torchrun --nproc_per_node 2 -m instr.cli train --data ROOT ...  # data parallel, same options
"""

from __future__ import annotations

import math
import os
import signal
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from torch.utils.data import DataLoader, DistributedSampler
from tqdm import tqdm

from instr.checkpoint import describe_mismatch, extract, load_strict, safe_torch_load, save_checkpoint, transfer_weights
from instr.eval.metrics import stios_scores
from instr.model.efficientnet import load_imagenet_backbone, state_for_levels
from instr.model.preprocess import MEAN, STD, preprocess
from instr.model.presets import build_model, get_config, inference_size
from instr.read.mask_refiner import REFINER_KEY
from instr.read.settings import READ_KEYS
from instr.stios import StiosDataset
from instr.train.criterion import SetCriterion
from instr.train.data import MixedStream, RenderedStream, StiosTrainSet, training_disparity
from instr.train.ema import WeightAverage
from instr.train.log import append_log, truncate_log
from instr.weights import resolve_weights_path


@dataclass
class TrainOptions:
    out: Path
    data: Path | None = None  # STIOS-layout training set; None renders on the fly
    preset: str | dict = "lite"  # a preset name or a full config dict
    input_size: tuple[int, int] | None = None  # train at this (H, W), not the preset's; then also run at it
    steps: int = 10000
    batch_size: int = 8
    lr: float = 3e-4
    weight_decay: float = 0.01
    disp_weight: float = 1.0  # the paper's 1; the lite run uses 0.1 so disparity does not swamp masks
    warmup: int | None = None  # linear warm-up steps; None: a tenth of the run, at most 200 (``warmup_steps``)
    workers: int = 1
    seed: int = 0
    val_data: Path | None = None
    val_every: int = 1000
    val_frames: int = 48
    save_every: int = 200
    save_minutes: float = 15.0  # also save when this long has passed since the last save
    init: Path | str | None = None  # start from these weights (fine-tuning), or "imagenet" (lite preset)
    freeze: tuple[str, ...] = ()  # top-level modules kept fixed, BN included (e.g. layer1, layer2)
    freeze_bn: tuple[str, ...] = ()  # top-level modules whose BatchNorm statistics stay fixed (weights train)
    backbone_lr_scale: float = 1.0  # lr multiplier of the trainable layer1-4 parameters
    object_disp_weight: float = 1.0  # an object pixel's weight in the disparity loss (background: 1)
    ema: float = 0.0  # decay of a moving average of the weights (instr/train/ema.py) that validation scores; 0: none
    device: str = "cpu"
    threads: int = 0
    progress: bool = True
    replay: float = 0.0  # with ``data``: this share of the samples are rendered training frames (fine-tuning)
    minutes: float | None = None  # a time budget: the schedule runs over it and the run stops at it (``steps`` caps)


# How each preset's shipped weights were trained; `instr train` fills in what the command line leaves
# open, so `instr train --out runs/x` reproduces the recipe. "none" means from random weights.
RECIPES: dict[str, dict] = {
    "lite": {"init": "imagenet", "freeze": ("layer1", "layer2"), "backbone_lr_scale": 0.3, "disp_weight": 0.1,
             "ema": 0.999, "object_disp_weight": 4.0},
    "lite_scratch": {"init": "none", "freeze": (), "backbone_lr_scale": 1.0, "disp_weight": 0.1,
                     "ema": 0.0, "object_disp_weight": 1.0},
    "paper": {"init": "none", "freeze": (), "backbone_lr_scale": 1.0, "disp_weight": 1.0,
              "ema": 0.0, "object_disp_weight": 1.0},
}
RECIPES["lite_deep"] = {**RECIPES["lite"], "init": "lite"}  # lite's recipe, grown from the shipped weights
# cut down from the shipped lite weights: every level trains (the blocks left have new neighbours)
RECIPES["fast"] = {**RECIPES["lite"], "init": "lite", "freeze": ()}


def _dist_setup(device: str) -> tuple[int, int]:
    if "WORLD_SIZE" not in os.environ or int(os.environ["WORLD_SIZE"]) == 1:
        return 0, 1
    backend = "nccl" if device.startswith("cuda") else "gloo"
    dist.init_process_group(backend)
    return dist.get_rank(), dist.get_world_size()


def warmup_steps(opts: TrainOptions) -> int:
    """``opts.warmup``, else a tenth of the run's steps, at least 1 and at most 200 (the shipped runs' 200
    for runs of 2,000 steps and more; a 30-step run warms up for 3)."""
    return int(opts.warmup) if opts.warmup is not None else min(200, max(1, opts.steps // 10))


def lr_at(step: int, opts: TrainOptions, wall_s: float = 0.0) -> float:
    """Linear warm-up, then cosine decay to 5% of the peak: the base rate (the backbone levels run at
    ``backbone_lr_scale`` times it). With a time budget (``minutes``) the cosine runs over the time
    spent (``wall_s``) instead of the steps."""
    warmup = warmup_steps(opts)
    if step < warmup:
        return opts.lr * (step + 1) / warmup
    t = (step - warmup) / max(1, opts.steps - warmup)
    if opts.minutes:
        t = max(t, wall_s / (60 * opts.minutes))
    return opts.lr * (0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * min(t, 1.0))))


def out_of_time(opts: TrainOptions, wall_s: float) -> bool:
    return bool(opts.minutes) and wall_s >= 60 * opts.minutes


class TrainingInterrupted(Exception):
    """SIGINT or SIGTERM stopped a run after its checkpoint was written (``signum``, ``step``, ``path``)."""

    def __init__(self, signum: int, step: int, path: Path):
        super().__init__(f"{signal.Signals(signum).name} at step {step}: checkpoint and log written to {path.parent}; "
                         "run the same command to resume")
        self.signum, self.step, self.path = signum, step, path


class StopOnSignal:
    """While entered: SIGINT and SIGTERM ask the run to stop after the step in progress (``requested``)
    instead of killing it mid-write; a second one stops at once. Only the main thread can install
    handlers: elsewhere (a thread running a run) nothing changes."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self.requested: int | None = None
        self._old: dict[int, object] = {}

    def _handle(self, signum: int, frame) -> None:
        if self.requested is not None:  # asked twice: the user means now
            raise KeyboardInterrupt
        self.requested = signum

    def __enter__(self) -> StopOnSignal:
        if threading.current_thread() is threading.main_thread():
            for sig in self.SIGNALS:
                self._old[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)


def ignore_stop_signals(_worker_id: int = 0) -> None:
    """A data-loader worker leaves SIGINT and SIGTERM to the main process (a terminal's Ctrl-C reaches the
    whole process group), which stops the run cleanly; workers exit when it does."""
    for sig in StopOnSignal.SIGNALS:
        signal.signal(sig, signal.SIG_IGN)


@torch.no_grad()
def validate(model: torch.nn.Module, root: Path, size: tuple[int, int], frames: int) -> dict[str, float]:
    """STIOS-protocol mIoU / F1 (percent) on ``frames`` labelled frames of a folder spread over it,
    and the disparity EPE (training-camera px at 640 width, the network's unit) on valid-depth pixels
    at gt resolution. Every module's train/eval mode is restored afterwards (frozen levels stay in
    eval mode)."""
    ds = StiosDataset(root)
    refs = [f for f in ds.frames if f.gt is not None]
    idx = np.linspace(0, len(refs) - 1, min(frames, len(refs))).astype(int)
    modes = [(m, m.training) for m in model.modules()]
    model.eval()
    ious, f1s, epes = [], [], []
    for i in idx:
        fr = ds.load(refs[i])
        model.adapt_to_intrinsics(fr.camera.focal_640, fr.camera.baseline)
        out = model(preprocess(fr.left, size), preprocess(fr.right, size))
        logits = torch.nn.functional.interpolate(out.logits[0, -1][None], size=fr.gt.shape, mode="bilinear",
                                                 align_corners=False)[0]
        s = stios_scores((logits >= 0).numpy(), fr.gt)
        ious.append(s["iou"])
        f1s.append(s["f1"])
        if fr.depth is not None and (fr.depth > 0).any():
            disp = torch.nn.functional.interpolate(out.disparity, size=fr.depth.shape, mode="bilinear",
                                                   align_corners=False)[0, 0].numpy()
            valid = fr.depth > 0
            epes.append(float(np.abs(disp[valid] - training_disparity(fr.depth[valid])).mean()))
    for m, mode in modes:
        m.training = mode
    res = {"miou": 100 * float(np.mean(ious)), "f1": 100 * float(np.mean(f1s)), "frames": len(idx)}
    if epes:
        res["epe"] = float(np.mean(epes))
    return res


class ResumableSampler(DistributedSampler):
    """DistributedSampler (also for one process) that leaves out the first ``skip`` indices of an
    epoch: a resumed run continues the epoch where the checkpoint left it."""

    skip = 0

    def __iter__(self):
        return iter(list(super().__iter__())[self.skip:])

    def __len__(self) -> int:
        return super().__len__() - self.skip


def stop_requested(stop: StopOnSignal, world: int) -> int:
    """The signal that asked this run to stop (0: none); under DDP any rank's, so all stop together."""
    if world == 1:
        return stop.requested or 0
    flag = torch.tensor([stop.requested or 0])
    dist.all_reduce(flag, op=dist.ReduceOp.MAX)
    return int(flag.item())


def carried_read(config: dict) -> dict:
    """The read a run carries from the weights it started from (``instr/read/settings.py``): the
    choices that do not change the network, so exported weights read as the start weights did."""
    return {k: config[k] for k in READ_KEYS if k in config}


def init_weights(model: torch.nn.Module, path: Path | str) -> list[str]:
    """Start from a checkpoint: strictly when it fits, else (an older architecture, e.g. the lite
    model before its disparity read-out) every tensor that fits, the rest freshly initialised.
    Returns the keys left fresh. A head that regressed disparity on its own is not carried into
    a model where it adds a residual to the correlation read-out: that starts at zero."""
    path = resolve_weights_path(path)  # a shipped name ("lite") or a file
    sd = state_for_levels(model, extract(safe_torch_load(path))[0])  # a pruned model takes its blocks' weights
    if describe_mismatch(model, sd) is None:
        load_strict(model, sd, str(path))
        return []
    readout_new = getattr(model, "disparity", None) is not None and not any(k.startswith("disparity.") for k in sd)
    fresh = transfer_weights(model, sd, skip=("disp_decoder.out_lay.",) if readout_new else ())
    tqdm.write(f"init from {path}: {len(fresh)} tensors not in it, freshly initialised "
               f"({', '.join(sorted({k.rsplit('.', 2)[0] for k in fresh})[:8])} ...)")
    return fresh


def disparity_reach(model: torch.nn.Module, input_width: int) -> float | None:
    """How far (training-camera px at 640 width) a model with a correlation read-out can see: its
    first level's searched range at this input width. None for the paper head (no read-out)."""
    disparity = getattr(model, "disparity", None)
    if disparity is None:
        return None
    first = disparity.readouts[0]
    return first.d_max_train * first.stride * 640.0 / input_width


BACKBONE = ("layer1", "layer2", "layer3", "layer4")


def _child(model: torch.nn.Module, name: str, option: str) -> torch.nn.Module:
    """The top-level module ``name``, or a ValueError that names the option and the choices."""
    children = dict(model.named_children())
    if name not in children:
        raise ValueError(f"{option}: no module {name!r}; choose from {', '.join(children)}")
    return children[name]


def set_train_mode(model: torch.nn.Module, frozen: tuple[str, ...], frozen_bn: tuple[str, ...] = ()) -> None:
    """model.train(), except that frozen modules stay in eval mode and the BatchNorm layers of
    ``frozen_bn`` modules keep their running statistics (DETR's frozen BN): unfreezing a level then
    starts from exactly the function it had, where batch statistics would shift its features at step 0."""
    model.train()
    for name in frozen:
        getattr(model, name).eval()
    for name in frozen_bn:
        for m in _child(model, name, "--freeze-bn").modules():
            if isinstance(m, torch.nn.modules.batchnorm._BatchNorm):
                m.eval()


def make_optimizer(model: torch.nn.Module, opts: TrainOptions) -> torch.optim.Optimizer:
    """AdamW over the trainable parameters; backbone levels get ``backbone_lr_scale`` x the lr."""
    for name in opts.freeze:
        _child(model, name, "--freeze").requires_grad_(False)
    groups: dict[float, list[torch.nn.Parameter]] = {}
    for name, p in model.named_parameters():
        if p.requires_grad:
            scale = opts.backbone_lr_scale if name.split(".", 1)[0] in BACKBONE else 1.0
            groups.setdefault(scale, []).append(p)
    return torch.optim.AdamW([{"params": ps, "lr_scale": k} for k, ps in groups.items()], lr=opts.lr,
                             weight_decay=opts.weight_decay)


def _check_optimizer(optim: torch.optim.Optimizer) -> None:
    """Adam moments must have their parameter's shape (they do not when the module order changed)."""
    for group in optim.param_groups:
        for p in group["params"]:
            st = optim.state.get(p, {})
            if "exp_avg" in st and st["exp_avg"].shape != p.shape:
                raise ValueError("optimizer state does not match the parameters")


def train(opts: TrainOptions) -> Path:
    if opts.val_data:
        StiosDataset(opts.val_data)  # a wrong folder fails now, not at the first validation
    rank, world = _dist_setup(opts.device)
    if opts.threads:
        torch.set_num_threads(opts.threads)
    torch.manual_seed(opts.seed + rank)
    out = Path(opts.out)
    last = out / "last.pt"
    config = {**get_config(opts.preset), "preset": opts.preset if isinstance(opts.preset, str) else "custom"}
    if opts.input_size:  # a model trained at a size runs at it by default (presets.inference_size)
        inference_size(config, opts.input_size)  # a size the network cannot take fails here
        config["input_size"] = config["infer_size"] = list(opts.input_size)
    size = tuple(config["input_size"])
    model = build_model(config).to(opts.device)
    optim = make_optimizer(model, opts)
    step, history, wall0 = 0, [], 0.0
    ckpt: dict = {}
    carried: dict = {}  # the start weights' mask refiner, carried into every checkpoint (and the export)
    if last.is_file():  # resume after an interruption
        ckpt = safe_torch_load(last)
        load_strict(model, extract(ckpt)[0], str(last))
        step, history = int(ckpt["step"]), list(ckpt.get("meta", {}).get("history", []))
        if step >= opts.steps or out_of_time(opts, float(ckpt.get("meta", {}).get("wall_s", 0.0))):
            budget = f"{opts.minutes:g} minutes" if opts.minutes else f"{opts.steps} steps"
            print(f"this run is finished: step {step}, its {budget} spent (checkpoint {last}); "
                  f"give a larger {'--minutes' if opts.minutes else '--steps'} to train on", flush=True)
            return last
        try:
            optim.load_state_dict(ckpt["optimizer"])
            _check_optimizer(optim)
        except (ValueError, RuntimeError, KeyError) as exc:  # parameter order changed: fresh moments
            optim = make_optimizer(model, opts)
            tqdm.write(f"optimizer state not resumed ({exc}); starting fresh moments")
        wall0 = float(ckpt.get("meta", {}).get("wall_s", 0.0))
        config.update(carried_read(ckpt.get("config") or {}))
        carried = {k: ckpt[k] for k in (REFINER_KEY,) if k in ckpt}
        truncate_log(out / "log.csv", step)
    elif opts.init == "imagenet":
        load_imagenet_backbone(model, MEAN, STD)
    elif opts.init:
        init_weights(model, opts.init)
        start = safe_torch_load(resolve_weights_path(opts.init))
        config.update(carried_read(extract(start)[1] or {}))  # the start weights' read (instr/read/settings.py)
        carried = {k: start[k] for k in (REFINER_KEY,) if isinstance(start, dict) and k in start}
    ema = WeightAverage(model, opts.ema) if opts.ema else None
    if ema is not None and "ema" in ckpt:
        ema.load_state_dict(ckpt["ema"])  # else (a run that had none) the average starts here
    # The last decoder layer's FFN and the final norm feed no output (as published): unused parameters.
    ddp = torch.nn.parallel.DistributedDataParallel(model, find_unused_parameters=True) if world > 1 else model
    criterion = SetCriterion(disp_weight=opts.disp_weight, object_disp_weight=opts.object_disp_weight,
                             max_disparity=disparity_reach(model, size[1]))

    if opts.data and opts.replay > 0:  # labelled frames with rendered ones replayed: the seeds start from the step
        sampler, per_epoch = None, 1
        labelled = StiosTrainSet(opts.data, size, augment=True, seed=opts.seed, max_objects=model.num_queries)
        mixed = MixedStream(labelled, opts.replay, opts.seed + step, rank)
        loader = DataLoader(mixed, opts.batch_size, num_workers=opts.workers, worker_init_fn=ignore_stop_signals)
    elif opts.data:
        # The data-stream position is the step: epoch = step // steps per epoch, the order within an
        # epoch is seeded by (seed, epoch), and a resumed run skips what the epoch already gave.
        ds = StiosTrainSet(opts.data, size, augment=True, seed=opts.seed)
        sampler = ResumableSampler(ds, world, rank, shuffle=True, seed=opts.seed, drop_last=True)
        # not persistent: workers are re-created each epoch with the dataset's new epoch (augmentation)
        loader = DataLoader(ds, opts.batch_size, sampler=sampler, drop_last=True, num_workers=opts.workers,
                            worker_init_fn=ignore_stop_signals)
        per_epoch = max(1, len(loader))  # before the skip below shortens the loader
        sampler.skip = (step % per_epoch) * opts.batch_size
    else:  # rendered frames: the stream's seeds start from the step
        sampler, per_epoch = None, 1
        loader = DataLoader(RenderedStream(size, opts.seed + step, rank), opts.batch_size, num_workers=opts.workers,
                            worker_init_fn=ignore_stop_signals)

    def batches():
        epoch = step // per_epoch if opts.data else 0
        while True:
            if sampler is not None:
                sampler.set_epoch(epoch)
                loader.dataset.epoch = epoch
            yield from loader
            if sampler is not None:
                sampler.skip = 0
            epoch += 1

    if opts.minutes:  # the bar counts the budget's seconds, so its ETA is the time left
        bar = tqdm(total=round(60 * opts.minutes), initial=min(round(wall0), round(60 * opts.minutes)), desc="train",
                   disable=not opts.progress or rank != 0, unit="s", bar_format="{l_bar}{bar}| {n:.0f}/{total} s "
                   "[{elapsed}<{remaining}{postfix}]")
    else:
        bar = tqdm(total=opts.steps, initial=step, desc="train", disable=not opts.progress or rank != 0, unit="step")
    t0, seen = time.time(), 0
    saved_at, saved_step = t0, step if last.is_file() else -1
    scale = max((g.get("lr_scale", 1.0) for g in optim.param_groups), key=lambda k: abs(k - 1.0))

    def save(rec: dict) -> None:
        meta = {"history": history[-2000:], "steps": step, "batch_size": opts.batch_size * world,
                "world_size": world, "wall_s": rec["wall_s"]}
        extra = {"optimizer": optim.state_dict(), "step": step, **carried}
        if ema is not None:
            extra["ema"] = ema.state_dict()
        save_checkpoint(last, model, config, meta, extra)

    set_train_mode(model, opts.freeze, opts.freeze_bn)
    with StopOnSignal() as stop:
        for batch in batches():
            if step >= opts.steps or out_of_time(opts, wall0 + time.time() - t0):
                break
            base_lr = lr_at(step, opts, wall0 + time.time() - t0)
            for g in optim.param_groups:
                g["lr"] = base_lr * g.get("lr_scale", 1.0)
            dev = {k: v.to(opts.device) for k, v in batch.items()}
            res = ddp(dev["left"], dev["right"], decode="all", ratio=dev["ratio"], full_res=False)
            terms = criterion(res.logits, dev["segmap"], res.disparity, dev["disparity"], res.disparity_estimates)
            optim.zero_grad(set_to_none=True)
            terms.total.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
            optim.step()
            if ema is not None:
                ema.update(model)
            step += 1
            seen += dev["left"].shape[0] * world
            rec = {"step": step, "loss": terms.total.item(), "mask": terms.mask.item(),
                   "disp": terms.disparity.item(), "lr": base_lr, "pairs_per_s": seen / (time.time() - t0),
                   "wall_s": wall0 + time.time() - t0}
            if scale != 1.0:
                rec["lr_backbone"] = base_lr * scale
            bar.set_postfix(step=step, loss=f"{rec['loss']:.3f}", mask=f"{rec['mask']:.3f}", disp=f"{rec['disp']:.3f}")
            bar.update(min(rec["wall_s"], 60 * opts.minutes) - bar.n if opts.minutes else 1)
            if rank == 0 and opts.val_data and (step % opts.val_every == 0 or step == opts.steps
                                                or out_of_time(opts, rec["wall_s"])):
                scored = model if ema is None else ema.averaged_copy(model)
                rec.update({f"val_{k}": v for k, v in validate(scored, opts.val_data, size, opts.val_frames).items()})
                tqdm.write(f"step {step}: val mIoU {rec['val_miou']:.1f} F1 {rec['val_f1']:.1f} "
                           f"EPE {rec.get('val_epe', float('nan')):.2f}")
            history.append(rec)
            stopping = stop_requested(stop, world)
            due = step % opts.save_every == 0 or time.time() - saved_at > 60 * opts.save_minutes
            final = step == opts.steps or out_of_time(opts, rec["wall_s"])
            if rank == 0:
                if due or final or stopping:
                    saved_at, saved_step = time.time(), step
                    save(rec)
                append_log(out / "log.csv", [rec])  # every step; a resume truncates it to its checkpoint
            if stopping:
                bar.close()
                if world > 1:
                    dist.destroy_process_group()
                raise TrainingInterrupted(stopping, step, last)
    bar.close()
    # The budget can run out between a step and the next batch (loading, validation): the step that
    # ended the run was then not marked final, so it is saved here.
    if rank == 0 and saved_step != step:
        save({"wall_s": wall0 + time.time() - t0})
    if world > 1:
        dist.barrier()
        dist.destroy_process_group()
    return last
