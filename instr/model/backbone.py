"""ResNet stages with torchvision's key names, written here because torchvision is not available.

The paper preset uses the ResNet-50 stem, ``layer1`` and ``layer2`` (Bottleneck, v1.5 layout: the
stride sits in the 3x3 conv). The lite preset uses BasicBlock stages of the same naming scheme.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn


def conv1x1(cin: int, cout: int, stride: int = 1) -> nn.Conv2d:
    return nn.Conv2d(cin, cout, kernel_size=1, stride=stride, bias=False)


def conv3x3(cin: int, cout: int, stride: int = 1) -> nn.Conv2d:
    return nn.Conv2d(cin, cout, kernel_size=3, stride=stride, padding=1, bias=False)


class Bottleneck(nn.Module):
    """torchvision Bottleneck: 1x1 -> 3x3 (stride) -> 1x1 (x4), residual. (B, Cin, H, W) -> (B, 4P, H/s, W/s)."""

    expansion = 4

    def __init__(self, inplanes: int, planes: int, stride: int = 1, downsample: nn.Module | None = None):
        super().__init__()
        self.conv1 = conv1x1(inplanes, planes)
        self.bn1 = nn.BatchNorm2d(planes)
        self.conv2 = conv3x3(planes, planes, stride)
        self.bn2 = nn.BatchNorm2d(planes)
        self.conv3 = conv1x1(planes, planes * self.expansion)
        self.bn3 = nn.BatchNorm2d(planes * self.expansion)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = downsample

    def forward(self, x: Tensor) -> Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.relu(self.bn2(self.conv2(out)))
        out = self.bn3(self.conv3(out))
        out += identity  # in place, as torchvision: one (B, 4P, H, W) buffer less
        return self.relu(out)


class BasicBlock(nn.Module):
    """torchvision BasicBlock: two 3x3 convs, residual. (B, Cin, H, W) -> (B, P, H/s, W/s)."""

    expansion = 1

    def __init__(self, inplanes: int, planes: int, stride: int = 1, downsample: nn.Module | None = None):
        super().__init__()
        self.conv1 = conv3x3(inplanes, planes, stride)
        self.bn1 = nn.BatchNorm2d(planes)
        self.conv2 = conv3x3(planes, planes)
        self.bn2 = nn.BatchNorm2d(planes)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = downsample

    def forward(self, x: Tensor) -> Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


def make_stage(block: type[nn.Module], inplanes: int, planes: int, blocks: int, stride: int) -> nn.Sequential:
    """A torchvision ``layerN``: block 0 carries the stride and the projection shortcut."""
    out = planes * block.expansion
    downsample = None
    if stride != 1 or inplanes != out:
        downsample = nn.Sequential(conv1x1(inplanes, out, stride), nn.BatchNorm2d(out))
    layers = [block(inplanes, planes, stride, downsample)]
    layers += [block(out, planes) for _ in range(1, blocks)]
    return nn.Sequential(*layers)


class MaxPoolChannelsLast(nn.MaxPool2d):
    """nn.MaxPool2d computed in channels-last layout: a max does not depend on the order it is
    taken in, so the result is bit-identical, and on CPU the stem's pool (2x64x240x320 for the
    paper preset) takes 4 ms on a channels-last input against 43 on NCHW. The result is NCHW unless
    ``keep_channels_last`` (the folded stages run channels-last; the exact ones need NCHW for
    their bits)."""

    keep_channels_last = False

    def forward(self, x: Tensor) -> Tensor:
        y = super().forward(x.contiguous(memory_format=torch.channels_last))
        return y if self.keep_channels_last else y.contiguous()


def make_stem_stage(block: type[nn.Module], stem_width: int, planes: int, blocks: int) -> nn.Sequential:
    """The published ``layer1``: Sequential(conv1, bn1, relu, maxpool, resnet.layer1), stride 4.

    (B, 3, H, W) -> (B, planes * expansion, H/4, W/4).
    """
    return nn.Sequential(
        nn.Conv2d(3, stem_width, kernel_size=7, stride=2, padding=3, bias=False),
        nn.BatchNorm2d(stem_width),
        nn.ReLU(inplace=True),
        MaxPoolChannelsLast(kernel_size=3, stride=2, padding=1),
        make_stage(block, stem_width, planes, blocks, stride=1),
    )


BLOCKS: dict[str, type[nn.Module]] = {"bottleneck": Bottleneck, "basic": BasicBlock}
