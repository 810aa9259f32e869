"""The objects' planes (instr/read/object_planes.py): which pixels an instance's plane sets, which it
leaves, and that a rendered pair's hidden object pixels come out closer to the truth."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np

from instr.camera import Camera
from instr.predictor import Predictor
from instr.read.object_planes import MIN_TRUSTED, PLANE_WEIGHT, complete_objects
from instr.read.photometric import RefineSettings
from instr.synth.generate import render_frame

WINDOW = 13
SETTINGS = RefineSettings(window=WINDOW)
SEED = 35  # a rendered ZED pair with an object cut by the right view's left edge


def _plane(shape: tuple[int, int], a: float, b: float, c: float) -> np.ndarray:
    v, u = np.mgrid[0:shape[0], 0:shape[1]].astype(np.float32)
    return a * u + b * v + c


def test_hidden_pixels_take_their_instance_plane_and_nothing_else_moves():
    """Instance 1 touches the left border with a disparity of about 60 px, so its leftmost ~60
    columns have no match in the right view; there the 'network' guessed 20 px short and the search
    accepted nothing; elsewhere both are exact. Instance 2 lies far inside the view. Instance 3 is hidden too but has fewer
    trusted pixels than a plane needs."""
    shape = (120, 240)
    truth = _plane(shape, -0.05, 0.02, 62.0)
    d = truth.copy()
    ids = np.zeros(shape, np.uint8)
    ids[10:70, 0:150] = 1
    ids[80:110, 160:230] = 2
    ids[80:110, 0:12] = 3
    u = np.arange(shape[1])[None].repeat(shape[0], 0)
    hidden = u < truth
    accepted = ~hidden & (ids != 3)
    d[hidden] -= 20.0  # the network's short guess where no match exists
    out, changed = complete_objects(d, accepted, ids, SETTINGS)
    one = ids == 1
    # every hidden pixel of instance 1 now holds the mean of its plane and the guess: half the error
    assert changed[one & hidden].all()
    assert np.abs(out - (truth - 20.0 * (1 - PLANE_WEIGHT)))[one & hidden].max() < 0.05
    # the strip within half a patch of the edge, matched but not trusted, keeps the plane's value
    strip = one & ~hidden & (u - truth < WINDOW // 2)
    assert changed[strip].all() and np.abs(out - truth)[strip].max() < 0.05
    # what the search accepted, instance 2, instance 3 (too few trusted pixels) and the background keep theirs
    assert not changed[one & (u - truth >= WINDOW // 2 + 0.5) & accepted].any()  # (off the strip edge, where rounding decides)
    assert not changed[(ids == 2) | (ids == 3) | (ids == 0)].any()
    np.testing.assert_array_equal(out[~changed], d[~changed])
    assert (accepted & (ids == 3)).sum() < MIN_TRUSTED


def test_unmatched_pixels_inside_the_view_take_the_mean_of_their_guess_and_the_plane():
    """A blank patch in the middle of an instance far from the border: the search accepted nothing
    there and the guess is 8 px off; the rest of the instance was matched."""
    shape = (100, 200)
    truth = _plane(shape, 0.02, -0.03, 30.0)
    ids = np.zeros(shape, np.uint8)
    ids[20:90, 60:190] = 1
    blank = np.zeros(shape, bool)
    blank[40:60, 100:140] = True
    d = np.where(blank, truth + 8.0, truth).astype(np.float32)
    out, changed = complete_objects(d, ~blank, ids, SETTINGS)
    assert changed[blank].all() and not changed[~blank].any()
    assert np.abs(out - (truth + 8.0 * (1 - PLANE_WEIGHT)))[blank].max() < 0.05


def test_pixels_the_search_missed_find_their_match_around_the_plane():
    """A textured pair whose right view is the left shifted by a planar disparity: in a block
    inside one instance the network guessed 14 px too far, beyond the search's 8 px, so nothing
    was accepted there. Given the views, the block's pixels search around the instance's plane and
    land on the truth (sub-pixel); without them they take the mean of guess and plane; pixels
    outside the block and the background keep theirs."""
    shape = (120, 260)
    truth = _plane(shape, 0.0, 0.02, 30.0)  # constant along rows, so the synthetic right view is exact
    rng = np.random.default_rng(3)
    left = cv2.GaussianBlur(rng.uniform(0, 255, shape).astype(np.float32), (0, 0), 1.2)
    v, u = np.mgrid[0:shape[0], 0:shape[1]].astype(np.float32)
    # right(x - d) = left(x): each right pixel samples the left view d px to its right
    right = cv2.remap(left, u + truth, v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    ids = np.zeros(shape, np.uint8)
    ids[20:110, 60:250] = 1
    block = np.zeros(shape, bool)
    block[50:80, 120:180] = True
    d = np.where(block, truth + 14.0, truth).astype(np.float32)
    settings = SETTINGS
    out, changed = complete_objects(d, ~block, ids, settings, (left, right))
    assert changed[block].all() and not changed[~block].any()
    assert np.abs(out - truth)[block].mean() < 0.1
    mean_only, _ = complete_objects(d, ~block, ids, settings)
    assert np.abs(mean_only - (truth + 14.0 * (1 - PLANE_WEIGHT)))[block].max() < 0.05
    off, _ = complete_objects(d, ~block, ids, replace(settings, object_plane_radius=0), (left, right))
    np.testing.assert_array_equal(off, mean_only)


def test_no_instances_or_no_hidden_strip_changes_nothing():
    shape = (60, 100)
    d = _plane(shape, 0.0, 0.0, 5.0)
    ids = np.zeros(shape, np.uint8)
    out, changed = complete_objects(d, np.ones(shape, bool), ids, SETTINGS)
    assert not changed.any() and np.array_equal(out, d)
    ids[10:50, 40:90] = 1  # leftmost column 40, disparity 5: well inside the right view
    out, changed = complete_objects(d, np.zeros(shape, bool), ids, SETTINGS)
    assert not changed.any() and np.array_equal(out, d)


def test_the_shipped_read_of_a_rendered_pair_improves_its_hidden_object_pixels():
    """Through the Predictor, on a rendered training-split ZED pair with an object at the left
    border: the objects' planes (on by default) move only pixels of instances (the network's own,
    or the final ones, which complete the disparity again), and the object pixels whose match lies
    outside the right view come out closer to the truth."""
    cam = Camera.preset("zed", 640, 480)
    fr = render_frame(SEED, cam)
    pred = Predictor.load("lite")
    assert pred.refine is not None and pred.refine.object_planes and pred.refine.final_masks
    pred.set_stereo_pair(fr.left, fr.right, cam)
    with_planes, ids = pred.disparity(), pred.network_instances()
    claimed = (ids > 0) | (pred.instances().instances > 0)
    pred.refine = replace(pred.refine, object_planes=False)
    pred.set_stereo_pair(fr.left, fr.right, cam)
    without = pred.disparity()
    claimed |= pred.instances().instances > 0  # the final masks read the refinement, so they may differ
    moved = with_planes != without
    assert moved.any() and not moved[~claimed].any()
    gt = cam.depth_to_disparity(fr.depth)
    hidden = (fr.gt > 0) & (np.arange(gt.shape[1])[None] < gt)
    assert np.abs(with_planes - gt)[hidden].mean() < np.abs(without - gt)[hidden].mean() - 1.0
