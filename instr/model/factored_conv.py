"""Two convolutions of the FPN decoders computed in fewer multiply-adds: the same function,
different rounding (inference only; ``FPNDecoder.infer_attention``).

1. The first conv on the expanded cross-attention maps. A query's map is
   ``x[h*dh + n, p] = A[h, q, p] * V[h, p, n]`` (``transformer.expand_attention``), so a k x k conv
   over it factors through the values, which every query shares:

       conv(x_q)[o, p] = b[o] + sum_{h, t} A[h, q, p + t] * U[h, t, o, p + t],
       U[h, t, o, p'] = sum_n W[o, h*dh + n, t] * V[h, p', n]

   U costs one product per image; each query then sums H*k*k terms per output instead of
   H*dh*k*k. For the paper's 256-channel 3x3 conv over 15 queries: 0.26 instead of 2.65 G
   multiply-adds.

2. A 3x3 conv after a nearest 2x upsample plus a skip, ``conv(skip + up(x))``, as
   ``conv(skip)`` (once per image, not per query: the skip is the same for all of an image's
   maps) plus ``conv(up(x))``. Each output pixel (2i + a, 2j + b) of the latter sees only a 2x2
   neighbourhood of x, with the 3x3 taps summed onto it, so it is four 2x2 convs at the low
   resolution: 16 instead of 36 multiply-adds per input channel and 2x2 output pixels.

The decoders run after the transformer, where the parity network carries rounding at a gain
of about 1 (README, "Performance"): tests/test_parity.py runs the paper preset through them.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn


def expanded_conv(attn: Tensor, values: Tensor, conv: nn.Conv2d, size: tuple[int, int]) -> Tensor:
    """``conv`` over the expanded maps of (attn, values), without building them.

    attn (B, H, Q, S), values (B, H, S, dh), S = h * w = size; conv: odd square kernel,
    "same" zero padding, stride 1, H*dh input channels -> (B*Q, O, h, w), channels-last.
    """
    b, nh, nq, s = attn.shape
    dh = values.shape[-1]
    h, w = size
    o, _, k, _ = conv.weight.shape
    kk, pad = k * k, k // 2
    # U[b, h, p, t*o]: per head, values (S x dh) times that head's slice of the weights (dh x k*k*O)
    wr = conv.weight.view(o, nh, dh, kk).permute(1, 2, 3, 0).reshape(nh, dh, kk * o)
    u = torch.matmul(values, wr)
    if k == 1:  # no neighbourhood: per pixel, (Q x H) times (H x O)
        out = torch.matmul(attn.permute(0, 3, 2, 1), u.permute(0, 2, 1, 3))  # (B, S, Q, O)
    else:
        # Gather, per tap t = (dy, dx), the attention and U at p + t (zero outside the map), so each
        # pixel becomes one (Q x k*k*H) by (k*k*H x O) product.
        up = F.pad(u.view(b, nh, h, w, kk, o), (0, 0, 0, 0, pad, pad, pad, pad))
        ap = F.pad(attn.view(b, nh, nq, h, w), (pad, pad, pad, pad))
        uu = u.new_empty(b, h, w, kk, nh, o)
        aa = u.new_empty(b, h, w, nq, kk, nh)
        for t in range(kk):
            dy, dx = divmod(t, k)
            uu[:, :, :, t] = up[:, :, dy:dy + h, dx:dx + w, t].permute(0, 2, 3, 1, 4)
            aa[:, :, :, :, t] = ap[:, :, :, dy:dy + h, dx:dx + w].permute(0, 3, 4, 2, 1)
        out = torch.matmul(aa.view(b * s, nq, kk * nh), uu.view(b * s, kk * nh, o)).view(b, s, nq, o)
    if conv.bias is not None:
        out = out + conv.bias
    # (B, Q, S, O) in memory is each map channels-last
    return out.transpose(1, 2).reshape(b * nq, h, w, o).permute(0, 3, 1, 2)


def phase_kernels(weight: Tensor) -> Tensor:
    """(O, C, 3, 3) -> (4, O, C, 2, 2): for output phase (a, b) (index 2a + b), the 2x2 kernel on
    the low-resolution rows/columns {i - 1, i} (phase 0) or {i, i + 1} (phase 1) that a 3x3 conv
    of the nearest-2x-upsampled map applies."""
    rows = [torch.stack([weight[:, :, 0], weight[:, :, 1] + weight[:, :, 2]], 2),
            torch.stack([weight[:, :, 0] + weight[:, :, 1], weight[:, :, 2]], 2)]  # (O, C, 2, 3)
    out = []
    for r in rows:
        out.append(torch.stack([r[..., 0], r[..., 1] + r[..., 2]], -1))
        out.append(torch.stack([r[..., 0] + r[..., 1], r[..., 2]], -1))
    return torch.stack(out)


def fits_upsampled_conv(conv: nn.Conv2d, x: Tensor, skip: Tensor) -> bool:
    """Whether ``upsampled_conv`` applies: a 3x3 "same" conv, a skip at exactly twice x's size, and
    more maps than images (else sharing the skip's conv saves nothing)."""
    return (conv.kernel_size == (3, 3) and conv.padding == (1, 1) and conv.stride == (1, 1)
            and conv.dilation == (1, 1) and conv.groups == 1
            and skip.shape[-2:] == (2 * x.shape[-2], 2 * x.shape[-1]) and x.shape[0] > skip.shape[0])


def upsampled_conv(x: Tensor, skip: Tensor, conv: nn.Conv2d) -> Tensor:
    """``conv(skip + nearest_up2(x))`` with each image's skip broadcast over its maps.

    x (B*R, C, h, w): each image's R maps consecutive; skip (B, C, 2h, 2w) -> (B*R, O, 2h, 2w),
    channels-last.
    """
    n, c, h, w = x.shape
    b, o = skip.shape[0], conv.out_channels
    reps = n // b
    shared = F.conv2d(skip, conv.weight, None, padding=1)  # (B, O, 2h, 2w), bias added below
    shared = shared.permute(0, 2, 3, 1).reshape(b, 1, h, 2, w, 2, o)
    xp = F.pad(x.contiguous(memory_format=torch.channels_last), (1, 1, 1, 1))
    kernels = phase_kernels(conv.weight.float())  # summed in fp32 when the weights are stored in bf16
    out = x.new_empty(b, reps, h, 2, w, 2, o)  # (B*R, 2h, 2w, O) in memory
    for i in range(4):
        a, c2 = divmod(i, 2)
        k = kernels[i].contiguous(memory_format=torch.channels_last)
        phase = F.conv2d(xp[:, :, a:a + h + 1, c2:c2 + w + 1], k, conv.bias)  # (B*R, O, h, w)
        torch.add(phase.permute(0, 2, 3, 1).reshape(b, reps, h, w, o), shared[:, :, :, a, :, c2],
                  out=out[:, :, :, a, :, c2])
    return out.view(n, 2 * h, 2 * w, o).permute(0, 3, 1, 2)
