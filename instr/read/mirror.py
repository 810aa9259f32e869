"""The mirrored pass: the same pair seen in a mirror, its masks read back into the left view.

Flipping both views left-right and swapping them gives a rectified pair again: the flipped right
camera sits to the left of the flipped left camera, at the same baseline and focal length. It shows
the mirrored scene, which is as likely as the scene itself for table-tops (nothing in our data has
a handedness), so the network sees a new view of the same objects at the cost of one more pass.
The pass also estimates the right view's disparity; sampled where each left pixel matches (x - d(x)
with the main pass's disparity), it is a second estimate of the same surface point, and the
predictor's disparity is the mean of the two. Its masks are in the (flipped) right view: flipped
back, they are brought to the left view by sampling the right view at x - d(x) with that mean
(``disparity.warp_right``), then averaged into the default read like another input size
(``layer_ensemble.matched_mean``).

Why: on 72 rendered training-split frames (never validation), one mirrored pass at the main input
added to lite's three-input read scored +1.6 (rc_visard) and +1.3 (ZED) mIoU, F1 +1.0 / +0.9. A
second mirrored pass at 288x384 lost 1.1 mIoU on ZED against one (0.6 with the masks warped by
the two views' mean disparity; the warp carries the disparity's errors at object edges into the
masks), and weighting the mirrored masks by a left-right disparity check gained nothing over
using them everywhere. The mean of the two views'
disparities lowered the object EPE from 3.59 to 3.24 px (rc_visard) and 7.07 to 6.38 px (ZED) and
the table's plane RMS from 67 to 60 mm and 72 to 63 mm on the same frames; averaging only where
the two agree within 1 or 3 px changed almost nothing, so the gain is on the pixels where one view
is wrong.

How far the two estimates disagree (``disagreement``) is a per-pixel confidence, like a classical
left-right check. On the same frames, pixels whose estimates disagree by more than 8 px have an
EPE of 9.2 (rc_visard) / 11.6 px (ZED) and 78-79% of them are off by more than 3 px, against 1.8-3.3
px and 15-33% where they agree within 0.5-2 px; the app can hide the points that disagree.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from instr.model.disparity import warp_right


def mirrored_pair(left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(H, W, C) left and right views -> the mirrored pair (left', right'): the right view flipped
    left-right as the new left one, the left view flipped as the new right one."""
    return np.ascontiguousarray(right[:, ::-1]), np.ascontiguousarray(left[:, ::-1])


def mirrored_inputs(left: Tensor, right: Tensor) -> tuple[Tensor, Tensor]:
    """(B, 3, h, w) preprocessed views -> the mirrored pair's, as ``mirrored_pair`` then
    ``preprocess`` would make them: PIL's antialiased resize is mirror-symmetric, so flipping its
    output gives the same bits (tests/test_mirror.py) without resizing both views again."""
    return right.flip(-1), left.flip(-1)


def to_left_view(mirrored: Tensor, disparity_px: Tensor) -> Tensor:
    """Maps read on the mirrored pair, brought to the original left view.

    mirrored: (C, h, w) maps of the mirrored pair's left view (the flipped right view), for
    example mask logits; disparity_px: (h, w) the left view's disparity in pixels of this width.
    Returns (C, h, w): out(x) = right-view map at x - d(x); left-view pixels whose match falls
    outside the right view take its nearest edge pixel's value.
    """
    right_view = mirrored.flip(-1)
    return warp_right(right_view[None], disparity_px[None, None].to(right_view.dtype), padding="border")[0]


def _has_match(disparity_px: Tensor) -> Tensor:
    """(h, w) bool: the left pixel's match x - d(x) lies inside the right view (disparity in pixels)."""
    return torch.arange(disparity_px.shape[-1], dtype=disparity_px.dtype, device=disparity_px.device) \
        - disparity_px >= 0


def second_estimate(mirrored_disparity: Tensor, disparity: Tensor, px_per_unit: float) -> Tensor:
    """The mirrored pass's disparity as a second estimate for each left pixel.

    mirrored_disparity, disparity: (1, 1, h, w) the mirrored pass's and the main pass's, in the
    same units; px_per_unit: pixels of this width per unit. Returns (1, 1, h, w): the right view's
    disparity where each left pixel matches (x - d(x)), or the main estimate where that match lies
    left of the right view (no second estimate exists there).
    """
    px = disparity[0, 0] * px_per_unit
    right_view = to_left_view(mirrored_disparity[0], px)
    return torch.where(_has_match(px), right_view, disparity[0])[None]


def disagreement(disparity_px: Tensor, second_px: Tensor) -> Tensor:
    """|main - second estimate| per left pixel, NaN where the match x - d(x) lies left of the right
    view (no second estimate there: ``second_estimate`` fell back to the main one).

    disparity_px, second_px: (h, w) the main pass's disparity and ``second_estimate``'s, in pixels
    of this width. Returns (h, w), in those pixels.
    """
    return torch.where(_has_match(disparity_px), (disparity_px - second_px).abs(),
                       torch.full_like(disparity_px, float("nan")))


def _resized(d: Tensor, size: tuple[int, int]) -> Tensor:
    return d if d.shape[-2:] == size else F.interpolate(d, size=size, mode="bilinear", align_corners=False)


def read_back(read: Tensor, mirrored_disparity: Tensor, disparity: Tensor, px_per_unit: float
              ) -> tuple[Tensor, Tensor]:
    """The mirrored pass's masks and disparity brought to the left view.

    read: (Q, h, w) its mask read; mirrored_disparity, disparity: (1, 1, h', w') its and the main
    pass's disparity, in the same units; px_per_unit: pixels per unit at a map one pixel wide (the
    camera's px per unit / its width). Returns the read warped with the two views' mean disparity
    (``to_left_view``) and the ``second_estimate``."""
    second = second_estimate(mirrored_disparity, disparity, px_per_unit * disparity.shape[-1])
    fused = _resized(0.5 * (disparity + second), tuple(read.shape[-2:]))
    return to_left_view(read, fused[0, 0] * px_per_unit * read.shape[-1]), second


def disagreement_at(disparity: Tensor, second: Tensor, size: tuple[int, int], px_per_unit: float) -> Tensor:
    """``disagreement`` of (1, 1, h, w) main and second estimates brought to ``size`` (bilinear),
    px_per_unit converting their units to pixels there. Returns (H, W)."""
    main, other = (_resized(d, size)[0, 0] * px_per_unit for d in (disparity, second))
    return disagreement(main, other)
