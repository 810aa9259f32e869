"""Pre-labels never change what the user labelled; one user action is one undo step."""

from __future__ import annotations

import numpy as np
import pytest

from annotator.document import AnnotationError, Document
from annotator.prelabels import place_prelabels


def rect(shape, y0, y1, x0, x1):
    m = np.zeros(shape, bool)
    m[y0:y1, x0:x1] = True
    return m


def disc(shape, cy, cx, r):
    yy, xx = np.mgrid[:shape[0], :shape[1]]
    return (yy - cy) ** 2 + (xx - cx) ** 2 <= r * r


def hand_labelled() -> Document:
    doc = Document((120, 200))
    doc.add_instance("disc", 1, disc(doc.shape, 40, 40, 15))
    doc.add_instance("box", 2, rect(doc.shape, 60, 110, 100, 160))
    return doc


def test_prelabels_take_only_unlabelled_pixels_and_skip_labelled_objects():
    doc = hand_labelled()
    before = doc.flatten().copy()
    masks = [disc(doc.shape, 41, 41, 17),  # the disc again, a little larger: the user's object
             rect(doc.shape, 50, 100, 140, 190),  # a new object that overlaps the box's right part
             rect(doc.shape, 5, 30, 120, 180)]  # a new object on the empty table
    res = place_prelabels(doc, masks)
    assert res.labelled == 1 and len(res.added) == 2 and res.slivers == 0
    flat = doc.flatten()
    hand = before > 0
    assert np.array_equal(flat[hand], before[hand]), "a pre-label changed a hand-labelled pixel"
    second = doc.get(res.added[0]).mask
    assert np.array_equal(second, masks[1] & ~hand)
    assert np.array_equal(doc.get(res.added[1]).mask, masks[2])
    assert "2 added" in res.summary() and "1 skipped (already labelled)" in res.summary()


def test_paint_over_lets_a_prelabel_take_other_instances_pixels():
    doc = hand_labelled()
    res = place_prelabels(doc, [rect(doc.shape, 50, 100, 140, 190)], paint_over=True)
    assert len(res.added) == 1
    assert doc.flatten()[80, 150] == res.added[0]  # in front: owns the overlap
    assert doc.get(2).mask[80, 150]  # the box keeps its own mask underneath


def test_a_prelabel_over_mostly_labelled_pixels_is_skipped_and_slivers_are_dropped():
    doc = hand_labelled()
    # 60% over the box: the box itself, predicted too wide
    over = rect(doc.shape, 60, 110, 100, 160) | rect(doc.shape, 60, 110, 160, 193)
    res = place_prelabels(doc, [over])
    assert res.labelled == 1 and not res.added
    # part of the box and a scatter of 2x2 crumbs: nothing but crumbs is unlabelled
    crumbs = np.zeros(doc.shape, bool)
    crumbs[0:58:4, 0:98:4] = crumbs[1:58:4, 0:98:4] = True
    crumbs[:, 1:] |= crumbs[:, :-1].copy()
    res = place_prelabels(doc, [rect(doc.shape, 60, 75, 100, 160) | crumbs])
    assert res.slivers == 1 and not res.added and "only slivers" in res.summary()
    sliver_piece = rect(doc.shape, 0, 3, 0, 3)  # 9 px beside a 600-px piece: dropped
    res2 = place_prelabels(doc, [rect(doc.shape, 0, 20, 60, 90) | sliver_piece])
    assert len(res2.added) == 1 and not doc.get(res2.added[0]).mask[:3, :3].any()


def test_one_undo_step_per_action_with_a_description():
    doc = hand_labelled()
    depth = len(doc.undo_stack)
    before = doc.flatten().copy()
    res = place_prelabels(doc, [rect(doc.shape, 5, 30, 120, 180), rect(doc.shape, 5, 30, 0, 20)])
    assert len(doc.undo_stack) == depth + 1, "accept all must be one undo step"
    after = doc.flatten().copy()
    e = doc.undo()
    assert np.array_equal(doc.flatten(), before) and len(doc.instances) == 2
    assert e.describe() == f"accept 2 pre-labels (instances {res.added[0]}, {res.added[1]})"
    doc.redo()
    assert np.array_equal(doc.flatten(), after)
    # a single instance with its mask is one step too, and says what it was
    doc.add_instance("mug", 9, rect(doc.shape, 100, 110, 0, 10))
    assert doc.undo().describe() == "add instance 9 'mug' with its mask" and 9 not in {i.id for i in doc.instances}
    assert doc.paint(1, rect(doc.shape, 0, 2, 0, 2)).describe() == "brush on instance 1 (4 px)"


def test_an_action_that_fails_half_way_is_still_one_step():
    doc = hand_labelled()
    depth = len(doc.undo_stack)
    with pytest.raises(AnnotationError):
        with doc.action("test", "two adds"):
            doc.add_instance("a", 10, rect(doc.shape, 0, 5, 0, 5))
            doc.add_instance("dup", 10)
    assert len(doc.undo_stack) == depth + 1 and 10 in {i.id for i in doc.instances}
    doc.undo()
    assert 10 not in {i.id for i in doc.instances}
