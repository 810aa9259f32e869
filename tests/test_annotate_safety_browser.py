"""The annotator never changes labels the user did not aim a tool at, through a real browser: pre-labels
keep hand labels, a frame that fails to open leaves the open frame (and the dropdown) as they were,
and a second tab on a frame is read-only for as long as the first holds it, then editable by itself."""

from __future__ import annotations

import shutil
import time
from contextlib import contextmanager

import cv2
import numpy as np

from app.main import DEMO, build_server
from app.state import AppContext
from instr.stios import StiosDataset

from .test_annotate_browser import image_center
from .test_app import free_port, wait_for

VIEWPORT = {"width": 1400, "height": 860}


def copy_demo(tmp_path, keep_gt: bool):
    root = tmp_path / "labels"
    shutil.copytree(DEMO / "rc_visard", root / "rc_visard")
    if not keep_gt:
        for gt in (root / "rc_visard" / "demo" / "gt").glob("*.png"):
            gt.unlink()
    return root, root / "rc_visard" / "demo"


@contextmanager
def server(root, service):
    ctx = AppContext(service, {"labels": StiosDataset(root)}, annotate_root=root)
    port = free_port()
    srv, tabs = build_server(ctx, "127.0.0.1", port)
    try:
        yield f"http://127.0.0.1:{port}", tabs
    finally:
        for t in list(tabs.values()):
            t.close()
        srv.stop()


def open_page(browser, url, tabs):
    """A new browser tab on the annotator and its server-side UI, once its first frame is open."""
    before = set(tabs)
    page = browser.new_page(viewport=VIEWPORT)
    page.goto(url)
    ui = wait_for(lambda: next((tabs[k] for k in tabs if k not in before), None), what="a new tab")
    # opened and predicted (the status line says so once the pre-labels exist)
    wait_for(lambda: ui.s.key is not None and ui.status.content.startswith("opened"), timeout=120,
             what="frame opened")
    page.get_by_label("Frame", exact=True).wait_for(timeout=30000)
    return page, ui


def choose(page, label: str, option: str) -> None:
    page.get_by_label(label, exact=True).click()
    page.get_by_role("option", name=option, exact=True).click()


def gt_of(surface, name):
    path = surface / "gt" / f"{name}.png"
    return cv2.imread(str(path), cv2.IMREAD_UNCHANGED) if path.is_file() else None


def test_accept_all_keeps_hand_labels_and_is_one_undo(tmp_path, browser, service):
    root, surface = copy_demo(tmp_path, keep_gt=True)
    full = gt_of(surface, "00")
    hand = np.where(np.isin(full, [1, 2, 3]), full, 0).astype(np.uint8)  # three objects labelled by hand
    cv2.imwrite(str(surface / "gt" / "00.png"), hand)
    with server(root, service) as (url, tabs):
        page, ui = open_page(browser, url, tabs)
        wait_for(lambda: len(ui.s.prelabels) > 0, what="pre-labels")
        page.get_by_role("button", name="All").click()
        status = page.get_by_text("pre-labels:", exact=False)
        status.wait_for(timeout=30000)
        text = status.inner_text()
        after = gt_of(surface, "00")
        labelled = hand > 0
        assert np.array_equal(after[labelled], hand[labelled]), (
            f"a pre-label changed {int((after[labelled] != hand[labelled]).sum())} hand-labelled pixels")
        new_ids = set(np.unique(after)) - set(np.unique(hand))
        assert new_ids, f"no pre-label added on the three unlabelled objects ({text})"
        assert "skipped (already labelled)" in text  # the shipped model finds the hand-labelled objects too
        # every new instance lies on an object the user had not labelled (gt ids 4..6), not on the table
        for i in new_ids:
            on = full[after == i]
            assert np.isin(on, [4, 5, 6]).mean() > 0.8, f"pre-label {i} is not on an unlabelled object"
        page.get_by_role("button", name="Undo").click()
        page.get_by_text("undid: accept", exact=False).wait_for(timeout=30000)
        assert np.array_equal(gt_of(surface, "00"), hand), "one undo did not take the whole accept back"


