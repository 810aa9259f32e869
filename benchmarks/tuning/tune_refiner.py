"""Choose the mask refiner's growth limit (instr/read/mask_refiner.py, MAX_GROWTH) on rendered
TRAINING-split frames, beside the unrefined read.

    make tune-set
    python benchmarks/tune.py refiner ~/.cache/instr/tune ~/.cache/instr/tune2 [--sensor zed]

The network runs once per frame, as the predictor runs it; each row then refines its snapped
masks with one limit and scores them as ``instr eval`` does: mIoU / F1 (STIOS protocol on the
per-query masks), boundary F (Xie et al., exclusive instances) and instances that are not an
object per frame. Never run on validation or held-out frames.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from instr.eval.metrics import false_instances, stios_scores, xie_scores  # noqa: E402
from instr.predictor import Predictor  # noqa: E402
from instr.read.mask_refiner import refine_probabilities  # noqa: E402
from instr.read.postprocess import default_min_area, instances_from_logits  # noqa: E402
from instr.stios import StiosDataset  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("roots", nargs="+", help="rendered TRAINING-split roots (never validation)")
    ap.add_argument("--sensor", default="rc_visard")
    ap.add_argument("--weights", default="lite")
    ap.add_argument("--limits", default="1.5,2,3,inf", help="growth limits to score")
    args = ap.parse_args()
    torch.set_num_threads(2)
    predictor = Predictor.load(args.weights)
    refiner, predictor.mask_refiner = predictor.mask_refiner, None  # each row refines the snapped read itself
    if refiner is None:
        raise SystemExit(f"{args.weights} carries no mask refiner")
    limits = [None, *(float(x) for x in args.limits.split(","))]
    rows: dict[float | None, list[dict]] = {lim: [] for lim in limits}
    for root in args.roots:
        ds = StiosDataset(root, args.sensor)
        for ref in [f for f in ds.frames if f.gt is not None]:
            fr = ds.load(ref)
            predictor.set_stereo_pair(fr.left, fr.right, fr.camera)
            logits = torch.from_numpy(predictor.logits())
            snapped, pair = predictor.half_probabilities(), predictor.refiner_features()
            size = fr.gt.shape
            for lim in limits:
                probs = snapped if lim is None else refine_probabilities(refiner, snapped, pair, lim)
                full = F.interpolate(probs[None], size=size, mode="bilinear", align_corners=False)[0]
                rec = stios_scores((full >= 0.5).numpy(), fr.gt)
                inst = instances_from_logits(logits, size, 0.5, default_min_area(size), snapped=probs).instances
                rec["boundary_f"] = xie_scores(inst, fr.gt)["boundary_f"]
                rec["false"] = false_instances(inst, fr.gt)
                rows[lim].append(rec)
    print(f"{len(rows[None])} frames of {', '.join(args.roots)} / {args.sensor}, weights {args.weights}")
    print(f"{'limit':>10}{'mIoU':>8}{'F1':>8}{'boundary F':>12}{'false / frame':>15}")
    for lim, recs in rows.items():
        name = "unrefined" if lim is None else f"{lim:g}"
        print(f"{name:>10}{100 * np.mean([r['iou'] for r in recs]):>8.1f}{100 * np.mean([r['f1'] for r in recs]):>8.1f}"
              f"{100 * np.mean([r['boundary_f'] for r in recs]):>12.1f}{np.mean([r['false'] for r in recs]):>15.2f}")


if __name__ == "__main__":
    main()
