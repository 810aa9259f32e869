"""Background-plane completion: the disparity of pixels no mask claims, from the planes around them.

The photometric refinement (``instr/read/photometric.py``) pins a pixel's disparity only where its
patch has texture and a match lies within a few pixels of the network's estimate. A table-top
scene's background is mostly the table: where it is blank, or the network's estimate was too far
off for the search to reach the match, the network's error stays, and the point cloud's table
is a rumpled sheet. On rectified views the
disparity of any scene plane is affine in pixel coordinates, d = a u + b v + c, so the trusted
background pixels (refined, and claimed by no mask) give the planes the background lies on:
up to ``RefineSettings.planes`` of them, found one after another by RANSAC, each holding at least
``MIN_SUPPORT`` of the trusted pixels. Each plane is then a second prior: the same search runs
``RADIUS`` px around it. Every background pixel takes, of the network's search and the planes'
searches, the accepted match with the highest ZNCC; a pixel none of them matched takes
- the plane nearest the network's estimate where its patch is blank (no match can tell), or
- the plane whose patch best matches it where that match beats the best one near the
  network's estimate (a wrong estimate, a weak match at the right depth);
otherwise it keeps its refined disparity. Background pixels whose match the nearest plane puts
within half a patch of the right view's left edge, or outside it, take that plane whatever the
searches found: no patch comparison reaches them. So do background pixels within half a patch of
a claimed pixel that stand more than ``HALO_PX`` in front of the nearest plane (occlusion and
foreground fattening at object edges), unless a ``HALO_CHECK_WINDOW`` patch, small enough to lie
on one side of the edge, matches them where they are clearly better than on the plane. Object
pixels keep theirs: "background" means every mask probability below ``BACKGROUND_BELOW`` (object
pixels that no mask found are taken for background; a plane's search and score still keep a
textured one off the table).

Constants chosen for the shipped lite weights on 72 rendered training-split frames
(``benchmarks/tune.py planes``, never validation).
"""

from __future__ import annotations

import cv2
import numpy as np

from instr.read.photometric import RefineSettings, Search, search_disparity, zncc_costs

BACKGROUND_BELOW = 0.15  # a pixel is background where every mask's probability is below this
INLIER_PX = 1.0  # RANSAC inlier distance, px of disparity
MIN_SUPPORT = 0.1  # a plane must hold this share of the trusted pixels
RADIUS = 2  # px searched either side of a plane
HALO_PX = 1.0  # a background pixel near a claimed one this far in front of its plane takes the plane ...
HALO_CHECK_WINDOW, HALO_KEEP_ZNCC, HALO_KEEP_MARGIN = 5, 0.7, 0.1  # ... unless such a patch matches it there this well
WEAK_MARGIN = 0.0  # an unmatched textured pixel takes a plane whose best ZNCC beats the network's by this
SAMPLES, ITERATIONS = 5000, 200  # trusted pixels drawn for the fit; RANSAC hypotheses per plane


def fit_planes(disparity: np.ndarray, trusted: np.ndarray, count: int, seed: int = 0,
               samples: int = SAMPLES, iterations: int = ITERATIONS) -> list[np.ndarray]:
    """Up to ``count`` planes (3,) [a, b, c], d = a u + b v + c in px, each the RANSAC plane of
    the trusted pixels of ``disparity`` that the planes before it left over; fewer where fewer
    hold ``MIN_SUPPORT`` of them. Deterministic for a seed. trusted: (H, W) bool, or the trusted
    pixels' flat indices (1-D ints); samples: trusted pixels drawn for the fit; iterations: RANSAC
    hypotheses per plane (each costs a pass over the samples)."""
    idx = trusted if trusted.ndim == 1 and trusted.dtype.kind in "iu" else np.flatnonzero(trusted)
    if count <= 0 or len(idx) < 300:
        return []
    rng = np.random.default_rng(seed)
    idx = rng.choice(idx, min(samples, len(idx)), replace=False)
    v, u = np.divmod(idx, disparity.shape[1])
    x = np.stack([u, v, np.ones(len(idx))], 1).astype(np.float64)
    y = disparity.ravel()[idx].astype(np.float64)
    planes: list[np.ndarray] = []
    left = np.ones(len(idx), bool)
    for _ in range(count):
        if left.sum() < max(50, MIN_SUPPORT * len(idx)):
            break
        plane, inliers = _ransac(x[left], y[left], rng, iterations)
        if plane is None or inliers.sum() < MIN_SUPPORT * len(idx):
            break
        planes.append(plane)
        left[np.flatnonzero(left)[inliers]] = False
    return planes


