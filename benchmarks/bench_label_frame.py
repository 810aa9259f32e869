"""Label a whole frame as a user would, through the browser: actions and seconds until every object
is saved at IoU >= 0.9 against the frame's own gt.

    python benchmarks/bench_label_frame.py [--sensors rc_visard zed] [--max-clicks 6]

For frame 00 of each demo sensor, a copy of the demo without its gt is opened in the annotator in
headless Debian Chromium (1400x860); the true gt stays outside, and only says where the next click goes
(the interactive-segmentation protocol of ``annotator/click_protocol.py``: the first click at the object's most
interior point, each next one into the largest error region, positive or negative). Two routes:

- clicks: the "click object" tool from nothing: per object, clicks until its preview reaches IoU 0.9
  (at most --max-clicks), then "Accept object";
- pre-labels, then clicks: "Accept all" INSTR pre-labels, then each object whose saved mask is
  under 0.9 is selected, deleted and labelled with clicks as above.

An action is one click on the image, one button press or one dropdown choice (tool, click sign,
selected instance); image clicks and buttons go through the page, dropdown choices through the server.
Seconds: wall time of the scripted session from its first action to the last save, the tool's answers
included (a person's reading and aiming time comes on top). Prints one table.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_app_latency import ARGS, VIEWPORT, dismiss, port, wait  # noqa: E402

from annotator.click_protocol import farthest_inside, iou, next_click  # noqa: E402
from app.image_plane import page_from_world  # noqa: E402
from app.inference import ModelService  # noqa: E402
from app.main import DEMO, build_server  # noqa: E402
from app.state import AppContext  # noqa: E402
from instr.predictor import Predictor  # noqa: E402
from instr.stios import StiosDataset, read_gt  # noqa: E402

TARGET = 0.9


class Session:
    """One annotator page and its server-side UI, counting actions."""

    def __init__(self, page, ui, gt_path: Path):
        self.page, self.ui, self.gt_path, self.actions = page, ui, gt_path, 0

    def choose(self, handle, value) -> None:
        if handle.value != value:
            handle.value = value
            self.actions += 1

    def button(self, name: str) -> None:
        self.page.get_by_role("button", name=name, exact=True).click()
        self.actions += 1

    def click(self, row: int, col: int) -> None:
        box = self.page.locator("canvas").first.bounding_box()
        self.page.mouse.click(*page_from_world(self.ui.client, self.ui.s.plane.world_from_pixel(float(col), float(row)),
                                               box))
        self.actions += 1

    def saved(self) -> np.ndarray:
        return read_gt(self.gt_path) if self.gt_path.is_file() else np.zeros((1, 1), np.uint8)

    def revision(self) -> int:
        return self.ui.doc.revision

    def wait_saved(self, before: int) -> None:
        """Until an edit after revision ``before`` is on disk: the status line names its revision once
        it is saved (the revision itself moves before the file is written)."""
        wait(lambda: self.revision() > before and self.ui.status.content.endswith(f"revision {self.revision()}"),
             timeout=60)

    def label_with_clicks(self, obj: np.ndarray, max_clicks: int) -> None:
        """The click tool on one object until its preview reaches the target, then Accept object."""
        ui = self.ui
        self.choose(ui.tool, "click object")
        r, c = farthest_inside(obj)
        positive = True
        for _ in range(max_clicks):
            self.choose(ui.click_sign, "object" if positive else "background")
            clicks = len(ui.s.clicker.clicks) if ui.s.clicker is not None else 0
            self.click(r, c)
            # the status line names the click count once the click's mask is previewed (the click
            # itself is counted before its mask is computed)
            done = f"click object: {clicks + 1} click"
            wait(lambda done=done: ui.status.content.startswith(done), timeout=60)
            pred = ui.s.preview if ui.s.preview is not None else np.zeros_like(obj)
            if iou(pred, obj) >= TARGET:
                break
            r, c, positive = next_click(pred, obj)
        before = self.revision()
        self.button("Accept object")
        self.wait_saved(before)


def object_ious(saved: np.ndarray, truth: np.ndarray) -> list[float]:
    """Each true object's best IoU with a saved instance (0 when nothing is saved there)."""
    out = []
    for g in [int(i) for i in np.unique(truth) if i > 0]:
        obj = truth == g
        ids = [int(i) for i in np.unique(saved[obj]) if i > 0] if saved.shape == truth.shape else []
        out.append(max((iou(saved == i, obj) for i in ids), default=0.0))
    return out


