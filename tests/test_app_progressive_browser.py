"""The app answers at once and keeps its layout: with the shipped weights a new frame first shows the
single-pass read, marked as such, then the full read replaces it; a frame another tab has predicted
comes from the server's cache (no prediction, no notice), and so does a frame a tab has seen before;
while the user looks at a frame, the one Next opens is predicted in the background, so Next shows its
full read at once; the grid keeps its size from frame to frame."""

from __future__ import annotations

import time

import numpy as np
import pytest

from app.main import DEMO, build_server
from app.screenshots import control_panel_left
from app.state import AppContext
from instr.stios import StiosDataset

from .pixels import dismiss_notifications, steady_screenshot
from .test_app import free_port, open_tab, wait_for


@pytest.fixture(scope="module")
def shipped_app(service):
    service.cache.clear()
    service.prefetching = False  # these tests count predictions; the prefetch test turns it on
    ctx = AppContext(service, {"demo": StiosDataset(DEMO)})
    port = free_port()
    server, tabs = build_server(ctx, "127.0.0.1", port)
    yield service, tabs, f"http://127.0.0.1:{port}"
    server.stop()
    service.prefetching = True


def record_answers(ui) -> list[tuple[bool, str, str]]:
    """(final, network input, the Display tab's first line) for each prediction the tab draws."""
    seen: list[tuple[bool, str, str]] = []
    show = ui._show_prediction

    def wrapped(fr, f, final):
        before = ui.state.bundle
        show(fr, f, final=final)
        if ui.state.bundle is not before and ui.state.bundle is not None:
            seen.append((final, ui.state.bundle.network.label, ui.metrics.content.splitlines()[0]))

    ui._show_prediction = wrapped
    return seen


def test_a_new_frame_answers_first_with_the_single_pass_then_the_full_read(shipped_app, browser):
    service, tabs, url = shipped_app
    page, ui = open_tab(browser, tabs, url, viewport={"width": 1400, "height": 860})
    chosen = ui.input_size()
    quick = service.quick_input(chosen)
    assert quick is not None and quick.sizes == chosen.sizes[:1] and not quick.mirror and not quick.refine
    answers = record_answers(ui)
    misses = service.cache.misses
    page.get_by_role("button", name="Next").first.click()
    wait_for(lambda: ui.state.frame.key == "rc_visard/demo/01" and ui.settled(), what="the full read")
    assert [a[:2] for a in answers] == [(False, quick.label), (True, chosen.label)], answers
    assert "first answer, the single pass" in answers[0][2] and "first answer" not in answers[1][2]
    assert service.cache.misses == misses + 2  # the two reads, each once
    # what the user reads says which read is shown
    dismiss_notifications(page)
    page.get_by_text("Display", exact=True).first.click()
    page.get_by_text(f"ms at {chosen.label}").wait_for(timeout=10000)
    assert steady_screenshot(page).std() > 5
    # back to a frame seen before: from the cache, at once, no first answer and no notice
    answers.clear()
    page.get_by_text("Input", exact=True).first.click()
    page.get_by_role("button", name="Previous").first.click()
    wait_for(lambda: ui.state.frame.key == "rc_visard/demo/00" and ui.settled(), what="the cached frame")
    assert [a[0] for a in answers] == [True] and service.cache.misses == misses + 2
    assert page.get_by_text("Running INSTR").count() == 0
    page.close()


def test_a_second_tab_on_a_predicted_frame_gets_it_from_the_cache(shipped_app, browser):
    service, tabs, url = shipped_app
    page, ui = open_tab(browser, tabs, url)
    misses, hits = service.cache.misses, service.cache.hits
    other, ui2 = open_tab(browser, tabs, url)
    assert ui2.state.frame.key == ui.state.frame.key and ui2.state.bundle is ui.state.bundle
    assert service.cache.misses == misses and service.cache.hits > hits
    for p in (page, other):
        p.close()


def test_the_frames_next_opens_are_predicted_while_the_user_looks_at_this_one(shipped_app, browser):
    """The two frames Next opens are predicted (full read only) while the user looks at this one, so
    that Next clicked twice in quick succession shows both full reads with no first answer and no
    prediction."""
    service, tabs, url = shipped_app
    service.cache.clear()
    service.prefetching = True
    try:
        page, ui = open_tab(browser, tabs, url, viewport={"width": 1400, "height": 860})
        chosen = ui.input_size()
        ds = StiosDataset(DEMO)
        ahead = [ds.load(ds.find(f"rc_visard/demo/{name}")) for name in ("01", "02")]
        wait_for(lambda: all(service.cached(f.left, f.right, f.camera, chosen) is not None for f in ahead)
                 and service.idle, what="the prefetch of the two frames Next opens")  # before Next is clicked
        quick = service.quick_input(chosen)
        assert all(service.cached(f.left, f.right, f.camera, quick) is None for f in ahead)  # only the full read
        answers = record_answers(ui)
        misses = service.cache.misses
        dismiss_notifications(page)
        for name in ("01", "02"):  # Next twice, each as soon as its frame is drawn
            page.get_by_role("button", name="Next").first.click()
            wait_for(lambda name=name: ui.state.frame.key == f"rc_visard/demo/{name}" and ui.settled(),
                     what=f"the prefetched frame {name}")
        assert [a[:2] for a in answers] == [(True, chosen.label)] * 2, answers  # the full reads, no first answers
        assert page.get_by_text("Running INSTR").count() == 0
        time.sleep(0.5)
        assert service.cache.misses == misses and service.idle  # nothing predicted again: 00 is cached too
        page.close()
    finally:
        service.prefetching = False


def grid_span(shot, panel_left: float) -> tuple[int, int]:
    """(left, right) screen columns of the 2-D grid's images: non-white pixels in the rows the images
    fill across most of the grid (titles and colour bars fill less), left of the control panel."""
    area = shot[:, : int(panel_left), :3].min(-1) < 240
    rows = area.mean(1) > 0.5 * area.mean(1).max()
    cols = np.nonzero(area[rows].mean(0) > 0.5)[0]
    return int(cols[0]), int(cols[-1])


def test_the_grid_keeps_its_size_across_frames_and_clear_of_the_control_panel(shipped_app, browser):
    service, tabs, url = shipped_app
    page, ui = open_tab(browser, tabs, url, viewport={"width": 1400, "height": 860})
    dismiss_notifications(page)
    panel_left = control_panel_left(page)
    first = grid_span(steady_screenshot(page), panel_left)
    page.get_by_role("button", name="Next").first.click()
    wait_for(lambda: ui.state.frame.key == "rc_visard/demo/01" and ui.settled(), what="the next frame")
    dismiss_notifications(page)
    second = grid_span(steady_screenshot(page), panel_left)
    assert abs((first[1] - first[0]) - (second[1] - second[0])) <= 3, f"the grid went from {first} to {second}"
    assert first[1] < panel_left - 8 and second[1] < panel_left - 8, "the grid reaches the control panel"
    page.close()
