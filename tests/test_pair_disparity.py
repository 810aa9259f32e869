"""The refinement's two completions (instr/read/pair_disparity.py): from the network's own masks, which
the mask refiner reads, then from the final masks, through the Predictor on a rendered pair."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from instr.camera import Camera
from instr.predictor import Predictor
from instr.synth.generate import render_frame

SEED = 35  # a rendered training-split rc_visard pair whose network masks miss a few object edges


def test_the_final_masks_keep_their_edges_off_the_table():
    """Object pixels that the final masks claim but the network's own masks left to the background
    planes (whose halo rule sends such edges to the table) come out closer to the truth; nothing
    outside an instance moves; the mask refiner reads the first completion, which is the whole
    refinement with ``final_masks`` off."""
    cam = Camera.preset("rc_visard", 640, 480)
    fr = render_frame(SEED, cam)
    gt = cam.depth_to_disparity(fr.depth)
    pred = Predictor.load("lite")
    assert pred.refine is not None and pred.refine.final_masks and pred.masks_refined
    pred.set_stereo_pair(fr.left, fr.right, cam)
    on, first = pred.disparity(), pred.refiner_disparity()[0]
    final, network, background = pred.instances().instances, pred.network_instances(), pred.unclaimed_pixels()
    planar = pred.planar_pixels()
    pred.refine = replace(pred.refine, final_masks=False)
    pred.set_stereo_pair(fr.left, fr.right, cam)
    off = pred.disparity()
    np.testing.assert_array_equal(first, off)
    moved = on != off
    assert moved.any() and not moved[(final == 0) & (network == 0)].any()
    edges = (fr.gt > 0) & (gt > 0) & (final > 0) & background
    assert edges.sum() > 500
    assert np.abs(on - gt)[edges].mean() < 0.5 * np.abs(off - gt)[edges].mean()
    objects = (fr.gt > 0) & (gt > 0)
    assert np.abs(on - gt)[objects].mean() < np.abs(off - gt)[objects].mean()
    # the pixels it gave back to their masks are no longer the background planes'
    assert not (planar & (final > 0) & background).any()
