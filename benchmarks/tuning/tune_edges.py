"""Choose the guided filter's radius and eps (instr/read/edges.py) on rendered TRAINING-split frames.

    instr render --out ~/.cache/instr/tune --sensor rc_visard --surfaces 2 --frames-per-surface 12 \\
        --seed 77 --split train
    python benchmarks/tune.py edges ~/.cache/instr/tune [--sensor rc_visard] [--weights lite]

Prints mIoU / F1 (STIOS protocol on the per-query masks) and boundary F (Xie et al., exclusive
instances) for each setting beside no snapping. The filter runs as the predictor runs it: at half
the input size (radius given at 640-px width), probabilities brought back up bilinearly, the id map
by nearest neighbour. Never run on validation or held-out frames: the
chosen values are the defaults in instr/read/edges.py.
"""

from __future__ import annotations

import argparse
import itertools
import sys
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn.functional as F

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from instr.eval.metrics import stios_scores, xie_scores  # noqa: E402
from instr.predictor import Predictor  # noqa: E402
from instr.read.edges import gray_guide, guided_filter, radius_for  # noqa: E402
from instr.read.postprocess import instances_from_probs  # noqa: E402
from instr.stios import StiosDataset  # noqa: E402


def tuning_arguments(doc: str) -> argparse.ArgumentParser:
    """What every tuning script takes: a training-split STIOS root, a sensor, the weights."""
    ap = argparse.ArgumentParser(description=doc.splitlines()[0])
    ap.add_argument("root", help="rendered TRAINING-split frames (never validation)")
    ap.add_argument("--sensor", default="rc_visard")
    ap.add_argument("--weights", default="lite")
    return ap


def main() -> None:
    ap = tuning_arguments(__doc__)
    ap.add_argument("--radii", default="4,8,16")
    ap.add_argument("--eps", default="1e-4,1e-3,1e-2")
    args = ap.parse_args()
    torch.set_num_threads(2)
    predictor = Predictor.load(args.weights, snap_edges=False)
    ds = StiosDataset(args.root, args.sensor)
    frames = []
    for ref in [f for f in ds.frames if f.gt is not None]:
        fr = ds.load(ref)
        predictor.set_stereo_pair(fr.left, fr.right, fr.camera)
        h, w = fr.left.shape[:2]
        logits = torch.from_numpy(predictor.logits())
        half = F.interpolate(logits[None], size=(h // 2, w // 2), mode="bilinear", align_corners=False)[0]
        frames.append((torch.sigmoid(half), gray_guide(fr.left, (h // 2, w // 2)), fr.gt))
    settings = [None, *itertools.product([int(r) for r in args.radii.split(",")],
                                         [float(e) for e in args.eps.split(",")])]
    print(f"{len(frames)} frames of {args.root}/{args.sensor}, weights {args.weights}")
    print(f"{'radius':>7}{'eps':>9}{'mIoU':>8}{'F1':>8}{'boundary F':>12}")
    for setting in settings:
        ious, f1s, bfs = [], [], []
        for probs, guide, gt in frames:
            q = probs if setting is None else guided_filter(probs, guide, radius_for(guide.shape[1], setting[0]),
                                                            setting[1])
            full = F.interpolate(q[None], size=gt.shape, mode="bilinear", align_corners=False)[0]
            s = stios_scores((full >= 0.5).numpy(), gt)
            ious.append(s["iou"])
            f1s.append(s["f1"])
            ids = cv2.resize(instances_from_probs(q).instances, gt.shape[::-1], interpolation=cv2.INTER_NEAREST)
            bfs.append(xie_scores(ids, gt)["boundary_f"])
        r, e = ("-", "-") if setting is None else setting
        print(f"{r!s:>7}{e!s:>9}{100 * np.mean(ious):>8.1f}{100 * np.mean(f1s):>8.1f}{100 * np.mean(bfs):>12.1f}",
              flush=True)


if __name__ == "__main__":
    main()
