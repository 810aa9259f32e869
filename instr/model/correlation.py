"""Sub-pixel horizontal correlation with intrinsics adaptation (paper Eq. 2 and 3).

corr[b, k, y, x] = sum_c L[b, c, y, x] * R[b, c, y, x - d_k],  d_k = linspace(0, d_max, c_c)[k],

with R sampled bilinearly and zero outside the image, exactly as the published
``grid_sample(align_corners=True, padding_mode='zeros')``. Because every d_k is the same for all
pixels, the bilinear sample is a fixed blend of two integer shifts, so we compute integer-shift
correlations once and blend them: no c_c-fold copy of the features and no sampling grid. The grid
implementation is kept (``method="grid"``) as the reference the fast path is tested against.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

# Training camera of the published model: focal at 640 px width and baseline (metres).
TRAIN_FOCAL = 541.14
TRAIN_BASELINE = 0.065


def max_disparity_for(d_max_train: float, focal: float, baseline: float) -> float:
    """Eq. 2/3: scale the searched disparity range with f*b so each channel keeps its training depth."""
    if not (math.isfinite(focal) and math.isfinite(baseline)) or focal <= 0 or baseline <= 0:
        raise ValueError(f"focal and baseline must be positive, got f={focal}, b={baseline}")
    return d_max_train * (focal * baseline) / (TRAIN_FOCAL * TRAIN_BASELINE)


def integer_shift_correlation(left: Tensor, right: Tensor, max_shift: int) -> Tensor:
    """S[b, m, y, x] = sum_c L[b,c,y,x] * R[b,c,y,x-m] for m = 0..max_shift; zero where x-m < 0.

    left, right: (B, C, H, W) -> (B, max_shift + 1, H, W)
    """
    b, _, h, w = left.shape
    out = left.new_zeros(b, max_shift + 1, h, w)
    for m in range(min(max_shift, w - 1) + 1):
        if m == 0:
            out[:, 0] = (left * right).sum(1)
        else:
            out[:, m, :, m:] = (left[..., m:] * right[..., : w - m]).sum(1)
    return out


def subpixel_correlation(left: Tensor, right: Tensor, d_max: float | Tensor, channels: int) -> Tensor:
    """Sub-pixel correlation by blending integer shifts.

    left, right: (B, C, H, W); d_max: a float or a (B,) tensor (one camera per sample, for training
    on mixed intrinsics) -> (B, channels, H, W).
    """
    b, _, h, w = left.shape
    d = torch.as_tensor(d_max, dtype=torch.float64).reshape(-1, 1).expand(b, 1)
    disps = d * torch.linspace(0.0, 1.0, channels, dtype=torch.float64)[None]  # (B, c_c)
    # linspace(0, d_max, c) computed as d_max * linspace(0, 1, c) differs by float64 rounding only.
    base = torch.floor(disps)
    frac = (disps - base).to(device=left.device, dtype=left.dtype)
    base = base.long().to(left.device)
    shifts = integer_shift_correlation(left, right, int(base.max().item()) + 1)
    idx = base[:, :, None, None].expand(b, channels, h, w)
    lo = shifts.gather(1, idx)
    hi = shifts.gather(1, idx + 1)
    frac = frac[:, :, None, None]
    # Sampling at x - n - f blends R[x-n] with weight (1-f) and R[x-n-1] with weight f.
    return lo * (1 - frac) + hi * frac


def grid_correlation(left: Tensor, right: Tensor, d_max: float, channels: int) -> Tensor:
    """The published arithmetic: a normalised sampling grid and ``grid_sample`` of the right view.

    Bit-for-bit what the reference computes (grid built in float32 the same way), which matters
    for parity: the random-weight paper network amplifies rounding differences ~30x per axial block.
    The right view is expanded, not copied, and the left view is broadcast instead of repeated.
    """
    b, c, h, w = left.shape
    disps = torch.linspace(0, d_max, channels, device=left.device, dtype=left.dtype)
    ys, xs = torch.meshgrid(
        torch.arange(h, device=left.device, dtype=left.dtype),
        torch.arange(w, device=left.device, dtype=left.dtype),
        indexing="ij",
    )
    half_w, half_h = (w - 1) / 2, (h - 1) / 2
    gx = xs[None] / half_w - 1 - disps[:, None, None] / half_w
    gy = (ys / half_h - 1)[None].expand_as(gx)
    grid = torch.stack([gx, gy], dim=-1)  # (c_c, H, W, 2)
    out = left.new_empty(b, channels, h, w)
    # A few displacements at a time: the same per-element arithmetic without a (c_c, C, H, W) product
    # in memory (157 MB for the paper's first level).
    step = max(1, 2**22 // max(1, c * h * w))
    for i in range(b):
        for k in range(0, channels, step):
            g = grid[k : k + step]
            sampled = F.grid_sample(right[i : i + 1].expand(len(g), -1, -1, -1), g, mode="bilinear",
                                    padding_mode="zeros", align_corners=True)
            out[i, k : k + step] = (left[i : i + 1] * sampled).sum(1)
    return out


class SubpixelCorrelation(nn.Module):
    """One correlation level: shared 1x1 reduction (``down``) then correlation of left with right.

    Args:
        in_channels: feature channels of the backbone level.
        reduced: channels after ``down`` (planes / 8 in the paper).
        channels: c_c, number of displacement channels (kept fixed under adaptation).
        d_max_train: disparity range at the training camera, in pixels of this level.
        normalize: correlate unit-length feature vectors (a cosine in [-1, 1]): a stable scale for
            a soft-argmin read-out (lite presets); the paper correlates raw features.
        match_kernel: 1 (paper) for the 1x1 reduction; 3 for two 3x3 convs, so a frozen backbone
            level's features can still be turned into matching features (lite presets).
    Forward: left, right (B, in_channels, H, W) -> (B, channels, H, W).
    """

    def __init__(self, in_channels: int, reduced: int, channels: int, d_max_train: float, method: str = "shift",
                 normalize: bool = False, match_kernel: int = 1):
        super().__init__()
        if match_kernel == 1:
            self.down: nn.Module = nn.Conv2d(in_channels, reduced, kernel_size=1, bias=False)
        else:
            pad = match_kernel // 2
            self.down = nn.Sequential(nn.Conv2d(in_channels, 2 * reduced, match_kernel, padding=pad), nn.ReLU(),
                                      nn.Conv2d(2 * reduced, reduced, match_kernel, padding=pad))
        self.normalize = normalize
        self.channels = channels
        self.d_max_train = float(d_max_train)
        self.d_max = float(d_max_train)
        self.method = method

    def adapt(self, focal: float, baseline: float) -> None:
        """Re-derive d_max for a camera (focal at the 640-px-equivalent width, baseline in m)."""
        self.d_max = max_disparity_for(self.d_max_train, focal, baseline)

    def forward_with(self, left: Tensor, right: Tensor, d_max: float | Tensor) -> Tensor:
        """Correlate with an explicit range, e.g. a (B,) tensor of per-sample d_max during training."""
        fl, fr = self.down(left), self.down(right)
        if self.normalize:
            fl, fr = F.normalize(fl, dim=1), F.normalize(fr, dim=1)
        if self.method == "grid":
            return grid_correlation(fl, fr, float(d_max), self.channels)
        return subpixel_correlation(fl, fr, d_max, self.channels)

    def forward(self, left: Tensor, right: Tensor) -> Tensor:
        return self.forward_with(left, right, self.d_max)

    def extra_repr(self) -> str:
        return f"channels={self.channels}, d_max={self.d_max:.4f}, method={self.method}, normalize={self.normalize}"
