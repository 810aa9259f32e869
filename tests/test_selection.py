"""Selecting an object in the app's 2-D view (app/selection.py): what a click picks, the counterpart it
comes with, the line that names it, and the outline drawn (in the browser: tests/test_app_debug_browser.py)."""

from __future__ import annotations

import cv2
import numpy as np

from app.selection import OBJECT, PREDICTION, best_query, choices, highlight, pick, resolve
from instr.eval.fates import object_fates
from instr.read.postprocess import Instances

from .test_fates import scene


def instances(pred: np.ndarray) -> Instances:
    """The scene's prediction as instances, instance k from query 10 + k."""
    k = int(pred.max())
    return Instances(pred, np.zeros((0, *pred.shape), bool), np.linspace(0.9, 0.2, k).astype(np.float32),
                     np.arange(11, 11 + k))


def test_a_click_picks_the_instance_else_the_gt_object_else_nothing():
    pred, gt = scene()
    inst = instances(pred)
    assert pick(inst, gt, col=10, row=15) == (PREDICTION, 11)  # on A's match
    assert pick(inst, gt, col=70, row=40) == (OBJECT, 5)  # E: missed, only the gt is there
    assert pick(inst, gt, col=110, row=2) is None  # background
    assert pick(inst, None, col=70, row=40) is None  # no gt: nothing to pick there
    assert pick(inst, gt, col=500, row=2) is None  # off the image


def test_each_selection_comes_with_its_counterpart_and_names_it():
    pred, gt = scene()
    inst = instances(pred)
    fates = object_fates(pred, gt, inst.scores)
    sel = resolve((PREDICTION, 11), inst, fates, 0.5)
    assert sel.predictions == (1,) and sel.objects == (1,) and sel.query == 11
    assert "**matched** to gt 1" in sel.text and "query 11" in sel.text
    sel = resolve((OBJECT, 2), inst, fates, 0.5)  # B merged with C into #3
    assert sel.predictions == (3,) and sel.objects == (2, 3) and sel.query == 13
    assert "**merged** into #3" in sel.text and "with gt 3" in sel.text
    sel = resolve((PREDICTION, 14), inst, fates, 0.5)  # one piece of the split D comes with its siblings
    assert sel.predictions == (4, 5, 8) and sel.objects == (4,) and "split into #4, #5, #8" in sel.text
    sel = resolve((PREDICTION, 16), inst, fates, 0.5)
    assert sel.objects == () and "**false**" in sel.text
    sel = resolve((OBJECT, 5), inst, fates, 0.5, candidate=lambda g: (7, 0.8, 0.3))
    assert sel.predictions == () and sel.objects == (5,) and sel.query == 7  # the query that outlines it
    assert "**missed**" in sel.text and "a scoring miss" in sel.text
    assert resolve((OBJECT, 99), inst, fates, 0.5) is None
    assert "no mask at this threshold" in resolve((PREDICTION, 40), inst, fates, 0.5).text
    labels = list(choices(inst, fates))
    assert labels[0] == "gt 5: missed" and "#1 (query 11): matched" in labels  # errors first, then instances


def test_the_best_query_is_the_one_whose_own_mask_fits_the_object():
    mask = np.zeros((40, 40), bool)
    mask[10:30, 10:30] = True
    logits = -np.ones((3, 20, 20), np.float32)
    logits[1, 5:15, 5:15] = 1  # query 1 outlines it exactly (at half the resolution)
    logits[2, 0:10, 0:10] = 1  # query 2 only overlaps it
    q, iou, score = best_query(logits, np.array([0.9, 0.2, 0.8]), mask)
    assert (q, round(iou, 3), score) == (1, 1.0, 0.2)


def test_the_highlight_dims_the_rest_and_outlines_the_selection():
    img = np.full((60, 120, 3), 200, np.uint8)
    pred, gt = scene()
    out = highlight(img, [pred == 1], [gt == 5])
    assert (out[55, 110] < 100).all()  # outside: dimmed
    assert (out[15, 15] == 200).all()  # inside the instance: as it was
    assert (out[24, 15] == 255).all() and (out[23, 15] == 0).all()  # its outline: white line on a black rim
    obj = gt == 5
    ring = obj & ~cv2.erode(obj.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)  # its edge
    assert 0 < (out[ring] == 255).all(1).mean() < 1  # the gt object's outline is dashed
    assert highlight(img, []) is img
