"""The annotator in a real browser, and a server killed with SIGKILL mid-session."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from contextlib import contextmanager

import cv2
import numpy as np
import pytest

from app.inference import ModelService
from app.main import DEMO, build_server
from app.state import AppContext
from instr.predictor import Predictor
from instr.stios import StiosDataset

from .test_app import ARGS, CHROMIUM, free_port, wait_for


@pytest.fixture()
def label_root(tmp_path):
    root = tmp_path / "labels"
    shutil.copytree(DEMO / "rc_visard", root / "rc_visard")
    for gt in (root / "rc_visard" / "demo" / "gt").glob("*.png"):
        gt.unlink()  # start unlabelled
    return root


@pytest.fixture()
def page():
    if not CHROMIUM.exists():
        pytest.skip("Debian chromium not installed")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
        pg = b.new_page(viewport={"width": 1200, "height": 800})
        yield pg
        b.close()


def image_center(page, ui=None):
    """Where the middle of the image is on the page: projected with the browser's reported camera
    when the tab is known, else the middle of the canvas part left of the control panel."""
    from app.image_plane import CONTROL_PANEL_PX, page_from_world

    box = page.locator("canvas").first.bounding_box()
    if ui is None:
        return box["x"] + (box["width"] - CONTROL_PANEL_PX) / 2, box["y"] + box["height"] / 2
    h, w = ui.s.left.shape[:2]
    return page_from_world(ui.client, ui.s.plane.world_from_pixel((w - 1) / 2, (h - 1) / 2), box)


@contextmanager
def annotator(root, checkpoint, page):
    """An annotate-mode server on ``root`` with ``page`` connected; yields (tab UI, tabs). Every
    tab's frame lock is released and the server stopped afterwards."""
    ctx = AppContext(ModelService(Predictor.load(checkpoint)), {"labels": StiosDataset(root)}, annotate_root=root)
    port = free_port()
    server, tabs = build_server(ctx, "127.0.0.1", port)
    try:
        page.goto(f"http://127.0.0.1:{port}")
        yield wait_for(lambda: next(iter(tabs.values()), None), what="annotate tab"), tabs
    finally:
        for t in list(tabs.values()):
            t.close()
        server.stop()


def test_polygon_brush_undo_in_browser(label_root, page, lite_checkpoint):
    with annotator(label_root, lite_checkpoint, page) as (ui, _):
        wait_for(lambda: ui.s.session is not None and ui.s.prelabels is not None, what="frame opened")
        page.get_by_role("button", name="Add instance").click()
        wait_for(lambda: ui.current.value != "-", what="instance added")
        iid = ui.selected()
        ui.tool.value = "polygon"
        time.sleep(1.0)
        cx, cy = image_center(page, ui)
        for n, (dx, dy) in enumerate(((-50, -40), (50, -40), (50, 40), (-50, 40))):
            for _attempt in range(5):  # the first click can land before the scene is interactive
                page.mouse.click(cx + dx, cy + dy)
                t0 = time.time()
                while len(ui.s.polygon) <= n and time.time() - t0 < 2:
                    time.sleep(0.05)
                if len(ui.s.polygon) > n:
                    break
        if len(ui.s.polygon) != 4:
            page.screenshot(path="/tmp/poly_fail.png")
        assert len(ui.s.polygon) == 4, "clicks on the image did not add polygon vertices"
        page.get_by_role("button", name="Commit polygon").click()
        gt_path = label_root / "rc_visard" / "demo" / "gt" / "00.png"
        wait_for(lambda: gt_path.is_file() and cv2.imread(str(gt_path), cv2.IMREAD_UNCHANGED)[240, 320] == iid,
                 what="polygon written")
        after_polygon = cv2.imread(str(gt_path), cv2.IMREAD_UNCHANGED)
        assert after_polygon[240, 320] == iid and (after_polygon == iid).sum() > 1000
        ui.tool.value = "brush"
        ui.size.value = 20
        # The strokes cross the model's pre-labels (the demo's large disc), which the brush leaves
        # alone by default: paint over them, so what lands does not depend on the shipped weights.
        ui.overwrite.value = True
        # The commit only replaced the image node's texture: its drag binding is the one the clicks
        # above used, so the strokes below paint at once (a re-added node used to rebind late).
        def painted() -> int:
            return int((cv2.imread(str(gt_path), cv2.IMREAD_UNCHANGED) == iid).sum())

        strokes = 0
        cam = ui.client.camera
        pose = (cam.position, cam.wxyz, cam.look_at)
        for row in range(4):  # a loaded machine can drop a stroke begun before the brush is live
            strokes += 1
            if row:  # a dropped stroke orbits the camera instead: put the view back first
                with ui.client.atomic():
                    cam.position, cam.wxyz, cam.look_at = pose
                time.sleep(1.0)
            cx, cy = image_center(page, ui)
            page.mouse.move(cx - 150, cy + 120 - 30 * row)
            page.mouse.down()
            for k in range(12):
                page.mouse.move(cx - 150 + 25 * k, cy + 120 - 30 * row, steps=2)
                time.sleep(0.06)
            page.mouse.up()
            t0 = time.time()
            while painted() <= (after_polygon == iid).sum() + 200 and time.time() - t0 < 10:
                time.sleep(0.1)
            if painted() > (after_polygon == iid).sum() + 200:
                break
        assert painted() > (after_polygon == iid).sum() + 200, "brush strokes after a commit did not paint"
        for _ in range(strokes):  # one undo per stroke that landed (normally one)
            page.get_by_role("button", name="Undo").click()
            t0 = time.time()
            while time.time() - t0 < 5 and not np.array_equal(cv2.imread(str(gt_path), cv2.IMREAD_UNCHANGED),
                                                            after_polygon):
                time.sleep(0.1)
            if np.array_equal(cv2.imread(str(gt_path), cv2.IMREAD_UNCHANGED), after_polygon):
                break
        assert np.array_equal(cv2.imread(str(gt_path), cv2.IMREAD_UNCHANGED), after_polygon), \
            "undo did not restore the polygon-only labels on disk"


