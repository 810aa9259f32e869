"""Sanity check for the disparity path: can the model fit the disparity of a few fixed frames at all?

Trains on one fixed batch of rendered frames with the disparity loss alone (masks ignored), starting
from the shipped lite weights (tensors that fit; the correlation read-out and refinement of the
current lite preset start fresh), and prints the loss and the end-point error on valid pixels
(training-camera px at 640 width, the unit of the target) every few steps, for the final output and
each intermediate estimate, beside the error of a constant (the target's median). If the error does
not fall far below the constant's, the architecture or the target cannot learn disparity, and more
training will not help.

    python benchmarks/overfit_disparity.py [--preset lite] [--frames 4] [--steps 300]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from instr.model.presets import build_model  # noqa: E402
from instr.synth.generate import random_camera, render_frame  # noqa: E402
from instr.train.criterion import SetCriterion, disparity_loss  # noqa: E402
from instr.train.data import make_sample  # noqa: E402
from instr.train.loop import init_weights, set_train_mode  # noqa: E402

ASSETS = Path(__file__).resolve().parents[1] / "assets"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--preset", default="lite")
    ap.add_argument("--init", default=str(ASSETS / "instr_lite.pt"), help="weights to start from ('' for none)")
    ap.add_argument("--frames", type=int, default=4)
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--freeze", default="layer1,layer2", help="modules kept fixed ('' for none)")
    ap.add_argument("--every", type=int, default=25)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    model = build_model(args.preset)
    if args.init:
        init_weights(model, args.init)
    size = tuple(model_input_size(args.preset))
    samples = []
    for k in range(args.frames):
        rng = np.random.default_rng(1000 + k)
        cam = random_camera(rng, size[1], size[0])
        fr = render_frame(1000 + k, cam)
        samples.append(make_sample(fr.left, fr.right, fr.gt, fr.depth, cam, size, None))
    batch = {k: torch.stack([s[k] for s in samples]) for k in samples[0]}
    target = batch["disparity"]
    valid = target > 0
    const = float(target[valid].median())
    const_epe = float((target[valid] - const).abs().mean())
    frozen = [m for m in args.freeze.split(",") if m]
    for name in frozen:
        getattr(model, name).requires_grad_(False)
    params = [p for p in model.parameters() if p.requires_grad]
    optim = torch.optim.AdamW(params, lr=args.lr, weight_decay=0.0)
    set_train_mode(model, tuple(frozen))
    criterion = SetCriterion()

    def epe(pred: torch.Tensor) -> float:
        pred = F.interpolate(pred, size=target.shape[-2:], mode="bilinear", align_corners=False)
        return float((pred[valid] - target[valid]).abs().mean())

    print(f"{args.frames} frames at {size[1]}x{size[0]}; target {float(target[valid].min()):.1f}.."
          f"{float(target[valid].max()):.1f} px (median {const:.1f}, std {float(target[valid].std()):.1f}); "
          f"a constant's EPE {const_epe:.2f} px")
    t0 = time.time()
    header = None
    for step in range(args.steps + 1):
        out = model(batch["left"], batch["right"], decode="last", ratio=batch["ratio"], full_res=False)
        loss = disparity_loss(out.disparity, target)
        for name, est in out.disparity_estimates.items():
            loss = loss + criterion.estimate_weights.get(name, 0.0) * disparity_loss(est, target)
        if step % args.every == 0 or step == args.steps:
            with torch.no_grad():
                cols = {"final": out.disparity, **out.disparity_estimates}
                if header is None:
                    header = f"{'step':>6}{'loss':>9}" + "".join(f"{'EPE ' + k:>13}" for k in cols) + f"{'s/step':>8}"
                    print(header)
                print(f"{step:>6}{float(loss):>9.2f}" + "".join(f"{epe(v):>13.2f}" for v in cols.values())
                      + f"{(time.time() - t0) / max(step, 1):>8.2f}", flush=True)
        if step == args.steps:
            break
        optim.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        optim.step()


def model_input_size(preset: str) -> list[int]:
    from instr.model.presets import get_config

    return get_config(preset)["input_size"]


if __name__ == "__main__":
    main()
