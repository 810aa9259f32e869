"""The annotator's zoom in a real browser: "in" twice shows the image 4x larger around the last click,
the screen shows that part of the image, and a polygon drawn there lands on the pixels aimed at."""

from __future__ import annotations

import time

import cv2
import numpy as np

from app.annotate_zoom import zoomed_bounds
from app.image_plane import ImagePlane, page_from_world

from .pixels import correlation, dismiss_notifications, steady_screenshot
from .test_annotate_browser import annotator, label_root, page  # noqa: F401  (fixtures)
from .test_app import wait_for


def test_zoomed_bounds_frame_a_part_of_the_image_and_stay_inside_it():
    plane = ImagePlane((0.0, 0.0), 1.0, (480, 640))
    left, right, bottom, top = plane.bounds
    assert zoomed_bounds(plane, 1.0, (10.0, 10.0)) == plane.bounds
    b = zoomed_bounds(plane, 4.0, (320.0, 240.0))
    assert np.isclose(b[1] - b[0], 0.25) and np.isclose((b[0] + b[1]) / 2, plane.world_from_pixel(320, 240)[0])
    corner = zoomed_bounds(plane, 4.0, (0.0, 0.0))  # at the corner: shifted to stay within the image
    assert np.isclose(corner[0], left) and np.isclose(corner[3], top)


def _screen(pg, ui, col: float, row: float) -> tuple[float, float]:
    """Page coordinates of image pixel (col, row)."""
    return page_from_world(ui.client, ui.s.plane.world_from_pixel(col, row), pg.locator("canvas").first.bounding_box())


def test_zoom_shows_the_image_larger_where_the_user_worked_and_edits_land_there(label_root, page, lite_checkpoint):  # noqa: F811
    with annotator(label_root, lite_checkpoint, page) as (ui, _):
        wait_for(lambda: ui.s.session is not None and ui.s.prelabels is not None, what="frame opened")
        page.get_by_role("button", name="Add instance").click()
        wait_for(lambda: ui.current.value != "-", what="instance added")
        iid = ui.selected()
        ui.tool.value = "select"  # a click that edits nothing, only sets where the zoom centres
        dismiss_notifications(page)
        steady_screenshot(page)
        focus = (420.0, 150.0)  # (col, row)
        for _ in range(5):  # the first click can land before the scene is interactive
            dismiss_notifications(page)  # a late "software WebGL" notice takes a click meant for the image
            page.mouse.click(*_screen(page, ui, *focus))
            try:
                wait_for(lambda: ui.s.focus is not None, timeout=5, what="the click")
                break
            except AssertionError:
                continue
        assert abs(ui.s.focus[0] - focus[0]) <= 1.5 and abs(ui.s.focus[1] - focus[1]) <= 1.5
        (x0, _), (x1, _) = _screen(page, ui, focus[0] - 20, focus[1]), _screen(page, ui, focus[0] + 20, focus[1])
        before = x1 - x0
        for _ in range(2):
            page.get_by_role("button", name="in", exact=True).click()
        wait_for(lambda: ui.zoom_level == 4.0, what="zoom 4x")
        time.sleep(1.5)
        shot = steady_screenshot(page)
        (x0, _), (x1, _) = _screen(page, ui, focus[0] - 20, focus[1]), _screen(page, ui, focus[0] + 20, focus[1])
        assert 3.6 < (x1 - x0) / before < 4.4, f"the image is {(x1 - x0) / before:.2f}x larger, not 4x"
        # the screen shows the image's patch around the focus at that scale
        scale = (x1 - x0) / 40
        patch = ui.s.left[int(focus[1]) - 20:int(focus[1]) + 20, int(focus[0]) - 20:int(focus[0]) + 20]
        big = cv2.resize(patch, None, fx=scale, fy=scale, interpolation=cv2.INTER_LINEAR)
        box = page.locator("canvas").first.bounding_box()
        cx, cy = _screen(page, ui, *focus)
        hs = big.shape[0] // 2
        on_screen = shot[int(cy - box["y"]) - hs:int(cy - box["y"]) + hs, int(cx - box["x"]) - hs:int(cx - box["x"]) + hs]
        assert correlation(on_screen.astype(np.float32), big[:on_screen.shape[0], :on_screen.shape[1]].astype(np.float32)) > 0.6
        # a 10 x 10 px square drawn as a polygon at 4x lands on those pixels
        ui.tool.value = "polygon"
        time.sleep(0.5)
        c0, r0 = int(focus[0]) - 5, int(focus[1]) - 5
        corners = [(c0, r0), (c0 + 10, r0), (c0 + 10, r0 + 10), (c0, r0 + 10)]
        for n, (c, r) in enumerate(corners):
            page.mouse.click(*_screen(page, ui, float(c), float(r)))
            wait_for(lambda n=n: len(ui.s.polygon) > n, timeout=10, what="a vertex")
        got = np.array(ui.s.polygon)
        assert np.abs(got - np.array(corners, float)).max() <= 0.6, got  # within a pixel at 4x
        page.get_by_role("button", name="Commit polygon").click()
        gt_path = label_root / "rc_visard" / "demo" / "gt" / "00.png"
        wait_for(lambda: gt_path.is_file() and (cv2.imread(str(gt_path), cv2.IMREAD_UNCHANGED) == iid).any(),
                 what="the square saved")
        rows, cols = np.nonzero(cv2.imread(str(gt_path), cv2.IMREAD_UNCHANGED) == iid)
        assert abs(cols.min() - c0) <= 1 and abs(cols.max() - (c0 + 10)) <= 1
        assert abs(rows.min() - r0) <= 1 and abs(rows.max() - (r0 + 10)) <= 1
        page.get_by_role("button", name="fit", exact=True).click()
        wait_for(lambda: ui.zoom_level == 1.0, what="fit")
