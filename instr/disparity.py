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


class DisparityRefinement(nn.Module):
    """One StereoNet refinement stage: bilinear x2 (or to the image's size), then a residual from
    dilated residual convs over [disparity / 64, image]. The output conv starts at zero, so a new
    stage first passes the upsampled disparity through unchanged.

    forward(disp (B, 1, h, w), image (B, 3, H, W)) -> (B, 1, H, W).
    """

    def __init__(self, width: int, dilations: tuple[int, ...] = (1, 2, 4, 1), residual_scale: float = 8.0):
        super().__init__()
        self.inp = nn.Conv2d(4, width, 3, padding=1)
        self.blocks = nn.ModuleList(nn.Conv2d(width, width, 3, padding=d, dilation=d) for d in dilations)
        self.out = nn.Conv2d(width, 1, 3, padding=1)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)
        self.residual_scale = residual_scale

    def forward(self, disp: Tensor, image: Tensor) -> Tensor:
        up = F.interpolate(disp, size=image.shape[-2:], mode="bilinear", align_corners=False)
        x = F.leaky_relu(self.inp(torch.cat([up / 64.0, image], 1)), 0.2)
        for conv in self.blocks:
            x = F.leaky_relu(x + conv(x), 0.2)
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

    def forward(self, corrs: list[Tensor], head: Tensor, image: Tensor) -> tuple[Tensor, dict[str, Tensor]]:
        width = image.shape[-1]
        estimates = {f"corr{i + 1}": r(c, width) for i, (r, c) in enumerate(zip(self.readouts, corrs))}
        disp = estimates["corr1"] + head
        estimates["coarse"] = disp
        n = len(self.stages)
        for i, stage in enumerate(self.stages):
            k = 2 ** (n - 1 - i)
            guide = F.avg_pool2d(image, k) if k > 1 else image
            disp = stage(disp, guide)
        return disp, estimates
