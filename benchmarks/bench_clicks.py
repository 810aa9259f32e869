"""Interactive segmentation by the standard click protocol (NoC, as RITM and SimpleClick report it), for
the annotator's click tools on labelled STIOS-layout frames. Prints one table.

Per gt object: reset; the first click at the object's interior point farthest from its boundary; each
next click at the point farthest from the boundary of the largest error region (missed pixels: a
positive click; extra pixels: a negative one); stop at IoU >= 0.9 or after 20 clicks. NoC@85 / NoC@90:
the mean number of clicks to reach IoU 0.85 / 0.90 (20 where never reached); NoF@90: the share of
objects that never reach 0.90; ms: the median time a click takes once the pair is predicted.

    python benchmarks/bench_clicks.py ROOT [ROOT ...] [--sensor S] [--weights lite] [--frames N]
        [--methods instr proposal prelabel grabcut superpixels] [--baseline-frames 6] [--click-refiner PT]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from annotator import tools  # noqa: E402
from annotator.click_protocol import noc, run_object  # noqa: E402
from annotator.click_refiner import load_refiner  # noqa: E402
from annotator.clicks import ClickSegmenter  # noqa: E402
from instr.predictor import Predictor  # noqa: E402
from instr.stios import StiosDataset  # noqa: E402


class Method:
    """A click tool: reset() for the next object, click(row, col, positive) -> (H, W) bool mask."""

    def __init__(self, predictor: Predictor):
        self.predictor = predictor

    def reset(self) -> None:
        raise NotImplementedError

    def click(self, row: int, col: int, positive: bool) -> np.ndarray:
        raise NotImplementedError


class InstrClicks(Method):
    """``ClickSegmenter`` with the click refiner (the shipped one unless --click-refiner)."""

    refiner: object = "shipped"  # "shipped", None or a loaded ClickRefiner

    def __init__(self, predictor: Predictor):
        super().__init__(predictor)
        self.seg = ClickSegmenter(predictor, refiner=self.refiner)

    def reset(self) -> None:
        self.seg.reset()

    def click(self, row, col, positive):
        return self.seg.click(row, col, positive)


class ProposalClicks(InstrClicks):
    """``ClickSegmenter``'s proposals alone: INSTR's queries and GrabCut, no learned refiner."""

    refiner = None


class PrelabelThenBrush(Method):
    """The predicted instance under the first click, then 6-px disks added or erased (at 640 width)."""

    def __init__(self, predictor: Predictor):
        super().__init__(predictor)
        self.instances = predictor.instances().instances
        self.radius = max(1, round(6 * self.instances.shape[1] / 640))
        self.mask = None

    def reset(self):
        self.mask = None

    def click(self, row, col, positive):
        if self.mask is None:
            iid = self.instances[row, col]
            self.mask = (self.instances == iid) if iid else np.zeros(self.instances.shape, bool)
            if not iid and positive:
                self.mask = tools.stroke_region(self.instances.shape, [(col, row)], self.radius)
            return self.mask.copy()
        disk = tools.stroke_region(self.mask.shape, [(col, row)], self.radius)
        self.mask = self.mask | disk if positive else self.mask & ~disk
        return self.mask.copy()


class GrabCutClicks(Method):
    """GrabCut from the clicks (box: the positive clicks grown by 40 px at 640 width), as the app's tool."""

    def reset(self):
        self.pos, self.neg = [], []

    def click(self, row, col, positive):
        (self.pos if positive else self.neg).append((col, row))
        if not self.pos:
            return np.zeros(self.predictor.left_image.shape[:2], bool)
        pts = np.array(self.pos)
        pad = 40 * self.predictor.left_image.shape[1] / 640
        box = (pts[:, 0].min() - pad, pts[:, 1].min() - pad, pts[:, 0].max() + pad, pts[:, 1].max() + pad)
        return tools.grabcut_region(self.predictor.left_image, box, fg_points=self.pos, bg_points=self.neg)


class SuperpixelClicks(Method):
    """SLIC superpixels (the app's 600): a positive click adds one, a negative one removes it."""

    def __init__(self, predictor: Predictor):
        super().__init__(predictor)
        self.labels = tools.superpixels(predictor.left_image)

    def reset(self):
        self.mask = np.zeros(self.labels.shape, bool)

    def click(self, row, col, positive):
        sp = tools.superpixel_at(self.labels, col, row)
        self.mask = self.mask | sp if positive else self.mask & ~sp
        return self.mask.copy()


METHODS = {"instr": ("INSTR clicks (annotator.clicks)", InstrClicks),
           "proposal": ("INSTR clicks, no click refiner", ProposalClicks),
           "prelabel": ("pre-label, then 6-px disks", PrelabelThenBrush),
           "grabcut": ("GrabCut from clicks", GrabCutClicks),
           "superpixels": ("SLIC superpixels", SuperpixelClicks)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("roots", nargs="+", help="STIOS-layout roots with gt")
    ap.add_argument("--sensor", help="only this sensor")
    ap.add_argument("--weights", default="lite")
    ap.add_argument("--frames", type=int, default=0, help="at most this many frames per root (0: all)")
    ap.add_argument("--methods", nargs="+", default=list(METHODS), choices=list(METHODS))
    ap.add_argument("--baseline-frames", type=int, default=6,
                    help="GrabCut and superpixels take seconds a click: at most this many frames for them")
    ap.add_argument("--click-refiner", help="the click refiner's file for 'instr' (default: the shipped one)")
    args = ap.parse_args()
    if args.click_refiner:
        InstrClicks.refiner = load_refiner(args.click_refiner)  # once, not per frame
    predictor = Predictor.load(args.weights, fuse=True)
    rows = []
    for root in args.roots:
        ds = StiosDataset(root, args.sensor)
        refs = [f for f in ds.frames if f.gt is not None][: args.frames or None]
        per = {m: {"ious": [], "ms": []} for m in args.methods}
        for i, ref in enumerate(refs):
            fr = ds.load(ref)
            predictor.set_stereo_pair(fr.left, fr.right, fr.camera)
            predictor.predict()
            for m in args.methods:
                if m in ("grabcut", "superpixels") and i >= args.baseline_frames:
                    continue
                method = METHODS[m][1](predictor)
                for iid in [int(v) for v in np.unique(fr.gt) if v > 0]:
                    ious, ms = run_object(method.reset, method.click, fr.gt == iid)
                    per[m]["ious"].append(ious)
                    per[m]["ms"] += ms
        for m in args.methods:
            objs = per[m]["ious"]
            if not objs:
                continue
            rows.append((Path(root).name, METHODS[m][0], len(objs), float(np.mean([noc(o, 0.85) for o in objs])),
                         float(np.mean([noc(o, 0.9) for o in objs])),
                         100 * float(np.mean([max(o) < 0.9 for o in objs])), float(np.median(per[m]["ms"]))))
    print(f"{'set':<14}{'method':<34}{'objects':>8}{'NoC@85':>8}{'NoC@90':>8}{'NoF@90':>8}{'ms/click':>10}")
    for s, name, n, n85, n90, nof, ms in rows:
        print(f"{s:<14}{name:<34}{n:>8}{n85:>8.2f}{n90:>8.2f}{nof:>7.1f}%{ms:>10.1f}")


if __name__ == "__main__":
    main()
