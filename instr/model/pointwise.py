"""oneDNN post-ops for the folded inference model: conv + ReLU and conv + residual add + ReLU as one call.

Once ``fuse_for_inference`` has folded the BatchNorms, a Bottleneck is conv -> ReLU -> conv -> ReLU
-> conv -> + identity -> ReLU, and each ReLU and the add is a pass over memory of its own (in the
paper preset's bf16 forward, ReLU 30 ms and the residual adds 20 ms of ~440). oneDNN applies them to
the conv's results before they are stored. Same function: a ReLU is exact either way; the fused add
rounds once instead of twice (in bf16 the fused result is the more accurate one).

Only on CPU with oneDNN and for zero-padded convs; anywhere else the helpers run the plain ops.
The module classes here are the folded blocks' inference twins: ``fuse_for_inference`` switches a
block's class once its BatchNorms are gone (same attributes, only ``forward`` differs).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from instr.model.axial import AxialBlock
from instr.model.backbone import BasicBlock, Bottleneck
from instr.model.efficientnet import MBConv


def _fusable(conv: nn.Conv2d, x: Tensor) -> bool:
    return (x.device.type == "cpu" and torch.backends.mkldnn.is_available() and conv.padding_mode == "zeros"
            and not isinstance(conv.padding, str) and not torch.is_grad_enabled())


def conv_relu(conv: nn.Conv2d, x: Tensor, cap: float | None = None) -> Tensor:
    """relu(conv(x)), or relu6 style min(max(conv(x), 0), cap).
    (B, Cin, H, W) -> (B, Cout, H', W') in x's memory format, conv's dtype."""
    if not _fusable(conv, x):
        y = conv(x)
        return F.relu_(y) if cap is None else F.hardtanh_(y, 0.0, cap)
    attr, scalars = ("relu", []) if cap is None else ("hardtanh", [0.0, cap])
    # The input takes the weights' dtype, as autocast would (bf16 weights run under bf16 autocast).
    return torch.ops.mkldnn._convolution_pointwise(x.to(conv.weight.dtype), conv.weight, conv.bias, conv.padding,
                                                   conv.stride, conv.dilation, conv.groups, attr, scalars, "")


def conv_add_relu(conv: nn.Conv2d, x: Tensor, residual: Tensor, relu: bool = True) -> Tensor:
    """relu(conv(x) + residual) (or without the ReLU), residual shaped like the conv's output."""
    if not _fusable(conv, x):
        y = conv(x) + residual
        return F.relu_(y) if relu else y
    # One layout for both: the residual's, since the conv's input is the narrower tensor in every
    # block here (planes against 2 or 4 x planes), so converting it is the cheaper copy.
    cl = residual.is_contiguous(memory_format=torch.channels_last)
    fmt = torch.channels_last if cl else torch.contiguous_format
    x = x.to(conv.weight.dtype).contiguous(memory_format=fmt)
    residual = residual.to(conv.weight.dtype).contiguous(memory_format=fmt)
    return torch.ops.mkldnn._convolution_pointwise.binary(x, residual, conv.weight, conv.bias, conv.padding,
                                                          conv.stride, conv.dilation, conv.groups, "add", 1.0,
                                                          "relu" if relu else None, [], "")


class ConvReLU(nn.Module):
    """A folded conv and the ReLU after it (the stem's conv1 / bn1 / relu once bn1 is folded)."""

    def __init__(self, conv: nn.Conv2d):
        super().__init__()
        self.conv = conv

    def forward(self, x: Tensor) -> Tensor:
        return conv_relu(self.conv, x)


class PointwiseBottleneck(Bottleneck):
    """A folded Bottleneck (bn1..bn3 are Identity) with its ReLUs and residual add fused."""

    def forward(self, x: Tensor) -> Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = conv_relu(self.conv2, conv_relu(self.conv1, x))
        return conv_add_relu(self.conv3, out, identity)


class PointwiseBasicBlock(BasicBlock):
    """A folded BasicBlock (bn1, bn2 are Identity) with its ReLUs and residual add fused."""

    def forward(self, x: Tensor) -> Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        return conv_add_relu(self.conv2, conv_relu(self.conv1, x), identity)


class PointwiseAxialBlock(AxialBlock):
    """A folded AxialBlock (bn1, bn2 are Identity): conv_down + ReLU and conv_up + residual + ReLU fused."""

    def forward(self, x: Tensor) -> Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = conv_relu(self.conv_down, x)
        out = self.relu(self.width_block(self.height_block(out)))
        return conv_add_relu(self.conv_up, out, identity)


class PointwiseMBConv(MBConv):
    """A folded MBConv (its BatchNorms are Identity) with its ReLU6s and skip add fused."""

    def forward(self, x: Tensor) -> Tensor:
        y = conv_relu(self._expand_conv, x, cap=6.0) if self.has_expand else x
        y = conv_relu(self._depthwise_conv, y, cap=6.0)
        if self.residual:
            return conv_add_relu(self._project_conv, y, x, relu=False)
        return self._project_conv(y)


TWINS: dict[type, type] = {Bottleneck: PointwiseBottleneck, BasicBlock: PointwiseBasicBlock,
                           AxialBlock: PointwiseAxialBlock, MBConv: PointwiseMBConv}
FOLDED = {Bottleneck: ("bn1", "bn2"), BasicBlock: ("bn1", "bn2"), AxialBlock: ("bn1", "bn2"), MBConv: ("_bn1", "_bn2")}


def fuse_pointwise(model: nn.Module) -> nn.Module:
    """Switch every folded block of ``model`` to its pointwise twin, and a folded stem's conv + ReLU
    to ConvReLU; in place, returns the model. Call after the BatchNorms are folded. (The
    EfficientNet stem's conv + ReLU6 stays as it is: 0.7 ms.)"""
    for m in list(model.modules()):
        if type(m) in TWINS and all(isinstance(getattr(m, n), nn.Identity) for n in FOLDED[type(m)]):
            m.__class__ = TWINS[type(m)]
        elif isinstance(m, nn.Sequential):
            names = list(m._modules)
            for a, b, c in zip(names, names[1:], names[2:]):
                conv, bn, relu = m._modules[a], m._modules[b], m._modules[c]
                if isinstance(conv, nn.Conv2d) and isinstance(bn, nn.Identity) and isinstance(relu, nn.ReLU):
                    m._modules[a], m._modules[c] = ConvReLU(conv), nn.Identity()
    return model
