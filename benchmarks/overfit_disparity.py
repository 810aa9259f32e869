"""Sanity check for the disparity head: can the model fit the disparity of a few fixed frames at all?

Trains on one fixed batch of rendered frames with the disparity loss alone (masks ignored), starting
from the shipped lite weights, and prints the loss and the end-point error on valid pixels (training-
camera px at 640 width, the unit of the target) every few steps, beside the error of a constant
(the target's median). If the error does not fall far below the constant's, the architecture or
the target cannot learn disparity, and more training will not help.

    python benchmarks/overfit_disparity.py [--frames 4] [--steps 300] [--freeze layer1,layer2]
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

from instr.data import make_sample  # noqa: E402
from instr.predictor import Predictor  # noqa: E402
from instr.synth.generate import random_camera, render_frame  # noqa: E402


class Normalize(torch.nn.Module):
    """Unit-length feature vectors: the correlation becomes a cosine similarity in [-1, 1]."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.normalize(x, dim=1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--weights", default="lite")
    ap.add_argument("--frames", type=int, default=4)
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--freeze", default="layer1,layer2", help="modules kept fixed ('' for none)")
    ap.add_argument("--every", type=int, default=25)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--readout", default="regress", choices=["regress", "soft_argmin"],
                    help="soft_argmin: the expected displacement under a softmax over the stride-4 correlation "
                         "channels (GC-Net), plus the head's output as a residual (an experiment, not a preset)")
    ap.add_argument("--temperature", type=float, default=1.0, help="initial softmax scale of the soft-argmin")
    ap.add_argument("--cosine", action="store_true", help="L2-normalise the features before correlating")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    model = Predictor.load(args.weights, fuse=False).model.float()  # trainable: BatchNorm kept
    size = (192, 256)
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
    corr = {}
    soft = None
    if args.readout == "soft_argmin":
        c1 = model.corr_layer1
        # channel k is k * d_max_train / (c - 1) level px at the training camera whatever the camera
        # (the range follows f*b), i.e. x stride 4 x 640 / W_in in the target's unit
        disp_k = torch.linspace(0, c1.d_max_train, c1.channels) * 4 * 640 / size[1]
        log_temp = torch.nn.Parameter(torch.tensor(float(np.log(args.temperature))))
        if args.cosine:
            c1.down = torch.nn.Sequential(c1.down, Normalize())
        orig = c1.forward_with

        def forward_with(left, right, d_max):
            out = orig(left, right, d_max)
            corr["c1"] = out
            return out

        c1.forward_with = forward_with

        def soft(residual):
            p = torch.softmax(corr["c1"] * log_temp.exp(), 1)
            return (p * disp_k[None, :, None, None]).sum(1, keepdim=True) + residual

        model.disp_decoder.out_lay.weight.data.zero_()  # the residual starts at 0
        model.disp_decoder.out_lay.bias.data.zero_()
    frozen = [m for m in args.freeze.split(",") if m]
    for name in frozen:
        getattr(model, name).requires_grad_(False)
    params = [p for p in model.parameters() if p.requires_grad] + ([log_temp] if soft else [])
    optim = torch.optim.AdamW(params, lr=args.lr, weight_decay=0.0)
    model.train()
    for name in frozen:
        getattr(model, name).eval()
    print(f"{args.frames} frames at {size[1]}x{size[0]}; target {float(target[valid].min()):.1f}.."
          f"{float(target[valid].max()):.1f} px (median {const:.1f}); a constant's EPE {const_epe:.2f} px")
    print(f"{'step':>6}{'loss':>10}{'EPE px':>10}{'pred std':>10}{'target std':>12}{'s/step':>9}")
    t0 = time.time()
    for step in range(args.steps + 1):
        out = model(batch["left"], batch["right"], decode="last", ratio=batch["ratio"], full_res=False)
        disp = soft(out.disparity) if soft else out.disparity
        pred = F.interpolate(disp, size=target.shape[-2:], mode="bilinear", align_corners=False)
        loss = F.smooth_l1_loss(pred[valid], target[valid], beta=1.0)
        if step % args.every == 0 or step == args.steps:
            with torch.no_grad():
                epe = float((pred[valid] - target[valid]).abs().mean())
                print(f"{step:>6}{float(loss):>10.3f}{epe:>10.2f}{float(pred[valid].std()):>10.2f}"
                      f"{float(target[valid].std()):>12.2f}{(time.time() - t0) / max(step, 1):>9.2f}", flush=True)
        if step == args.steps:
            break
        optim.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        optim.step()


if __name__ == "__main__":
    main()
