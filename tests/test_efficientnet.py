"""The EfficientNet-Lite0 backbone: ImageNet weights map onto every backbone tensor, the input
normalisation fold is exact, and frozen levels really stay fixed during training."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from instr.camera import Camera
from instr.checkpoint import CheckpointError, extract, safe_torch_load
from instr.model.efficientnet import (
    imagenet_checkpoint,
    imagenet_state_for_levels,
    load_imagenet_backbone,
    make_levels,
    unit_scale_levels,
)
from instr.model.preprocess import MEAN, STD
from instr.model.presets import build_model, get_config
from instr.synth.generate import render_dataset
from instr.train.loop import TrainOptions, train

TINY_ENET = {**get_config("lite"), "input_size": [64, 96]}


def _imagenet_sd() -> dict[str, torch.Tensor]:
    try:
        path = imagenet_checkpoint()
    except CheckpointError as exc:
        pytest.skip(str(exc))
    return torch.load(path, map_location="cpu", weights_only=True)


def test_key_mapping_covers_the_whole_backbone():
    sd = _imagenet_sd()
    mapped = imagenet_state_for_levels(sd)
    model = build_model("lite")
    own = model.state_dict()
    backbone = {k for k in own if k.split(".")[0] in ("layer1", "layer2", "layer3", "layer4")}
    assert set(mapped) == backbone
    assert all(own[k].shape == v.shape for k, v in mapped.items())
    assert "layer3._blocks.0._expand_conv.weight" in mapped  # global block 5 is layer3's first
    assert torch.equal(mapped["layer3._blocks.0._expand_conv.weight"], sd["_blocks.5._expand_conv.weight"])


def _levels(sd: dict[str, torch.Tensor]) -> torch.nn.Module:
    net = torch.nn.Module()
    for i, level in enumerate(make_levels()):
        net.add_module(f"layer{i + 1}", level)
    net.load_state_dict(imagenet_state_for_levels(sd))
    return net.eval()


def _per_channel_factor(want: torch.Tensor, got: torch.Tensor) -> torch.Tensor:
    return (want * got).sum((0, 2, 3)) / (got * got).sum((0, 2, 3))


def test_unit_scale_reparametrisation_is_exact_up_to_a_factor_per_channel():
    sd = _imagenet_sd()
    ref, unit = _levels(sd), _levels(unit_scale_levels(sd))
    want = got = torch.rand(1, 3, 128, 128) * 2 - 1
    with torch.no_grad():
        for name in ("layer1", "layer2", "layer3", "layer4"):
            want, got = getattr(ref, name)(want), getattr(unit, name)(got)
            k = _per_channel_factor(want, got)
            assert (k > 0).all()
            assert torch.allclose(got * k.view(1, -1, 1, 1), want, atol=1e-4 * float(want.abs().max())), name
            rms = float(got.pow(2).mean().sqrt())
            assert 0.3 < rms < 3, (name, rms)
    assert float(ref.layer1(torch.rand(1, 3, 64, 64)).pow(2).mean().sqrt()) > 3  # the original scale


def test_loaded_stem_sees_instr_input_as_efficientnet_input():
    """The normalisation fold: INSTR's (x - mean) / std input gives the features EfficientNet-Lite
    computes from (x - 0.5) / 0.5 (away from the zero-padded border)."""
    sd = _imagenet_sd()
    unit = _levels(unit_scale_levels(sd))
    model = build_model("lite")
    assert load_imagenet_backbone(model, MEAN, STD) == len(unit.state_dict())
    x = torch.rand(1, 3, 256, 256)
    with torch.no_grad():
        want = unit.layer1((x - 0.5) / 0.5)
        got = model.layer1.eval()((x - MEAN) / STD)
    centre = (slice(None), slice(None), slice(16, -16), slice(16, -16))
    assert torch.allclose(got[centre], want[centre], atol=1e-4 * float(want.abs().max()))


def test_wrong_preset_is_a_clear_error():
    _imagenet_sd()
    with pytest.raises(CheckpointError, match="lite preset"):
        load_imagenet_backbone(build_model("lite_scratch"), MEAN, STD)


def test_frozen_levels_stay_fixed_while_the_rest_trains(tmp_path):
    _imagenet_sd()
    root = tmp_path / "set"
    render_dataset(root, Camera.preset("rc_visard", 96, 64), "rc_visard", 1, 2, seed=5, workers=1, progress=False)
    opts = TrainOptions(out=tmp_path / "run", data=root, preset=TINY_ENET, steps=3, batch_size=2, lr=1e-3,
                        warmup=1, workers=0, save_every=3, progress=False, init="imagenet",
                        freeze=("layer1", "layer2"), backbone_lr_scale=0.3)
    train(opts)
    trained = extract(safe_torch_load(tmp_path / "run" / "last.pt"))[0]
    start = build_model(TINY_ENET)
    load_imagenet_backbone(start, MEAN, STD)
    init = start.state_dict()
    for name in ("layer1", "layer2"):  # weights and BN running statistics untouched
        assert all(torch.equal(trained[k], init[k]) for k in init if k.startswith(name + "."))
    assert not torch.equal(trained["layer3._blocks.0._expand_conv.weight"], init["layer3._blocks.0._expand_conv.weight"])
    assert not torch.equal(trained["query_embed.weight"], init["query_embed.weight"])
    with pytest.raises(ValueError, match="no module"):
        train(TrainOptions(out=tmp_path / "bad", data=root, preset=TINY_ENET, steps=1, workers=0, progress=False,
                           freeze=("layer9",)))


def test_correlation_injection_starts_as_the_identity_on_left_features():
    model = build_model("lite")
    l2_cat = torch.randn(2, 40 + 12, 6, 8)
    with torch.no_grad():
        assert torch.equal(model.corr_reduction(l2_cat), l2_cat[:, :40])


def test_validation_restores_every_module_mode(tmp_path):
    from instr.train.loop import set_train_mode, validate

    render_dataset(tmp_path, Camera.preset("zed", 96, 64), "zed", 1, 2, seed=4, workers=1, progress=False)
    model = build_model(TINY_ENET)
    set_train_mode(model, ("layer1", "layer2"))
    before = {name: m.training for name, m in model.named_modules()}
    res = validate(model, tmp_path, (64, 96), 2)
    assert res["frames"] == 2 and 0 <= res["miou"] <= 100
    assert {name: m.training for name, m in model.named_modules()} == before
    assert not model.layer1.training and model.transformer.training


def test_inference_predictor_folds_batchnorm_exactly(lite_checkpoint, stereo_pair):
    """The predictor folds BatchNorm into the EfficientNet convs: same outputs up to float rounding."""
    from instr.camera import Camera
    from instr.predictor import Predictor

    left, right = stereo_pair
    cam = Camera.preset("rc_visard", 640, 480)
    fused, plain = Predictor.load(lite_checkpoint), Predictor.load(lite_checkpoint, fuse=False)
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in fused.model.layer1.modules())
    assert any(isinstance(m, torch.nn.BatchNorm2d) for m in plain.model.layer1.modules())
    outs = []
    for p in (fused, plain):
        p.set_stereo_pair(left, right, cam)
        outs.append((p._require().logits.clone(), p.disparity()))
    assert (outs[0][0] - outs[1][0]).abs().max() < 1e-3
    assert np.abs(outs[0][1] - outs[1][1]).max() < 1e-3


def test_frozen_batchnorm_statistics_stay_while_the_weights_train():
    """--freeze '' --freeze-bn layer1,layer2: the levels' convs learn, their BN running statistics do not move."""
    from instr.train.loop import TrainOptions, make_optimizer, set_train_mode

    model = build_model(TINY_ENET)
    opts = TrainOptions(out=None, freeze=(), freeze_bn=("layer1", "layer2"), lr=1e-2)
    set_train_mode(model, opts.freeze, opts.freeze_bn)
    optim = make_optimizer(model, opts)
    bn = next(m for m in model.layer1.modules() if isinstance(m, torch.nn.BatchNorm2d))
    conv = next(m for m in model.layer1.modules() if isinstance(m, torch.nn.Conv2d))
    stats, weight = bn.running_mean.clone(), conv.weight.detach().clone()
    later = next(m for m in model.layer3.modules() if isinstance(m, torch.nn.BatchNorm2d))
    later_stats = later.running_mean.clone()
    out = model.layer1(torch.randn(2, 3, 32, 48) * 3 + 1)
    out.square().mean().backward()
    optim.step()
    model.layer3(model.layer2(model.layer1(torch.randn(2, 3, 32, 48))))
    assert torch.equal(bn.running_mean, stats) and not bn.training
    assert not torch.equal(conv.weight, weight) and model.layer1.training
    assert not torch.equal(later.running_mean, later_stats) and later.training
    with pytest.raises(ValueError, match="--freeze-bn: no module 'layer9'"):
        set_train_mode(model, (), ("layer9",))


