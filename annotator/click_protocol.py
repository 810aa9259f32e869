"""The standard interactive-segmentation click protocol (NoC, as RITM and SimpleClick report it),
GUI-free: the benchmarks, the click refiner's training and the tests place clicks the same way.

Per gt object: reset; the first click at the object's interior point farthest from its boundary;
each next click at the point farthest from the boundary of the larger of the largest missed region
(a positive click) and the largest extra region (a negative one); stop at IoU >= 0.9 or after
``MAX_CLICKS``.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import cv2
import numpy as np

MAX_CLICKS = 20
TARGET = 0.9


def farthest_inside(region: np.ndarray) -> tuple[int, int]:
    """(row, col) of the region's pixel farthest from its boundary (the image border counts as one)."""
    padded = np.pad(region.astype(np.uint8), 1)
    dist = cv2.distanceTransform(padded, cv2.DIST_L2, 5)[1:-1, 1:-1]
    r, c = np.unravel_index(int(np.argmax(dist)), dist.shape)
    return int(r), int(c)


def largest_piece(mask: np.ndarray) -> np.ndarray:
    """The largest 8-connected piece of a bool mask (all False when it has none)."""
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    if n <= 1:
        return np.zeros_like(mask, dtype=bool)
    return labels == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))


def next_click(pred: np.ndarray, gt: np.ndarray) -> tuple[int, int, bool]:
    """The protocol's next click (row, col, positive) for a prediction of the gt object."""
    missed, extra = largest_piece(gt & ~pred), largest_piece(pred & ~gt)
    positive = missed.sum() >= extra.sum()
    r, c = farthest_inside(missed if positive else extra)
    return r, c, positive


def iou(a: np.ndarray, b: np.ndarray) -> float:
    union = (a | b).sum()
    return float((a & b).sum() / union) if union else 1.0


def run_object(reset: Callable[[], None], click: Callable[[int, int, bool], np.ndarray], gt: np.ndarray,
               max_clicks: int = MAX_CLICKS, target: float = TARGET) -> tuple[list[float], list[float]]:
    """One gt object by the protocol: the IoU after each click and each click's time (ms)."""
    reset()
    r, c = farthest_inside(gt)
    positive = True
    ious, times = [], []
    for _ in range(max_clicks):
        t0 = time.perf_counter()
        pred = click(r, c, positive)
        times.append(1000 * (time.perf_counter() - t0))
        ious.append(iou(pred, gt))
        if ious[-1] >= target:
            break
        r, c, positive = next_click(pred, gt)
    return ious, times


def noc(ious: list[float], target: float, max_clicks: int = MAX_CLICKS) -> int:
    """Clicks to reach the target IoU (``max_clicks`` where never reached)."""
    return next((k + 1 for k, v in enumerate(ious) if v >= target), max_clicks)
