"""The annotator as a user sees it: find the displayed image from its corner marks in a screenshot,
draw with every tool over a known feature of it, and check the saved gt/NN.png at that feature's
pixels. Two viewport sizes x two image sizes."""

from __future__ import annotations

import time

import cv2
import numpy as np
import pytest

from .pixels import (
    dismiss_notifications,
    features,
    find_marks,
    fit_image_to_screen,
    mark_centres,
    steady_screenshot,
    to_screen,
    write_pattern_dataset,
)
from .test_annotate_browser import annotator
from .test_app import wait_for

SHAPES = [(480, 640), (1242, 2208)]
VIEWPORTS = [(1200, 800), (1600, 900)]


@pytest.fixture(scope="module")
def pattern_root(tmp_path_factory):
    return write_pattern_dataset(tmp_path_factory.mktemp("pattern"), SHAPES, gt=False)


def read_gt(path):
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED) if path.is_file() else None
    return np.zeros((1, 1), np.uint8) if img is None else img


def drag(page, pts, pause: float = 0.06) -> None:
    page.mouse.move(*pts[0])
    page.mouse.down()
    for p in pts[1:]:
        page.mouse.move(*p, steps=4)
        time.sleep(pause)
    page.mouse.up()


@pytest.mark.parametrize("viewport", VIEWPORTS, ids=lambda v: f"{v[0]}x{v[1]}")
@pytest.mark.parametrize("shape", SHAPES, ids=lambda s: f"{s[1]}x{s[0]}")
def test_every_tool_lands_under_the_pointer(pattern_root, browser, lite_checkpoint, viewport, shape, tmp_path):
    import shutil

    h, w = shape
    root = tmp_path / "labels"
    shutil.copytree(pattern_root, root)
    page = browser.new_page(viewport={"width": viewport[0], "height": viewport[1]})
    with annotator(root, lite_checkpoint, page) as (ui, _):
        wait_for(lambda: ui.s.session is not None, what="frame opened")
        surface = f"s{w}x{h}"
        if ui.surface.value != surface:
            ui.surface.value = surface
        wait_for(lambda: ui.s.left is not None and ui.s.left.shape[:2] == shape and ui.s.session is not None,
                 what="the frame of this size")
        gt_path = root / "pattern" / surface / "gt" / "00.png"
        time.sleep(2.0)
        dismiss_notifications(page)
        time.sleep(0.5)
        found = find_marks(steady_screenshot(page))  # the view settled: not measured while it re-aims
        assert all(len(v) == 1 for v in found.values()), f"corner marks not all visible: {found}"
        marks = {k: v[0][:2] for k, v in found.items()}
        # the image is upright and unmirrored on screen: red top-left, green top-right, blue bottom-left
        assert marks["tl"][0] < marks["tr"][0] and marks["tl"][1] < marks["bl"][1]
        assert marks["br"][0] > marks["bl"][0] and marks["br"][1] > marks["tr"][1]
        A = fit_image_to_screen(marks, shape)
        resid = [np.hypot(*(np.array(to_screen(A, *c)) - marks[k])) for k, c in mark_centres(shape).items()]
        assert max(resid) < 2.5, f"marks do not form the image's rectangle: {resid}"
        px_per_image_px = np.hypot(*A[:, 0])
        feats = features(shape)
        scale = w / 640
        tol = max(3.0, 2.0 / px_per_image_px)  # a few px, or one screen pixel's worth of image pixels

        def add_instance() -> int:
            before = ui.current.value
            page.get_by_role("button", name="Add instance").click()
            wait_for(lambda: ui.current.value not in ("-", before), what="instance added")
            return ui.selected()

        def labelled(iid) -> np.ndarray:
            return read_gt(gt_path) == iid

        # --- brush across disk A's centre row
        iid = add_instance()
        ui.tool.value, ui.size.value = "brush", max(4, int(8 * scale))
        fa = feats["disk_a"]
        cx, cy, r = fa.geom
        drag(page, [to_screen(A, cx - 0.7 * r + k * 0.14 * r, cy) for k in range(11)])
        wait_for(lambda: labelled(iid).sum() > 0, what="brush saved")
        got = labelled(iid)
        row = int(round(cy))
        cols = np.arange(int(cx - 0.7 * r + tol), int(cx + 0.7 * r - tol))
        assert got[row, cols].all(), "the brush stroke is not on the row it was drawn along"
        rows = np.nonzero(got.any(1))[0]
        assert rows.min() >= cy - ui.size.value / 2 - tol and rows.max() <= cy + ui.size.value / 2 + tol
        # --- eraser over the stroke's middle
        ui.tool.value = "eraser"
        drag(page, [to_screen(A, cx - 0.25 * r + k * 0.1 * r, cy) for k in range(6)])
        wait_for(lambda: not labelled(iid)[row, int(cx)], what="eraser saved")
        got = labelled(iid)
        assert not got[row, int(cx - 0.25 * r + tol):int(cx + 0.25 * r - tol)].any()
        assert got[row, int(cx - 0.7 * r + tol):int(cx - 0.25 * r - ui.size.value / 2 - tol)].all()
        # --- polygon on box B's corners
        iid = add_instance()
        ui.tool.value = "polygon"
        x0, y0, x1, y1 = feats["box_b"].geom
        for n, (u, v) in enumerate([(x0, y0), (x1 - 1, y0), (x1 - 1, y1 - 1), (x0, y1 - 1)]):
            page.mouse.click(*to_screen(A, u, v))
            wait_for(lambda n=n: len(ui.s.polygon) > n, timeout=10, what="vertex added")
        for (u, v), (pu, pv) in zip([(x0, y0), (x1 - 1, y0)], ui.s.polygon):
            assert abs(u - pu) <= tol and abs(v - pv) <= tol, "the vertex is not where it was clicked"
        page.get_by_role("button", name="Commit polygon").click()
        wait_for(lambda: labelled(iid).sum() > 0, what="polygon saved")
        got = labelled(iid)
        assert got[feats["box_b"].inner(shape, tol)].all() and not got[~feats["box_b"].outer(shape, tol)].any()
        # --- GrabCut box around disk C
        iid = add_instance()
        ui.tool.value = "grabcut box"
        cx, cy, r = feats["disk_c"].geom
        drag(page, [to_screen(A, cx - 1.5 * r + k * 0.3 * r, cy - 1.5 * r + k * 0.3 * r) for k in range(11)])
        wait_for(lambda: labelled(iid).sum() > 0, timeout=30, what="GrabCut saved")
        got = labelled(iid)
        assert got[feats["disk_c"].inner(shape, tol)].mean() > 0.95
        assert got[~feats["disk_c"].outer(shape, 2 * tol)].sum() < 0.03 * feats["disk_c"].mask(shape).sum()
        # --- stereo fill on disk D: a preview first, nothing written until accepted
        iid = add_instance()
        ui.tool.value = "stereo fill"
        cx, cy, r = feats["disk_d"].geom
        page.mouse.click(*to_screen(A, cx, cy))
        wait_for(lambda: ui.s.preview is not None, timeout=20, what="stereo fill preview")
        assert labelled(iid).sum() == 0
        page.get_by_role("button", name="Accept fill").click()
        wait_for(lambda: labelled(iid).sum() > 0, what="stereo fill saved")
        got, m = labelled(iid), feats["disk_d"].mask(shape)
        assert (got & m).sum() / (got | m).sum() > 0.7
        # --- GrabCut from clicks on disk E
        iid = add_instance()
        ui.tool.value = "grabcut clicks"
        cx, cy, r = feats["disk_e"].geom
        page.mouse.click(*to_screen(A, cx, cy))
        wait_for(lambda: len(ui.s.clicks) == 1, timeout=10, what="GrabCut click")
        assert np.hypot(ui.s.clicks[0][0] - cx, ui.s.clicks[0][1] - cy) <= tol
        page.get_by_role("button", name="GrabCut from clicks").click()
        wait_for(lambda: labelled(iid).sum() > 0, timeout=30, what="GrabCut clicks saved")
        assert labelled(iid)[feats["disk_e"].inner(shape, tol)].mean() > 0.9
        # --- superpixel at a table point
        iid = add_instance()
        ui.tool.value = "superpixel"
        u, v = 0.45 * w, 0.08 * h
        page.mouse.click(*to_screen(A, u, v))
        wait_for(lambda: labelled(iid).sum() > 0, timeout=30, what="superpixel saved")
        got = labelled(iid)
        rr, cc = int(round(v)), int(round(u))
        assert got[rr, cc], "the superpixel was not taken at the clicked pixel"
        assert not got[h - 1 - rr, cc] and not got[rr, w - 1 - cc]
        # --- select: a click on disk C selects its instance
        ui.tool.value = "select"
        want = int(read_gt(gt_path)[int(feats["disk_c"].geom[1]), int(feats["disk_c"].geom[0])])
        cx, cy, _ = feats["disk_c"].geom
        page.mouse.click(*to_screen(A, cx, cy))
        wait_for(lambda: ui.current.value.startswith(f"{want}:"), timeout=10, what="select by click")
    page.close()


