"""Pictures of where the shipped read fails, for the model card: the real Middlebury pair, the ZED
demo frame that scores worst and the worst of a few rendered second-domain frames, each as left | gt | prediction
(| disparity where there is no gt), with the frame's STIOS mIoU / F1. Prints a table of what it drew.

    python benchmarks/failure_figures.py [--out assets/failures] [--weights lite] [--frames 6]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from instr.camera import Camera  # noqa: E402
from instr.eval.metrics import stios_scores  # noqa: E402
from instr.palette import colorize, overlay  # noqa: E402
from instr.predictor import Predictor  # noqa: E402
from instr.stios import StiosDataset, encode_png  # noqa: E402
from instr.synth.generate import render_frame  # noqa: E402

PANEL_W = 320  # each panel's width in the figure


def panel(image: np.ndarray, title: str) -> np.ndarray:
    h, w = image.shape[:2]
    small = cv2.resize(image, (PANEL_W, round(h * PANEL_W / w)), interpolation=cv2.INTER_AREA)
    bar = np.full((22, PANEL_W, 3), 255, np.uint8)
    cv2.putText(bar, title, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    return np.concatenate([bar, small])


def figure(left: np.ndarray, gt: np.ndarray | None, pred, disparity: np.ndarray) -> np.ndarray:
    panels = [panel(left, "left image")]
    if gt is not None:
        panels.append(panel(overlay(left, gt, 0.6), f"ground truth ({len(np.unique(gt)) - 1} objects)"))
    panels.append(panel(overlay(left, pred.instances, 0.6), f"INSTR ({len(pred.scores)} instances)"))
    if gt is None:
        panels.append(panel(colorize(disparity), "INSTR disparity"))
    return np.concatenate(panels, axis=1)


def score(pred, gt: np.ndarray) -> tuple[float, float]:
    s = stios_scores(pred.masks, gt)
    return 100 * s["iou"], 100 * s["f1"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "assets" / "failures"))
    ap.add_argument("--weights", default="lite")
    ap.add_argument("--frames", type=int, default=6, help="rendered second-domain frames per sensor to pick from")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    predictor = Predictor.load(args.weights, fuse=True)
    demo = StiosDataset(ROOT / "assets" / "demo")
    rows = []

    def draw(name: str, left, right, camera, gt) -> None:
        predictor.set_stereo_pair(left, right, camera)
        pred = predictor.predict()
        miou, f1 = score(pred, gt) if gt is not None else (float("nan"), float("nan"))
        path = out / f"{name}.png"
        path.write_bytes(encode_png(figure(left, gt, pred, pred.disparity)))
        rows.append((name, miou, f1, len(pred.scores), 0 if gt is None else len(np.unique(gt)) - 1, path.name))

    fr = demo.load(demo.find("middlebury/motorcycle/00"))
    draw("middlebury_motorcycle", fr.left, fr.right, fr.camera, None)
    zed = [demo.load(ref) for ref in demo.frames if ref.sensor == "zed"]
    scored = []
    for k, fr in enumerate(zed):
        predictor.set_stereo_pair(fr.left, fr.right, fr.camera)
        scored.append((score(predictor.predict(), fr.gt)[0], k))
    fr = zed[min(scored)[1]]
    draw(f"demo_zed_worst_of_{len(zed)}", fr.left, fr.right, fr.camera, fr.gt)
    for sensor, base in (("rc_visard", 950_500), ("zed", 951_500)):  # second held-out domain, unseen seeds
        camera = Camera.preset(sensor, 640, 480)
        scored = []
        for k in range(args.frames):
            fr = render_frame(base + k, camera, split="domain2")
            predictor.set_stereo_pair(fr.left, fr.right, camera)
            scored.append((score(predictor.predict(), fr.gt)[0], base + k))
        miou, seed = min(scored)
        fr = render_frame(seed, camera, split="domain2")
        draw(f"domain2_{sensor}_worst_of_{args.frames}", fr.left, fr.right, camera, fr.gt)
    print(f"{'figure':<34}{'mIoU':>7}{'F1':>7}{'instances':>11}{'objects':>9}")
    for name, miou, f1, n, g, _ in rows:
        print(f"{name:<34}{miou:>7.1f}{f1:>7.1f}{n:>11}{g:>9}")


if __name__ == "__main__":
    main()
