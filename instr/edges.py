"""Mask probabilities snapped to the left image's edges: a guided filter (He, Sun, Tang, TPAMI 2013).

INSTR's masks come from a stride-4 map of the network input (48x64 for the lite preset), so
upsampled to 480x640 their boundaries are smooth ramps ~10-25 px wide that ignore the image. The
guided filter makes the output a local linear function of the (full-resolution) left image: where
the image has an edge inside the ramp, the 0.5 crossing moves onto it; in flat regions the
probabilities pass through. It is linear in the input, so filtering Q maps at once costs one
filtering of the guide plus a few box filters per map, all maps in one batch. ``radius`` is in
pixels of the map it is applied to; ``eps`` in squared guide units (the guide is gray in [0, 1]).
"""

from __future__ import annotations

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

# Chosen on 24 rendered training-split frames (never validation) with benchmarks/tune_edges.py, run
# at half the input size as the predictor runs it: boundary F 22.7 -> 36.0 and mIoU 53.0 -> 56.0 with
# the shipped lite weights; radius in pixels at 640-px width (``radius_for`` scales it to the size
# filtered), eps in squared gray levels of [0, 1].
DEFAULT_RADIUS = 16
DEFAULT_EPS = 1e-4
DEFAULT_SUBSAMPLE = 4


def gray_guide(rgb: np.ndarray, size: tuple[int, int] | None = None) -> Tensor:
    """(H, W, 3) uint8 RGB -> (h, w) float32 gray in [0, 1], resized to ``size`` (h, w) if given."""
    g = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2GRAY).astype(np.float32) / 255.0
    if size is not None and g.shape != tuple(size):
        g = cv2.resize(g, (size[1], size[0]), interpolation=cv2.INTER_AREA)
    return torch.from_numpy(g)


def radius_for(width: int, radius_640: int = DEFAULT_RADIUS) -> int:
    """The filter radius for an image ``width`` px wide (the default is tuned at 640)."""
    return max(1, round(radius_640 * width / 640))


def _box(x: Tensor, r: int) -> Tensor:
    """Mean over (2r+1)^2 windows, reflect-padded. x: (N, C, H, W)."""
    return F.avg_pool2d(F.pad(x, (r, r, r, r), mode="reflect"), 2 * r + 1, stride=1)


def guided_filter(p: Tensor, guide: Tensor, radius: int = DEFAULT_RADIUS, eps: float = DEFAULT_EPS,
                  subsample: int = DEFAULT_SUBSAMPLE) -> Tensor:
    """Filter each map of p (K, H, W) with the gray guide (H, W) in [0, 1] -> (K, H, W) in [0, 1].

    q = mean(a) * I + mean(b) with a = cov(I, p) / (var(I) + eps), b = mean(p) - a * mean(I), means
    over (2r+1)^2 windows. The fast guided filter (He and Sun 2015): a and b are computed on maps
    ``subsample`` x smaller and upsampled bilinearly, then applied to the full-resolution guide.
    """
    if p.ndim != 3 or tuple(guide.shape) != tuple(p.shape[1:]):
        raise ValueError(f"maps {tuple(p.shape)} and guide {tuple(guide.shape)} must be (K, H, W) and (H, W)")
    if len(p) == 0:
        return p.float()
    h, w = guide.shape
    full = guide.float()[None, None]
    small = (max(1, h // subsample), max(1, w // subsample))
    r = max(1, round(radius / subsample))
    gi = F.interpolate(full, size=small, mode="area")
    pi = F.interpolate(p.float()[None], size=small, mode="area")
    mean_i, mean_p = _box(gi, r), _box(pi, r)
    var_i = _box(gi * gi, r) - mean_i * mean_i
    a = (_box(gi * pi, r) - mean_i * mean_p) / (var_i + eps)
    b = mean_p - a * mean_i
    a = F.interpolate(_box(a, r), size=(h, w), mode="bilinear", align_corners=False)
    b = F.interpolate(_box(b, r), size=(h, w), mode="bilinear", align_corners=False)
    return (a * full + b)[0].clamp_(0.0, 1.0)


def snap_logits(logits: Tensor, guide: Tensor, eps: float = DEFAULT_EPS) -> Tensor:
    """Mask logits (K, h, w) at any size -> probabilities (K, H', W') snapped to the edges of the
    guide (H', W'), at the guide's size; the radius follows the guide's width (``radius_for``)."""
    up = F.interpolate(logits[None], size=tuple(guide.shape), mode="bilinear", align_corners=False)[0]
    return guided_filter(torch.sigmoid(up), guide, radius_for(guide.shape[1]), eps)
