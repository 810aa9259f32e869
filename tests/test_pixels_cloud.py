"""The 3-D view's disagreement filter as a user sees it: with the shipped weights (which read the
mirrored pair) the cloud on screen loses the points whose two views disagree, the left band only
the left camera sees first of all, and gets them back at 0."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from app.inference import ModelService
from app.main import build_server
from app.state import AppContext
from instr.predictor import Predictor
from instr.stios import StiosDataset

from .pixels import dismiss_notifications, steady_screenshot
from .test_app import free_port, open_tab, wait_for

DEMO = Path(__file__).resolve().parent.parent / "assets" / "demo"
VIEWPORT = {"width": 1400, "height": 860}


@pytest.fixture(scope="module")
def shipped_app():
    ctx = AppContext(ModelService(Predictor.load("lite")), {"demo": StiosDataset(DEMO)})
    port = free_port()
    server, tabs = build_server(ctx, "127.0.0.1", port)
    yield tabs, f"http://127.0.0.1:{port}"
    server.stop()


def cloud_pixels(shot: np.ndarray) -> np.ndarray:
    """(H, W) bool: scene pixels that are not the white background, left of the control panel and
    clear of the axes gizmo (bottom left)."""
    mask = shot[..., :3].min(-1) < 235
    mask[:, 1050:] = False
    mask[-80:, :80] = False
    return mask


def test_the_disagreement_slider_hides_the_points_the_views_disagree_on(shipped_app, browser):
    tabs, url = shipped_app
    page, ui = open_tab(browser, tabs, url, viewport=VIEWPORT)
    b = ui.state.bundle
    assert b.network.mirror and b.disagreement is not None
    page.get_by_text("3D", exact=True).first.click()
    page.get_by_role("button", name="3D").click()
    wait_for(lambda: ui.settings_mode == "3D", what="3-D view")
    dismiss_notifications(page)
    full = cloud_pixels(steady_screenshot(page))
    ui.max_disagreement.value = 1.0
    filtered = cloud_pixels(steady_screenshot(page))
    ui.max_disagreement.value = 0.0
    again = cloud_pixels(steady_screenshot(page))
    page.close()
    kept = float(((b.disagreement <= 1.0) & (b.depth > 0)).mean())
    assert kept < 0.8
    assert filtered.sum() < 0.9 * full.sum()
    assert abs(int(again.sum()) - int(full.sum())) < 0.01 * full.sum()
    # the left band (NaN: only the left camera sees it) goes first: the cloud's left edge moves right
    rows = slice(300, 560)
    left_edge = lambda m: np.median([np.argmax(r) for r in m[rows] if r.any()])  # noqa: E731
    assert left_edge(filtered) > left_edge(full) + 10


def _extent(mask: np.ndarray) -> tuple[int, int]:
    """(height, width) in screen pixels of the rows and columns that hold most of the cloud (the
    1st to 99th percentile of its pixels: a few stray points do not count)."""
    ys, xs = np.nonzero(mask)
    return (int(np.percentile(ys, 99) - np.percentile(ys, 1)), int(np.percentile(xs, 99) - np.percentile(xs, 1)))


def test_view_presets_show_the_scene_as_the_camera_sees_it_edge_on_and_from_above(shipped_app, browser):
    """'View from': front fills the view like the left image, side shows the table edge-on (a flat
    band), top looks down its normal, and reset gives back the first 3-D view."""
    tabs, url = shipped_app
    page, ui = open_tab(browser, tabs, url, viewport=VIEWPORT)
    page.get_by_text("3D", exact=True).first.click()
    page.get_by_role("button", name="3D").click()
    wait_for(lambda: ui.settings_mode == "3D", what="3-D view")
    dismiss_notifications(page)
    home = steady_screenshot(page)
    shots = {}
    for name in ("front", "side", "top", "reset"):
        page.get_by_role("button", name=name, exact=True).click()
        time.sleep(1.0)
        dismiss_notifications(page)  # the browser's "software WebGL" notice can come late, over the view
        shots[name] = steady_screenshot(page)
    page.close()
    masks = {k: cloud_pixels(v) for k, v in shots.items()}
    canvas = masks["front"].size - 80 * 80 - masks["front"].shape[0] * (masks["front"].shape[1] - 1050)
    assert masks["front"].sum() > 0.7 * canvas, "the front view does not fill the view with the scene"
    h, w = _extent(masks["side"])
    assert h < 0.4 * w, f"the side view is not edge-on: the cloud is {w}x{h} px"
    th, tw = _extent(masks["top"])
    assert th > 2 * h and masks["top"].sum() > 2 * masks["side"].sum(), "the top view does not look down on the table"
    assert np.abs(shots["reset"].astype(int) - home.astype(int)).mean() < 3, "reset does not restore the first view"