def test_a_frame_that_fails_to_open_leaves_the_open_frame_and_its_dropdown(tmp_path, browser, service):
    root, surface = copy_demo(tmp_path, keep_gt=False)
    with server(root, service) as (url, tabs):
        page, ui = open_page(browser, url, tabs)
        choose(page, "Frame", "01")
        wait_for(lambda: ui.s.key is not None and ui.s.key[2] == "01", what="frame 01 open")
        garbage = b"this is not a png"
        (surface / "gt").mkdir(exist_ok=True)
        (surface / "gt" / "00.png").write_bytes(garbage)  # made unreadable while the server runs
        choose(page, "Frame", "00")
        page.get_by_text("Cannot open frame rc_visard/demo/00").wait_for(timeout=30000)
        time.sleep(0.5)
        assert page.get_by_label("Frame", exact=True).input_value() == "01"
        assert ui.s.key[2] == "01" and ui.frame.value == "01"
        wait_for(lambda: len(ui.s.prelabels) > 0, what="pre-labels of 01")
        page.get_by_role("button", name="All").click()
        wait_for(lambda: gt_of(surface, "01") is not None and gt_of(surface, "01").any(), what="01 labelled")
        assert (surface / "gt" / "00.png").read_bytes() == garbage, "an edit reached frame 00"
        assert not (surface / ".annotations" / "00.npz").exists()


def test_second_tab_is_read_only_while_the_first_holds_the_frame(tmp_path, browser, service):
    root, surface = copy_demo(tmp_path, keep_gt=False)
    with server(root, service) as (url, tabs):
        page_a, ui_a = open_page(browser, url, tabs)
        page_b, ui_b = open_page(browser, url, tabs)
        banner = page_b.get_by_text("Nothing can be edited here", exact=False)
        banner.wait_for(timeout=10000)
        time.sleep(12.0)  # longer than any notification stays up
        assert banner.is_visible(), "the read-only state is no longer shown while it lasts"
        assert not page_a.get_by_text("Nothing can be edited here", exact=False).is_visible()
        # a drag on the read-only tab says why nothing happens, and writes nothing
        for _ in range(3):
            cx, cy = image_center(page_b, ui_b)
            page_b.mouse.move(cx - 60, cy)
            page_b.mouse.down()
            for k in range(6):
                page_b.mouse.move(cx - 60 + 20 * k, cy, steps=2)
                time.sleep(0.05)
            page_b.mouse.up()
            try:
                page_b.get_by_text("read-only: frame is open for editing in another tab", exact=False).first \
                    .wait_for(timeout=5000)
                break
            except Exception:
                continue
        assert page_b.get_by_text("read-only: frame is open for editing", exact=False).count() > 0
        assert gt_of(surface, "00") is None
        # the first tab's edits show in the second (read from disk)
        page_a.get_by_role("button", name="Add instance").click()
        wait_for(lambda: ui_a.current.value != "-", what="instance in tab A")
        page_a.get_by_role("button", name="All").click()
        wait_for(lambda: ui_b.s.readonly_doc is not None and ui_b.s.readonly_doc.flatten().any(),
                 what="tab B shows tab A's labels")
        # A moves to another frame: B becomes editable by itself
        choose(page_a, "Frame", "01")
        wait_for(lambda: ui_a.s.key[2] == "01", what="tab A on 01")
        page_b.get_by_text("is editable now", exact=False).wait_for(timeout=15000)
        assert not banner.is_visible()
        labelled = gt_of(surface, "00").copy()
        page_b.get_by_role("button", name="Add instance").click()
        wait_for(lambda: ui_b.current.value != "-", what="tab B edits")
        assert ui_b.doc.revision > 0 and np.array_equal(ui_b.doc.flatten(), labelled)
        # a third tab on 00 is read-only now; closing B hands the frame to it
        page_c, ui_c = open_page(browser, url, tabs)
        page_c.get_by_text("Nothing can be edited here", exact=False).wait_for(timeout=10000)
        page_b.close()
        page_c.get_by_text("is editable now", exact=False).wait_for(timeout=15000)
        assert ui_c.s.session is not None and not ui_c.s.read_only
        page_a.close()
        page_c.close()