def run_route(browser, service, sensor: str, route: str, max_clicks: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "labels"
        shutil.copytree(DEMO / sensor, root / sensor)
        gt_dir = root / sensor / "demo" / "gt"
        truth = read_gt(gt_dir / "00.png")
        shutil.rmtree(gt_dir)
        shutil.rmtree(root / sensor / "demo" / "labels", ignore_errors=True)
        ctx = AppContext(service, {"labels": StiosDataset(root)}, annotate_root=root)
        p = port()
        server, tabs = build_server(ctx, "127.0.0.1", p)
        page = browser.new_page(viewport=VIEWPORT)
        page.goto(f"http://127.0.0.1:{p}")
        wait(lambda: bool(tabs))
        ui = next(iter(tabs.values()))
        wait(lambda: ui.s.key is not None and ui.status.content.startswith("opened"), timeout=120)
        assert ui.s.key[-1] == "00", ui.s.key
        time.sleep(1.0)
        dismiss(page)
        s = Session(page, ui, root / sensor / "demo" / "gt" / "00.png")
        objects = [int(i) for i in np.unique(truth) if i > 0]
        t0 = time.perf_counter()
        if route == "pre-labels, then clicks":
            before = s.revision()
            s.button("All")
            s.wait_saved(before)
        for g, score in zip(objects, object_ious(s.saved(), truth)):
            if score >= TARGET:
                continue
            saved, obj = s.saved(), truth == g
            ids = [int(i) for i in np.unique(saved[obj]) if i > 0] if saved.shape == truth.shape else []
            for i in ids:  # a pre-label mostly on this object, under the target: delete it
                if (saved == i).sum() and ((saved == i) & obj).sum() >= 0.5 * (saved == i).sum():
                    label = next(o for o in ui.current.options if o.startswith(f"{i}:"))
                    s.choose(ui.current, label)
                    before = s.revision()
                    s.button("Delete selected")
                    wait(lambda before=before: s.revision() > before, timeout=60)
            s.label_with_clicks(obj, max_clicks)
        seconds = time.perf_counter() - t0
        final = object_ious(s.saved(), truth)
        page.close()
        for t in list(tabs.values()):
            t.close()
        server.stop()
    return {"sensor": sensor, "route": route, "objects": len(objects), "reached": sum(v >= TARGET for v in final),
            "actions": s.actions, "seconds": seconds, "min_iou": min(final) if final else 1.0}


def main() -> None:
    from playwright.sync_api import sync_playwright

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sensors", nargs="+", default=["rc_visard", "zed"])
    ap.add_argument("--max-clicks", type=int, default=6, help="clicks per object at the most")
    ap.add_argument("--no-click-refiner", action="store_true", help="the click tool's proposals alone")
    args = ap.parse_args()
    service = ModelService(Predictor.load("lite", fuse=True), click_refiner=None if args.no_click_refiner else "shipped")
    rows = []
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path="/usr/bin/chromium", args=ARGS)
        for sensor in args.sensors:
            for route in ("clicks", "pre-labels, then clicks"):
                rows.append(run_route(browser, service, sensor, route, args.max_clicks))
        browser.close()
    print(f"{'frame':<19}{'route':<26}{'objects >= 0.9':>15}{'actions':>9}{'seconds':>9}{'lowest IoU':>12}")
    for r in rows:
        print(f"{r['sensor'] + '/demo/00':<19}{r['route']:<26}{str(r['reached']) + ' of ' + str(r['objects']):>15}"
              f"{r['actions']:>9}{r['seconds']:>9.1f}{r['min_iou']:>12.2f}")


if __name__ == "__main__":
    main()
