"""BatchNorm folded into the conv in front of it, for inference: the same function in one op.

Shared by the modules that fold themselves (``EfficientLevel.fuse_batchnorm``) and by
``fusion.fuse_for_inference``, which folds the rest of the network.
"""

from __future__ import annotations

from torch import nn
from torch.nn.utils.fusion import fuse_conv_bn_eval


def fold_pairs(module: nn.Module, pairs: list[tuple[str, str]]) -> None:
    """Fold ``module.<bn>`` into ``module.<conv>`` for each pair whose BN is still there."""
    for conv, bn in pairs:
        if isinstance(getattr(module, bn), nn.modules.batchnorm._BatchNorm):
            setattr(module, conv, fuse_conv_bn_eval(getattr(module, conv).eval(), getattr(module, bn).eval()))
            setattr(module, bn, nn.Identity())


def fold_sequential(seq: nn.Sequential) -> None:
    """Conv directly followed by BN inside a Sequential (downsample branches, the paper's stem)."""
    names = list(seq._modules)
    for a, b in zip(names, names[1:]):
        conv, bn = seq._modules[a], seq._modules[b]
        if isinstance(conv, nn.Conv2d) and isinstance(bn, nn.BatchNorm2d):
            seq._modules[a] = fuse_conv_bn_eval(conv.eval(), bn.eval())
            seq._modules[b] = nn.Identity()
