"""Choose the photometric disparity refinement (instr/read/photometric.py) on rendered TRAINING-split frames.

    python benchmarks/tune.py refine ~/.cache/instr/tune [~/.cache/instr/tune2 ...] [--weights lite]
        [--radius 6 8 10] [--window 9 11 13] [--min-zncc 0.5 0.7] [--min-texture 2] [--max-speckle 0 1]
        [--threads 2]

Each frame runs the weights' default read once without refinement; every setting is then applied
to that same disparity, as ``Predictor.disparity`` applies it. Per sensor and setting, frame means
of: object EPE and > 3 px rate (as ``instr eval``), the share of object pixels the search moved,
the table plane's RMS over the whole table and where it is 0.5-0.7 m away
(``metrics.table_flatness``), and the refinement's time at the frame's resolution. Never run it on
validation or held-out frames: the choice is stored with ``instr export-weights CKPT OUT --refine``.
"""

from __future__ import annotations

import argparse
import itertools
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from instr.eval.metrics import disparity_errors, table_flatness  # noqa: E402
from instr.predictor import Predictor  # noqa: E402
from instr.read.photometric import RefineSettings, refine_disparity, to_gray  # noqa: E402
from instr.stios import StiosDataset  # noqa: E402

COLUMNS = ["EPE px", ">3px %", "moved %", "table mm", "0.6m mm", "ms"]


def frame_row(disp: np.ndarray, moved: np.ndarray | None, fr, ms: float) -> list[float]:
    gt_disp = fr.camera.depth_to_disparity(fr.depth)
    objects = fr.gt > 0
    err = disparity_errors(disp, gt_disp, objects)
    flat = table_flatness(fr.camera.disparity_to_depth(disp), fr.depth, fr.gt, fr.camera)
    share = float(moved[objects].mean()) if moved is not None and objects.any() else 0.0
    return [err["epe"], 100 * err["bad3"], 100 * share, 1000 * flat["plane_rms_m"], 1000 * flat["plane_rms_06_m"], ms]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("roots", nargs="+", type=Path)
    ap.add_argument("--weights", default="lite")
    ap.add_argument("--radius", type=int, nargs="+", default=[6, 8, 10])
    ap.add_argument("--window", type=int, nargs="+", default=[9, 11, 13])
    ap.add_argument("--min-zncc", type=float, nargs="+", default=[0.5, 0.7])
    ap.add_argument("--min-texture", type=float, nargs="+", default=[2.0])
    ap.add_argument("--max-speckle", type=float, nargs="+", default=[0.0, 1.0])
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    predictor = Predictor.load(args.weights, refine=False)
    settings = [RefineSettings(*values) for values in itertools.product(
        args.radius, args.window, args.min_zncc, args.min_texture, args.max_speckle)]
    rows: dict[tuple[str, RefineSettings | None], list[list[float]]] = defaultdict(list)
    for root in args.roots:
        ds = StiosDataset(root)
        for fr in ds.labelled_frames():
            predictor.set_stereo_pair(fr.left, fr.right, fr.camera)
            disp = predictor.disparity()
            rows[(fr.ref.sensor, None)].append(frame_row(disp, None, fr, 0.0))
            left, right = to_gray(fr.left), to_gray(fr.right)
            for s in settings:
                t0 = time.perf_counter()
                refined, moved = refine_disparity(left, right, disp, s)
                rows[(fr.ref.sensor, s)].append(frame_row(refined, moved, fr, (time.perf_counter() - t0) * 1000))
    head = ["sensor", "radius", "window", "zncc", "texture", "speckle"]
    print(" ".join(f"{h:>{10 if k == 0 else 7}}" for k, h in enumerate(head)) + " " + " ".join(f"{c:>9}" for c in COLUMNS))
    for (sensor, s), r in sorted(rows.items(), key=lambda kv: (kv[0][0], kv[0][1] is not None,
                                                               tuple(kv[0][1].to_config().values()) if kv[0][1] else ())):
        a = np.array(r)
        head = f"{sensor:>10} " + (f"{s.radius:>7} {s.window:>7} {s.min_zncc:>7.2f} {s.min_texture:>7.1f} {s.max_speckle:>7.1f}"
                                   if s else f"{'none':>7} {'':>7} {'':>7} {'':>7} {'':>7}")
        cells = " ".join(f"{np.nanmean(a[:, k]):9.2f}" for k in range(a.shape[1]))
        print(f"{head} {cells}  ({len(a)} frames)", flush=True)


if __name__ == "__main__":
    main()
