"""Where a Predictor's read spends its time, stage by stage: each stage's own milliseconds per call.

    python benchmarks/profile_read.py [--weights lite] [--frame rc_visard/demo/00] [--runs 9] [--threads 2]

A call is what a user runs for one pair: set_stereo_pair + predict. Each stage is timed around its
function, and the time of the stages it calls is taken out of it, so the rows add up to the call
(the rest is what no timed function covers). Unlike cProfile this adds almost nothing to the call.
"""

from __future__ import annotations

import argparse
import functools
import sys
import time
from collections import defaultdict
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import instr.predictor as predictor_module  # noqa: E402
import instr.read.layer_ensemble as layer_ensemble  # noqa: E402
import instr.read.mask_reads as mask_reads  # noqa: E402
import instr.read.pair_disparity as pair_disparity  # noqa: E402
from instr.stios import StiosDataset  # noqa: E402

READING = "reading the passes (layer means, the mirrored pass brought back)"
REFINEMENT_REST = "the rest of the disparity refinement"
# (where the function is looked up when called, its name, the stage it counts towards), in table order
STAGES = [
    (predictor_module.Predictor, "_network", "the network's passes"),
    (predictor_module, "preprocess", "preprocessing (resize, normalise)"),
    (predictor_module.Predictor, "_read", READING),
    (predictor_module.Predictor, "_mirrored_read", READING),
    (layer_ensemble, "matched_mean", READING),
    (pair_disparity, "search_disparity", "the main ZNCC search around the network's disparity"),
    (pair_disparity, "complete_background", "the background planes, with their searches"),
    (pair_disparity, "complete_objects", "each object's plane, with its search (both completions)"),
    (pair_disparity.PairDisparity, "_read", REFINEMENT_REST),
    (pair_disparity.PairDisparity, "_final", REFINEMENT_REST),
    (mask_reads, "refine_probabilities", "the mask refiner"),
]


class StageTimer:
    """Wraps functions so that each call adds its own time (less its timed callees') to its stage."""

    def __init__(self) -> None:
        self.own: dict[str, float] = defaultdict(float)
        self._children: list[float] = []

    def wrap(self, owner, name: str, stage: str) -> None:
        fn = getattr(owner, name)

        @functools.wraps(fn)
        def timed(*args, **kwargs):
            self._children.append(0.0)
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                took = time.perf_counter() - t0
                self.own[stage] += took - self._children.pop()
                if self._children:
                    self._children[-1] += took

        setattr(owner, name, timed)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", default="lite")
    ap.add_argument("--frame", default="rc_visard/demo/00", help="a demo frame's key: SENSOR/SURFACE/NAME")
    ap.add_argument("--runs", type=int, default=9)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    timer = StageTimer()
    for owner, name, stage in STAGES:
        timer.wrap(owner, name, stage)
    predictor = predictor_module.Predictor.load(args.weights)
    demo = StiosDataset(ROOT / "assets" / "demo")
    frame = demo.load(demo.find(args.frame))
    left, right = frame.left, frame.right  # the training camera scaled to the image, as the bench's calls

    def call() -> None:
        predictor.set_stereo_pair(left, right)
        predictor.predict()

    for _ in range(2):  # warm-up: allocator, oneDNN kernels
        call()
    timer.own.clear()
    total = 0.0
    for _ in range(args.runs):
        t0 = time.perf_counter()
        call()
        total += time.perf_counter() - t0
    rows = [(stage, timer.own[stage]) for stage in dict.fromkeys(s for _, _, s in STAGES)]
    rows.append(("the rest: instances, edge snapping, copies", total - sum(t for _, t in rows)))
    print(f"{args.weights} on {args.frame}, {args.runs} calls, {args.threads} threads: "
          f"{total / args.runs * 1000:.1f} ms a call")
    print(f"{'stage':70s} {'ms a call':>9s} {'share':>6s}")
    for stage, took in rows:
        print(f"{stage:70s} {took / args.runs * 1000:9.1f} {took / total:6.0%}")


if __name__ == "__main__":
    main()