def test_zoomed_out_and_panned_view_still_maps_to_the_pixel(pattern_root, browser, lite_checkpoint, tmp_path):
    """After the user zooms out (mouse wheel) and pans (right drag), a stroke still lands under the pointer."""
    import shutil

    shape = (480, 640)
    root = tmp_path / "labels"
    shutil.copytree(pattern_root, root)
    page = browser.new_page(viewport={"width": 1200, "height": 800})
    with annotator(root, lite_checkpoint, page) as (ui, _):
        wait_for(lambda: ui.s.session is not None, what="frame opened")
        if ui.surface.value != "s640x480":
            ui.surface.value = "s640x480"
        wait_for(lambda: ui.s.session is not None and ui.s.left.shape[:2] == shape, what="the 640x480 frame")
        time.sleep(2.0)
        dismiss_notifications(page)
        before = np.array(ui.client.camera.position)
        page.mouse.move(400, 400)
        for _ in range(4):
            page.mouse.wheel(0, 300)
            time.sleep(0.3)
        page.mouse.move(400, 400)
        page.mouse.down(button="right")
        page.mouse.move(330, 360, steps=8)
        page.mouse.up(button="right")
        time.sleep(1.5)
        assert np.linalg.norm(np.array(ui.client.camera.position) - before) > 0.05, "the view did not move"
        found = find_marks(steady_screenshot(page))  # the view settled: not measured while it re-aims
        assert all(len(v) == 1 for v in found.values()), f"corner marks not all visible: {found}"
        A = fit_image_to_screen({k: v[0][:2] for k, v in found.items()}, shape)
        page.get_by_role("button", name="Add instance").click()
        wait_for(lambda: ui.current.value != "-", what="instance added")
        iid = ui.selected()
        ui.tool.value, ui.size.value = "brush", 6
        row, c0, c1 = 0.55 * shape[0], 0.1 * shape[1], 0.3 * shape[1]
        drag(page, [to_screen(A, c0 + k * (c1 - c0) / 10, row) for k in range(11)])
        gt_path = root / "pattern" / "s640x480" / "gt" / "00.png"
        wait_for(lambda: (read_gt(gt_path) == iid).sum() > 0, what="brush saved")
        got = read_gt(gt_path) == iid
        tol = max(3.0, 2.0 / np.hypot(*A[:, 0]))
        assert got[int(round(row)), int(c0 + tol):int(c1 - tol)].all()
        rows = np.nonzero(got.any(1))[0]
        assert rows.min() >= row - 3 - tol and rows.max() <= row + 3 + tol
    page.close()
