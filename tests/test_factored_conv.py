"""The decoders' factored convolutions compute the published decoder's function."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from instr.model.factored_conv import expanded_conv, fits_upsampled_conv, phase_kernels, upsampled_conv
from instr.model.heads import FPNDecoder
from instr.model.presets import build_model
from instr.model.transformer import expand_attention


def _attention(b: int, heads: int, q: int, hw: tuple[int, int], dh: int, seed: int):
    g = torch.Generator().manual_seed(seed)
    attn = torch.softmax(3 * torch.randn(b, heads, q, hw[0] * hw[1], generator=g), -1)
    return attn, torch.randn(b, heads, hw[0] * hw[1], dh, generator=g)


@pytest.mark.parametrize("kernel", [1, 3])
@pytest.mark.parametrize("b,q,hw", [(1, 15, (15, 20)), (2, 5, (6, 7))])
def test_expanded_conv_is_the_conv_of_the_expanded_maps(kernel, b, q, hw):
    torch.manual_seed(0)
    heads, dh = 4, 8
    attn, values = _attention(b, heads, q, hw, dh, seed=kernel)
    conv = torch.nn.Conv2d(heads * dh, 24, kernel, padding=kernel // 2)
    with torch.no_grad():
        ref = conv(expand_attention(attn, values).reshape(b * q, heads * dh, *hw))
        out = expanded_conv(attn, values, conv, hw)
    assert out.shape == ref.shape
    torch.testing.assert_close(out, ref, rtol=1e-5, atol=1e-5)


def test_phase_kernels_are_the_upsampled_conv_per_output_phase():
    """A one-hot 3x3 kernel at each tap lands on the low-resolution neighbour that tap reads."""
    for dy in range(3):
        for dx in range(3):
            w = torch.zeros(1, 1, 3, 3)
            w[0, 0, dy, dx] = 1
            k = phase_kernels(w)
            for a in (0, 1):
                for b in (0, 1):
                    # high-res row 2i + a + dy - 1 is low-res row i + (a + dy - 1) // 2; phase rows
                    # start at offset a - 1
                    r, c = (a + dy - 1) // 2 - (a - 1), (b + dx - 1) // 2 - (b - 1)
                    expect = torch.zeros(2, 2)
                    expect[r, c] = 1
                    assert torch.equal(k[2 * a + b, 0, 0], expect), (dy, dx, a, b)


@pytest.mark.parametrize("b,reps,c,o,hw", [(1, 15, 16, 8, (5, 7)), (2, 3, 8, 4, (4, 4))])
def test_upsampled_conv_is_conv_of_skip_plus_nearest_upsample(b, reps, c, o, hw):
    torch.manual_seed(1)
    x = torch.randn(b * reps, c, *hw)
    skip = torch.randn(b, c, 2 * hw[0], 2 * hw[1])
    conv = torch.nn.Conv2d(c, o, 3, padding=1)
    assert fits_upsampled_conv(conv, x, skip)
    with torch.no_grad():
        up = F.interpolate(x, scale_factor=2, mode="nearest")
        ref = conv(skip.repeat_interleave(reps, 0) + up)
        out = upsampled_conv(x, skip, conv)
    torch.testing.assert_close(out, ref, rtol=1e-5, atol=1e-5)


def test_upsampled_conv_only_where_it_applies():
    conv = torch.nn.Conv2d(4, 4, 3, padding=1)
    x, skip = torch.randn(6, 4, 5, 5), torch.randn(2, 4, 10, 10)
    assert fits_upsampled_conv(conv, x, skip)
    assert not fits_upsampled_conv(conv, x[:2], skip)  # one map per image: nothing to share
    assert not fits_upsampled_conv(conv, x, skip[..., :9, :])  # not exactly twice the size
    assert not fits_upsampled_conv(torch.nn.Conv2d(4, 4, 1), x, skip)


@pytest.mark.parametrize("preset,size", [("paper", (480, 640)), ("lite", (240, 320)), ("lite", (250, 330))])
def test_decoders_infer_what_forward_computes(preset, size):
    """The model's inference path (factored decoders) against the published arithmetic, all layers,
    two images; 250x330 has skips that are not twice the coarser map, so part runs unfactored."""
    torch.manual_seed(0)
    model = build_model(preset).eval()
    b = 2 if preset == "lite" else 1
    left, right = torch.randn(b, 3, *size), torch.randn(b, 3, *size)
    with torch.no_grad():
        fast = model(left, right, decode="all")
        with torch.enable_grad():
            ref = model(left, right, decode="all")
    assert fast.logits.shape == ref.logits.shape
    torch.testing.assert_close(fast.logits, ref.logits, rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(fast.disparity, ref.disparity, rtol=1e-4, atol=1e-4)


def test_infer_attention_orders_maps_batch_then_layer_then_query():
    torch.manual_seed(2)
    dec = FPNDecoder(32, [16, 12, 8], 32, (4, 4, 4, 4, 2)).eval()
    hw = (3, 4)
    layers = [_attention(2, 4, 3, hw, 8, seed=s) for s in (5, 6)]
    skips = [torch.randn(2, 16, 6, 8), torch.randn(2, 12, 12, 16), torch.randn(2, 8, 24, 32)]
    maps = torch.cat([expand_attention(a, v) for a, v in layers], 1).reshape(2 * 2 * 3, 32, *hw)
    with torch.no_grad():
        ref = dec(maps, skips)
        out = dec.infer_attention([a for a, _ in layers], [v for _, v in layers], hw, skips)
    torch.testing.assert_close(out, ref, rtol=1e-5, atol=1e-5)
