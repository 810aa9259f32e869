"""Two reads side by side (app/compare_view.py): the pixels where they put a different object, matched
by IoU whichever slot found it (in the browser: tests/test_app_debug_browser.py)."""

from __future__ import annotations

import numpy as np

from app.compare_view import DIFF_COLOR, compare_panel, difference, summary
from instr.read.postprocess import Instances


def two_reads() -> tuple[np.ndarray, np.ndarray]:
    shown = np.zeros((40, 60), np.uint8)
    other = np.zeros_like(shown)
    shown[5:20, 5:20], other[5:20, 5:22] = 1, 2  # one object in both, 2 columns wider in the other read
    shown[25:35, 5:30] = 2  # one object the other read splits in two
    other[25:35, 5:17], other[25:35, 17:30] = 1, 3
    other[2:6, 40:50] = 4  # only in the other read
    return shown, other


def test_the_difference_is_where_the_reads_put_another_object():
    shown, other = two_reads()
    d = difference(shown, other)
    assert d.pairs[0][:2] == (1, 2) and d.pairs[0][2] > 0.85  # matched across numbering
    assert d.only_shown == () or d.only_shown == (2,)
    expected = np.zeros_like(d.diff)
    expected[5:20, 20:22] = True  # the wider columns
    expected[2:6, 40:50] = True  # the extra instance
    assert d.diff[expected].all()
    assert not d.diff[10, 10] and not d.diff[0, 0]  # the same object, the background: no difference
    assert d.diff[25:35, 5:30].mean() >= 0.45  # the split: at least one piece is another object
    same = difference(shown, shown)
    assert not same.diff.any() and len(same.pairs) == 2


def test_the_panel_marks_the_difference_and_the_line_names_the_slots():
    shown, other = two_reads()
    d = difference(shown, other)
    a = Instances(shown, np.zeros((0, 40, 60), bool), np.array([0.9, 0.8], np.float32), np.array([3, 7]))
    b = Instances(other, np.zeros((0, 40, 60), bool), np.full(4, 0.9, np.float32), np.array([5, 3, 7, 1]))
    img = compare_panel(np.full((40, 60, 3), 128, np.uint8), b, d.diff)
    assert np.abs(img[3, 45].astype(int) - DIFF_COLOR).max() < 60  # marked red
    assert np.abs(img[0, 0].astype(int) - 128).max() == 0  # background untouched
    line = summary("layer 0", a, b, d)
    assert "matched" in line and "q3→q3" not in line and "only in layer 0: " in line and "q1" in line
