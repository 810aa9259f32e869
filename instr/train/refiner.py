"""Training the mask refiner (``instr/read/mask_refiner.py``) on the frozen predictor's reads.

The predictor runs once per rendered training-split frame; what the refiner sees of it (each
active query's crop of features, and the gt object Hungarian-matched to that query, empty for a
query matched to none) is cached, and the refiner trains on random windows of those crops with
BCE + dice. Scoring runs the refiner as the predictor does, on whole frames, under the STIOS
protocol beside the unrefined read. Never run on validation or held-out frames.
"""

from __future__ import annotations

import hashlib
import math
import time
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from scipy.optimize import linear_sum_assignment

from instr.checkpoint import atomic_torch_save
from instr.eval.metrics import stios_scores
from instr.predictor import Predictor
from instr.read.mask_refiner import (
    ACTIVE,
    MaskRefiner,
    OtherQueries,
    active_queries,
    crop_box,
    query_features,
    refine_probabilities,
)
from instr.stios import StiosDataset
from instr.train.log import append_log, truncate_log

WINDOW = (96, 96)  # training windows at half the input size
SAVE_EVERY_S = 600.0  # the run's state is written at least this often (resumable across sessions)
# The read pipeline's version, part of every reads cache's fingerprint: bump it when what
# ``frame_reads`` returns for the same frame and weights changes (2: the objects' planes, which
# change the disparity the refiner reads).
READS_VERSION = 2


def frame_reads(predictor: Predictor, root: str | Path, sensor: str) -> list[dict]:
    """Per gt frame of root/sensor: the default read's snapped probabilities (Q, h, w) at half the
    input size (float16), the refiner's ``PairFeatures`` and the gt ids at full and half size."""
    if predictor.mask_refiner is not None:
        raise ValueError("the reads a refiner learns from are the unrefined ones: load with refine_masks=False")
    ds = StiosDataset(root, sensor)
    frames = []
    for ref in [f for f in ds.frames if f.gt is not None]:
        fr = ds.load(ref)
        predictor.set_stereo_pair(fr.left, fr.right, fr.camera)
        probs = predictor.half_probabilities()  # snapped, not refined: the predictor carries no refiner
        gt_half = cv2.resize(fr.gt, probs.shape[:0:-1], interpolation=cv2.INTER_NEAREST)
        frames.append({"key": ref.key, "probs": probs.half(), "pair": predictor.refiner_features(), "gt": fr.gt,
                       "gt_half": gt_half})
    return frames


def matched_targets(probs: torch.Tensor, active: torch.Tensor, gt: np.ndarray) -> dict[int, torch.Tensor]:
    """Each active query's target at half size: its Hungarian-matched (dice) gt object, or empty."""
    ids = np.unique(gt)
    ids = ids[ids > 0]
    masks = torch.from_numpy(gt[None] == ids[:, None, None]).float()
    pred = (probs[active] >= ACTIVE).float()
    targets = {int(k): torch.zeros(gt.shape) for k in active}
    if len(ids) and len(active):
        inter = pred.flatten(1) @ masks.flatten(1).T
        dice = 2 * inter / (pred.flatten(1).sum(1)[:, None] + masks.flatten(1).sum(1)[None]).clamp(min=1)
        qi, ti = linear_sum_assignment(-dice.numpy())
        for q, t in zip(qi, ti):
            if dice[q, t] > 0:
                targets[int(active[q])] = masks[t]
    return targets


def crops(frame: dict) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """(features, target) crops of every active query of a cached frame, as the refiner sees them."""
    probs = frame["probs"].float()
    active = active_queries(probs)
    targets = matched_targets(probs, active, frame["gt_half"])
    others = OtherQueries(probs, active)
    out = []
    for k in active.tolist():
        box = crop_box(probs[k] >= ACTIVE)
        y0, y1, x0, x1 = box
        x = query_features(probs, k, others, frame["pair"], box)
        out.append((x.half(), targets[k][y0:y1, x0:x1].bool()))
    return out


def _window(x: torch.Tensor, t: torch.Tensor, rng: np.random.Generator) -> tuple[torch.Tensor, ...]:
    """A random WINDOW of a crop (zero-padded where it is smaller, ``valid`` marks real pixels),
    flipped left-right half the time."""
    wh, ww = WINDOW
    h, w = t.shape
    y = int(rng.integers(0, max(h - wh, 0) + 1))
    xo = int(rng.integers(0, max(w - ww, 0) + 1))
    xs, ts = x[:, y:y + wh, xo:xo + ww].float(), t[y:y + wh, xo:xo + ww].float()
    feats, target, valid = torch.zeros(x.shape[0], wh, ww), torch.zeros(wh, ww), torch.zeros(wh, ww)
    ch, cw = ts.shape
    feats[:, :ch, :cw], target[:ch, :cw], valid[:ch, :cw] = xs, ts, 1.0
    if rng.random() < 0.5:
        feats, target, valid = feats.flip(-1), target.flip(-1), valid.flip(-1)
    return feats, target, valid


