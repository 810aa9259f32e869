"""Training the click refiner (``annotator/click_refiner.py``) on rendered training-split frames.

The shipped predictor reads each frame once; per gt object the click protocol
(``annotator/click_protocol.py``) places clicks on ``ClickSegmenter``'s masks, and each click's crop
of features, with the gt object's share of each refiner cell as its target, is one sample. The first
round places the clicks on the proposals; a later round (``--clicks-from``) on an earlier refiner's
masks, which is where the clicks fall when it is in the loop. The refiner trains on those samples
with BCE + dice, writing its resumable state every few minutes. Never run on validation, held-out or
real frames.

    python -m annotator.click_training --data ROOT [ROOT ...] --out assets/click_refiner.pt \\
        --cache ~/.cache/instr/click_refiner [--steps 3000] [--clicks-from REFINER.pt]
"""

from __future__ import annotations

import argparse
import hashlib
import math
import time
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn.functional as F

from annotator import click_refiner
from annotator.click_protocol import farthest_inside, iou, next_click
from annotator.click_refiner import SIZE, ClickRefiner
from annotator.clicks import ClickSegmenter
from instr.checkpoint import atomic_torch_save, safe_torch_load
from instr.predictor import Predictor
from instr.stios import StiosDataset

STEPS_PER_OBJECT = 5  # clicks recorded per object (the protocol stops earlier at IoU 0.9)
SAVE_EVERY_S = 300.0


def object_samples(seg: ClickSegmenter, gt: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """One gt object by the protocol: per click, the refiner's features and its (SIZE, SIZE) target."""
    seg.reset()
    r, c = farthest_inside(gt)
    positive = True
    samples = []
    for _ in range(STEPS_PER_OBJECT):
        step = seg.step(r, c, positive, features=True)
        assert step.features is not None and step.box is not None  # every object starts with a positive click
        box = step.box
        target = cv2.resize(gt[box.y0:box.y1, box.x0:box.x1].astype(np.float32), (SIZE, SIZE),
                            interpolation=cv2.INTER_AREA)
        samples.append((step.features.astype(np.float16), target.astype(np.float16)))
        if iou(step.mask, gt) >= 0.9:  # the mask shown decides where the next click falls
            break
        r, c, positive = next_click(step.mask, gt)
    return samples


def collect(predictor: Predictor, roots: list[str], refiner: ClickRefiner | None) -> tuple[np.ndarray, np.ndarray]:
    """(N, CHANNELS, SIZE, SIZE) features and (N, SIZE, SIZE) targets, float16, over every gt frame."""
    feats, targets = [], []
    for root in roots:
        ds = StiosDataset(root)
        refs = [f for f in ds.frames if f.gt is not None]
        for i, ref in enumerate(refs):
            fr = ds.load(ref)
            predictor.set_stereo_pair(fr.left, fr.right, fr.camera)
            predictor.predict()
            seg = ClickSegmenter(predictor, refiner=refiner)
            for iid in [int(v) for v in np.unique(fr.gt) if v > 0]:
                for f, t in object_samples(seg, fr.gt == iid):
                    feats.append(f)
                    targets.append(t)
            print(f"collect {root}: {i + 1}/{len(refs)} frames, {len(feats)} samples", flush=True)
    return np.stack(feats), np.stack(targets)


def loss_fn(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    bce = F.binary_cross_entropy_with_logits(logits, target)
    p = torch.sigmoid(logits)
    dice = 1 - (2 * (p * target).flatten(1).sum(1) + 1) / (p.flatten(1).sum(1) + target.flatten(1).sum(1) + 1)
    return bce + dice.mean()


def train(feats: np.ndarray, targets: np.ndarray, steps: int, state_path: Path, batch: int = 16,
          lr: float = 2e-3, seed: int = 0, init: ClickRefiner | None = None) -> ClickRefiner:
    """Train (from ``init``'s weights where given; resuming from ``state_path`` when it exists) and
    return the refiner."""
    torch.manual_seed(seed)
    model = ClickRefiner()
    if init is not None:
        model.load_state_dict(click_refiner.widened(init).state_dict())  # an older refiner reads fewer features
    opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=1e-4)
    step = 0
    if state_path.is_file():
        state = safe_torch_load(state_path)
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["opt"])
        step = int(state["step"])
        print(f"resumed at step {step}", flush=True)
    rng = np.random.default_rng(seed + step)
    x_all, y_all = torch.from_numpy(feats), torch.from_numpy(targets)
    saved, t0, running = time.monotonic(), time.monotonic(), []
    model.train()
    while step < steps:
        idx = torch.from_numpy(rng.integers(0, len(x_all), batch))
        x, y = x_all[idx].float(), y_all[idx].float()[:, None]
        if rng.random() < 0.5:  # a mirrored table-top is still a table-top
            x, y = x.flip(-1), y.flip(-1)
        for g in opt.param_groups:  # cosine decay with a short warm-up
            g["lr"] = lr * min(1.0, (step + 1) / 100) * 0.5 * (1 + math.cos(math.pi * step / steps))
        loss = loss_fn(model(x), y)
        opt.zero_grad()
        loss.backward()
        opt.step()
        step += 1
        running.append(float(loss.detach()))
        if step % 100 == 0 or step == steps:
            rate = (time.monotonic() - t0) / max(1, len(running))
            print(f"step {step}/{steps} loss {np.mean(running[-100:]):.4f} eta {rate * (steps - step) / 60:.1f} min",
                  flush=True)
        if time.monotonic() - saved > SAVE_EVERY_S or step == steps:
            atomic_torch_save({"model": model.state_dict(), "opt": opt.state_dict(), "step": step}, state_path)
            saved = time.monotonic()
    return model.eval()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", nargs="+", required=True, help="rendered training-split STIOS roots with gt")
    ap.add_argument("--out", required=True, help="the refiner's file (assets/click_refiner.pt ships)")
    ap.add_argument("--cache", required=True, help="the samples and the run's resumable state")
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--weights", default="lite")
    ap.add_argument("--clicks-from", help="an earlier refiner: place the clicks on its masks")
    ap.add_argument("--init", help="start from this refiner's weights")
    ap.add_argument("--lr", type=float, default=2e-3)
    args = ap.parse_args()
    cache = Path(args.cache).expanduser()
    cache.mkdir(parents=True, exist_ok=True)
    key = hashlib.sha1(repr((sorted(args.data), args.weights, args.clicks_from, STEPS_PER_OBJECT, SIZE,
                             click_refiner.CHANNELS)).encode()).hexdigest()[:10]
    samples = cache / f"samples_{key}.npz"
    if samples.is_file():
        data = np.load(samples)
        feats, targets = data["feats"], data["targets"]
    else:
        refiner = click_refiner.load_refiner(args.clicks_from) if args.clicks_from else None
        feats, targets = collect(Predictor.load(args.weights, fuse=True), args.data, refiner)
        np.savez(samples, feats=feats, targets=targets)
    print(f"{len(feats)} samples", flush=True)
    init = click_refiner.load_refiner(args.init) if args.init else None
    run = hashlib.sha1(repr((key, args.steps, args.init, args.lr)).encode()).hexdigest()[:10]
    model = train(feats, targets, args.steps, cache / f"state_{run}.pt", lr=args.lr, init=init)
    click_refiner.save_refiner(model, args.out, meta={"data": args.data, "steps": args.steps,
                                                      "samples": len(feats), "clicks_from": args.clicks_from,
                                                      "init": args.init, "lr": args.lr})
    print(f"wrote {args.out}", flush=True)


if __name__ == "__main__":
    main()
