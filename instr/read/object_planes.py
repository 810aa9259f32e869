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
The background planes (``instr/read/background_planes.py``) complete the table in both cases; this
does the same for each object, from its own matched pixels.

Per instance (an id map of the masks: ``Predictor``'s default read before edge snapping and the
mask refiner, which read this disparity): its trusted pixels are those the search accepted whose
match lies at least a patch inside the right view. Their RANSAC plane
(``background_planes.fit_planes``: on rectified views a scene plane's disparity is affine in pixel
coordinates, and a small object's surface is near one) is a second estimate for each of its other
pixels that the search did not accept or whose match the plane puts within half a patch of the
right view's left edge, or beyond; the pixel takes the mean of the two. Inside the right view,
the unaccepted pixels first search ``RefineSettings.object_plane_radius`` px around the plane
(the background planes' second prior, for one object): where the network's guess was further off
than its own search reached, the plane's search finds the match, and an accepted match there is
the pixel's disparity. The plane alone is right
where the surface continues the matched part and far off where it does not (a box's other face,
two objects under one mask, an extrapolation over 200 px); the network's guess is short, but
never that far off, and the mean bounds the harm. An instance with fewer than ``MIN_TRUSTED``
trusted pixels (wholly hidden from the right camera) keeps the network's.

Chosen on training-split frames only: the tune frames (``benchmarks/tune.py object-planes``) and 80
fresh training-split renders (``synth.generate.render_frame`` seeds 2000-2039 per sensor,
prototyped on their saved reads).
The plane's search radius on the 72 tune frames (object EPE rc_visard / ZED, px): none 1.320 /
3.695, 2 px 1.294 / 3.638, 3 px 1.288 / 3.623, 4 px 1.285 / 3.613, 6 px 1.280 / 3.601; 4 px
ships (the gain flattens, the cost grows with it). A hidden pixel taking 0.75 of a quadratic surface
fitted around the plane instead of the plane's mean with the guess gained on 108 training-split
frames (rc_visard 1.272 -> 1.207, ZED 3.730 -> 3.649) but lost on every held-out set: not taken.
"""

from __future__ import annotations

import numpy as np

from instr.read.background_planes import fit_planes
from instr.read.photometric import RefineSettings, search_disparity

MIN_TRUSTED = 300  # trusted pixels an instance needs for its plane
# An object's plane from fewer samples than the background's (one plane of a few thousand pixels,
# not three of the whole frame): ~1.5 instead of ~3.5 ms an instance, the same EPE on the tune
# frames to 0.01 px (5000: 1.320 / 3.688, 2000: 1.320 / 3.695, 1000 with 100 hypotheses: 1.323 / 3.755).
SAMPLES, ITERATIONS = 2000, 200
PLANE_WEIGHT = 0.5  # a hidden pixel takes this share of its plane's value, the rest of the network's


def complete_objects(disparity: np.ndarray, accepted: np.ndarray, instances: np.ndarray,
                     settings: RefineSettings, views: tuple[np.ndarray, np.ndarray] | None = None
                     ) -> tuple[np.ndarray, np.ndarray]:
    """disparity (H, W) float32 px (refined); accepted (H, W) bool: where the photometric search
    accepted a match; instances (H, W) int ids, 0 = no instance; settings: the search's (its
    window, and ``object_plane_radius``); views: the (H, W) float32 grey left and right images:
    where given (and the radius > 0) the unaccepted pixels inside the right view search around
    their plane -> (disparity (H, W) float32 px, changed (H, W) bool: the pixels an instance's
    plane or its search moved)."""
    window = settings.window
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
        hidden = xs - plane < half
        move = hidden | ~flat_accepted[rest]
        value = PLANE_WEIGHT * plane + (1 - PLANE_WEIGHT) * flat_out[rest]
        if views is not None and settings.object_plane_radius > 0:
            _search_near_plane(value, np.flatnonzero(move & ~hidden), ys, xs, (a, b, c), views, settings)
        at = rest[move]
        flat_out[at] = value[move]
        flat_changed[at] = True
    return out, changed


def _search_near_plane(value: np.ndarray, sel: np.ndarray, ys: np.ndarray, xs: np.ndarray,
                       plane: tuple[float, float, float], views: tuple[np.ndarray, np.ndarray],
                       settings: RefineSettings) -> None:
    """Write into ``value`` (N,) the matches that a search ``settings.object_plane_radius`` px
    around ``plane`` accepts at the pixels ``sel`` (indices into ys, xs (N,): rows and columns).
    The search runs on the left view's crop around them (half a patch more on each side, so their
    patches and the speckle check's neighbourhood are whole) against the right view's same rows."""
    if len(sel) == 0:
        return
    left, right = views
    half = settings.window // 2 + 2
    (h, w), yb, xb = left.shape, ys[sel], xs[sel]
    y0, y1 = max(0, int(yb.min()) - half), min(h, int(yb.max()) + half + 1)
    x0, x1 = max(0, int(xb.min()) - half), min(w, int(xb.max()) + half + 1)
    v, u = np.mgrid[y0:y1, x0:x1].astype(np.float32)
    a, b, c = plane
    prior = (a * u + b * v + c).astype(np.float32)
    found = search_disparity(left[y0:y1, x0:x1], right[y0:y1], prior, settings.object_plane_radius, settings, x0)
    rows, cols = yb - y0, xb - x0
    ok = found.accepted[rows, cols]
    value[sel[ok]] = found.refined[rows[ok], cols[ok]]
