"""The fast sub-pixel correlation against the published grid_sample formulation."""

from __future__ import annotations

import torch

from instr.model.correlation import grid_correlation, subpixel_correlation


def explicit(left, right, d_max, c):
    """Bilinear shift by hand, zero outside: R[x - d] = (1-a) R[floor] + a R[floor+1]."""
    b, ch, h, w = left.shape
    out = torch.zeros(b, c, h, w, dtype=torch.float64)
    for k, d in enumerate(torch.linspace(0, d_max, c, dtype=torch.float64)):
        xs = torch.arange(w, dtype=torch.float64) - d
        x0 = torch.floor(xs).long()
        a = xs - x0
        pad = torch.nn.functional.pad(right.double(), (2, 2))
        r0 = pad[..., (x0 + 2).clamp(0, w + 3)] * ((x0 >= -1) & (x0 <= w)).double()
        r1 = pad[..., (x0 + 3).clamp(0, w + 3)] * ((x0 + 1 >= -1) & (x0 + 1 <= w)).double()
        out[:, k] = (left.double() * ((1 - a) * r0 + a * r1)).sum(1)
    return out


def test_fast_matches_grid_and_explicit_shift():
    g = torch.Generator().manual_seed(0)
    left, right = torch.randn(2, 8, 12, 40, generator=g), torch.randn(2, 8, 12, 40, generator=g)
    for d_max, c in [(64 / 4, 16), (87.9716 / 4, 16), (7.3, 5)]:
        fast = subpixel_correlation(left, right, d_max, c)
        ref = grid_correlation(left, right, d_max, c)
        ex = explicit(left, right, d_max, c)
        assert torch.allclose(fast.double(), ex, atol=1e-4)
        assert torch.allclose(ref.double(), ex, atol=1e-3)


def test_zero_disparity_is_channel_dot_product_and_border_is_zero():
    left, right = torch.randn(1, 4, 3, 10), torch.randn(1, 4, 3, 10)
    out = subpixel_correlation(left, right, 5.0, 6)  # integer steps 0..5
    assert torch.allclose(out[:, 0], (left * right).sum(1), atol=1e-6)
    assert (out[0, 5, :, :5] == 0).all()  # x - 5 < 0 samples zeros


def test_per_sample_ranges():
    left, right = torch.randn(2, 4, 5, 30), torch.randn(2, 4, 5, 30)
    both = subpixel_correlation(left, right, torch.tensor([6.0, 11.0], dtype=torch.float64), 8)
    assert torch.allclose(both[0], subpixel_correlation(left[:1], right[:1], 6.0, 8)[0], atol=1e-6)
    assert torch.allclose(both[1], subpixel_correlation(left[1:], right[1:], 11.0, 8)[0], atol=1e-6)
