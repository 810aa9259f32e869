"""Debugging a failure in the browser: each object's fate on screen beside the gt objects, and a view
that follows every change after a jump from the Eval tab's worst-first list and a run of
decoder-layer and threshold switches (once, the bundle's memo overflowed after 17 entries, every
redraw raised, and the view stayed on an earlier picture while the controls named another)."""

from __future__ import annotations

import time

import cv2
import numpy as np
import pytest

from app.main import DEMO, build_server
from app.scene_view import MEAN_OF_LAYERS
from app.state import AppContext
from instr.image_io import read_image
from instr.stios import StiosDataset

from .pixels import dismiss_notifications, steady_screenshot
from .test_app import free_port, open_tab, prediction_drawn, wait_for


@pytest.fixture(scope="module")
def shipped_app(service):
    """The app on the demo with the shipped weights (they draw masks to switch between)."""
    port = free_port()
    server, tabs = build_server(AppContext(service, {"demo": StiosDataset(DEMO)}), "127.0.0.1", port)
    yield tabs, f"http://127.0.0.1:{port}"
    server.stop()


def left_file(key: str) -> np.ndarray:
    sensor, surface, name = key.split("/")
    return read_image(DEMO / sensor / surface / "left_rgb" / f"{name}.png")


def best_match(shot: np.ndarray, image: np.ndarray) -> float:
    """The best normalised correlation of ``image``, at the panel sizes a 1400x860 window shows, in the screenshot."""
    h, w = image.shape[:2]
    return max(cv2.minMaxLoc(cv2.matchTemplate(shot, cv2.resize(image, (int(w * f), int(h * f)),
                                                                 interpolation=cv2.INTER_AREA), cv2.TM_CCOEFF_NORMED))[1]
               for f in np.arange(0.40, 0.56, 0.01))


def test_the_view_follows_layer_and_threshold_switches_after_a_jump(shipped_app, browser):
    tabs, url = shipped_app
    page, ui = open_tab(browser, tabs, url, viewport={"width": 1400, "height": 860})
    try:
        first = ui.state.frame.key
        ui.eval.run()
        wait_for(lambda: len(ui.eval.worst.options) > 1, timeout=180, what="the evaluation")
        target = next(o for o in ui.eval.worst.options[1:] if not o.startswith(first))
        key = target.split()[0]
        ui.eval.worst.value = target
        wait_for(lambda: ui.state.frame.key == key and prediction_drawn(ui), what="the frame jumped to")
        overlay = ui.state.shown["left"].copy()  # the masks drawn over it
        for layer in ("0", "1", MEAN_OF_LAYERS):
            ui.layer.value = layer
            for t in (0.3, 0.6, 0.9, 0.5):
                ui.threshold.value = t
        ui.threshold.value = 1.0  # no mask passes: the left panel is the file itself
        raw = left_file(key)
        wait_for(lambda: np.array_equal(ui.state.shown.get("left"), raw), what="the server's left panel")
        time.sleep(2.0)
        dismiss_notifications(page)
        shot = steady_screenshot(page)
        on_raw, on_overlay = best_match(shot, raw), best_match(shot, overlay)
        opened = left_file(first)
        assert on_raw > on_overlay + 0.03, f"the screen keeps the masks: {on_raw:.3f} raw vs {on_overlay:.3f} overlay"
        assert on_raw > best_match(shot, opened) + 0.3, "the screen shows the frame the tab opened on"
        assert ui.frame.value == key.split("/")[2] and ui.layer.value == MEAN_OF_LAYERS
    finally:
        page.close()


def test_each_objects_fate_is_on_screen_beside_the_gt_objects(shipped_app, browser):
    from app.fate_view import fate_overlay, gt_panel

    tabs, url = shipped_app
    page, ui = open_tab(browser, tabs, url, viewport={"width": 1400, "height": 860})
    try:
        ui.errors.value = True
        fr, b = ui.state.frame, ui.state.bundle
        fates = b.fates(fr.gt, ui.threshold.value)
        wait_for(lambda: "right" in ui.state.shown and np.array_equal(ui.state.shown["right"],
                                                                      gt_panel(fr.left, fr.gt, fates)), what="gt panel")
        time.sleep(2.0)
        dismiss_notifications(page)
        shot = steady_screenshot(page)
        overlay = fate_overlay(fr.left, b.instances(ui.threshold.value).instances, fr.gt, fates)
        on_gt, on_right = best_match(shot, gt_panel(fr.left, fr.gt, fates)), best_match(shot, fr.right)
        assert best_match(shot, overlay) > 0.85 and on_gt > 0.85, "the fates are not on screen"
        assert on_gt > on_right + 0.05, f"the right view is shown, not the gt objects ({on_gt:.3f} vs {on_right:.3f})"
        counts = fates["counts"]
        assert sum(counts["objects"].values()) == int(fr.gt.max()) and ui.fate_legend.visible
        assert f"found <b>{counts['objects']['found']}</b>" in ui.fate_legend.content
        page.get_by_text("Display", exact=True).first.click()
        wait_for(lambda: page.get_by_text(f"found {counts['objects']['found']}", exact=False).count() >= 1,
                 what="the legend in the Display tab")
    finally:
        page.close()


