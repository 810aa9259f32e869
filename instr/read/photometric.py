"""Photometric refinement of a disparity map around the network's own estimate.

The network reads disparity off stride-4 and stride-8 correlation levels of a 240x320 input and
refines it with two learned upsampling stages; at 480x640 that leaves errors of a few pixels on
surfaces that a local match pins to a fraction of one (``docs/how-it-works.md``). Here each left pixel searches
``radius`` whole pixels either side of its estimate for the right-view match that maximises the
zero-mean normalised cross-correlation (ZNCC) of a ``window`` x ``window`` patch, then fits a
parabola through the best score and its neighbours for a sub-pixel offset. It is a local search
around a prior (the network's disparity), not a stereo matcher: it never looks further than
``radius`` from the prior, and a pixel keeps the prior where the search is not trustworthy:
- the best score lies on the edge of the range (the match, if any, lies further away);
- the best ZNCC is below ``min_zncc`` (no patch looks alike);
- the left patch's intensity standard deviation is below ``min_texture`` grey levels (a blank
  surface matches everywhere);
- the match falls outside the right view;
- its move differs by more than ``max_speckle`` px from the median move of its 5x5 neighbourhood
  (pixels that kept the prior count as 0): an isolated chance match, which a point cloud would
  show as a speck floating off its surface.

Pure numpy / OpenCV functions at the image's resolution: OpenCV's box filters and remap ran 2-4x
faster here than torch's pooling and grid_sample. ``Predictor.disparity`` calls it when the
weights' config (or the user) asks for it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import cv2
import numpy as np
import torch


@dataclass(frozen=True)
class RefineSettings:
    """radius: whole pixels searched either side of the prior; window: patch side (odd);
    min_zncc, min_texture: acceptance thresholds (see the module docstring); planes: how many
    background planes complete the pixels no mask claims (``instr/read/background_planes.py``);
    object_planes: whether object pixels whose match lies outside the right view take their
    instance's plane (``instr/read/object_planes.py``; weights saved before it take it on);
    object_plane_radius: how far the other unaccepted object pixels search around it (the same);
    final_masks: whether the final masks (edge-snapped, refined) complete the disparity again:
    their pixels keep their own match where the background planes set them, and the objects'
    planes run on them (``PairDisparity.disparity``; weights saved before it take it on).

    The defaults were chosen for the shipped lite weights on 72 rendered training-split frames
    (``benchmarks/tune.py refine``, never validation): object EPE without refinement 2.11 (rc_visard)
    / 5.16 px (ZED); radius 6 -> 8 -> 10 at window 13: 1.45 / 4.32, 1.39 / 4.16, 1.37 / 4.10 at
    85, 110 and 140 ms a 640x480 frame; window 9 -> 13 at radius 8: 1.43 / 4.20 -> 1.39 / 4.16;
    min_zncc 0.7 instead of 0.5: 1.44 / 4.28.
    """

    radius: int = 8
    window: int = 13
    min_zncc: float = 0.5
    min_texture: float = 2.0
    max_speckle: float = 1.0  # 0: no speckle check
    planes: int = 3  # background planes completed (``instr/read/background_planes.py``); 0: none
    object_planes: bool = True  # hidden object pixels from their instance's plane (``instr/read/object_planes.py``)
    object_plane_radius: int = 4  # px an object's unaccepted pixels search around its plane; 0: none
    final_masks: bool = True  # complete again from the final masks (``instr/read/pair_disparity.py``)

    @classmethod
    def from_config(cls, value: dict | bool | None) -> RefineSettings | None:
        """A config's ``photometric_refine`` entry (a dict of these fields, True for the defaults,
        False / None / absent for no refinement) -> settings or None."""
        if not value:
            return None
        return cls() if value is True else cls(**value)

    def to_config(self) -> dict:
        return {"radius": self.radius, "window": self.window, "min_zncc": self.min_zncc,
                "min_texture": self.min_texture, "max_speckle": self.max_speckle, "planes": self.planes,
                "object_planes": self.object_planes, "object_plane_radius": self.object_plane_radius,
                "final_masks": self.final_masks}


def to_gray(rgb: np.ndarray) -> np.ndarray:
    """HxWx3 uint8 RGB -> (H, W) float32 grey levels 0-255 (OpenCV's BT.601 weights)."""
    return cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2GRAY).astype(np.float32)


def _box(x: np.ndarray, window: int, out: np.ndarray | None = None) -> np.ndarray:
    """Mean over the window x window box around each pixel (reflected at the borders), into
    ``out`` (float32, x's shape) where given."""
    return cv2.boxFilter(x, cv2.CV_32F, (window, window), dst=out, borderType=cv2.BORDER_REFLECT_101)


