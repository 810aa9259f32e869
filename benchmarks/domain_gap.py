"""Take the second domain's gap apart: which of its scene conditions, or its objects, cost the read.

    python benchmarks/domain_gap.py [--cache ~/.cache/instr/gap] [--weights lite] [--sensor rc_visard zed]

The second held-out domain (``--split domain2``) differs from validation in its shapes and textures
and in three scene conditions (``instr/synth/scene.py``: clutter, lights, camera). Each row renders
one mix of the two at the validation sets' size (2 surfaces of 12 frames per sensor, 480x640) and
scores the weights' read there with ``instr eval``'s protocol, beside the classical baseline:
- validation's objects (seeds 900 / 901, the validation sets themselves when no condition is on)
  under each condition alone, and under all three;
- the second domain's objects (seeds 950 / 951) under validation's conditions, and under its own
  (the second held-out set itself).
Under "lights" or "camera" the objects are validation's very objects: those conditions are drawn
after them. "clutter" draws more objects, so its scenes differ.

Rendered once into the cache, then read from there. Every set is validation-split or held-out
content: score weights on it, never train or choose anything on it.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from instr.camera import Camera  # noqa: E402
from instr.eval.evaluate import evaluate  # noqa: E402
from instr.predictor import Predictor  # noqa: E402
from instr.synth.generate import render_dataset  # noqa: E402
from instr.synth.scene import CONDITIONS  # noqa: E402

SEEDS = {("val", "rc_visard"): 900, ("val", "zed"): 901, ("domain2", "rc_visard"): 950, ("domain2", "zed"): 951}
# (objects: the split whose shapes and textures are drawn, conditions on)
ROWS = [("val", ()), *[("val", (c,)) for c in CONDITIONS], ("val", CONDITIONS), ("domain2", ()), ("domain2", CONDITIONS)]


def set_name(split: str, conditions: tuple[str, ...]) -> str:
    return f"{split}_{'+'.join(conditions) or 'plain'}"


def render_set(cache: Path, split: str, conditions: tuple[str, ...], sensor: str) -> Path:
    """The set's root under ``cache``, rendered unless it is complete (resumable)."""
    root = cache / set_name(split, conditions)
    render_dataset(root, Camera.preset(sensor, 640, 480), sensor, 2, 12, SEEDS[(split, sensor)], split,
                   progress=False, resume=True, conditions=conditions)
    return root


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cache", type=Path, default=Path.home() / ".cache/instr/gap")
    ap.add_argument("--weights", default="lite")
    ap.add_argument("--sensor", nargs="+", default=["rc_visard", "zed"])
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    predictor = Predictor.load(args.weights)
    head = " | ".join(f"{s}: mIoU / F1 | {s}: baseline" for s in args.sensor)
    print(f"| objects | conditions | {head} |")
    print("|---|---|" + "---|---|" * len(args.sensor))
    for split, conditions in ROWS:
        cells = []
        for sensor in args.sensor:
            root = render_set(args.cache, split, conditions, sensor)
            res = evaluate(predictor, root, sensor, with_sgbm=False, progress=False)
            base = res["baseline"]
            cells.append(f"{res['miou']:.1f} / {res['f1']:.1f} | {base['miou']:.1f} / {base['f1']:.1f}")
        objects = "validation's" if split == "val" else "the second domain's"
        print(f"| {objects} | {', '.join(conditions) or 'validation'} | {' | '.join(cells)} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
