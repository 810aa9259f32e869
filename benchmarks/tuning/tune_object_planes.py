"""The objects' planes (instr/read/object_planes.py) on and off, on rendered TRAINING-split frames.

    python benchmarks/tune.py object-planes ~/.cache/instr/tune [~/.cache/instr/tune2 ...]
        [--weights lite] [--min-trusted 300] [--radius 0 3] [--threads 2]

Each frame runs the weights' default read once (``Predictor.set_stereo_pair``); then its
``disparity`` is read without and with the objects' planes (the same search and background
planes, ``RefineSettings.object_planes``), at each ``--min-trusted`` and each ``--radius`` (the
search around an instance's plane, ``RefineSettings.object_plane_radius``; 0: none). Per sensor and setting,
frame means of: object EPE (as ``instr eval``), the EPE on the object pixels whose gt match lies
outside the right view (u < d), background EPE, and the time of the refinement (median ms: the search,
the background planes and, when on, the objects' planes, then the final masks' completion with the
mask refiner those masks need). Never run it on
validation or held-out frames.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import defaultdict
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from labelled_frames import labelled_frames, refining_predictor  # noqa: E402

from instr.read import object_planes  # noqa: E402
from instr.read.photometric import RefineSettings  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("roots", nargs="+")
    ap.add_argument("--weights", default="lite")
    ap.add_argument("--min-trusted", type=int, nargs="+", default=[object_planes.MIN_TRUSTED])
    ap.add_argument("--radius", type=int, nargs="+", default=[0, RefineSettings().object_plane_radius])
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    pred = refining_predictor(args.weights, args.threads)
    base = pred.refine
    settings = [("off", None, 0)] + [(f"min_trusted {n} r{r}", n, r) for n in args.min_trusted for r in args.radius]
    rows: dict[tuple[str, str], list[tuple[float, float, float, float]]] = defaultdict(list)
    for sensor, fr, gt in labelled_frames(args.roots):
        pred.set_stereo_pair(fr.left, fr.right, fr.camera)
        objects, background = fr.gt > 0, (fr.gt == 0) & (gt > 0)
        hidden = objects & (np.arange(gt.shape[1])[None] < gt)
        for name, n, radius in settings:
            pred.refine = replace(base, object_planes=n is not None, object_plane_radius=radius)
            if n is not None:
                object_planes.MIN_TRUSTED = n
            pred._disparities.refine = pred.refine  # the same network read, refined again (and its
            pred._disparities._cache.clear()  # final masks, which the mask refiner makes from the refinement)
            pred._half_cache, pred._probs_cache, pred._instances_cache = {}, {}, {}
            t0 = time.perf_counter()
            err = np.abs(pred.disparity() - gt)
            ms = 1000 * (time.perf_counter() - t0)
            rows[(sensor, name)].append((float(err[objects].mean()),
                                         float(err[hidden].mean()) if hidden.any() else np.nan,
                                         float(err[background].mean()), ms))
    print(f"{'sensor':<10}{'setting':<22}{'frames':>7}{'obj EPE':>9}{'hidden EPE':>12}{'bg EPE':>8}{'ms':>7}")
    for (sensor, name), vals in rows.items():
        a = np.array(vals)
        print(f"{sensor:<10}{name:<22}{len(a):>7}{a[:, 0].mean():>9.3f}{np.nanmean(a[:, 1]):>12.2f}"
              f"{a[:, 2].mean():>8.3f}{np.median(a[:, 3]):>7.0f}")


if __name__ == "__main__":
    main()
