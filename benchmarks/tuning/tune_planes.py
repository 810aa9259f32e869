"""Choose the background planes (instr/read/background_planes.py) on rendered TRAINING-split frames.

    python benchmarks/tune.py planes ~/.cache/instr/tune [~/.cache/instr/tune2 ...] [--weights lite]
        [--planes 0 1 3] [--below 0.15 0.3] [--weak-margin 0 0.2 9] [--halo-px 1 inf]
        [--halo-keep-zncc 0.7 2] [--threads 2]

Each frame runs the weights' default read once; the photometric search around the network's
disparity runs once (the weights' refinement settings), then every setting completes the
background from it, as ``Predictor.disparity`` does. Per sensor and setting, frame means of: object
EPE (as ``instr eval``), the EPE and > 3 px rate on background pixels (gt id 0), the table plane's
RMS over the whole table and where it is 0.5-0.7 m away (``metrics.table_flatness``), the share of
pixels the planes set, and the completion's time at the frame's resolution. ``--halo-px inf``
turns the edge-halo rule off, ``--halo-keep-zncc 2`` its 5x5 check. Never run it on validation or
held-out frames.
"""

from __future__ import annotations

import argparse
import itertools
import sys
import time
from collections import defaultdict
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from instr.eval.metrics import disparity_errors, table_flatness  # noqa: E402
from instr.predictor import Predictor  # noqa: E402
from instr.read import background_planes  # noqa: E402
from instr.read.background_planes import complete_background  # noqa: E402
from instr.read.photometric import RefineSettings, search_disparity, to_gray  # noqa: E402
from instr.stios import StiosDataset  # noqa: E402

COLUMNS = ["obj EPE", "bg EPE", "bg>3px %", "table mm", "0.6m mm", "planar %", "ms"]


def frame_row(disp: np.ndarray, planar: np.ndarray, fr, ms: float) -> list[float]:
    gt_disp = fr.camera.depth_to_disparity(fr.depth)
    objects, background = fr.gt > 0, (fr.gt == 0) & (fr.depth > 0)
    err = np.abs(disp - gt_disp)[background]
    flat = table_flatness(fr.camera.disparity_to_depth(disp), fr.depth, fr.gt, fr.camera)
    return [disparity_errors(disp, gt_disp, objects)["epe"], float(err.mean()), 100 * float((err > 3).mean()),
            1000 * flat["plane_rms_m"], 1000 * flat["plane_rms_06_m"], 100 * float(planar.mean()), ms]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("roots", nargs="+", type=Path)
    ap.add_argument("--weights", default="lite")
    ap.add_argument("--planes", type=int, nargs="+", default=[0, 1, 3])
    ap.add_argument("--below", type=float, nargs="+", default=[background_planes.BACKGROUND_BELOW])
    ap.add_argument("--weak-margin", type=float, nargs="+", default=[background_planes.WEAK_MARGIN])
    ap.add_argument("--halo-px", type=float, nargs="+", default=[background_planes.HALO_PX])
    ap.add_argument("--halo-keep-zncc", type=float, nargs="+", default=[background_planes.HALO_KEEP_ZNCC])
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    predictor = Predictor.load(args.weights, refine=True)
    base = predictor.refine or RefineSettings()
    rows: dict[tuple[str, int, float, float, float, float], list[list[float]]] = defaultdict(list)
    for root in args.roots:
        ds = StiosDataset(root)
        for fr in ds.labelled_frames():
            predictor.set_stereo_pair(fr.left, fr.right, fr.camera)
            network = predictor.network_disparity()
            left, right = to_gray(fr.left), to_gray(fr.right)
            found = search_disparity(left, right, network, base.radius, base)
            for below in args.below:
                unclaimed = predictor.unclaimed_pixels(below)
                for planes, margin, halo, keep in itertools.product(args.planes, args.weak_margin, args.halo_px,
                                                                    args.halo_keep_zncc):
                    background_planes.WEAK_MARGIN = margin  # these are read at call time
                    background_planes.HALO_PX, background_planes.HALO_KEEP_ZNCC = halo, keep
                    t0 = time.perf_counter()
                    disp, planar = complete_background(left, right, network, found, unclaimed,
                                                       replace(base, planes=planes))
                    ms = (time.perf_counter() - t0) * 1000
                    rows[(fr.ref.sensor, planes, below, margin, halo, keep)].append(frame_row(disp, planar, fr, ms))
    print(f"{'sensor':>10} {'planes':>7} {'below':>6} {'margin':>6} {'halo':>5} {'keep':>5} "
          + " ".join(f"{c:>9}" for c in COLUMNS))
    for (sensor, planes, below, margin, halo, keep), r in sorted(rows.items()):
        a = np.array(r)
        cells = " ".join(f"{np.nanmean(a[:, k]):9.2f}" for k in range(a.shape[1]))
        print(f"{sensor:>10} {planes:>7} {below:>6.2f} {margin:>6.2f} {halo:>5.1f} {keep:>5.1f} {cells}  ({len(a)} frames)",
              flush=True)


if __name__ == "__main__":
    main()
