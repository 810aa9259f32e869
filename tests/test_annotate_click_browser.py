"""The 'click object' tool through the browser: a click on an object previews its mask, 'Accept object'
saves it under that object's pixels as a new instance."""

from __future__ import annotations

import cv2
import numpy as np

from app.image_plane import page_from_world
from instr.stios import read_gt

from .pixels import dismiss_notifications, steady_screenshot
from .test_annotate_safety_browser import copy_demo, open_page, server
from .test_app import wait_for


def test_a_click_on_an_object_saves_its_mask(tmp_path, browser, service):
    root, surface = copy_demo(tmp_path, keep_gt=True)
    truth = read_gt(surface / "gt" / "00.png")
    for path in (surface / "gt").glob("*.png"):
        path.unlink()  # unlabelled
    with server(root, service) as (url, tabs):
        page, ui = open_page(browser, url, tabs)
        ui.tool.value = "click object"
        dismiss_notifications(page)
        steady_screenshot(page)  # the view has settled: the projection below is where the image is
        target = truth == 3
        rows, cols = np.nonzero(target)
        r, c = float(np.median(rows)), float(np.median(cols))
        for _ in range(5):  # the first click can land before the scene is interactive, or while it re-aims
            box = page.locator("canvas").first.bounding_box()
            page.mouse.click(*page_from_world(ui.client, ui.s.plane.world_from_pixel(c, r), box))
            try:
                wait_for(lambda: ui.s.preview is not None, timeout=30, what="the clicked object previewed")
            except AssertionError:
                continue
            if ui.s.preview[int(r), int(c)]:
                break
            page.get_by_role("button", name="Reset").click()  # it landed beside the object: again
            wait_for(lambda: ui.s.preview is None, timeout=10, what="reset")
            steady_screenshot(page)
        preview = ui.s.preview
        assert preview is not None and preview[int(r), int(c)], f"no preview at the object ({ui.status.content})"
        page.get_by_role("button", name="Accept object").click()
        gt_path = surface / "gt" / "00.png"
        wait_for(lambda: gt_path.is_file(), timeout=30, what="the object saved")
        saved = cv2.imread(str(gt_path), cv2.IMREAD_UNCHANGED) > 0
        inter = (saved & target).sum() / (saved | target).sum()
        assert inter >= 0.85, f"the saved mask is not the clicked object (IoU {inter:.2f})"
