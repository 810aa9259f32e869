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

# Chosen on 24 rendered training-split frames (never validation) with benchmarks/tune.py edges, run
# at half the input size as the predictor runs it; radius in pixels at 640-px width (``radius_for``
# scales it to the size filtered, the subsampled grid rounds it: 4-8 all give a 1-cell window there,
# 12-16 a 2-cell one), eps in squared gray levels of [0, 1]. Re-chosen for the phase-3 step-5000
# weights: no snapping 72.8 mIoU / 50.5 boundary F, radius 16 / eps 1e-4 (the previous choice)
# 72.9 / 51.4, radius 8 / eps 1e-3 74.8 / 57.3 (radius 24: 68.3 / 45.0; eps 1e-2: 74.7 / 56.5).
DEFAULT_RADIUS = 8
DEFAULT_EPS = 1e-3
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


def _hwk(x: np.ndarray) -> np.ndarray:
    """OpenCV drops a single channel: keep (h, w, K)."""
    return x if x.ndim == 3 else x[..., None]


def _resize(x: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """(h, w, K) float32 -> (H, W, K): area averaging when shrinking, bilinear (half-pixel centres,
    as torch's align_corners=False) when growing."""
    if x.shape[:2] == tuple(size):
        return x
    shrink = size[0] <= x.shape[0] and size[1] <= x.shape[1]
    mode = cv2.INTER_AREA if shrink else cv2.INTER_LINEAR
    if shrink and x.shape[2] > 4:  # OpenCV's area resize takes at most 4 channels at a time
        return np.concatenate([_resize(np.ascontiguousarray(x[..., c : c + 4]), size)
                               for c in range(0, x.shape[2], 4)], axis=2)
    return _hwk(cv2.resize(x, (size[1], size[0]), interpolation=mode))


def _box(x: np.ndarray, r: int) -> np.ndarray:
    """Mean over (2r+1)^2 windows, reflected at the border (without repeating the edge). x: (h, w, K)."""
    return _hwk(cv2.blur(x, (2 * r + 1, 2 * r + 1), borderType=cv2.BORDER_REFLECT_101))


def _filter(p_small: np.ndarray, guide: Tensor, radius: int, eps: float, subsample: int) -> Tensor:
    """The guided filter from the maps' local means: p_small (h/s, w/s, K) float32 is p averaged
    over subsample x subsample blocks (all the filter needs of p) -> (K, H, W) float32 in [0, 1]."""
    h, w = guide.shape
    small = p_small.shape[:2]
    r = max(1, round(radius / subsample))
    full = np.ascontiguousarray(guide.float().numpy())
    gi = _resize(full[..., None], small)
    mean_i, mean_p = _box(gi, r), _box(p_small, r)
    var_i = _box(gi * gi, r) - mean_i * mean_i
    a = (_box(gi * p_small, r) - mean_i * mean_p) / (var_i + eps)
    b = mean_p - a * mean_i
    a, b = (torch.from_numpy(_resize(_box(x, r), (h, w))) for x in (a, b))
    q = torch.addcmul(b, a, torch.from_numpy(full)[..., None])  # b + a * I in one pass
    return q.clamp_(0.0, 1.0).permute(2, 0, 1)  # (K, H, W) view of (H, W, K) memory


def _small_size(shape: tuple[int, int], subsample: int) -> tuple[int, int]:
    return max(1, shape[0] // subsample), max(1, shape[1] // subsample)


def guided_filter(p: Tensor, guide: Tensor, radius: int = DEFAULT_RADIUS, eps: float = DEFAULT_EPS,
                  subsample: int = DEFAULT_SUBSAMPLE) -> Tensor:
    """Filter each map of p (K, H, W) with the gray guide (H, W) in [0, 1] -> (K, H, W) in [0, 1].

    q = mean(a) * I + mean(b) with a = cov(I, p) / (var(I) + eps), b = mean(p) - a * mean(I), means
    over (2r+1)^2 windows. The fast guided filter (He and Sun 2015): a and b are computed on maps
    ``subsample`` x smaller and upsampled bilinearly, then applied to the full-resolution guide.
    Box filters and resizing run in OpenCV (constant time per pixel whatever the radius).
    """
    if p.ndim != 3 or tuple(guide.shape) != tuple(p.shape[1:]):
        raise ValueError(f"maps {tuple(p.shape)} and guide {tuple(guide.shape)} must be (K, H, W) and (H, W)")
    if len(p) == 0:
        return p.float()
    hwk = np.ascontiguousarray(p.float().permute(1, 2, 0).numpy())
    return _filter(_resize(hwk, _small_size(tuple(guide.shape), subsample)), guide, radius, eps, subsample)


def snap_logits(logits: Tensor, guide: Tensor, eps: float = DEFAULT_EPS) -> Tensor:
    """Mask logits (K, h, w) at any size -> probabilities (K, H', W') snapped to the edges of the
    guide (H', W'), at the guide's size; the radius follows the guide's width (``radius_for``).

    The filter sees the probabilities only through their block means at 1/subsample of the guide,
    so those are area means straight from the logits' own resolution, and the (K, H', W')
    probabilities of the upsampled logits are never built."""
    if len(logits) == 0:
        return torch.zeros((0, *guide.shape))
    size = _small_size(tuple(guide.shape), DEFAULT_SUBSAMPLE)
    probs = torch.sigmoid(logits.float())[None]
    if probs.shape[-2] >= size[0] and probs.shape[-1] >= size[1]:
        probs = F.interpolate(probs, size=size, mode="area")
    else:  # maps coarser than the filter's grid: sampled up to it
        probs = F.interpolate(probs, size=size, mode="bilinear", align_corners=False)
    small = probs[0].permute(1, 2, 0).contiguous().numpy()
    return _filter(small, guide, radius_for(guide.shape[1]), eps, DEFAULT_SUBSAMPLE)
