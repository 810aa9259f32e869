"""Object pixels whose match lies outside the right view, from the plane of their instance.

A left pixel at column u with disparity d has its match at u - d in the right view; where that is
left of the right view's edge (u < d), no patch comparison can tell d, and the network's guess
there runs short: on the 36 rendered training-split tune frames per sensor (tune, tune2; never
validation) such pixels were 4.1% (rc_visard) and 11% (ZED) of the object pixels but 24% and 48%
of the summed object disparity error, their EPE 11 and 40 px (close frames, where an object near
the left border is hidden from the right camera). The background planes (``instr/background_planes.py``) already
extrapolate the table into that strip; this does the same for each object, from its own pixels.

Per instance (an id map of the masks, ``Predictor``'s default read before edge snapping and the
mask refiner, which read this disparity): its trusted pixels are those the photometric search
accepted (``photometric.search_disparity``) whose match lies at least a patch inside the right
view. Their RANSAC plane (``background_planes.fit_planes``: on rectified views any scene plane's
disparity is affine in pixel coordinates, and a small object's surface is near one) gives every
other pixel of the instance whose match that plane puts within half a patch of the right view's
left edge, or beyond it, a second estimate of its disparity, and the pixel takes the mean of the
two: the plane's and the network's. The plane alone is right where the hidden part continues the
visible one, and far off where it does not (a box's other face, two objects under one mask,
an extrapolation over 200 px); the network's guess is short but never that far off, and the
mean bounds the harm. An instance with fewer than ``MIN_TRUSTED`` trusted pixels (wholly hidden
from the right camera) keeps the network's.

Chosen on training-split frames only. On the tune frames (36 per sensor,
``benchmarks/tune_object_planes.py``), frame means: object EPE 1.51 -> 1.44 px (rc_visard) and
4.48 -> 3.90 px (ZED); on the object pixels whose gt match lies outside the right view 7.8 -> 5.9
and 30.0 -> 21.4 px; background EPE 1.10 -> 1.10 and 2.32 -> 2.33 px (table pixels that an
instance's mask runs over); the masks within 0.07 mIoU (``instr eval``). The plane's value alone
(no mean) scored about the same there (1.45 / 3.90) but on 80 fresh training-split renders
(``synth.generate.render_frame`` seeds 2000-2039 per sensor, prototyped on their saved reads) it
made rc_visard worse, 2.43 -> 2.73 px (one frame +12 px), where the mean gives 2.43 -> 2.14 with no
frame worse by more than 0.05 px (ZED 5.73 -> 4.43 alone, 4.78 with the mean). Weights 0.3 / 0.7
instead of 0.5: 2.14 / 2.32 (rc_visard) and 5.14 / 4.50 (ZED) there. Clamping the plane to its
trusted pixels' range, or moving only pixels within 24-96 px of a trusted one, kept less of the
gain, and ``MIN_TRUSTED`` 150, 300 or 600 gave the same to within 0.03 px (these with the plane alone).
"""

from __future__ import annotations

import numpy as np

from .background_planes import fit_planes

MIN_TRUSTED = 300  # trusted pixels an instance needs for its plane
PLANE_WEIGHT = 0.5  # a hidden pixel takes this share of its plane's value, the rest of the network's
REACH = 1.5  # an instance is checked if its largest disparity this many times over reaches the edge


def complete_objects(disparity: np.ndarray, accepted: np.ndarray, instances: np.ndarray,
                     window: int) -> tuple[np.ndarray, np.ndarray]:
    """disparity (H, W) float32 px (refined); accepted (H, W) bool: where the photometric search
    accepted a match; instances (H, W) int ids, 0 = no instance; window: the search's patch side ->
    (disparity (H, W) float32 px, changed (H, W) bool: the pixels an instance's plane moved)."""
    out = disparity.astype(np.float32, copy=True)
    changed = np.zeros(disparity.shape, bool)
    h, w = disparity.shape
    u = np.arange(w, dtype=np.float32)[None].repeat(h, 0)
    # only instances that reach the strip where a match can leave the view need a plane
    inside = accepted & (u - np.nan_to_num(disparity) >= window)
    half = window // 2
    for k in np.unique(instances):
        if k == 0:
            continue
        own = instances == k
        ys, xs = np.nonzero(own)
        if xs.min() - REACH * np.nanmax(np.where(own, disparity, -np.inf)) >= window:
            continue  # every match lies well inside the right view, even for a guess REACH x short
        trusted = own & inside
        if trusted.sum() < MIN_TRUSTED:
            continue
        planes = fit_planes(disparity, trusted, 1)
        if not planes:
            continue
        a, b, c = planes[0]
        plane = a * xs + b * ys + c
        hidden = (xs - plane < half) & ~trusted[ys, xs]
        ys, xs = ys[hidden], xs[hidden]
        out[ys, xs] = PLANE_WEIGHT * plane[hidden] + (1 - PLANE_WEIGHT) * out[ys, xs]
        changed[ys, xs] = True
    return out, changed
