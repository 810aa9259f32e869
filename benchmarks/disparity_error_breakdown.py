"""Where the shipped read's object disparity error lies, on rendered TRAINING-split frames.

    python benchmarks/disparity_error_breakdown.py ~/.cache/instr/tune [~/.cache/instr/tune2 ...]
        [--weights lite] [--threads 2]

Each gt object pixel (with gt depth) of each frame falls in one class, by what the refinement
(``PairDisparity.disparity``) did with it:
- unclaimed, background: no instance of the network's read (``network_instances``) holds it and
  every mask is below the background planes' threshold (``unclaimed_pixels``), within 10 px of
  an instance ("near": an object's edge that went to the table) or further ("far": a missed object);
- unclaimed, ring: no instance holds it, but some mask is above that threshold;
- hidden: an instance holds it and its gt match lies within half a patch of the right view's left
  edge or beyond it (u - d < window / 2: no patch comparison reaches it);
- unmatched: an instance holds it, inside the right view, and the search around the network's
  estimate accepted nothing;
- matched: the rest.
Per sensor: each class's share of the object pixels and its part of the object EPE (px summed
over the class / object pixels, frame means; the parts add up to the EPE), and the share of
object pixels in it that are > 3 px off. Never run it on validation or held-out frames.
"""

from __future__ import annotations

import argparse
import sys
from collections import defaultdict
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from labelled_frames import labelled_frames, refining_predictor  # noqa: E402

from instr.predictor import Predictor  # noqa: E402

CLASSES = ["unclaimed, background near", "unclaimed, background far", "unclaimed, ring", "hidden", "unmatched",
           "matched"]
NEAR_PX = 10


def classes(pred: Predictor, gt_disparity: np.ndarray, objects: np.ndarray) -> dict[str, np.ndarray]:
    """(H, W) bool per class over ``objects`` for the predictor's current pair (see the docstring),
    after its ``disparity``: the classes read the search that refinement ran."""
    pair = pred._disparities
    assert pair is not None and pair.refine is not None
    pair.read()
    found = pair._found
    assert found is not None
    inst, background = pred.network_instances(), pred.unclaimed_pixels()
    near = cv2.dilate((inst > 0).astype(np.uint8), np.ones((2 * NEAR_PX + 1,) * 2, np.uint8)) > 0
    hidden = np.arange(gt_disparity.shape[1])[None] - gt_disparity < pair.refine.window // 2
    claimed = objects & (inst > 0)
    unclaimed = objects & (inst == 0)
    return {"unclaimed, background near": unclaimed & background & near,
            "unclaimed, background far": unclaimed & background & ~near,
            "unclaimed, ring": unclaimed & ~background,
            "hidden": claimed & hidden,
            "unmatched": claimed & ~hidden & ~found.accepted,
            "matched": claimed & ~hidden & found.accepted}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("roots", nargs="+")
    ap.add_argument("--weights", default="lite")
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    pred = refining_predictor(args.weights, args.threads)
    sums: dict[tuple[str, str, str], float] = defaultdict(float)
    frames: dict[str, int] = defaultdict(int)
    for sensor, fr, gt in labelled_frames(args.roots):
        pred.set_stereo_pair(fr.left, fr.right, fr.camera)
        objects = (fr.gt > 0) & (gt > 0)
        n = max(int(objects.sum()), 1)
        err = np.abs(pred.disparity() - gt)
        frames[sensor] += 1
        sums[(sensor, "all", "epe")] += float(err[objects].sum()) / n
        for name, m in classes(pred, gt, objects).items():
            sums[(sensor, name, "share")] += 100.0 * m.sum() / n
            sums[(sensor, name, "epe")] += float(err[m].sum()) / n
            sums[(sensor, name, "bad3")] += 100.0 * (m & (err > 3)).sum() / n
    print(f"{'sensor':<10}{'class':<30}{'% of pixels':>12}{'EPE part px':>13}{'> 3 px, % of pixels':>21}")
    for sensor, count in frames.items():
        for name in CLASSES:
            row = [sums[(sensor, name, k)] / count for k in ("share", "epe", "bad3")]
            print(f"{sensor:<10}{name:<30}{row[0]:>12.1f}{row[1]:>13.3f}{row[2]:>21.1f}")
        print(f"{sensor:<10}{'all (' + str(count) + ' frames)':<30}{100.0:>12.1f}{sums[(sensor, 'all', 'epe')] / count:>13.3f}")


if __name__ == "__main__":
    main()