def test_eval_shows_progress_cancels_and_exports(shipped_app, browser, tmp_path):
    tabs, url = shipped_app
    page, ui = open_tab(browser, tabs, url, viewport={"width": 1400, "height": 860})
    try:
        page.get_by_text("Eval", exact=True).first.click()
        page.get_by_role("button", name="Evaluate this sensor (STIOS protocol)").click()
        page.get_by_role("button", name="Cancel").click()  # while the first frame is scored
        wait_for(lambda: "cancelled after" in ui.eval.progress_text.content, timeout=120, what="the cancel")
        kept = ui.ctx.eval_results[ui.eval.key()]
        assert 1 <= len(kept) < 3 and f"cancelled after {len(kept)} of 3 frames" in ui.eval.progress_text.content
        page.get_by_role("button", name="Evaluate this sensor (STIOS protocol)").click()
        seen = []
        wait_for(lambda: seen.append(ui.eval.progress_text.content) or "evaluated 3 frames" in seen[-1], timeout=180,
                 what="the whole evaluation")
        assert any("/ 3 frames, about" in s for s in seen), seen  # the progress with its ETA
        assert len(ui.eval.worst.options) == 4 and "objects: found" in ui.eval.info.content
        ui.eval.sort.value = "F1"
        with page.expect_download(timeout=60000) as dl:
            page.get_by_role("button", name="Export the list (.csv)").click()
        path = tmp_path / dl.value.suggested_filename
        dl.value.save_as(path)
        lines = path.read_text().splitlines()
        assert lines[0].startswith("frame,surface,miou,f1") and len(lines) == 4
        f1 = [float(ln.split(",")[3]) for ln in lines[1:]]
        assert f1 == sorted(f1)  # worst F1 first, as listed
    finally:
        page.close()


def test_the_disparity_error_map_and_the_frames_disparity_figures(shipped_app, browser):
    from app.scene_view import ERROR_MAP, _error_scale, disparity_error
    from instr.palette import colorize

    tabs, url = shipped_app
    page, ui = open_tab(browser, tabs, url, viewport={"width": 1400, "height": 860})
    try:
        fr, b = ui.state.frame, ui.state.bundle
        gt = fr.camera.depth_to_disparity(fr.depth)
        assert "disparity vs gt: EPE" in ui.metrics.content and "on objects EPE" in ui.metrics.content
        ui.map_kind.value = ERROR_MAP
        err = disparity_error(b.disparity, gt)
        want = colorize(err, 0.0, _error_scale(err))
        wait_for(lambda: np.array_equal(ui.state.shown.get("disparity"), want), what="the error map")
        title = ui.client.scene._handle_from_node_name["/images/titles/disparity"].text
        assert title == "INSTR disparity error vs gt (px)"
        assert np.isnan(err[gt <= 0]).all() and np.nanmax(err) > 3  # the table's edge, for one
        time.sleep(2.0)
        dismiss_notifications(page)
        assert best_match(steady_screenshot(page), want) > 0.85, "the error map is not on screen"
    finally:
        page.close()


