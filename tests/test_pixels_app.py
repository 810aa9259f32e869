"""The app's 2-D view as a user sees it: each panel in a screenshot against its source, upright and
unmirrored, and clear of the control panel. Two viewport sizes x two image sizes."""

from __future__ import annotations

import time

import cv2
import numpy as np
import pytest

from app.inference import ModelService
from app.main import build_server
from app.scene_view import large_gallery_plane, panel_layout
from app.screenshots import control_panel_left
from app.state import AppContext
from instr.image_io import read_image
from instr.predictor import Predictor
from instr.stios import StiosDataset

from .pixels import (
    correlation,
    dismiss_notifications,
    find_marks,
    fit_image_to_screen,
    steady_screenshot,
    to_screen,
    write_pattern_dataset,
)
from .test_app import free_port, prediction_drawn, wait_for

SHAPES = [(480, 640), (720, 1280), (500, 741)]  # 741x500: the middlebury demo's odd size
VIEWPORTS = [(1200, 800), (1400, 860)]


@pytest.fixture(scope="module")
def pattern_app(tmp_path_factory, lite_checkpoint):
    root = write_pattern_dataset(tmp_path_factory.mktemp("pattern"), SHAPES, gt=True)
    ctx = AppContext(ModelService(Predictor.load(lite_checkpoint)), {"pattern": StiosDataset(root)})
    port = free_port()
    server, tabs = build_server(ctx, "127.0.0.1", port)
    yield root, tabs, f"http://127.0.0.1:{port}"
    server.stop()


def crop_rect(shot: np.ndarray, corners: list[tuple[float, float]], size: tuple[int, int]) -> np.ndarray:
    """The screen quadrilateral (tl, tr, bl, br) warped to ``size`` (w, h)."""
    w, h = size
    src = np.array(corners[:3], np.float32)
    dst = np.array([(0, 0), (w, 0), (0, h)], np.float32)
    return cv2.warpAffine(shot, cv2.getAffineTransform(src, dst), (w, h), flags=cv2.INTER_AREA)


def _pixel(plane, x: float, y: float) -> tuple[float, float]:
    """World (x, y) on the z = 0 plane in ``plane``'s pixel coordinates, also outside the image."""
    left, _, _, top = plane.bounds
    h, w = plane.shape
    return (x - left) / plane.width * w - 0.5, (top - y) / plane.height * h - 0.5