def test_pruned_levels_take_the_full_networks_weights_block_by_block():
    """The fast preset keeps 7 of the 16 blocks: each kept block gets the same global block's
    weights from a full lite network, and the pruned levels keep every stride and channel count."""
    from instr.model.efficientnet import state_for_levels
    from instr.train.loop import init_weights

    full = build_model("lite")
    fast = build_model("fast")
    assert [m.block_ids for m in (fast.layer1, fast.layer2, fast.layer3, fast.layer4)] == [[0, 1], [3], [5, 8], [11, 15]]
    sd = state_for_levels(fast, full.state_dict())
    assert torch.equal(sd["layer3._blocks.1._expand_conv.weight"], full.state_dict()["layer3._blocks.3._expand_conv.weight"])
    assert torch.equal(sd["layer4._blocks.1._project_conv.weight"], full.state_dict()["layer4._blocks.4._project_conv.weight"])
    assert not any(k.startswith("layer3._blocks.2.") for k in sd)  # layer3 keeps two blocks
    assert state_for_levels(full, full.state_dict()) is not None
    path = Path(__file__).resolve().parents[1] / "assets" / "instr_lite.pt"
    assert init_weights(fast, path) == []  # every tensor the fast model has comes from the lite weights
    x = torch.rand(2, 3, 64, 96)
    with torch.no_grad():
        shapes = [tuple(level(x).shape) for level in (full.layer1, fast.layer1)]
    assert shapes[0] == shapes[1] == (2, 24, 16, 24)


def test_only_blocks_with_an_identity_skip_can_be_dropped():
    with pytest.raises(ValueError, match="block 5 changes the shape"):
        make_levels([[0, 1, 2], [3, 4], [6, 7, 8, 9, 10], [11, 12, 13, 14, 15]])
