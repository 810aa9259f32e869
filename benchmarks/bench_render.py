"""Renderer throughput: stereo pairs per second at 480x640 (STIOS layout written), 1 and 2 workers.

    python benchmarks/bench_render.py [--pairs 48]

"fork" is what `instr render` uses; "spawn" (each worker imports open3d etc. first) is shown for
comparison. Times include pool start-up.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from instr.camera import Camera  # noqa: E402
from instr.synth.generate import render_dataset  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--pairs", type=int, default=48)
    args = ap.parse_args()
    cam = Camera.preset("rc_visard", 640, 480)
    print(f"{'workers':>8}{'start':>7}{'pairs':>7}{'seconds':>9}{'pairs/s':>9}")
    # fork first: a process may fork its workers only before it has ray-cast itself.
    for workers, method in ((2, "fork"), (2, "spawn"), (1, "-")):
        with tempfile.TemporaryDirectory() as d:
            t0 = time.perf_counter()
            n = render_dataset(Path(d), cam, "rc_visard", 1, args.pairs, seed=77, workers=workers, progress=False,
                               start_method="spawn" if method == "-" else method)
            dt = time.perf_counter() - t0
        print(f"{workers:>8}{method:>7}{n:>7}{dt:>9.2f}{n / dt:>9.2f}")


if __name__ == "__main__":
    main()
