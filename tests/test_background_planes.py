"""Background-plane completion (instr/read/background_planes.py): the planes it finds, the pixels it
sets, and what it does to the shipped weights' disparity on the demo frames."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from instr.predictor import Predictor
from instr.read.background_planes import complete_background, fit_planes
from instr.read.photometric import RefineSettings, search_disparity, to_gray

DEMO = Path(__file__).resolve().parent.parent / "assets" / "demo"


def _plane(shape: tuple[int, int], a: float, b: float, c: float) -> np.ndarray:
    v, u = np.mgrid[0:shape[0], 0:shape[1]].astype(np.float32)
    return a * u + b * v + c


def test_fit_planes_finds_the_two_planes_of_a_noisy_map_and_stops_there():
    rng = np.random.default_rng(1)
    shape = (120, 160)
    table, wall = _plane(shape, 0.01, 0.2, 20.0), _plane(shape, -0.02, 0.0, 12.0)
    d = np.where(np.arange(shape[0])[:, None] > 40, table, wall) + rng.normal(0, 0.1, shape).astype(np.float32)
    outliers = rng.random(shape) < 0.1
    d[outliers] = rng.uniform(0, 60, outliers.sum())
    planes = fit_planes(d, np.ones(shape, bool), count=3)
    assert len(planes) == 2  # the outliers hold no third plane with 10% of the pixels
    rows = np.arange(shape[0])[:, None] > 40
    for found, true, region in zip(planes, (table, wall), (rows, ~rows)):  # the larger first
        fitted = _plane(shape, *found)
        assert np.abs(fitted - true)[region & ~outliers].max() < 0.3
    assert fit_planes(d, np.zeros(shape, bool), count=3) == []
    assert fit_planes(d, np.ones(shape, bool), count=0) == []


def test_a_blank_background_takes_the_plane_and_a_textured_object_keeps_its_match():
    """A textured table with a blank patch and a textured box standing on it; the network's estimate
    is 6 px off everywhere. The blank patch takes the table's plane; the box, which the masks missed
    (everything counts as background here), keeps what the search around the network found."""
    rng = np.random.default_rng(2)
    h, w = 160, 240
    truth = _plane((h, w), 0.0, 0.1, 30.0)
    truth[100:140, 140:200] += 15.0  # the box
    scene = cv2.GaussianBlur(rng.uniform(0, 255, (h, w)).astype(np.float32), (0, 0), 1.0)
    scene[20:70, 60:140] = 128.0  # the blank patch, seen by both views
    xs = np.arange(w, dtype=np.float32)
    ys = np.repeat(np.arange(h, dtype=np.float32)[:, None], w, 1)
    # the right view: what the left sees at x + d, d the disparity of the right pixel's match; for
    # the test a disparity that varies slowly is close enough to invert by one fixed-point step
    d_right = cv2.remap(truth, xs[None] + truth, ys, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    right = cv2.remap(scene, xs[None] + d_right, ys, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    network = truth + 6.0
    settings = RefineSettings()
    found = search_disparity(scene, right, network, settings.radius, settings)
    out, planar = complete_background(scene, right, network, found, np.ones((h, w), bool), settings)
    blank = (slice(30, 60), slice(70, 130))  # inside the patch: every window blank
    assert not found.accepted[blank].any() and planar[blank].all()
    assert np.abs(out[blank] - truth[blank]).max() < 0.1  # on the table's plane
    inner = (slice(110, 130), slice(150, 190))
    assert np.median(np.abs(out[inner] - truth[inner])) < 0.3  # the box kept its own match
    table = (slice(80, 95), slice(20, 120))
    assert np.median(np.abs(out[table] - truth[table])) < 0.2


def test_on_the_demo_frames_the_shipped_weights_background_error_falls_and_objects_keep_theirs():
    """Background pixels (gt id 0) of every demo frame with gt depth: the completed disparity's mean
    error is below the refinement's alone on average and on most frames; the object EPE moves by
    less than 0.3 px on average (the demo frames were not used to choose the planes)."""
    from instr.eval.metrics import disparity_errors
    from instr.stios import StiosDataset

    predictor = Predictor.load("lite")
    assert predictor.refine is not None and predictor.refine.planes == 3
    demo = StiosDataset(DEMO)
    bg_ratio, obj_moves, lower = [], [], 0
    for fr in demo.labelled_frames():
        predictor.set_stereo_pair(fr.left, fr.right, fr.camera)
        completed = predictor.disparity()
        left, right = to_gray(fr.left), to_gray(fr.right)
        refined = search_disparity(left, right, predictor.network_disparity(), predictor.refine.radius,
                                   predictor.refine).refined
        gt = fr.camera.depth_to_disparity(fr.depth)
        background = (fr.gt == 0) & (fr.depth > 0)
        before, after = (float(np.abs(d - gt)[background].mean()) for d in (refined, completed))
        lower += after < before
        bg_ratio.append(after / before)
        obj_moves.append(disparity_errors(completed, gt, fr.gt > 0)["epe"] - disparity_errors(refined, gt, fr.gt > 0)["epe"])
        assert predictor.planar_pixels() is not None and predictor.planar_pixels()[background].mean() > 0.2
    assert len(bg_ratio) >= 4 and np.mean(bg_ratio) < 0.9 and lower >= len(bg_ratio) - 1
    assert np.mean(obj_moves) < 0.3


def _forward_warped_right(scene: np.ndarray, disparity: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The right view of a left view with integer ``disparity``: each left pixel moves d px left,
    the nearer (larger d) wins where two land on one pixel, and what no left pixel reaches (the
    background the left view does not see) is new texture."""
    h, w = scene.shape
    right = cv2.GaussianBlur(rng.uniform(0, 255, (h, w)).astype(np.float32), (0, 0), 1.0)
    depth = np.full((h, w), -1.0, np.float32)
    for v in range(h):
        for u in np.argsort(disparity[v], kind="stable"):  # far first, so near ones overwrite
            x = u - int(disparity[v, u])
            if 0 <= x < w and disparity[v, u] >= depth[v, x]:
                right[v, x], depth[v, x] = scene[v, u], disparity[v, u]
    return right


