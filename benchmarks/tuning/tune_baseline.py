"""Tune the classical baseline (instr.eval.baseline.PlaneBaseline) on validation frames only: a grid over
its thresholds, scored by the STIOS protocol. Prints the table, best first.

    python benchmarks/tune.py baseline --data data/val --sensors rc_visard zed
"""

from __future__ import annotations

import argparse
import itertools
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from instr.eval.baseline import PlaneBaseline, baseline_max_disparity, classical_instances, padded_sgbm  # noqa: E402
from instr.eval.evaluate import score_baseline  # noqa: E402
from instr.stios import StiosDataset  # noqa: E402

GRID = {"min_height": [0.010, 0.016, 0.025, 0.035], "depth_edge": [0.01, 0.02, 0.04], "close_px": [1, 3],
        "min_area": [0.002, 0.004]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--data", required=True)
    ap.add_argument("--sensors", nargs="+", default=["rc_visard", "zed"])
    ap.add_argument("--limit", type=int, default=24)
    args = ap.parse_args()
    frames = []
    for sensor in args.sensors:
        ds = StiosDataset(args.data, sensor)
        for ref in [f for f in ds.frames if f.gt is not None][: args.limit]:
            fr = ds.load(ref)
            sg = padded_sgbm(fr.left, fr.right, baseline_max_disparity(fr.camera, PlaneBaseline()))
            frames.append((sensor, fr, sg))
    rows = []
    for values in itertools.product(*GRID.values()):
        p = replace(PlaneBaseline(), **dict(zip(GRID, values)))
        per = {s: [] for s in args.sensors}
        for sensor, fr, sg in frames:
            per[sensor].append(score_baseline(classical_instances(fr.left, fr.right, fr.camera, p, sg), fr.gt))
        miou = {s: 100 * np.mean([r["baseline_iou"] for r in v]) for s, v in per.items()}
        rows.append((np.mean(list(miou.values())), values, miou))
    rows.sort(key=lambda r: -r[0])
    print(f"{len(frames)} validation frames; " + "  ".join(GRID))
    print(f"{'mean mIoU':>10}  " + "".join(f"{s:>11}" for s in args.sensors) + "  parameters")
    for mean, values, miou in rows[:15]:
        print(f"{mean:>10.1f}  " + "".join(f"{miou[s]:>11.1f}" for s in args.sensors) + f"  {values}")


if __name__ == "__main__":
    main()