def _ransac(x: np.ndarray, y: np.ndarray, rng: np.random.Generator,
            iterations: int = ITERATIONS) -> tuple[np.ndarray | None, np.ndarray]:
    """The plane through three of the (N, 3) [u, v, 1] rows that most rows' y lie within
    ``INLIER_PX`` of, refitted to them by least squares; and its inliers (N,) bool.

    All hypotheses are drawn, solved and scored as arrays (a draw that repeats a row or is
    collinear is skipped), in chunks that stay in cache: a numpy call or three per hypothesis
    cost ~80 us each, 16-33 ms a plane; this takes ~2 ms."""
    picks = rng.integers(0, len(y), (iterations, 3))
    systems = x[picks]  # (I, 3, 3)
    drawn = (picks[:, 0] != picks[:, 1]) & (picks[:, 0] != picks[:, 2]) & (picks[:, 1] != picks[:, 2])
    drawn &= np.abs(np.linalg.det(systems)) >= 1e-9
    if not drawn.any():
        return None, np.zeros(len(y), bool)
    hypotheses = np.linalg.solve(systems[drawn], y[picks[drawn]][..., None])[..., 0]  # (I', 3)
    step = max(1, 2**17 // len(y))  # hypotheses scored at once: ~1 MB of residuals
    counts = np.concatenate([np.count_nonzero(np.abs(x @ hypotheses[i:i + step].T - y[:, None]) < INLIER_PX, axis=0)
                             for i in range(0, len(hypotheses), step)])
    best = hypotheses[int(np.argmax(counts))]
    inliers = np.abs(x @ best - y) < INLIER_PX
    best = np.linalg.lstsq(x[inliers], y[inliers], rcond=None)[0]
    return best, np.abs(x @ best - y) < INLIER_PX


def complete_background(left: np.ndarray, right: np.ndarray, network: np.ndarray, found: Search,
                        background: np.ndarray, settings: RefineSettings = RefineSettings()
                        ) -> tuple[np.ndarray, np.ndarray]:
    """The refined disparity with its background completed from the background's planes.

    left, right (H, W) float32 grey; network (H, W) px the network's disparity; found: the search
    around it (``search_disparity``); background (H, W) bool: pixels no mask claims ->
    (disparity (H, W) float32 px, changed (H, W) bool: the pixels a plane's search or a plane set).
    """
    out = found.refined.copy()
    planes = fit_planes(found.refined, background & found.accepted, settings.planes)
    if not planes:
        return out, np.zeros_like(background)
    h, w = network.shape
    v, u = np.mgrid[0:h, 0:w].astype(np.float32)
    net = np.nan_to_num(network.astype(np.float32))
    best = np.where(found.accepted, found.score, -np.inf)  # the best accepted match so far
    nearest = np.full((h, w), np.inf, np.float32)  # |network - plane| of the nearest plane
    nearest_d = np.zeros((h, w), np.float32)
    matched = np.full((h, w), -np.inf, np.float32)  # best match score near any plane, accepted or not
    matched_d = np.zeros((h, w), np.float32)
    taken = np.zeros((h, w), bool)
    for a, b, c in planes:
        plane = (a * u + b * v + c).astype(np.float32)
        near = search_disparity(left, right, plane, RADIUS, settings)
        take = background & near.accepted & (near.score > best)
        best = np.where(take, near.score, best)
        out = np.where(take, near.refined, out)
        taken |= take
        closer = np.abs(net - plane) < nearest
        nearest = np.where(closer, np.abs(net - plane), nearest)
        nearest_d = np.where(closer, plane, nearest_d)
        better = near.score > matched
        matched = np.where(better, near.score, matched)
        matched_d = np.where(better, plane, matched_d)
    unmatched = background & ~np.isfinite(best)
    blank = found.texture < settings.min_texture
    fill = unmatched & (blank | (matched >= found.score + WEAK_MARGIN))
    out = np.where(fill, np.where(blank, nearest_d, matched_d), out)
    # Within half a patch of a claimed pixel a background patch straddles the object's edge, and
    # left of an object the background is hidden from the right view: matches there take the
    # object's disparity (the halo of "flying pixels" around each object in the point cloud).
    # Such a pixel standing out of its plane towards the camera takes the plane, unless its 5x5
    # patch matches clearly better where it is: object pixels that no mask claims stand out of the
    # table too. On the training-split frames, table at 0.6 m 12.1 -> 10.7 / 15.0 -> 13.6 mm,
    # object EPE 1.41 -> 1.51 / 4.24 -> 4.45 px (without the check 10.2 / 13.2 mm, 1.60 / 4.58 px).
    near_claim = cv2.dilate((~background).astype(np.uint8), np.ones((settings.window, settings.window), np.uint8)) > 0
    halo = background & near_claim & (out > nearest_d + HALO_PX)
    if halo.any():  # ... unless a patch small enough to stay on one side matches it clearly better where it is
        at = np.zeros(1, np.float32)
        own = zncc_costs(left, right, out, at, HALO_CHECK_WINDOW)[0][0]
        on_plane = zncc_costs(left, right, nearest_d, at, HALO_CHECK_WINDOW)[0][0]
        halo &= ~((own >= HALO_KEEP_ZNCC) & (own > on_plane + HALO_KEEP_MARGIN))
    # Where the nearest plane puts a pixel's match within half a patch of the right view's left
    # edge or beyond it, no patch comparison can tell its disparity (any "match" there compares
    # against the padding): the plane's extrapolation is the estimate. That border strip held
    # about 30% of the background's > 3 px errors on the training-split frames.
    outside = background & (u - nearest_d < settings.window // 2)
    out = np.where(halo | outside, nearest_d, out)
    return out.astype(np.float32), taken | fill | halo | outside