def test_a_click_selects_an_object_with_its_counterpart_and_query(shipped_app, browser):
    from app.image_plane import page_from_world
    from app.scene_view import panel_layout
    from app.selection import OBJECT, PREDICTION

    tabs, url = shipped_app
    page, ui = open_tab(browser, tabs, url, viewport={"width": 1400, "height": 860})
    try:
        fr, b = ui.state.frame, ui.state.bundle
        inst = b.instances(ui.threshold.value)
        plain = ui.state.shown["left"].copy()
        k = 1 + int(np.argmax([(inst.instances == k).sum() for k in range(1, len(inst.scores) + 1)]))
        qid = int(inst.query_ids[k - 1])
        # the instance's most interior pixel: a click there is on it even a few pixels off
        dist = cv2.distanceTransform(np.pad((inst.instances == k).astype(np.uint8), 1), cv2.DIST_L2, 3)[1:-1, 1:-1]
        r, c = np.unravel_index(int(np.argmax(dist)), dist.shape)
        dismiss_notifications(page)
        steady_screenshot(page)  # the view has settled: the projection below is where the image is
        plane = panel_layout(fr.left.shape[:2])["left"]
        for _ in range(5):  # the first click can land before the scene is interactive
            dismiss_notifications(page)  # a late "software WebGL" notice over the panel takes the click
            box = page.locator("canvas").first.bounding_box()
            page.mouse.click(*page_from_world(ui.client, plane.world_from_pixel(float(c), float(r)), box))
            try:
                wait_for(lambda: ui.state.selected is not None, timeout=10, what="the click")
                break
            except AssertionError:
                continue
        assert ui.state.selected == (PREDICTION, qid), \
            f"selected {ui.state.selected}, not query {qid}: clicked at ({c}, {r}), landed at {ui.select.last_click}"
        wait_for(lambda: int(ui.query.value) == qid and f"#{k} (query {qid}" in ui.select.text.content,
                 what="the query's attention and the selection's line")
        gt_id = int(np.bincount(fr.gt[inst.instances == k]).argmax())
        assert f"gt {gt_id}" in ui.select.text.content, ui.select.text.content  # its counterpart named
        wait_for(lambda: not np.array_equal(ui.state.shown.get("left"), plain), what="the highlight drawn")
        highlighted = ui.state.shown["left"]
        assert highlighted[int(r), int(c)].tolist() == plain[int(r), int(c)].tolist()  # the selection as it was
        outside = (inst.instances == 0) & (fr.gt == 0)
        assert highlighted[outside].mean() < 0.6 * plain[outside].mean()  # the rest dimmed
        time.sleep(1.0)
        shot = steady_screenshot(page)
        on_sel, on_plain = best_match(shot, highlighted), best_match(shot, plain)
        assert on_sel > 0.85 and on_sel > on_plain + 0.02, f"the selection is not on screen ({on_sel:.3f} vs {on_plain:.3f})"
        # a gt object chosen from the list (how a missed one is reached) comes with its prediction
        label = next(lbl for lbl, t in ui.select._targets.items() if t == (OBJECT, gt_id))
        ui.select.dropdown.value = label
        wait_for(lambda: ui.state.selected == (OBJECT, gt_id) and f"gt {gt_id} (" in ui.select.text.content,
                 what="the gt object selected")
        # a click on the background clears it
        bg = np.argwhere(outside)[len(np.argwhere(outside)) // 2]
        dismiss_notifications(page)
        box = page.locator("canvas").first.bounding_box()
        page.mouse.click(*page_from_world(ui.client, plane.world_from_pixel(float(bg[1]), float(bg[0])), box))
        wait_for(lambda: ui.state.selected is None and ui.select.dropdown.value == "none", what="cleared")
        wait_for(lambda: np.array_equal(ui.state.shown.get("left"), plain), what="the plain view back")
    finally:
        page.close()


def test_another_read_beside_the_one_shown_with_the_difference_marked(shipped_app, browser):
    from app.compare_view import compare_panel, difference

    tabs, url = shipped_app
    page, ui = open_tab(browser, tabs, url, viewport={"width": 1400, "height": 860})
    try:
        fr, b = ui.state.frame, ui.state.bundle
        shown = b.instances(ui.threshold.value)
        for choice, other in (("layer 0", b.instances(ui.threshold.value, 0)), ("single pass", None)):
            ui.compare.dropdown.value = choice
            wait_for(lambda c=choice: ui.compare.text.content.startswith(f"**{c}**"), what=f"the {choice} compared")
            if other is None:  # the first answer, from the server's cache
                other = ui.state.single_pass.instances(ui.threshold.value, None)
            expected = compare_panel(fr.left, other, difference(shown.instances, other.instances).diff,
                                     ui.opacity.value)
            wait_for(lambda e=expected: np.array_equal(ui.state.shown.get("right"), e), what="the compared panel")
        time.sleep(1.0)
        dismiss_notifications(page)
        shot = steady_screenshot(page)
        on_compare, on_right = best_match(shot, expected), best_match(shot, fr.right)
        assert on_compare > 0.85 and on_compare > on_right + 0.02, f"{on_compare:.3f} vs {on_right:.3f}"
        ui.compare.dropdown.value = "none"
        wait_for(lambda: ui.state.shown.get("right") is fr.right, what="the right view back")
    finally:
        page.close()
