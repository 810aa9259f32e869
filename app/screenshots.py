"""Regenerate the README screenshots: the app's 2-D and 3-D views (front and side), the annotator and its
click tool on the bundled demo, in headless Chromium (needs the test extras: playwright and Debian's chromium).

    python -m app.screenshots assets/screenshots
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from instr.predictor import Predictor
from instr.stios import StiosDataset, read_gt

from .image_plane import page_from_world
from .inference import ModelService
from .main import DEMO, build_server
from .state import AppContext

CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--no-first-run", "--disable-sync"]


def wait_until(cond, timeout: float = 120.0, what: str = "the app did not get ready", poll: float = 0.1) -> None:
    """Poll ``cond`` until it holds; TimeoutError(``what``) after ``timeout`` s."""
    t0 = time.time()
    while not cond():
        if time.time() - t0 > timeout:
            raise TimeoutError(what)
        time.sleep(poll)


def dismiss_notifications(page, timeout_ms: int = 1000) -> None:
    """Close viser's notifications (e.g. 'Software WebGL rendering detected') that cover the canvas."""
    for btn in page.locator(".mantine-Notification-closeButton").all():
        try:
            btn.click(timeout=timeout_ms)
        except Exception:
            pass



def control_panel_left(page) -> float:
    """The page's x (CSS px) left of which viser's control panel covers nothing: the image panels
    lie there (the panel's "Dataset" label, less its 12-px padding)."""
    return page.get_by_text("Dataset", exact=True).first.bounding_box()["x"] - 12


def _settle(page) -> None:
    """Let the scene render, close viser's notifications (the software-WebGL warning)."""
    time.sleep(2.0)
    dismiss_notifications(page)
    time.sleep(1.0)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("out", type=Path)
    ap.add_argument("--weights", default="lite")
    ap.add_argument("--size", default="1400x860")
    args = ap.parse_args(argv)
    from playwright.sync_api import sync_playwright

    w, h = (int(v) for v in args.size.split("x"))
    args.out.mkdir(parents=True, exist_ok=True)
    service = ModelService(Predictor.load(args.weights))
    with sync_playwright() as p, tempfile.TemporaryDirectory() as tmp:
        browser = p.chromium.launch(executable_path="/usr/bin/chromium", args=CHROMIUM_ARGS)
        # the app on the demo: 2-D grid, then the point cloud
        server, tabs = build_server(AppContext(service, {"demo": StiosDataset(DEMO)}), "127.0.0.1", 0)
        page = browser.new_page(viewport={"width": w, "height": h})
        page.goto(f"http://127.0.0.1:{server.get_port()}")
        wait_until(lambda: tabs and next(iter(tabs.values())).settled())
        ui = next(iter(tabs.values()))
        _settle(page)
        page.screenshot(path=str(args.out / "app_2d.png"))
        page.get_by_text("3D", exact=True).first.click()
        page.get_by_role("button", name="3D").click()
        wait_until(lambda: ui.settings_mode == "3D")
        ui.cloud_colors.value = "instances"
        _settle(page)
        page.screenshot(path=str(args.out / "app_3d.png"))
        # the same cloud from the side ("View from: side", along the table, edge-on), beside the
        # ground-truth cloud in magenta (a colour no instance takes): how flat the table is and how far
        # objects stand out
        ui.reference_cloud.value = "gt"
        page.get_by_role("button", name="side", exact=True).click()
        _settle(page)
        page.screenshot(path=str(args.out / "app_3d_side.png"))
        page.close()
        # each object's fate on the ZED demo frame with a merge, the gt objects beside it
        before = set(tabs)
        page = browser.new_page(viewport={"width": w, "height": h})
        page.goto(f"http://127.0.0.1:{server.get_port()}")
        wait_until(lambda: set(tabs) - before)
        ui = tabs[next(iter(set(tabs) - before))]
        wait_until(ui.settled)
        ui.sensor.value = "zed"
        ui.frame.value = "02"
        wait_until(lambda: ui.state.frame.key == "zed/demo/02" and ui.settled())
        ui.errors.value = True
        page.get_by_text("Display", exact=True).first.click()
        _settle(page)
        page.screenshot(path=str(args.out / "app_fates.png"))
        # the merged object selected: it and the prediction that swallowed it outlined, the rest dimmed
        merged = next((t for label, t in ui.select._targets.items() if label.endswith(": merged")), None)
        if merged is not None:
            ui.select.choose(merged)
            _settle(page)
            page.screenshot(path=str(args.out / "app_select.png"))
        page.close()
        server.stop()
        # the annotator on a copy of the demo scenes (labels of frame 00 shown)
        root = Path(tmp) / "demo"
        shutil.copytree(DEMO / "rc_visard", root / "rc_visard")
        ctx = AppContext(service, {"demo": StiosDataset(root)}, annotate_root=root)
        server, tabs = build_server(ctx, "127.0.0.1", 0)
        page = browser.new_page(viewport={"width": w, "height": h})
        page.goto(f"http://127.0.0.1:{server.get_port()}")
        wait_until(lambda: tabs and next(iter(tabs.values())).s.session is not None)
        _settle(page)
        page.screenshot(path=str(args.out / "annotator.png"))
        for ui in tabs.values():
            ui.close()
        server.stop()
        page.close()
        # the click tool on an unlabelled copy: one click on the cone, its mask previewed
        root = Path(tmp) / "unlabelled"
        shutil.copytree(DEMO / "rc_visard", root / "rc_visard")
        gt = read_gt(root / "rc_visard" / "demo" / "gt" / "00.png")
        for path in (root / "rc_visard" / "demo" / "gt").glob("*.png"):
            path.unlink()
        ctx = AppContext(service, {"demo": StiosDataset(root)}, annotate_root=root)
        server, tabs = build_server(ctx, "127.0.0.1", 0)
        page = browser.new_page(viewport={"width": w, "height": h})
        page.goto(f"http://127.0.0.1:{server.get_port()}")
        wait_until(lambda: tabs and next(iter(tabs.values())).s.session is not None)
        ui = next(iter(tabs.values()))
        ui.tool.value = "click object"
        _settle(page)
        rows, cols = np.nonzero(gt == 3)
        box = page.locator("canvas").first.bounding_box()
        page.mouse.click(*page_from_world(ui.client, ui.s.plane.world_from_pixel(float(np.median(cols)),
                                                                                  float(np.median(rows))), box))
        wait_until(lambda: ui.s.preview is not None, timeout=60.0)
        _settle(page)
        page.screenshot(path=str(args.out / "annotator_click.png"))
        ui.close()
        server.stop()
        browser.close()
    print(f"wrote {args.out}/app_2d.png, app_3d.png, app_3d_side.png, app_fates.png, app_select.png, annotator.png, "
          "annotator_click.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
