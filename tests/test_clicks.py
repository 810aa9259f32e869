"""annotator.clicks.ClickSegmenter on the shipped weights: one click segments most demo objects, later
clicks correct it, and no click takes long once the pair is predicted."""

from __future__ import annotations

import numpy as np
import pytest

from annotator.clicks import ClickSegmenter
from app.main import DEMO
from instr.predictor import Predictor
from instr.stios import StiosDataset


def iou(a, b):
    return float((a & b).sum() / max(1, (a | b).sum()))


def interior(mask):
    import cv2

    dist = cv2.distanceTransform(np.pad(mask.astype(np.uint8), 1), cv2.DIST_L2, 5)[1:-1, 1:-1]
    return np.unravel_index(int(np.argmax(dist)), dist.shape)


@pytest.fixture(scope="module")
def frame_and_segmenter():
    ds = StiosDataset(DEMO, "rc_visard")
    fr = ds.load(0)
    p = Predictor.load("lite", fuse=True)
    p.set_stereo_pair(fr.left, fr.right, fr.camera)
    return fr, ClickSegmenter(p)


def test_one_click_segments_the_demo_objects(frame_and_segmenter):
    """(The time a click takes is benchmarks/bench_clicks.py's ms column, not a test's.)"""
    fr, seg = frame_and_segmenter
    ious = []
    for iid in [int(v) for v in np.unique(fr.gt) if v > 0]:
        gt = fr.gt == iid
        seg.reset()
        assert not seg.mask().any()  # no object before a positive click
        r, c = interior(gt)
        mask = seg.click(r, c, positive=True)
        assert mask[r, c]
        ious.append(iou(mask, gt))
    assert np.median(ious) >= 0.85, ious


def test_a_negative_click_takes_a_spill_out_and_never_the_positive(frame_and_segmenter):
    fr, seg = frame_and_segmenter
    gt = fr.gt == int(np.unique(fr.gt)[1])
    seg.reset()
    r, c = interior(gt)
    first = seg.click(r, c, True)
    spill = first & ~gt
    if not spill.any():  # the demo object is clean: mark a table pixel beside it instead
        ys, xs = np.nonzero(~gt & ~first)
        k = int(np.argmin((ys - r) ** 2 + (xs - c) ** 2))
        after = seg.click(ys[k], xs[k], False)
        assert not after[ys[k], xs[k]] and after[r, c]
        return
    rr, cc = interior(spill)
    after = seg.click(rr, cc, False)
    assert not after[rr, cc] and after[r, c]
    assert iou(after, gt) >= iou(first, gt) - 0.02


def test_a_click_outside_the_image_is_an_error(frame_and_segmenter):
    _, seg = frame_and_segmenter
    with pytest.raises(ValueError, match="outside"):
        seg.click(-1, 5)


def test_the_app_segments_clicks_from_its_cached_read_without_predicting_again(frame_and_segmenter, service,
                                                                             monkeypatch):
    """The annotator's click tool reads the prediction its pre-labels made (no second prediction of
    the pair) and gives the masks a Predictor with the pair set gives."""
    fr, seg = frame_and_segmenter
    service.predict(fr.left, fr.right, fr.camera)  # the pre-labels' prediction

    def predict_again(*args):
        raise AssertionError("the pair was predicted again")

    monkeypatch.setattr(service, "_predict", predict_again)
    monkeypatch.setattr(service.predictor, "set_stereo_pair", predict_again)
    cached = service.click_segmenter(fr.left, fr.right, fr.camera)
    assert np.abs(cached.probs - seg.probs).max() < 1e-5
    assert np.array_equal(cached.disparity, seg.disparity) and np.array_equal(cached.left, seg.left)
    for iid in [int(v) for v in np.unique(fr.gt) if v > 0][:3]:
        r, c = interior(fr.gt == iid)
        seg.reset()
        cached.reset()
        assert np.array_equal(cached.click(r, c, True), seg.click(r, c, True))
