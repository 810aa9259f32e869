"""Re-run one of the read's choices for a set of weights, on rendered TRAINING-split frames (never on
validation, held-out or real evaluation frames). Each choice is a script in ``benchmarks/tuning/``
that prints its table, best first; this is their one entry point.

    python benchmarks/tune.py                      # the choices, one line each
    python benchmarks/tune.py layer --help         # one choice's options
    python benchmarks/tune.py layer ~/.cache/instr/tune --weights my_weights.pt
"""

from __future__ import annotations

import runpy
import sys
from pathlib import Path

TUNING = Path(__file__).resolve().parent / "tuning"

# choice -> (script, what it chooses, where the choice lives)
CHOICES = {
    "resolution": ("tune_resolution.py", "the network input size", "config infer_size"),
    "layer": ("tune_layer.py", "the decoder layer, or the mean of all layers", "config mask_layer, mask_ensemble"),
    "mirror": ("tune_mirror.py", "whether the mirrored pair is read too", "config mirror_read"),
    "edges": ("tune_edges.py", "the guided filter's radius and eps", "instr/read/edges.py"),
    "instances": ("tune_instances.py", "the score threshold and minimum area", "instr/read/postprocess.py"),
    "refine": ("tune_refine.py", "the photometric search's radius, window and thresholds",
               "config photometric_refine"),
    "planes": ("tune_planes.py", "the background planes", "instr/read/background_planes.py"),
    "object-planes": ("tune_object_planes.py", "the objects' planes", "instr/read/object_planes.py"),
    "refiner": ("tune_refiner.py", "the mask refiner's growth limit", "instr/read/mask_refiner.py"),
    "baseline": ("tune_baseline.py", "the classical baseline's thresholds", "instr/eval/baseline.py"),
}


def usage() -> str:
    rows = [f"  {name:<14} {what} ({where})" for name, (_, what, where) in CHOICES.items()]
    return "usage: python benchmarks/tune.py CHOICE [options]\n\nchoices:\n" + "\n".join(rows)


def main(argv: list[str]) -> int:
    if not argv or argv[0] in ("-h", "--help"):
        print(usage())
        return 0
    name, rest = argv[0], argv[1:]
    if name not in CHOICES:
        print(f"tune.py: error: unknown choice {name!r}\n\n{usage()}", file=sys.stderr)
        return 2
    script = TUNING / CHOICES[name][0]
    sys.argv = [f"benchmarks/tune.py {name}", *rest]
    sys.path.insert(0, str(TUNING))
    runpy.run_path(str(script), run_name="__main__")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
