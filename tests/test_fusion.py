"""Inference rewrites (instr/model/fusion.py, the axial softmax clamp): the same function as before."""

from __future__ import annotations

import copy

import torch
from torch import nn

from instr.model.axial import AxialAttention, AxialBlock, softmax_without_denormals
from instr.model.backbone import Bottleneck
from instr.model.efficientnet import EfficientLevel
from instr.model.fusion import fuse_for_inference
from instr.model.pointwise import TWINS, PointwiseMBConv
from instr.model.presets import build_model
from instr.predictor import Predictor


def _random_statistics(module: nn.Module) -> nn.Module:
    """Trained-looking BatchNorms (identity statistics would hide a folding mistake)."""
    torch.manual_seed(0)
    for bn in module.modules():
        if isinstance(bn, nn.modules.batchnorm._BatchNorm):
            bn.running_mean.normal_()
            bn.running_var.uniform_(0.5, 2.0)
            bn.weight.data.normal_()
            bn.bias.data.normal_()
    return module.eval()


def _agree(module: nn.Module, x: torch.Tensor) -> float:
    module = _random_statistics(module)
    fused = fuse_for_inference(nn.Sequential(copy.deepcopy(module)))
    if type(module) in TWINS:  # ReLUs and the residual add run as the convs' post-ops
        assert type(fused[0]) is TWINS[type(module)]
    with torch.no_grad():
        a, b = module(x), fused(x)
    assert not any(isinstance(m, nn.modules.batchnorm._BatchNorm) for m in fused.modules())
    return float((a - b).abs().max() / a.abs().max())


def test_folded_axial_attention_computes_the_same_function():
    x = torch.randn(2, 64, 10, 12)
    assert _agree(AxialAttention(64, 12, width=True), x) < 1e-5
    assert _agree(AxialAttention(64, 10, stride=2), x) < 1e-5


def test_folded_blocks_compute_the_same_function():
    down = nn.Sequential(nn.Conv2d(64, 64, 1, stride=2, bias=False), nn.BatchNorm2d(64))
    assert _agree(AxialBlock(64, 32, (10, 12), 2, down), torch.randn(2, 64, 10, 12)) < 1e-5
    down = nn.Sequential(nn.Conv2d(32, 64, 1, bias=False), nn.BatchNorm2d(64))
    assert _agree(Bottleneck(32, 16, downsample=down), torch.randn(2, 32, 9, 11)) < 1e-5


def test_folded_efficientnet_level_computes_the_same_function():
    level = EfficientLevel(1, 3)  # blocks 1-2: expansion, a stride-2 block and one with a skip
    assert _agree(level, torch.randn(2, 16, 24, 32)) < 1e-5
    fused = fuse_for_inference(copy.deepcopy(level))
    assert all(type(b) is PointwiseMBConv for b in fused._blocks)


def test_softmax_clamp_leaves_no_denormals_and_changes_nothing_visible():
    sim = torch.randn(4, 8, 60, 60) * 60
    p, ref = softmax_without_denormals(sim, 3), torch.softmax(sim, 3)
    assert ((p > 0) & (p < torch.finfo(torch.float32).tiny)).sum() == 0
    assert ((ref > 0) & (ref < torch.finfo(torch.float32).tiny)).sum() > 0  # the case it is for
    assert (p - ref).abs().max() < 1e-30


def test_axial_inference_path_is_bit_identical_to_the_published_arithmetic():
    """Under inference mode the unfolded attention skips its concatenations: not one bit may move
    (the parity weights amplify any rounding change past their tolerance)."""
    for att in (AxialAttention(64, 12, width=True), AxialAttention(64, 10), AxialAttention(64, 12, stride=2, width=True)):
        att = _random_statistics(att)
        x = torch.randn(2, 64, 10, 12) * 3
        with torch.no_grad():
            published = att(x)  # the concatenating path, as in training
        with torch.inference_mode():
            assert torch.equal(att(x), published)


def test_paper_predictor_keeps_the_exact_path_in_fp32_and_folds_otherwise():
    exact = Predictor(build_model("paper"), {"preset": "paper", "input_size": [480, 640]})
    assert not exact.fused and exact.model.corr_layer1.method == "grid"
    bf16 = Predictor(build_model("paper"), {"preset": "paper", "input_size": [480, 640]}, precision="bf16")
    assert bf16.fused == (bf16.precision == "bf16")  # a CPU without fast bf16 runs fp32, exactly
    fused = Predictor(build_model("paper"), {"preset": "paper", "input_size": [480, 640]}, fuse=True)
    assert fused.fused and fused.model.corr_layer1.method == fused.model.corr_layer2.method == "shift"
    assert Predictor(build_model("lite_scratch"), {"preset": "lite_scratch", "input_size": [192, 256]}).fused


def test_channels_last_stem_keeps_the_exact_bits():
    """The paper stem's conv and BN in channels-last, the pool native: not one bit may move on the
    exact path, which hands NCHW on; the folded path hands channels-last on."""
    from instr.model.backbone import make_stem_stage
    from instr.model.fusion import channels_last_stem, inplace_batchnorm

    stem = _random_statistics(make_stem_stage(Bottleneck, 16, 8, 1))
    x = torch.randn(2, 3, 64, 80)
    with torch.inference_mode():
        ref = stem(x)
        fast = channels_last_stem(inplace_batchnorm(copy.deepcopy(stem)), keep=False)
        out = fast(x)
        assert out.is_contiguous() and torch.equal(out, ref)
        assert fast[3](torch.randn(2, 16, 32, 40)).is_contiguous()
        folded = fuse_for_inference(copy.deepcopy(stem))
        assert folded[3](torch.randn(2, 16, 32, 40)).is_contiguous(memory_format=torch.channels_last)
        assert float((folded(x) - ref).abs().max() / ref.abs().max()) < 1e-5


def test_allocator_keeps_freed_memory_on_glibc():
    import platform

    from instr.model.memory import keep_freed_memory

    expected = platform.system() == "Linux" and platform.libc_ver()[0] == "glibc"
    assert keep_freed_memory() is expected and keep_freed_memory() is expected  # once, idempotent