def test_sigkill_loses_no_committed_edit(label_root, page, lite_checkpoint):
    port = free_port()
    cmd = [sys.executable, "-m", "app.main", "--annotate", str(label_root), "--port", str(port),
           "--weights", str(lite_checkpoint), "--no-record"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    state = label_root / "rc_visard" / "demo" / ".annotations" / "00.npz"
    gt_path = label_root / "rc_visard" / "demo" / "gt" / "00.png"
    try:
        wait_for(lambda: "INSTR app on" in (proc.stdout.readline() or ""), timeout=120, what="server start")
        page.goto(f"http://127.0.0.1:{port}")
        page.get_by_role("button", name="Add instance").wait_for(timeout=60000)
        time.sleep(3.0)  # the frame opens (INSTR pre-label runs) before editing
        page.get_by_role("button", name="Add instance").click()
        wait_for(lambda: state.is_file(), timeout=30, what="instance saved")
        cx, cy = image_center(page)

        def painted() -> int:
            img = cv2.imread(str(gt_path), cv2.IMREAD_UNCHANGED) if gt_path.is_file() else None
            return 0 if img is None else int((img > 0).sum())

        for row in range(6):  # strokes until three have been committed (early ones may land too soon)
            count = painted()
            page.mouse.move(cx - 120, cy - 60 + 25 * row)
            page.mouse.down()
            for k in range(8):
                page.mouse.move(cx - 120 + 30 * k, cy - 60 + 25 * row, steps=2)
                time.sleep(0.06)
            page.mouse.up()
            t0 = time.time()
            while painted() <= count and time.time() - t0 < 3:
                time.sleep(0.1)
        saved = painted()
        if not saved:
            page.screenshot(path="/tmp/sigkill_fail.png")
        before = cv2.imread(str(gt_path), cv2.IMREAD_UNCHANGED)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
        after = cv2.imread(str(gt_path), cv2.IMREAD_UNCHANGED)
        assert saved > 0 and np.array_equal(before, after)
        from annotator.formats import load_state

        doc = load_state(state)
        assert np.array_equal(doc.flatten(), after)  # state and PNG agree: resumable exactly
    finally:
        if proc.poll() is None:
            proc.kill()


def test_annotator_usability_in_browser(tmp_path, page):
    """Hints per tool, no hover tint over the image, a free id when the YCB id is taken, pre-labels
    accepted once, per-frame label names."""
    from app.annotate_panel import TOOL_HINTS

    from .pixels import dismiss_notifications, screenshot

    root = tmp_path / "labelled"
    shutil.copytree(DEMO / "rc_visard", root / "rc_visard")  # gt of frame 00 uses ids 1..6
    # the shipped weights: random ones need not predict any instance to pre-label
    with annotator(root, "lite", page) as (ui, _):
        wait_for(lambda: ui.s.session is not None, what="frame opened")
        for tool in ("polygon", "stereo fill", "brush"):
            ui.tool.value = tool
            page.get_by_text(TOOL_HINTS[tool]).wait_for(timeout=10000)
        # hovering the image changes no pixel of it (viser outlines clickable meshes in yellow)
        time.sleep(1.5)
        dismiss_notifications(page)
        page.mouse.move(5, 5)
        time.sleep(1.0)
        away = screenshot(page).astype(np.int16)
        cx, cy = image_center(page, ui)
        page.mouse.move(cx, cy, steps=10)
        time.sleep(0.3)
        page.mouse.move(cx + 15, cy + 10, steps=5)
        time.sleep(1.5)
        over = screenshot(page).astype(np.int16)
        changed = np.abs(over - away).max(axis=2) > 40
        assert changed.mean() < 0.002, f"{100 * changed.mean():.2f}% of the page changed on hover"
        # viser draws the yellow hover outline only for nodes with a click callback (OutlinesIfHovered);
        # headless software GL does not render it, so check the cause too: clicks come scene-wide
        image = ui.client.scene._handle_from_node_name["/annotate/image"]
        assert not image._impl.click_cb and image._impl.drag_cb
        # Add instance with YCB object 1 selected while the gt already uses ids 1..6
        assert {i.id for i in ui.doc.instances} == {1, 2, 3, 4, 5, 6}
        ui.ycb.value = ui.ycb.options[0]
        page.get_by_role("button", name="Add instance").click()
        wait_for(lambda: ui.current.value.startswith("7:"), what="a free id")
        assert "YCB id 1 is already used" in ui.status.content and "id 7" in ui.status.content
        # INSTR pre-labels: "All" twice adds them once
        assert ui.s.prelabels, "the shipped weights predict no instance to accept on the demo frame"
        page.get_by_role("button", name="All").click()
        wait_for(lambda: "pre-labels:" in ui.status.content, what="pre-labels accepted")
        n = len(ui.doc.instances)
        page.get_by_role("button", name="All").click()
        # (the first accept may already name some: pre-labels that match an instance of the gt)
        wait_for(lambda: " 0 added" in ui.status.content and "already labelled" in ui.status.content,
                 what="second accept")
        assert len(ui.doc.instances) == n


def test_each_tool_shows_its_own_controls_and_the_panel_fits_the_page(label_root, page, lite_checkpoint):
    """At 1400x860 the panel, status line included, fits the page with every tool; a tool's own
    buttons show only while it is chosen."""
    from app.annotate_panel import TOOLS

    page.set_viewport_size({"width": 1400, "height": 860})
    own = {"polygon": "Commit polygon", "click object": "Accept object", "grabcut clicks": "GrabCut from clicks",
           "superpixel": "Snap selected to superpixels", "stereo fill": "Accept fill"}
    with annotator(label_root, lite_checkpoint, page) as (ui, _):
        wait_for(lambda: ui.s.session is not None, what="frame opened")
        for tool in TOOLS:
            ui.tool.value = tool
            time.sleep(0.5)
            for other, button in own.items():
                shown = page.get_by_role("button", name=button).is_visible()
                assert shown == (other == tool), f"with {tool}: '{button}' {'shown' if shown else 'hidden'}"
            bottom = page.evaluate("() => Math.max(...[...document.querySelectorAll('*')]"
                                   ".map(e => e.getBoundingClientRect().bottom))")
            assert bottom <= 860, f"with {tool} the panel runs {bottom - 860:.0f} px past the page"
            status = page.get_by_text("opened rc_visard/demo/00").first.bounding_box()
            assert status is not None and status["y"] + status["height"] <= 860


def test_the_next_frame_is_predicted_while_the_user_labels_this_one(label_root, page, lite_checkpoint):
    """A second after a frame opens, the next frame of its surface is predicted in the background;
    opening it then takes its pre-labels from the cache (no second prediction)."""
    with annotator(label_root, lite_checkpoint, page) as (ui, _):
        wait_for(lambda: ui.s.session is not None and ui.s.prelabels is not None, what="frame opened")
        ds = StiosDataset(label_root)
        nxt, after = (ds.load(ds.find(f"rc_visard/demo/{name}")) for name in ("01", "02"))
        # the prefetch goes two frames ahead, 02 on its own thread once 01 is done: the model is idle
        # between the two, so wait for both, or 02's prefetch would count as a prediction below
        wait_for(lambda: all(ui.service.cached(f.left, f.right, f.camera) is not None for f in (nxt, after))
                 and ui.service.idle, what="the next two frames' prefetch")
        predicted = []
        original = ui.service._predict
        ui.service._predict = lambda *a: predicted.append(a) or original(*a)
        ui.frame.value = "01"
        wait_for(lambda: ui.s.key == ("rc_visard", "demo", "01") and ui.s.prelabels is not None, what="frame 01")
        assert not predicted  # its pre-labels came from the prefetch