def loss_fn(logits: torch.Tensor, target: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """BCE over the valid pixels plus a soft dice per window. All (B, h, w)."""
    bce = F.binary_cross_entropy_with_logits(logits, target, reduction="none")
    bce = (bce * valid).sum() / valid.sum().clamp(min=1)
    p = torch.sigmoid(logits) * valid
    dice = 1 - (2 * (p * target).flatten(1).sum(1) + 1) / (p.flatten(1).sum(1) + target.flatten(1).sum(1) + 1)
    return bce + dice.mean()


def train(samples: list[tuple[torch.Tensor, torch.Tensor]], steps: int, batch: int = 16, lr: float = 2e-3,
          seed: int = 0, log_every: int = 100, refiner: MaskRefiner | None = None,
          log_csv: str | Path | None = None, resume: str | Path | None = None,
          save_every_s: float = SAVE_EVERY_S) -> MaskRefiner:
    """AdamW with a cosine schedule over ``steps`` batches of random windows; every ``log_every``
    steps the mean loss is printed and, with ``log_csv``, appended to that training log
    (``instr/train/log.py``'s columns: the loss in "loss" and "mask").

    resume: a file for the run's state (refiner, optimizer, schedule, both random streams, step),
    written every ``save_every_s`` seconds and at the end; a run that finds one from the same
    settings continues from it, and so draws the same batches it would have drawn unbroken."""
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    refiner = refiner or MaskRefiner()
    opt = torch.optim.AdamW(refiner.parameters(), lr=lr, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: 0.5 * (1 + math.cos(math.pi * min(s / steps, 1.0))))
    run = {"steps": steps, "batch": batch, "lr": lr, "seed": seed, "samples": len(samples)}
    start, wall0 = 0, 0.0
    if resume is not None and Path(resume).is_file():
        state = torch.load(resume, weights_only=False)  # our own run file, written below
        if state.get("run") == run:
            refiner.load_state_dict(state["refiner"])
            opt.load_state_dict(state["opt"])
            sched.load_state_dict(state["sched"])
            rng.bit_generator.state = state["rng"]
            torch.set_rng_state(state["torch_rng"])
            start, wall0 = state["step"], state["wall_s"]
            if log_csv is not None:  # rows logged after the state was last written come again
                truncate_log(log_csv, start)
            print(f"resuming at step {start}/{steps} from {resume}", flush=True)
        else:
            print(f"{resume} holds another run ({state.get('run')}): starting afresh", flush=True)

    def save(step: int, wall: float) -> None:
        atomic_torch_save({"run": run, "step": step, "wall_s": wall, "refiner": refiner.state_dict(),
                           "opt": opt.state_dict(), "sched": sched.state_dict(), "rng": rng.bit_generator.state,
                           "torch_rng": torch.get_rng_state()}, resume)

    t0, running, saved = time.perf_counter() - wall0, [], time.perf_counter()
    for step in range(start, steps):
        picks = rng.integers(0, len(samples), batch)
        x, t, v = (torch.stack(z) for z in zip(*(_window(*samples[i], rng) for i in picks)))
        loss = loss_fn(refiner(x)[:, 0], t, v)
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        running.append(loss.item())
        if (step + 1) % log_every == 0 or step + 1 == steps:
            wall, mean = time.perf_counter() - t0, float(np.mean(running))
            print(f"step {step + 1}/{steps} loss {mean:.4f} ({wall:.0f} s)", flush=True)
            if log_csv is not None:
                append_log(log_csv, [{"step": step + 1, "loss": mean, "mask": mean, "lr": sched.get_last_lr()[0],
                                      "pairs_per_s": batch * (step + 1 - start) / (wall - wall0), "wall_s": wall}])
            running = []
            if resume is not None and (time.perf_counter() - saved >= save_every_s or step + 1 == steps):
                save(step + 1, wall)
                saved = time.perf_counter()
    return refiner.eval()


def score(frames: list[dict], refiner: MaskRefiner | None) -> dict[str, float]:
    """Mean STIOS mIoU / F1 (percent) of the cached frames' reads, refined or not."""
    ious, f1s = [], []
    for fr in frames:
        probs = fr["probs"].float()
        if refiner is not None:
            probs = refine_probabilities(refiner, probs, fr["pair"])
        full = F.interpolate(probs[None], size=fr["gt"].shape, mode="bilinear", align_corners=False)[0]
        s = stios_scores((full >= 0.5).numpy(), fr["gt"])
        ious.append(s["iou"])
        f1s.append(s["f1"])
    return {"miou": 100 * float(np.mean(ious)), "f1": 100 * float(np.mean(f1s))}


def reads_fingerprint(predictor: Predictor, weights_path: str | Path) -> dict:
    """What a frame's reads depend on besides the frame: the weights file's bytes, how the
    predictor reads (sizes, mirrored pass, snapping, the disparity refinement's settings) and
    ``READS_VERSION``, the read pipeline's own code. A cache made under another fingerprint is stale."""
    digest = hashlib.sha256(Path(weights_path).read_bytes()).hexdigest()
    return {"version": READS_VERSION, "weights": digest, "input_size": list(predictor.input_size),
            "extra_sizes": [list(sz) for sz in predictor.extra_sizes], "mirror": predictor.mirror,
            "snap_edges": predictor.snap_edges, "refine": predictor.refine.to_config() if predictor.refine else None}


def cached_reads(predictor: Predictor, root: str | Path, cache: Path | None, fingerprint: dict | None = None
                 ) -> list[dict]:
    """``frame_reads`` of every sensor under root, from ``cache`` when it holds them under the same
    ``fingerprint`` (``reads_fingerprint``); recomputed and rewritten otherwise, so a cache from
    other weights or an older read pipeline is never used."""
    if cache is not None and cache.is_file():
        held = torch.load(cache, weights_only=False)  # our own cache file, written below
        if isinstance(held, dict) and held.get("fingerprint") == fingerprint:
            return held["frames"]
        print(f"{cache.name}: made by other weights or an older read pipeline; reading the frames again", flush=True)
    frames = [f for sensor in StiosDataset(root).sensors() for f in frame_reads(predictor, root, sensor)]
    if cache is not None:
        atomic_torch_save({"fingerprint": fingerprint, "frames": frames}, cache)
    return frames


def train_into_checkpoint(weights: str, data: list[str], out: str | Path, steps: int, cache_dir: Path | None,
                          seed: int = 0, score_on: list[str] | None = None, log_csv: str | Path | None = None) -> dict:
    """Train a refiner on the reads of ``weights`` (without its own refiner) over the training-split
    roots ``data``, score it on ``score_on`` (training-split roots too) beside the unrefined read,
    and write ``weights`` with the refiner in it to ``out``. Returns the scores."""
    from instr.checkpoint import safe_torch_load
    from instr.read.mask_refiner import REFINER_KEY, refiner_entry
    from instr.weights import resolve_weights_path

    payload = safe_torch_load(resolve_weights_path(weights))  # checked before the minutes of training
    if not isinstance(payload, dict) or payload.get("format") != "instr":
        raise ValueError(f"{weights} is not one of our checkpoints: a refiner goes into those only")
    predictor = Predictor.load(weights, refine_masks=False)
    if predictor.refine is None:
        raise ValueError(f"{weights} does not refine its disparity: the mask refiner reads the refined disparity")

    fingerprint = reads_fingerprint(predictor, resolve_weights_path(weights))

    def reads(root: str) -> list[dict]:
        cache = None if cache_dir is None else cache_dir / f"{Path(root).name}_reads.pt"
        return cached_reads(predictor, root, cache, fingerprint)

    samples = [c for root in data for fr in reads(root) for c in crops(fr)]
    print(f"{len(samples)} query crops from {', '.join(data)}", flush=True)
    resume = None if cache_dir is None else cache_dir / "refiner_run.pt"
    refiner = train(samples, steps, seed=seed, log_csv=log_csv, resume=resume)
    scores = {}
    for root in score_on or []:
        frames = reads(root)
        for sensor in sorted({f["key"].split("/")[0] for f in frames}):
            fs = [f for f in frames if f["key"].startswith(sensor + "/")]
            scores[f"{Path(root).name}/{sensor}"] = {"unrefined": score(fs, None), "refined": score(fs, refiner)}
    payload[REFINER_KEY] = refiner_entry(refiner, {"steps": steps, "seed": seed, "data": [Path(d).name for d in data],
                                                   "scores": scores})
    atomic_torch_save(payload, out)
    return scores
