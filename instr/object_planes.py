"""Object pixels the photometric search could not pin, from the plane of their instance.

``photometric.search_disparity`` moves a pixel to its best-matching right-view patch near the
network's estimate where that match is trustworthy; elsewhere the network's guess stays. Object
pixels are left with it in two ways:
- hidden: a left pixel at column u with disparity d has its match at u - d; left of the right
  view's edge (u < d) no patch comparison can tell d, and the network's guess there runs short.
  On the 36 rendered training-split tune frames per sensor (tune, tune2; never validation) such
  pixels were 4.1% (rc_visard) and 11% (ZED) of the object pixels but 24% and 48% of the summed
  object error, their EPE 11 and 40 px (close frames: an object at the left border, hidden from
  the right camera);
- unmatched: blank patches, and pixels whose guess was further off than the search reaches.
The background planes (``instr/background_planes.py``) complete the table in both cases; this
does the same for each object, from its own matched pixels.

Per instance (an id map of the masks: ``Predictor``'s default read before edge snapping and the
mask refiner, which read this disparity): its trusted pixels are those the search accepted whose
match lies at least a patch inside the right view. Their RANSAC plane
(``background_planes.fit_planes``: on rectified views a scene plane's disparity is affine in pixel
coordinates, and a small object's surface is near one) is a second estimate for each of its other
pixels that the search did not accept or whose match the plane puts within half a patch of the
right view's left edge, or beyond; the pixel takes the mean of the two. The plane alone is right
where the surface continues the matched part and far off where it does not (a box's other face,
two objects under one mask, an extrapolation over 200 px); the network's guess is short, but
never that far off, and the mean bounds the harm. An instance with fewer than ``MIN_TRUSTED``
trusted pixels (wholly hidden from the right camera) keeps the network's.

Chosen on training-split frames only: the tune frames (``benchmarks/tune_object_planes.py``) and 80
fresh training-split renders (``synth.generate.render_frame`` seeds 2000-2039 per sensor,
prototyped on their saved reads); the model card ("Objects' planes") has the table.
"""

from __future__ import annotations

import numpy as np

from .background_planes import fit_planes

MIN_TRUSTED = 300  # trusted pixels an instance needs for its plane
# An object's plane from fewer samples than the background's (one plane of a few thousand pixels,
# not three of the whole frame): ~1.5 instead of ~3.5 ms an instance, the same EPE on the tune
# frames to 0.01 px (5000: 1.320 / 3.688, 2000: 1.320 / 3.695, 1000 with 100 hypotheses: 1.323 / 3.755).
SAMPLES, ITERATIONS = 2000, 200
PLANE_WEIGHT = 0.5  # a hidden pixel takes this share of its plane's value, the rest of the network's


def complete_objects(disparity: np.ndarray, accepted: np.ndarray, instances: np.ndarray,
                     window: int) -> tuple[np.ndarray, np.ndarray]:
    """disparity (H, W) float32 px (refined); accepted (H, W) bool: where the photometric search
    accepted a match; instances (H, W) int ids, 0 = no instance; window: the search's patch side ->
    (disparity (H, W) float32 px, changed (H, W) bool: the pixels an instance's plane moved)."""
    out = disparity.astype(np.float32, copy=True)
    changed = np.zeros(disparity.shape, bool)
    w = disparity.shape[1]
    u = np.arange(w, dtype=np.float32)[None]
    inside = (accepted & (u - np.nan_to_num(disparity) >= window)).ravel()
    flat_out, flat_changed, flat_accepted = out.ravel(), changed.ravel(), accepted.ravel()
    half = window // 2
    # every instance's flat pixel indices at once (one sort), not a full-frame mask per instance
    ids = instances.ravel().astype(np.intp)
    order = np.argsort(ids, kind="stable")
    ends = np.cumsum(np.bincount(ids))
    for k in range(1, len(ends)):
        idx = order[ends[k - 1]:ends[k]]
        trusted = inside[idx]
        if trusted.sum() < MIN_TRUSTED:
            continue
        planes = fit_planes(disparity, idx[trusted], 1, samples=SAMPLES, iterations=ITERATIONS)
        if not planes:
            continue
        rest = idx[~trusted]
        ys, xs = np.divmod(rest, w)
        a, b, c = planes[0]
        plane = a * xs + b * ys + c
        # hidden from the right view by the plane's account, or left as the network guessed it
        move = (xs - plane < half) | ~flat_accepted[rest]
        at = rest[move]
        flat_out[at] = PLANE_WEIGHT * plane[move] + (1 - PLANE_WEIGHT) * flat_out[at]
        flat_changed[at] = True
    return out, changed