def test_edge_halo_and_the_unmatchable_left_strip_take_the_plane_and_nothing_else_moves():
    """A textured table at 20 px and a box on it at 32 px, its right 54 columns claimed by a mask,
    its left 6 not (an object part the masks missed). The search is taken as sure of itself
    everywhere (score 1: no plane's search can outbid it), but it gave the background within 4 px
    of the box the box's disparity (occlusion on its left, fattening elsewhere) and the strip
    whose match lies outside the right view garbage. Those take the table's plane where they lie
    within half a patch of a claimed pixel (the strip everywhere); the missed
    part of the box keeps its own disparity (a small patch matches it there); the claimed box and
    the table away from both keep what the search found."""
    from instr.read.photometric import Search

    rng = np.random.default_rng(3)
    h, w = 160, 240
    table = np.full((h, w), 20.0, np.float32)
    box = np.zeros((h, w), bool)
    box[60:110, 120:180] = True
    claimed = box.copy()
    claimed[:, :126] = False
    truth = np.where(box, 32.0, table).astype(np.float32)
    scene = cv2.GaussianBlur(rng.uniform(0, 255, (h, w)).astype(np.float32), (0, 0), 1.0)
    right = _forward_warped_right(scene, truth, rng)
    around = (cv2.dilate(box.astype(np.uint8), np.ones((9, 9), np.uint8)) > 0) & ~box
    found_d = np.where(around, 32.0, truth).astype(np.float32)
    # the part of it within reach of the claimed pixels (the rest lies beyond the missed part)
    ring = around & (cv2.dilate(claimed.astype(np.uint8), np.ones((9, 9), np.uint8)) > 0)
    u = np.arange(w)[None].repeat(h, 0)
    strip = u < table + 3  # the match is outside the right view or within 3 px of its edge
    found_d[strip] = 5.0
    found = Search(found_d, np.ones((h, w), bool), np.ones((h, w), np.float32), np.full((h, w), 50.0, np.float32))
    out, planar = complete_background(scene, right, truth, found, ~claimed, RefineSettings())
    on_plane = np.abs(out - table) < 0.3
    # right at the box's edge a 5x5 patch lies half on the box and may match there as well
    off_edge = ring & (cv2.dilate(box.astype(np.uint8), np.ones((3, 3), np.uint8)) == 0)
    assert on_plane[off_edge].all() and on_plane[ring].mean() > 0.95 and planar[off_edge].all()
    assert np.abs(out[strip] - table[strip]).max() < 0.3 and planar[strip].all()
    missed = box & ~claimed
    assert np.median(np.abs(out[missed] - truth[missed])) < 0.3 and (np.abs(out[missed] - truth[missed]) < 0.3).mean() > 0.8
    assert np.array_equal(out[claimed], found_d[claimed])  # claimed pixels are never touched
    # beyond the strip by more than half a patch and away from the box
    far = ~box & ~around & (u >= table + 8) & (cv2.dilate(box.astype(np.uint8), np.ones((31, 31), np.uint8)) == 0)
    assert np.array_equal(out[far], found_d[far]) and not planar[far].any()
