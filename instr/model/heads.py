"""FPN decoders for masks and disparity (DETR's MaskHeadSmallConv as used by INSTR, spec 1.6)."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from instr.model.factored_conv import expanded_conv, fits_upsampled_conv, upsampled_conv


class FPNDecoder(nn.Module):
    """Three-skip FPN from stride 32 to stride 4.

    Args:
        dim: channels of the input maps (256: expanded attention maps or encoder memory).
        fpn_dims: channels of the skips, coarse to fine (paper: [1024, 544, 320]).
        context_dim: sets the intermediate widths [c, c/2, c/4, c/8, c/16].
        gn_groups: GroupNorm groups of gn1..gn5.
        first_kernel: kernel size of lay1 (3 in the paper).
    forward(x (N, dim, h, w), skips [(B, c_i, H_i, W_i)] coarse to fine) -> (N, 1, H_3, W_3).
    N must be a multiple of B: the skips are adapted once per image and repeated for each map.
    ``forward`` is the published arithmetic (training, parity); ``infer_attention`` computes the
    same function of the expanded maps in fewer multiply-adds (``instr/model/factored_conv.py``).
    """

    def __init__(self, dim: int, fpn_dims: list[int], context_dim: int,
                 gn_groups: tuple[int, ...] = (8, 8, 8, 8, 4), first_kernel: int = 3):
        super().__init__()
        inter = [context_dim, context_dim // 2, context_dim // 4, context_dim // 8, context_dim // 16]
        # first_kernel 1 (lite): lay1 runs on Q maps per layer per image and dominates training cost.
        self.lay1 = nn.Conv2d(dim, dim, first_kernel, padding=first_kernel // 2)
        self.gn1 = nn.GroupNorm(gn_groups[0], dim)
        self.lay2 = nn.Conv2d(dim, inter[1], 3, padding=1)
        self.gn2 = nn.GroupNorm(gn_groups[1], inter[1])
        self.lay3 = nn.Conv2d(inter[1], inter[2], 3, padding=1)
        self.gn3 = nn.GroupNorm(gn_groups[2], inter[2])
        self.lay4 = nn.Conv2d(inter[2], inter[3], 3, padding=1)
        self.gn4 = nn.GroupNorm(gn_groups[3], inter[3])
        self.lay5 = nn.Conv2d(inter[3], inter[4], 3, padding=1)
        self.gn5 = nn.GroupNorm(gn_groups[4], inter[4])
        self.out_lay = nn.Conv2d(inter[4], 1, 1)
        self.adapter1 = nn.Conv2d(fpn_dims[0], inter[1], 1)
        self.adapter2 = nn.Conv2d(fpn_dims[1], inter[2], 1)
        self.adapter3 = nn.Conv2d(fpn_dims[2], inter[3], 1)
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_uniform_(m.weight, a=1)
                nn.init.constant_(m.bias, 0)

    @staticmethod
    def _merge(skip: Tensor, x: Tensor) -> Tensor:
        """skip (B, C, H, W) broadcast over x's maps (each image's maps are consecutive) + nearest-up x.
        Broadcasting instead of repeating the skip: one pass less over Q maps at stride 4."""
        b, reps = skip.shape[0], x.shape[0] // skip.shape[0]
        up = F.interpolate(x, size=skip.shape[-2:], mode="nearest")
        if reps == 1:
            return skip + up
        return (skip[:, None] + up.view(b, reps, *up.shape[1:])).view(up.shape)

    def forward(self, x: Tensor, skips: list[Tensor]) -> Tensor:
        return self._tail(F.relu_(self.gn1(self.lay1(x))), skips, factored=False)

    @torch.no_grad()
    def infer_attention(self, attn: list[Tensor], values: list[Tensor], size: tuple[int, int],
                        skips: list[Tensor]) -> Tensor:
        """``forward`` of the expanded maps of each decoder layer's (attn (B, H, Q, S), values
        (B, H, S, dh)), without building them: (B*L*Q, 1, H_3, W_3), batch-major, then layer, then
        query, as ``forward`` on the concatenated maps."""
        parts = [expanded_conv(a, v, self.lay1, size) for a, v in zip(attn, values)]  # (B*Q, C, h, w)
        if attn[0].shape[0] == 1 or len(parts) == 1:
            first = torch.cat(parts)  # keeps their channels-last layout
        else:
            first = torch.stack([p.unflatten(0, (attn[0].shape[0], -1)) for p in parts], 1).flatten(0, 2)
        return self._tail(F.relu_(self.gn1(first)), skips, factored=True)

    def _tail(self, x: Tensor, skips: list[Tensor], factored: bool) -> Tensor:
        """Everything after gn1. factored: each upsampling conv as four low-resolution 2x2 convs with
        the skip's share computed once per image, where that applies (more maps than images)."""
        x = F.relu_(self.gn2(self.lay2(x)))
        for adapter, lay, gn, skip in ((self.adapter1, self.lay3, self.gn3, skips[0]),
                                       (self.adapter2, self.lay4, self.gn4, skips[1]),
                                       (self.adapter3, self.lay5, self.gn5, skips[2])):
            s = adapter(skip)
            if factored and fits_upsampled_conv(lay, x, s):
                x = upsampled_conv(x, s, lay)
            else:
                x = lay(self._merge(s, x))
            x = F.relu_(gn(x))
        return self.out_lay(x)
