"""The published INSTR forward pass, rebuilt from our modules for same-machine comparisons.

It does what the released code does (spec sections 1 and 7), none of our savings:
- each view runs the backbone separately,
- correlation repeats BOTH feature maps c_c times (repeat_interleave) before grid_sample,
- all 6 decoder layers x 15 queries (90 maps) go through the mask FPN,
- all 6 mask outputs are upsampled to 480x640 and cloned again (``predictions_map_i``),
- and, inside our modules (``published_arithmetic``): the axial softmax runs into denormal floats
  (no clamp), the mask FPN repeats each skip for every query map (DETR's ``expand``), and the
  stem's max-pool is torchvision's NCHW one.
The model it is given must be a plain one (``build_model`` + weights), not a Predictor's: those
carry inference rewrites (in-place BatchNorm, a channels-last stem) and tune the allocator.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import torch
import torch.nn.functional as F
from torch import nn

from instr.model import axial
from instr.model.backbone import MaxPoolChannelsLast
from instr.model.heads import FPNDecoder
from instr.model.network import INSTR
from instr.model.transformer import expand_attention


def _repeat_merge(skip: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    reps = x.shape[0] // skip.shape[0]
    return skip.repeat_interleave(reps, dim=0) + F.interpolate(x, size=skip.shape[-2:], mode="nearest")


@contextlib.contextmanager
def published_arithmetic() -> Iterator[None]:
    """Our modules compute as the released code does while this is active (same values up to
    denormal-sized weights; the published speed)."""
    saved = axial.softmax_without_denormals, FPNDecoder._merge, MaxPoolChannelsLast.forward
    axial.softmax_without_denormals = lambda sim, dim: F.softmax(sim, dim=dim)
    FPNDecoder._merge = staticmethod(_repeat_merge)
    MaxPoolChannelsLast.forward = nn.MaxPool2d.forward
    try:
        yield
    finally:
        axial.softmax_without_denormals, FPNDecoder._merge = saved[0], staticmethod(saved[1])
        MaxPoolChannelsLast.forward = saved[2]


def published_correlation(corr, left, right):
    b, _, h, w = left.shape
    fl, fr = corr.down(left), corr.down(right)
    c = corr.channels
    disps = torch.linspace(0, corr.d_max, c)
    ys, xs = torch.meshgrid(torch.arange(h, dtype=torch.float32), torch.arange(w, dtype=torch.float32), indexing="ij")
    gx = xs[None] / ((w - 1) / 2) - 1 - disps[:, None, None] / ((w - 1) / 2)
    gy = (ys / ((h - 1) / 2) - 1)[None].expand_as(gx)
    grid = torch.stack([gx, gy], -1).repeat(b, 1, 1, 1)
    sampled = F.grid_sample(fr.repeat_interleave(c, 0), grid, mode="bilinear", padding_mode="zeros", align_corners=True)
    return (fl.repeat_interleave(c, 0) * sampled).sum(1).view(b, c, h, w)


@torch.no_grad()
def published_forward(model: INSTR, left: torch.Tensor, right: torch.Tensor) -> dict[str, torch.Tensor]:
    with published_arithmetic():
        return _published_forward(model, left, right)


def _published_forward(model: INSTR, left: torch.Tensor, right: torch.Tensor) -> dict[str, torch.Tensor]:
    b, _, h, w = left.shape
    l1l, l1r = model.layer1(left), model.layer1(right)
    l2l, l2r = model.layer2(l1l), model.layer2(l1r)
    l1_cat = torch.cat([l1l, published_correlation(model.corr_layer1, l1l, l1r)], 1)
    l2_cat = torch.cat([l2l, published_correlation(model.corr_layer2, l2l, l2r)], 1)
    x3 = model.layer3(model.corr_reduction(l2_cat))
    src = model.backbone_reduction(model.layer4(x3))
    th, tw = src.shape[-2:]
    out = model.transformer(src, model.pos_embed(src), model.query_embed.weight)
    q = model.num_queries
    maps = torch.cat([expand_attention(a, v) for a, v in zip(out.attn, out.values)], 1)
    masks = model.query_decoder(maps.reshape(-1, maps.shape[2], th, tw), [x3, l2_cat, l1_cat])
    masks = masks.view(b, len(out.attn), q, *masks.shape[-2:])
    res = {}
    for i in range(len(out.attn)):
        res[f"predictions_{i}"] = F.interpolate(masks[:, -1 - i], size=(h, w), mode="bilinear", align_corners=True)
        res[f"predictions_map_{i}"] = res[f"predictions_{i}"].detach().clone()
    mem = out.memory.permute(1, 2, 0).reshape(b, -1, th, tw)
    disp = model.disp_decoder(mem, [x3, l2_cat, l1_cat])
    res["disp_pred"] = F.interpolate(disp, size=(h, w), mode="bilinear", align_corners=False)
    return res