def zncc_costs(left: np.ndarray, right: np.ndarray, disparity: np.ndarray, shifts: np.ndarray,
               window: int, x0: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """ZNCC of each left patch with the right patch at x - (disparity + shift), for every shift.

    left (H, W) float32 grey, or a crop of the left view whose first column is the view's column
    ``x0``; right (H, W') float32 grey, the right view's same rows (full width); disparity (H, W)
    px; shifts (S,) px -> (S, H, W) scores in [-1, 1] (-2 where the match lies outside the right
    view), and (H, W) the left patches' standard deviation in grey levels.
    """
    h, w = left.shape
    src = np.arange(x0, x0 + w, dtype=np.float32)[None] - disparity.astype(np.float32)  # right-view x of each match
    ys = np.repeat(np.arange(h, dtype=np.float32)[:, None], w, 1)
    mean_l = _box(left, window)
    std_l = np.sqrt(np.maximum(_box(left * left, window) - mean_l * mean_l, 0))
    scores = np.empty((len(shifts), h, w), np.float32)
    # One set of (H, W) buffers for every shift and OpenCV's element-wise ops (they ran 2x numpy's
    # here): the same arithmetic in the same order as fresh numpy arrays, bit for bit, at 60% of the time.
    xs, warped, product, mean_w, moment, cov = (np.empty((h, w), np.float32) for _ in range(6))
    outside = np.empty((h, w), bool)
    last = np.float32(right.shape[1] - 1)
    for k, shift in enumerate(shifts):
        cv2.subtract(src, float(shift), dst=xs)
        cv2.remap(right, xs, ys, cv2.INTER_LINEAR, dst=warped, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        _box(warped, window, mean_w)
        cv2.multiply(warped, warped, dst=product)
        _box(product, window, moment)
        cv2.multiply(mean_w, mean_w, dst=product)
        cv2.subtract(moment, product, dst=moment)
        cv2.max(moment, 0.0, dst=moment)  # the warped patch's variance
        cv2.multiply(warped, left, dst=product)
        _box(product, window, cov)
        cv2.multiply(mean_w, mean_l, dst=product)
        cv2.subtract(cov, product, dst=cov)
        cv2.sqrt(moment, dst=moment)
        cv2.multiply(std_l, moment, dst=moment)
        cv2.add(moment, 1e-3, dst=moment)
        cv2.divide(cov, moment, dst=scores[k])
        np.less(xs, 0, out=outside)
        scores[k][outside] = -2.0
        np.greater(xs, last, out=outside)
        scores[k][outside] = -2.0
    return scores, std_l


class Search(NamedTuple):
    """One search's result at each pixel: refined (H, W) float32 px (the prior where not
    accepted); accepted (H, W) bool; score (H, W) float32 the best whole-shift ZNCC found, accepted
    or not; texture (H, W) float32 the left patch's grey-level standard deviation."""

    refined: np.ndarray
    accepted: np.ndarray
    score: np.ndarray
    texture: np.ndarray


def refine_disparity(left: np.ndarray, right: np.ndarray, disparity: np.ndarray,
                     settings: RefineSettings = RefineSettings()) -> tuple[np.ndarray, np.ndarray]:
    """The disparity moved to the best-matching right patch within ``settings.radius`` px.

    left, right (H, W) float32 grey levels (``to_gray``); disparity (H, W) px of this resolution ->
    (refined (H, W) float32 px, accepted (H, W) bool: where the search moved the prior).
    """
    found = search_disparity(left, right, disparity, settings.radius, settings)
    return found.refined, found.accepted


def search_disparity(left: np.ndarray, right: np.ndarray, disparity: np.ndarray, radius: int,
                     settings: RefineSettings = RefineSettings(), x0: int = 0) -> Search:
    """``refine_disparity``'s search ``radius`` whole px either side of the prior ``disparity``
    with its acceptance rules (``settings``' window and thresholds), with the scores it found.
    left may be a crop from column ``x0`` with the right view's full rows (``zncc_costs``)."""
    shifts = np.arange(-radius, radius + 1, dtype=np.float32)
    prior = np.nan_to_num(disparity.astype(np.float32))
    scores_np, std_l = zncc_costs(left, right, prior, shifts, settings.window, x0)
    scores = torch.from_numpy(scores_np)  # torch: its reductions over the shift axis run ~10x faster here
    best_score, best = scores.max(0)
    i = best.clamp(1, len(shifts) - 2)[None]
    s0, s1, s2 = (scores.gather(0, i + k)[0] for k in (-1, 0, 1))
    curvature = s0 - 2 * s1 + s2  # < 0 at a proper maximum
    peaked = curvature < -1e-6
    offset = torch.where(peaked, 0.5 * (s0 - s2) / torch.where(peaked, curvature, -1.0), 0.0).clamp(-0.5, 0.5)
    accepted = ((best > 0) & (best < len(shifts) - 1) & (best_score >= settings.min_zncc)).numpy()
    accepted &= (std_l >= settings.min_texture) & np.isfinite(disparity)
    move = shifts[best.numpy()] + offset.numpy()
    if settings.max_speckle > 0:
        around = cv2.medianBlur(np.where(accepted, move, 0).astype(np.float32), 5)
        accepted &= np.abs(move - around) <= settings.max_speckle
    refined = np.where(accepted, prior + move, disparity).astype(np.float32)
    return Search(refined, accepted, best_score.numpy(), std_l)