def small(img: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    return cv2.GaussianBlur(cv2.resize(img, size, interpolation=cv2.INTER_AREA), (3, 3), 0)


@pytest.mark.parametrize("viewport", VIEWPORTS, ids=lambda v: f"{v[0]}x{v[1]}")
@pytest.mark.parametrize("shape", SHAPES, ids=lambda s: f"{s[1]}x{s[0]}")
def test_every_panel_is_upright_and_in_view(pattern_app, browser, viewport, shape):
    root, tabs, url = pattern_app
    h, w = shape
    before = set(tabs)
    page = browser.new_page(viewport={"width": viewport[0], "height": viewport[1]})
    try:
        page.goto(url)
        ui = wait_for(lambda: next((tabs[k] for k in tabs if k not in before), None), what="a new tab")
        wait_for(lambda: prediction_drawn(ui), what="the first prediction")
        ui.threshold.value = 1.0  # no instance overlay: the left panel shows the file as it is
        key = f"pattern/s{w}x{h}/00"
        if ui.surface.value != f"s{w}x{h}":
            ui.surface.value = f"s{w}x{h}"
        wait_for(lambda: ui.state.frame.key == key and prediction_drawn(ui)
                 and ui.state.bundle.left.shape[:2] == shape and "gallery" in ui.state.shown, what="this frame")
        time.sleep(2.0)
        dismiss_notifications(page)
        time.sleep(1.0)
        shot = steady_screenshot(page)
        box = page.locator("canvas").first.bounding_box()
        panel_left = control_panel_left(page)
        planes = panel_layout(shape)

        # left and right panels: found from their corner marks alone, compared with the files
        found = find_marks(shot, count=2)
        assert all(len(v) == 2 for v in found.values()), f"corner marks of both views not visible: {found}"
        files = {"left": read_image(root / "pattern" / f"s{w}x{h}" / "left_rgb" / "00.png"),
                 "right": read_image(root / "pattern" / f"s{w}x{h}" / "right_rgb" / "00.png")}
        fits = []
        for i, name in enumerate(("left", "right")):
            marks = {k: v[i][:2] for k, v in found.items()}
            assert marks["tl"][0] < marks["tr"][0] and marks["tl"][1] < marks["bl"][1], f"{name} is flipped"
            fits.append(fit_image_to_screen(marks, shape))
        # The view looks straight at the z = 0 plane, so world -> screen is affine there: take it from
        # the left panel's marks (pixels only; the server's copy of the browser camera can lag behind).
        left_plane = planes["left"]

        def on_screen(x: float, y: float) -> tuple[float, float]:
            return to_screen(fits[0], *_pixel(left_plane, x, y))

        def corners_of(name):
            """Screen corners (tl, tr, bl, br) of a panel."""
            left, right, bottom, top = planes[name].bounds
            return [on_screen(x, y) for x, y in ((left, top), (right, top), (left, bottom), (right, bottom))]

        for i, name in enumerate(("left", "right")):
            corners = [to_screen(fits[i], u, v) for u, v in ((-0.5, -0.5), (w - 0.5, -0.5), (-0.5, h - 0.5),
                                                               (w - 0.5, h - 0.5))]
            # the right panel's own marks sit where the layout puts it beside the left one (within 3 px)
            assert np.abs(np.array(corners) - np.array(corners_of(name))).max() < 3.0, f"{name} is misplaced"
            seen = small(crop_rect(shot, corners, (160, 120)), (80, 60))
            src = small(files[name], (80, 60))
            up, flipped = correlation(seen, src), correlation(seen, src[::-1])
            assert up > 0.9 and up > flipped + 0.3, f"{name}: {up:.2f} upright vs {flipped:.2f} flipped"
        # every other panel against what the app sent for it
        for name in ("attention", "disparity", "reference", "gallery"):
            corners = corners_of(name)
            assert corners[1][0] < panel_left and corners[0][0] > box["x"], f"{name} is behind the control panel"
            assert box["y"] <= corners[0][1] and corners[3][1] <= box["y"] + box["height"], f"{name} is cut off"
            seen = small(crop_rect(shot, corners, (160, 120)), (80, 60))
            want = small(ui.state.shown[name], (80, 60))
            up, flipped = correlation(seen, want), correlation(seen, want[::-1])
            assert up > 0.85, f"{name}: correlation {up:.2f} with what was sent"
            if correlation(want, want[::-1]) < 0.7:  # an image that is not its own mirror
                assert up > flipped + 0.05, f"{name}: {up:.2f} upright vs {flipped:.2f} flipped"
    finally:
        page.close()


def test_the_large_gallery_fills_the_grid_with_readable_tiles(pattern_app, browser):
    """'Large gallery' shows every query's map over the whole grid, each tile at least 128 px wide on
    a 1400x860 page, names the head in its title and hides the panels; turning it off brings them back."""
    root, tabs, url = pattern_app
    shape = (480, 640)
    before = set(tabs)
    page = browser.new_page(viewport={"width": 1400, "height": 860})
    try:
        page.goto(url)
        ui = wait_for(lambda: next((tabs[k] for k in tabs if k not in before), None), what="a new tab")
        wait_for(lambda: prediction_drawn(ui), what="the first prediction")
        ui.threshold.value = 1.0
        if ui.surface.value != "s640x480":
            ui.surface.value = "s640x480"
        wait_for(lambda: ui.state.frame.key == "pattern/s640x480/00" and prediction_drawn(ui), what="this frame")
        dismiss_notifications(page)
        found = find_marks(steady_screenshot(page), count=2)
        assert all(len(v) == 2 for v in found.values()), "the panels' corner marks are not visible"
        fit = fit_image_to_screen({k: v[0][:2] for k, v in found.items()}, shape)
        left_plane = panel_layout(shape)["left"]

        ui.large_gallery.value = True
        wait_for(lambda: "large_gallery" in ui.state.shown, what="the large gallery")
        time.sleep(1.0)
        shot = steady_screenshot(page)
        g = ui.state.shown["large_gallery"]
        plane = large_gallery_plane(shape, g.shape[:2])
        left, right, bottom, top = plane.bounds
        corners = [to_screen(fit, *_pixel(left_plane, x, y)) for x, y in ((left, top), (right, top), (left, bottom),
                                                                         (right, bottom))]
        tile_px = (corners[1][0] - corners[0][0]) * 320 / g.shape[1]  # 320-px tiles in the sent image
        assert tile_px >= 128, f"a gallery tile is {tile_px:.0f} px wide on screen"
        seen = small(crop_rect(shot, corners, (g.shape[1] // 4, g.shape[0] // 4)), (g.shape[1] // 8, g.shape[0] // 8))
        want = small(g, (g.shape[1] // 8, g.shape[0] // 8))
        assert correlation(seen, want) > 0.85, "the screen does not show the gallery that was sent"
        assert not any(find_marks(shot, count=2).values()), "the left and right panels are still shown"
        title = ui.client.scene._handle_from_node_name["/images/titles/large_gallery"].text
        assert "head mean" in title
        ui.head.value = "1"
        wait_for(lambda: "head 1" in ui.client.scene._handle_from_node_name["/images/titles/large_gallery"].text,
                 what="the head in the title")

        ui.large_gallery.value = False
        wait_for(lambda: "large_gallery" not in ui.state.shown, what="the panels")
        time.sleep(1.0)
        assert all(len(v) == 2 for v in find_marks(steady_screenshot(page), count=2).values())
    finally:
        page.close()
