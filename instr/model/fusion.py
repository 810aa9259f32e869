"""Inference-only rewrites of a trained INSTR: the same function, fewer passes over memory.

``fuse_for_inference`` folds every eval-mode BatchNorm into the conv in front of it (ResNet and
axial stages, the correlation reduction, the EfficientNet levels), lets the axial attention fold
its similarity and output BatchNorms (``AxialAttention.fuse_batchnorm``; its qkv conv then runs as
one GEMM over the whole map), correlates by blending
integer shifts instead of the published grid_sample, runs each folded block's ReLUs and residual
add inside its convs (``instr/model/pointwise.py``), and puts the ResNet
stages' convs and the stem in channels-last layout (oneDNN's native one on CPU). Outputs agree with the unfused
model up to float rounding (``tests/test_fusion.py``, per module with trained-looking statistics);
the chaotic parity weights amplify that rounding past the parity tolerance, which is why the
predictor keeps paper fp32 unfolded by default. The state_dict changes (BN keys disappear), so a
fused model is never trained or saved.
"""

from __future__ import annotations

import torch
from torch import nn

from instr.model.axial import AxialAttention, AxialBlock, batchnorm_over_
from instr.model.backbone import BasicBlock, Bottleneck, MaxPoolChannelsLast
from instr.model.batchnorm_fold import fold_pairs, fold_sequential
from instr.model.correlation import SubpixelCorrelation
from instr.model.disparity import DisparityRefinement
from instr.model.efficientnet import EfficientLevel
from instr.model.network import CorrReduction
from instr.model.pointwise import fuse_pointwise

# (conv, bn) attribute pairs per module type; BN becomes Identity after folding.
PAIRS: dict[type, list[tuple[str, str]]] = {
    Bottleneck: [("conv1", "bn1"), ("conv2", "bn2"), ("conv3", "bn3")],
    BasicBlock: [("conv1", "bn1"), ("conv2", "bn2")],
    AxialBlock: [("conv_down", "bn1"), ("conv_up", "bn2")],
    CorrReduction: [("conv", "norm")],
}


class _InplaceBatchNorm:
    """Eval-mode BatchNorm written over its input under inference mode: the same kernel and so the
    same bits, without allocating an output (the paper preset's BN outputs reach 39 MB, and fresh
    memory costs page faults: 1250 -> 1167 ms per paper fp32 pair, measured). Only for BNs whose
    input is a temporary nobody reads again, which holds for every BN in INSTR's stages (each
    follows a conv, a Conv1d or a cat); training and autograd take the ordinary path."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.training or not torch.is_inference_mode_enabled() or self.running_mean is None:
            return super().forward(x)
        return batchnorm_over_(x, self.weight, self.bias, self.running_mean, self.running_var, self.eps)


class InplaceBatchNorm1d(_InplaceBatchNorm, nn.BatchNorm1d):
    pass


class InplaceBatchNorm2d(_InplaceBatchNorm, nn.BatchNorm2d):
    pass


def inplace_batchnorm(model: nn.Module) -> nn.Module:
    """Every BatchNorm1d/2d of ``model`` becomes its in-place twin (same parameters and state_dict
    keys, bit-identical outputs at inference); in place, returns the model. For the exact paths
    that keep BatchNorm unfolded."""
    twins = {nn.BatchNorm1d: InplaceBatchNorm1d, nn.BatchNorm2d: InplaceBatchNorm2d}
    for m in model.modules():
        if type(m) in twins:
            m.__class__ = twins[type(m)]  # same attributes and buffers: only forward changes
    return model


def channels_last_stem(model: nn.Module, keep: bool) -> nn.Module:
    """The ResNet stem's conv in channels-last layout, in place; returns the model. On its three
    input channels oneDNN computes the same bits in either layout (checked with torch.equal on
    the paper preset's outputs) in 37 instead of 52 ms, and its channels-last output lets the
    max-pool after it skip a 39 MB layout copy (34 -> 4 ms). keep: the pool hands channels-last on
    (the folded stages); else it returns NCHW, which the exact stages need for their bits."""
    for m in model.modules():
        if isinstance(m, nn.Sequential) and len(m) > 3 and isinstance(m[3], MaxPoolChannelsLast):
            m[0].to(memory_format=torch.channels_last)
            m[3].keep_channels_last = keep
    return model


@torch.no_grad()
def fuse_for_inference(model: nn.Module) -> nn.Module:
    """Fold BatchNorm everywhere it follows a conv, in place; returns the model (eval mode)."""
    model.eval()
    for m in list(model.modules()):
        if isinstance(m, EfficientLevel):
            m.fuse_batchnorm()
        elif isinstance(m, AxialAttention):
            m.fuse_batchnorm()
        elif type(m) in PAIRS:
            fold_pairs(m, PAIRS[type(m)])
        elif isinstance(m, nn.Sequential):
            fold_sequential(m)
    # The published grid_sample correlation is kept only for bit-parity; blending integer shifts
    # is the same function (tests/test_correlation.py) at a fraction of the cost.
    for m in model.modules():
        if isinstance(m, SubpixelCorrelation):
            m.method = "shift"
    # oneDNN runs NCHW convs through a layout conversion each call. The EfficientNet levels switch
    # themselves in fuse_batchnorm; measured on the lite preset (interleaved, 25 runs), the
    # few-channel disparity refinement in channels-last takes the forward from 66 to 60 ms median.
    for m in model.modules():
        if isinstance(m, (Bottleneck, BasicBlock, DisparityRefinement)):
            m.to(memory_format=torch.channels_last)
    channels_last_stem(model, keep=True)
    return fuse_pointwise(model)
