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


def superpixel_at(labels: np.ndarray, col: int, row: int) -> np.ndarray:
    return labels == labels[int(row), int(col)]


def stereo_fill(disparity: np.ndarray, seed: tuple[int, int], max_step: float = 0.6,
                max_total: float = 8.0, limit: np.ndarray | None = None) -> np.ndarray:
    """Grow a region from a (col, row) seed across neighbours whose disparity changes by at most
    ``max_step`` px per pixel and stays within ``max_total`` px of the seed (an object surface is
    smooth in disparity; its silhouette against the table is a jump). OpenCV flood fill, then the
    seed's connected component of the pixels within range."""
    h, w = disparity.shape
    c0, r0 = int(seed[0]), int(seed[1])
    if not (0 <= r0 < h and 0 <= c0 < w) or not np.isfinite(disparity[r0, c0]):
        return np.zeros((h, w), bool)
    d = np.nan_to_num(disparity.astype(np.float32), nan=-1e6)
    allowed = np.abs(d - d[r0, c0]) <= max_total
    if limit is not None:
        allowed &= limit.astype(bool)
    d = np.where(allowed, d, np.float32(-1e6))  # out-of-range pixels become walls
    mask = np.zeros((h + 2, w + 2), np.uint8)
    cv2.floodFill(d, mask, (c0, r0), 0, loDiff=max_step, upDiff=max_step,
                  flags=4 | cv2.FLOODFILL_MASK_ONLY | (1 << 8))
    return mask[1:-1, 1:-1].astype(bool) & allowed
