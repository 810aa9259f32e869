"""Region tools: polygon, brush strokes, GrabCut, superpixel snapping, stereo-aware fill, pre-labels.

Each returns an (H, W) bool region; the document decides whether it is added or erased.
"""

from __future__ import annotations

import cv2
import numpy as np


def polygon_region(shape: tuple[int, int], vertices: list[tuple[float, float]]) -> np.ndarray:
    """Filled polygon from (col, row) vertices."""
    out = np.zeros(shape, np.uint8)
    if len(vertices) >= 3:
        pts = np.round(np.asarray(vertices, np.float64) * 16).astype(np.int32)
        cv2.fillPoly(out, [pts], 1, lineType=cv2.LINE_8, shift=4)
    return out.astype(bool)


def stroke_region(shape: tuple[int, int], points: list[tuple[float, float]], radius: float) -> np.ndarray:
    """A brush stroke through successive (col, row) points: consecutive points are joined by thick
    segments, so fast drags (sparse points) leave no gaps."""
    out = np.zeros(shape, np.uint8)
    r = max(1, int(round(radius)))
    pts = [(int(round(x)), int(round(y))) for x, y in points]
    for p in pts:
        cv2.circle(out, p, r, 1, -1)
    for a, b in zip(pts, pts[1:]):
        cv2.line(out, a, b, 1, thickness=2 * r + 1)
    return out.astype(bool)


def grabcut_region(image: np.ndarray, box: tuple[int, int, int, int] | None = None,
                   fg_points: list[tuple[int, int]] = (), bg_points: list[tuple[int, int]] = (),
                   iterations: int = 4, radius: int = 6) -> np.ndarray:
    """OpenCV GrabCut from a (x0, y0, x1, y1) box and/or foreground/background clicks (col, row)."""
    h, w = image.shape[:2]
    mask = np.full((h, w), cv2.GC_BGD if box else cv2.GC_PR_BGD, np.uint8)
    if box:
        x0, y0, x1, y1 = (int(v) for v in box)
        x0, x1 = sorted((max(0, x0), min(w, x1)))
        y0, y1 = sorted((max(0, y0), min(h, y1)))
        mask[y0:y1, x0:x1] = cv2.GC_PR_FGD
    for c, r in fg_points:
        cv2.circle(mask, (int(c), int(r)), radius, cv2.GC_FGD, -1)
    for c, r in bg_points:
        cv2.circle(mask, (int(c), int(r)), radius, cv2.GC_BGD, -1)
    if not ((mask == cv2.GC_FGD) | (mask == cv2.GC_PR_FGD)).any():
        return np.zeros((h, w), bool)
    bgd, fgd = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
    bgr = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
    cv2.grabCut(bgr, mask, None, bgd, fgd, iterations, cv2.GC_INIT_WITH_MASK)
    return (mask == cv2.GC_FGD) | (mask == cv2.GC_PR_FGD)


def superpixels(image: np.ndarray, n_segments: int = 600, compactness: float = 12.0) -> np.ndarray:
    """(H, W) int SLIC labels (scikit-image), computed once per frame."""
    from skimage.segmentation import slic

    return slic(image, n_segments=n_segments, compactness=compactness, start_label=0)


def snap_to_superpixels(region: np.ndarray, labels: np.ndarray, min_fraction: float = 0.5) -> np.ndarray:
    """Keep whole superpixels that the region covers by at least ``min_fraction``."""
    lab = labels.ravel()
    n = int(lab.max()) + 1
    inside = np.bincount(lab, weights=region.ravel().astype(np.float64), minlength=n)
    total = np.bincount(lab, minlength=n)
    keep = inside / np.maximum(total, 1) >= min_fraction
    return keep[labels]


def superpixel_at(labels: np.ndarray, col: float, row: float) -> np.ndarray:
    return labels == labels[int(round(row)), int(round(col))]


def stereo_fill(disparity: np.ndarray, seed: tuple[float, float], image: np.ndarray | None = None,
                max_step: float = 0.6, max_total: float = 8.0, color_tol: float | None = None,
                limit: np.ndarray | None = None) -> np.ndarray:
    """The region around a (col, row) seed that is one smooth surface in disparity and, with an
    image and ``color_tol``, close to the seed's colour.

    A pixel belongs when its disparity is within ``max_total`` px of the seed's (or unknown: 0/NaN,
    SGBM's holes), it is not across a jump of more than ``max_step`` px from a 4-neighbour (the pixel
    of such a pair farther from the seed's disparity becomes a wall: an object's silhouette against
    the table is a jump), its CIELAB distance to the seed's 5x5 mean colour is at most ``color_tol``,
    and ``limit`` allows it. Returns the seed's 4-connected component of those pixels."""
    h, w = disparity.shape
    c0, r0 = int(round(seed[0])), int(round(seed[1]))
    if not (0 <= r0 < h and 0 <= c0 < w):
        return np.zeros((h, w), bool)
    d = np.nan_to_num(disparity.astype(np.float32), nan=0.0)
    valid = d > 0
    d0 = None
    for rad in (2, 6, 12, max(16, w // 50)):  # the seed's disparity: the nearest valid pixels (SGBM has holes)
        patch = d[max(0, r0 - rad):r0 + rad + 1, max(0, c0 - rad):c0 + rad + 1]
        if (patch > 0).sum() >= 3:
            d0 = float(np.median(patch[patch > 0]))
            break
    if d0 is None:  # no disparity around the seed: the colour alone decides (the caller bounds the area)
        if image is None or color_tol is None:
            return np.zeros((h, w), bool)
        d0 = 0.0
        valid = np.zeros((h, w), bool)
    allowed = ~valid | (np.abs(d - d0) <= max_total)
    far = np.abs(d - d0)
    for axis in (0, 1):  # walls at disparity jumps between valid neighbours
        a = [slice(None)] * 2
        b = [slice(None)] * 2
        a[axis], b[axis] = slice(0, -1), slice(1, None)
        a, b = tuple(a), tuple(b)
        jump = valid[a] & valid[b] & (np.abs(d[a] - d[b]) > max_step)
        wall_a, wall_b = np.zeros_like(allowed), np.zeros_like(allowed)
        wall_a[a] = jump & (far[a] >= far[b])
        wall_b[b] = jump & (far[b] > far[a])
        allowed &= ~(wall_a | wall_b)
    if image is not None and color_tol is not None:
        lab = cv2.cvtColor(image, cv2.COLOR_RGB2LAB).astype(np.float32)
        lab[..., 0] *= 100 / 255  # OpenCV's 8-bit L is 0..255; a and b are offset by 128 only
        ref = lab[max(0, r0 - 2):r0 + 3, max(0, c0 - 2):c0 + 3].reshape(-1, 3).mean(0)
        allowed &= np.linalg.norm(lab - ref, axis=2) <= color_tol
    if limit is not None:
        allowed &= limit.astype(bool)
    if not allowed[r0, c0]:
        return np.zeros((h, w), bool)
    _, labels = cv2.connectedComponents(allowed.astype(np.uint8), connectivity=4)
    return labels == labels[r0, c0]
