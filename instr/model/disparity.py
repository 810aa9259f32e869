"""Disparity from the correlation volume, refined to the input resolution with the left image.

The published head regresses disparity from the encoder memory alone, and on our data it learns
little more than a constant (``../shared/notes/model-quality.md``). The lite presets read a first
estimate straight off the correlation levels instead (a soft-argmin, GC-Net: Kendall et al. 2017),
so the features in front of the correlation get a matching signal, and the FPN head only adds a
residual. Two StereoNet-style refinement stages (Khamis et al. 2018) take the stride-4 estimate to
/2 and then to the input resolution, guided by the left image, so disparity edges follow image edges.

Units everywhere: disparity of the training camera at 640-px-equivalent width (what the network
regresses; ``Predictor.disparity`` rescales to the user's camera).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn


class CostVolumeReadout(nn.Module):
    """Expected displacement under a softmax over a correlation's displacement channels.

    Channel k of a level searched ``d_max_train`` level pixels with ``channels`` channels sits at
    k * d_max_train / (channels - 1) level pixels at the training camera, whatever the camera (the
    searched range follows f*b), i.e. that times ``stride * 640 / input_width`` in target units.

    Args:
        channels, d_max_train: the correlation level's c_c and training range (level pixels).
        stride: the level's stride relative to the network input.
        temperature: initial softmax scale (cosine correlations lie in [-1, 1]); learned.
    forward(corr (B, channels, h, w), input_width) -> (B, 1, h, w).
    """

    def __init__(self, channels: int, d_max_train: float, stride: int, temperature: float = 20.0):
        super().__init__()
        self.channels, self.d_max_train, self.stride = channels, float(d_max_train), stride
        self.log_temperature = nn.Parameter(torch.tensor(math.log(temperature)))

    def forward(self, corr: Tensor, input_width: int) -> Tensor:
        step = self.d_max_train / (self.channels - 1) * self.stride * 640.0 / input_width
        disps = torch.arange(self.channels, device=corr.device, dtype=corr.dtype) * step
        p = torch.softmax(corr * self.log_temperature.exp(), dim=1)
        return (p * disps[None, :, None, None]).sum(1, keepdim=True)


def warp_right(right: Tensor, disp_px: Tensor, padding: str = "zeros") -> Tensor:
    """The right view seen from the left: out(x) = right(x - d(x)), bilinear; outside the right
    view zero, or with ``padding="border"`` its nearest edge pixel.

    right (B, C, H, W); disp_px (B, 1, H, W) disparity in pixels of this resolution -> (B, C, H, W).
    """
    b, _, h, w = right.shape
    xs = torch.arange(w, device=right.device, dtype=right.dtype).view(1, 1, w)
    ys = torch.arange(h, device=right.device, dtype=right.dtype).view(1, h, 1)
    gx = (xs - disp_px[:, 0] + 0.5) * (2.0 / w) - 1.0  # pixel centres, align_corners=False
    gy = ((ys + 0.5) * (2.0 / h) - 1.0).expand(b, h, w)
    grid = torch.stack([gx, gy], -1)
    return F.grid_sample(right, grid, mode="bilinear", padding_mode=padding, align_corners=False)


class DisparityRefinement(nn.Module):
    """One StereoNet refinement stage: bilinear x2 (or to the image's size), then a residual from
    dilated residual convs over [disparity / 64, image] and, with ``warp``, the photometric error
    [image - right view warped by the upsampled disparity] (iResNet, Liang et al. 2018): the stage
    then sees where the current estimate fails to match at its resolution, which the image alone
    cannot tell it. The output conv starts at zero, so a new stage first passes the upsampled
    disparity through unchanged; fine-tuned from a stage without the error, its input weights
    start at zero too (``checkpoint.transfer_weights`` grows a conv's inputs).

    forward(disp (B, 1, h, w), image (B, 3, H, W), right (B, 3, H, W) | None, px_per_unit (B,) |
    float) -> (B, 1, H, W). px_per_unit turns disparity units into pixels of this resolution.
    """

    def __init__(self, width: int, dilations: tuple[int, ...] = (1, 2, 4, 1), residual_scale: float = 8.0,
                 warp: bool = False):
        super().__init__()
        self.warp = warp
        self.inp = nn.Conv2d(7 if warp else 4, width, 3, padding=1)
        self.blocks = nn.ModuleList(nn.Conv2d(width, width, 3, padding=d, dilation=d) for d in dilations)
        self.out = nn.Conv2d(width, 1, 3, padding=1)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)
        self.residual_scale = residual_scale

    def forward(self, disp: Tensor, image: Tensor, right: Tensor | None = None,
                px_per_unit: Tensor | float = 1.0) -> Tensor:
        up = F.interpolate(disp, size=image.shape[-2:], mode="bilinear", align_corners=False)
        feats = [up / 64.0, image]
        if self.warp:
            if right is None:
                raise ValueError("a warping refinement stage needs the right view")
            # training passes per-sample ratios in float64 (the correlation's range arithmetic)
            scale = px_per_unit.to(up.dtype).view(-1, 1, 1, 1) if isinstance(px_per_unit, Tensor) else px_per_unit
            feats.append(image - warp_right(right, up * scale))
        x = F.leaky_relu_(self.inp(torch.cat(feats, 1)), 0.2)
        for conv in self.blocks:
            x = F.leaky_relu_(x + conv(x), 0.2)
        return up + self.out(x) * self.residual_scale


class RefinedDisparity(nn.Module):
    """Coarse-to-fine disparity: soft-argmin read-outs of the correlation levels, the FPN head's
    residual, then refinement stages up to the input resolution.

    Args:
        readouts: one CostVolumeReadout per correlation level (the first one, stride 4, is the base).
        stages: refinement stages, coarse to fine; stage i works at 1 / 2**(len(stages) - 1 - i) of the input.
    forward(corrs [(B, c_i, h_i, w_i)], head (B, 1, H/4, W/4), image (B, 3, H, W))
        -> (disparity (B, 1, H, W), estimates {name: (B, 1, h, w)} for the auxiliary losses).
    """

    def __init__(self, readouts: list[CostVolumeReadout], stages: list[DisparityRefinement]):
        super().__init__()
        self.readouts = nn.ModuleList(readouts)
        self.stages = nn.ModuleList(stages)

    def forward(self, corrs: list[Tensor], head: Tensor, image: Tensor, right: Tensor | None = None,
                ratio: Tensor | float = 1.0) -> tuple[Tensor, dict[str, Tensor]]:
        """right: the right view (B, 3, H, W), for warping stages; ratio: (B,) or scalar f*b /
        (f_train*b_train), what turns the training camera's disparity into this camera's."""
        width = image.shape[-1]
        estimates = {f"corr{i + 1}": r(c, width) for i, (r, c) in enumerate(zip(self.readouts, corrs))}
        disp = estimates["corr1"] + head
        estimates["coarse"] = disp
        n = len(self.stages)
        for i, stage in enumerate(self.stages):
            k = 2 ** (n - 1 - i)
            guide = F.avg_pool2d(image, k) if k > 1 else image
            other = None if right is None or not stage.warp else F.avg_pool2d(right, k) if k > 1 else right
            # disparity units are px at 640-px width of the training camera: x ratio for this
            # camera, x guide width / 640 for this stage's pixels
            disp = stage(disp, guide, other, ratio * (guide.shape[-1] / 640.0))
        return disp, estimates
