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
coordinates, and a small object's surface is near one), bent into a quadratic surface within
``SURFACE_CLIP_PX`` of it where the trusted pixels curve (``fit_surface``: a can, a bowl, a ball),
is a second estimate for each of its other
pixels that the search did not accept or whose match the plane puts within half a patch of the
right view's left edge, or beyond; the pixel takes a blend of the two: ``HIDDEN_WEIGHT`` of the
plane where the plane puts its match outside the right view (the guess there runs short), the
mean (``PLANE_WEIGHT``) elsewhere. Inside the right view,
the unaccepted pixels first search ``RefineSettings.object_plane_radius`` px around the plane
(the background planes' second prior, for one object): where the network's guess was further off
than its own search reached, the plane's search finds the match, and an accepted match there is
the pixel's disparity. The plane alone is right
where the surface continues the matched part and far off where it does not (a box's other face,
two objects under one mask, an extrapolation over 200 px); the network's guess is short, but
never that far off, and the blend bounds the harm. An instance with fewer than ``MIN_TRUSTED``
trusted pixels (wholly hidden from the right camera) keeps the network's.

Chosen on training-split frames only: the tune frames (``benchmarks/tune_object_planes.py``) and 80
fresh training-split renders (``synth.generate.render_frame`` seeds 2000-2039 per sensor,
prototyped on their saved reads); the model card ("Objects' planes") has the table.
The plane's search radius on the 72 tune frames (object EPE rc_visard / ZED, px): none 1.320 /
3.695, 2 px 1.294 / 3.638, 3 px 1.288 / 3.623, 4 px 1.285 / 3.613, 6 px 1.280 / 3.601; 4 px
ships (the gain flattens, the cost grows with it). The hidden pixels' share of their plane on the
same frames, the unmatched ones' at 0.5: 0.35 1.303 / 3.743, 0.5 1.285 / 3.613, 0.75 1.270 /
3.481, 0.9 1.278 / 3.487, 1.0 1.288 / 3.525; the unmatched ones' with the hidden at 0.5: 0.25
1.298 / 3.634, 0.75 1.322 / 3.716, 1.0 1.393 / 3.916. A share that grows towards the instance's
trusted pixels (the plane's extrapolation is shortest there) did no better than 0.75 flat: 0.5 ->
1.0 over 40 / 80 px 1.281 / 3.606, 1.275 / 3.575. With the hidden share at 0.75, the quadratic
surface clipped to 3 px of the plane instead of the plane: 1.270 / 3.481 -> 1.253 / 3.456 (clipped to
2 px 1.254 / 3.459, 5 px 1.255 / 3.455; unclipped 1.264 / 3.594). Checked on 36 more training-split
frames (tune3: seeds 781 / 782), the hidden share 0.5 -> 0.75 -> the surface: 1.245 -> 1.183 ->
1.116 (rc_visard), 3.965 -> 4.014 -> 4.035 (ZED); over all 108 frames 1.272 -> 1.241 -> 1.207 and
3.730 -> 3.659 -> 3.649.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from .background_planes import INLIER_PX, fit_planes
from .photometric import RefineSettings, search_disparity

MIN_TRUSTED = 300  # trusted pixels an instance needs for its plane
# An object's plane from fewer samples than the background's (one plane of a few thousand pixels,
# not three of the whole frame): ~1.5 instead of ~3.5 ms an instance, the same EPE on the tune
# frames to 0.01 px (5000: 1.320 / 3.688, 2000: 1.320 / 3.695, 1000 with 100 hypotheses: 1.323 / 3.755).
SAMPLES, ITERATIONS = 2000, 200
PLANE_WEIGHT = 0.5  # an unmatched pixel takes this share of its plane's value, the rest of the network's
HIDDEN_WEIGHT = 0.75  # a hidden pixel's share of its plane: the network's guess there runs short
# The plane's estimate is a quadratic surface within this of the plane (curved objects: cans,
# bowls, balls), fitted to the trusted pixels within SURFACE_BAND_PX of the plane (fit_surface).
SURFACE_BAND_PX, SURFACE_CLIP_PX = 3.0, 3.0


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
    rng = np.random.default_rng(0)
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
        surface = fit_surface(disparity, idx[trusted], planes[0], rng)
        plane = surface(xs, ys)
        # hidden from the right view by the surface's account, or left as the network guessed it
        hidden = xs - plane < half
        move = hidden | ~flat_accepted[rest]
        weight = np.where(hidden, HIDDEN_WEIGHT, PLANE_WEIGHT)
        value = weight * plane + (1 - weight) * flat_out[rest]
        if views is not None and settings.object_plane_radius > 0:
            _search_near_plane(value, np.flatnonzero(move & ~hidden), ys, xs, planes[0], views, settings)
        at = rest[move]
        flat_out[at] = value[move]
        flat_changed[at] = True
    return out, changed


def fit_surface(disparity: np.ndarray, trusted: np.ndarray, plane: np.ndarray, rng: np.random.Generator
                ) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """An instance's surface d = f(u, v): the quadratic in u, v fitted by least squares to the
    trusted pixels (flat indices into ``disparity``; up to ``SAMPLES`` of them) within
    ``SURFACE_BAND_PX`` of its RANSAC ``plane`` (3,) [a, b, c], then twice to those within
    ``INLIER_PX`` of the quadratic; evaluated at columns u, rows v (N,) -> (N,) px, kept within
    ``SURFACE_CLIP_PX`` of the plane (so an extrapolation far from the trusted pixels stays near
    the plane's). The plane itself where too few pixels fit."""
    a, b, c = plane
    if len(trusted) > SAMPLES:
        trusted = rng.choice(trusted, SAMPLES, replace=False)
    v, u = np.divmod(trusted, disparity.shape[1])
    d = disparity.ravel()[trusted].astype(np.float64)
    cu, cv = u.mean(), v.mean()

    def terms(u: np.ndarray, v: np.ndarray) -> np.ndarray:  # (N, 6), coordinates in units of 100 px
        x, y = (u - cu) / 100.0, (v - cv) / 100.0
        return np.stack([np.ones_like(x), x, y, x * x, x * y, y * y], 1)

    rows = terms(u, v)
    fit = np.abs(a * u + b * v + c - d) < SURFACE_BAND_PX
    coef = None
    for _ in range(3):
        if fit.sum() < 50:
            break
        coef = np.linalg.lstsq(rows[fit], d[fit], rcond=None)[0]
        fit = np.abs(rows @ coef - d) < INLIER_PX
    if coef is None:
        return lambda u, v: a * u + b * v + c

    def surface(u: np.ndarray, v: np.ndarray) -> np.ndarray:
        flat = a * u + b * v + c
        return np.clip(terms(u, v) @ coef, flat - SURFACE_CLIP_PX, flat + SURFACE_CLIP_PX)
    return surface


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
