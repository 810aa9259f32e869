"""Label frames from a file of clicks, with the annotator's "click object" tool (``annotator.clicks``
on the shipped weights' read), and write what the annotator writes (``gt/NN.png``, ``labels/NN.json``).

    python benchmarks/label_from_clicks.py --data ~/.cache/instr/real --clicks assets/real/clicks.yaml \
        --out assets/real [--overlays DIR] [--only oakd/desk]

The clicks file keeps the labels reproducible and shows the work behind them: per frame
(``<sensor>/<scene>``), one entry per object in the order it was labelled::

    oakd/desk:
      - name: monitor
        clicks: [[180, 335], [150, 300, -]]   # (row, col) in image pixels; "-" marks a background click
      - name: pen cup
        polygon: [[230, 250], [230, 262], [245, 262], [245, 250]]   # (row, col) vertices, where clicks fail
      - name: chair
        polygons: [[[...]], [[...]]]   # one object in several pieces

As in the annotator, each object takes only pixels no earlier object holds. The table printed gives,
per frame, its objects, clicks and polygon vertices (the actions a person makes) and the tool's time.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from annotator.clicks import ClickSegmenter  # noqa: E402
from annotator.document import Document  # noqa: E402
from annotator.formats import frame_paths, write_labels, write_stios  # noqa: E402
from annotator.tools import polygon_region  # noqa: E402
from instr.palette import palette  # noqa: E402
from instr.predictor import Predictor  # noqa: E402
from instr.stios import StiosDataset  # noqa: E402


def object_mask(seg: ClickSegmenter, spec: dict) -> tuple[np.ndarray, int]:
    """One object's mask from its clicks (or polygon); the number of actions it took."""
    if "polygon" in spec or "polygons" in spec:  # an object seen in pieces (a chair's legs) takes several
        polygons = spec.get("polygons") or [spec["polygon"]]
        mask = np.zeros(seg.shape, bool)
        for poly in polygons:
            mask |= polygon_region(seg.shape, [(c, r) for r, c in poly])
        return mask, sum(len(p) for p in polygons)
    seg.reset()
    mask = np.zeros(seg.shape, bool)
    for click in spec["clicks"]:
        mask = seg.click(click[0], click[1], positive=not (len(click) > 2 and click[2] == "-"))
    return mask, len(spec["clicks"])


def overlay(left: np.ndarray, labels: np.ndarray, specs: list[dict]) -> np.ndarray:
    """The left image with each object tinted and its clicks drawn (green +, red -): for checking by eye."""
    colors = palette()
    out = left.astype(np.float32).copy()
    for k in range(1, int(labels.max()) + 1):
        m = labels == k
        out[m] = 0.45 * out[m] + 0.55 * np.asarray(colors[k], np.float32)
        edge = m ^ cv2.erode(m.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
        out[edge] = 255
    out = out.astype(np.uint8)
    for spec in specs:
        for click in spec.get("clicks", []):
            neg = len(click) > 2 and click[2] == "-"
            cv2.circle(out, (int(click[1]), int(click[0])), 4, (255, 0, 0) if neg else (0, 255, 0), -1)
    return out


def label_frame(predictor: Predictor, frame, specs: list[dict]) -> tuple[np.ndarray, dict[int, str], int, float]:
    """The frame's label image and names, the actions taken and the tool's seconds."""
    t0 = time.perf_counter()
    predictor.set_stereo_pair(frame.left, frame.right, frame.camera)
    seg = ClickSegmenter(predictor)
    doc = Document(seg.shape)
    actions = 0
    for spec in specs:
        mask, n = object_mask(seg, spec)
        actions += n
        free = mask & (doc.flatten() == 0)
        if free.sum() < 20:  # left out, and said: its clicks need a look
            print(f"{frame.ref.key}: '{spec['name']}' took no free pixels: check its clicks", file=sys.stderr)
            continue
        doc.add_instance(spec["name"], mask=free)
    return doc.flatten(), {i.id: i.label for i in doc.instances}, actions, time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, required=True, help="the STIOS root holding the frames' images")
    ap.add_argument("--clicks", type=Path, required=True, help="the clicks file (YAML, see above)")
    ap.add_argument("--out", type=Path, required=True, help="where <sensor>/<scene>/gt and labels are written")
    ap.add_argument("--overlays", type=Path, help="also write <sensor>_<scene>.png overlays here")
    ap.add_argument("--only", nargs="*", default=[], help="label only these <sensor>/<scene> keys")
    ap.add_argument("--weights", default="lite")
    args = ap.parse_args(argv)
    plan = yaml.safe_load(args.clicks.read_text()) or {}
    predictor = Predictor.load(args.weights)
    print("| frame | objects | clicks + vertices | tool time (s) |\n|---|---|---|---|")
    for key, specs in plan.items():
        if args.only and key not in args.only:
            continue
        sensor, scene = key.split("/")
        ds = StiosDataset(args.data, sensor)
        ref = next(f for f in ds.frames if f.surface == scene)
        frame = ds.load(ref)
        labels, names, actions, seconds = label_frame(predictor, frame, specs)
        paths = frame_paths(args.out / sensor / scene, ref.name)
        doc = Document.from_label_image(labels, names)
        write_stios(paths["gt"], doc)
        write_labels(paths["labels"], names)
        if args.overlays:
            args.overlays.mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(args.overlays / f"{sensor}_{scene}.png"),
                        cv2.cvtColor(overlay(frame.left, labels, specs), cv2.COLOR_RGB2BGR))
        print(f"| {key} | {len(specs)} | {actions} | {seconds:.1f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
