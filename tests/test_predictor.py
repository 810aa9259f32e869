"""Predictor: any input size maps back exactly; disparity scales with width; API shapes."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from instr.camera import Camera
from instr.image_io import ImageError
from instr.model.presets import get_config, inference_size
from instr.predictor import Predictor


@pytest.fixture(scope="module")
def predictor(lite_checkpoint):
    return Predictor.load(lite_checkpoint)


def test_outputs_at_input_resolution(predictor, stereo_pair):
    left, right = stereo_pair
    big_l, big_r = (cv2.resize(x, (1280, 960), interpolation=cv2.INTER_LINEAR) for x in (left, right))
    predictor.set_stereo_pair(big_l, big_r, Camera.preset("rc_visard"))
    r = predictor.predict(score_threshold=0.0)
    assert r.instances.shape == (960, 1280) and r.instances.dtype == np.uint8
    assert r.masks.shape[1:] == (960, 1280) and r.masks.dtype == bool
    assert r.disparity.shape == (960, 1280) and r.disparity.dtype == np.float32
    assert r.depth.shape == (960, 1280)
    assert r.camera.width == 1280 and r.camera.fx == pytest.approx(1082.28)
    for k, m in enumerate(r.masks):
        assert np.array_equal(m, r.instances == k + 1)


def test_network_input_size_default_override_and_bad_sizes(lite_checkpoint, stereo_pair):
    left, right = stereo_pair
    p = Predictor.load(lite_checkpoint)
    assert p.input_size == (240, 320)
    p.set_stereo_pair(left, right)
    assert p.logits().shape[-2:] == (240, 320)  # the network input it was given
    fast = Predictor.load(lite_checkpoint, input_size=(192, 256))
    fast.set_stereo_pair(left, right)
    assert fast.logits().shape[-2:] == (192, 256)
    r = fast.predict()
    assert r.instances.shape == r.disparity.shape == left.shape[:2]
    for bad in [(250, 320), (48, 48)]:
        with pytest.raises(ValueError, match="multiples of 16"):
            Predictor.load(lite_checkpoint, input_size=bad)
    # a checkpoint from before the key runs at its preset's current size; others at their training size
    old = {k: v for k, v in get_config("lite").items() if k != "infer_size"}
    assert inference_size({**old, "preset": "lite"}) == (240, 320)
    assert inference_size({**get_config("lite_scratch"), "preset": "lite_scratch"}) == (192, 256)
    paper = {**get_config("paper"), "preset": "paper"}
    assert inference_size(paper) == (480, 640)
    with pytest.raises(ValueError, match="only runs at 480x640"):
        inference_size(paper, (240, 320))


def test_disparity_scales_with_width_and_depth_does_not(predictor, stereo_pair):
    left, right = stereo_pair
    predictor.set_stereo_pair(left, right, Camera.preset("rc_visard"))
    d640, z640 = predictor.disparity(), predictor.depth()
    big_l, big_r = (cv2.resize(x, (1280, 960), interpolation=cv2.INTER_LINEAR) for x in (left, right))
    predictor.set_stereo_pair(big_l, big_r, Camera.preset("rc_visard"))
    d1280 = cv2.resize(predictor.disparity(), (640, 480), interpolation=cv2.INTER_AREA)
    z1280 = cv2.resize(predictor.depth(), (640, 480), interpolation=cv2.INTER_AREA)
    valid = (np.abs(d640) > 1) & (z640 > 0)
    assert np.median(d1280[valid] / d640[valid]) == pytest.approx(2.0, rel=0.05)
    assert np.median(z1280[valid] / z640[valid]) == pytest.approx(1.0, rel=0.05)


def test_attention_layers_heads_and_point_cloud(predictor, stereo_pair):
    left, right = stereo_pair
    predictor.set_stereo_pair(left, right, Camera.preset("zed", 640, 480))
    q = predictor.model.num_queries
    n = predictor.num_layers
    h, w = predictor.input_size
    tokens = (q, -(-h // 32), -(-w // 32))  # the stride-32 grid, rounded up (8x10 at 240x320)
    for layer in range(-n, n):
        a = predictor.attention(layer=layer)
        assert a.shape == tokens
        assert np.allclose(a.reshape(q, -1).sum(1), 1, atol=1e-4)  # softmax over tokens
    assert predictor.attention(layer=0, head=3).shape == tokens
    with pytest.raises(IndexError):
        predictor.attention(layer=n)
    first = predictor.instances(score_threshold=0.0, layer=0)  # decodes all layers on demand
    assert first.instances.shape == (480, 640)
    pts, cols = predictor.point_cloud(stride=2)
    assert pts.dtype == np.float32 and cols.dtype == np.uint8 and len(pts) == len(cols) > 0
    uv = predictor.camera.project(pts)
    assert (uv[:, 0] >= -1).all() and (uv[:, 0] <= 640).all()


def test_bad_and_unusual_inputs(predictor, stereo_pair):
    left, right = stereo_pair
    with pytest.raises(ImageError, match="right"):
        predictor.set_stereo_pair(left, right[:-10])
    gray = cv2.cvtColor(left, cv2.COLOR_RGB2GRAY)
    predictor.set_stereo_pair(gray, cv2.cvtColor(right, cv2.COLOR_RGB2GRAY))
    rgba = np.dstack([left, np.full(left.shape[:2], 255, np.uint8)])
    predictor.set_stereo_pair(rgba, np.dstack([right, rgba[..., 3]]))
    predictor.set_stereo_pair(left.astype(np.uint16) * 257, right.astype(np.uint16) * 257)
    with pytest.raises(ImageError):
        predictor.set_stereo_pair(np.zeros((10, 10, 5), np.uint8), np.zeros((10, 10, 5), np.uint8))


def test_bf16_stores_weights_in_bf16_and_gives_what_autocast_alone_gives_up_to_rounding(stereo_pair):
    import torch

    from instr.model.precision import autocast, cpu_has_fast_bf16

    if not cpu_has_fast_bf16():
        pytest.skip("bf16 resolves to fp32 on this CPU")
    left, right = stereo_pair[:2]
    p = Predictor.load("lite", precision="bf16")
    fp32 = {id(m) for level in p.model.modules() if getattr(level, "runs_fp32", False) for m in level.modules()}
    convs = [m for m in p.model.modules() if isinstance(m, (torch.nn.Conv2d, torch.nn.Linear))]
    assert fp32 and all((m.weight.dtype == torch.float32) == (id(m) in fp32) for m in convs)
    attn = [m for m in p.model.modules() if isinstance(m, torch.nn.MultiheadAttention)]
    assert attn and all(m.in_proj_weight.dtype == torch.bfloat16 for m in attn)
    p.set_stereo_pair(left, right)
    ref = Predictor.load("lite")  # fp32 weights, run under the same autocast by hand
    x = [t.contiguous(memory_format=torch.channels_last) for t in p._pair]
    got = p._require()
    with torch.inference_mode(), autocast("bf16"):
        out = ref.model(*x, decode=list(got.layers))  # the layers the weights' read decoded
    assert out.logits.shape == got.logits.shape
    # the same up to bf16 rounding (oneDNN may pick another kernel for stored bf16 weights), which
    # the layers after it carry on: compare what a user gets, the masks
    a, b = out.logits.float(), got.logits
    diff = (a - b).abs()
    assert float(((a >= 0) == (b >= 0)).float().mean()) > 0.999 and float(diff.mean()) < 0.05


def test_mask_layer_from_the_weights_decodes_and_reads_that_layer(lite_checkpoint, stereo_pair, tmp_path):
    """export-weights --mask-layer stores the layer; predictors then decode and read it by default."""
    from instr.cli import main as cli_main
    from instr.read.settings import mask_layer

    left, right = stereo_pair
    plain = Predictor.load(lite_checkpoint)
    n = len(plain.model.transformer.decoder.layers)
    assert n > 1 and plain.mask_layer == n - 1  # no key: the last layer, as published
    plain.set_stereo_pair(left, right, decode="all")
    by_layer = [plain.instances(0.0, layer=k).instances for k in range(n)]

    out = tmp_path / "layer0.pt"
    assert cli_main(["export-weights", str(lite_checkpoint), str(out), "--mask-layer", "0"]) == 0
    p = Predictor.load(out)
    assert p.mask_layer == 0 and p.config["mask_layer"] == 0
    p.set_stereo_pair(left, right)
    assert p._require().layers == [0]  # only the layer that is read is decoded
    assert np.array_equal(p.instances(0.0).instances, by_layer[0])
    assert np.array_equal(p.predict(score_threshold=0.0).instances, by_layer[0])
    assert np.array_equal(p.attention(), p.attention(layer=0))
    assert np.array_equal(p.instances(0.0, layer=n - 1).instances, by_layer[-1])  # any layer on request
    assert Predictor.load(out, layer=-1).mask_layer == n - 1  # an explicit choice wins over the weights'
    with pytest.raises(ValueError, match="out of range"):
        Predictor.load(lite_checkpoint, layer=n)
    with pytest.raises(ValueError, match="out of range"):
        mask_layer({"mask_layer": 7}, n)
    assert cli_main(["export-weights", str(lite_checkpoint), str(tmp_path / "bad.pt"), "--mask-layer", "9"]) == 2


def test_instances_are_the_same_whichever_queries_were_snapped_and_a_caller_cannot_change_them(stereo_pair):
    """Without the mask refiner, instances snap only the kept queries; with every query's snapped
    maps at hand they use those: the same ids and scores. A second call returns the cached
    instances as fresh arrays. (The shipped weights, so there are instances to compare.)"""
    left, right = stereo_pair
    predictor = Predictor.load("lite", input_size=(192, 256), extra_sizes=[], mirror=False, refine=False,
                               refine_masks=False)
    predictor.set_stereo_pair(left, right, Camera.preset("rc_visard"))
    kept_only = predictor.instances(score_threshold=0.0)
    kept_only.instances[:] = 0  # a caller's edit must not reach the cache
    again = predictor.instances(score_threshold=0.0)
    assert again.instances.any()
    predictor._instances_cache = {}
    predictor.half_probabilities()  # every query snapped
    every = predictor.instances(score_threshold=0.0)
    assert np.array_equal(again.instances, every.instances) and np.array_equal(again.scores, every.scores)


def test_a_snapshot_answers_every_read_as_the_predictor_does(stereo_pair):
    """``Predictor.snapshot``: the shipped read (3 inputs, mirrored pair, refinements, mask refiner) as
    one immutable result that gives the Predictor's instances for the default read, a layer and the
    layers' mean, without the caller knowing which inputs were combined or refined."""
    from instr.read.layer_ensemble import ENSEMBLE

    p = Predictor.load("lite")
    p.set_stereo_pair(*stereo_pair, Camera.preset("rc_visard", 640, 480), decode="all")
    read = p.snapshot()
    assert read.sizes_logits is not None and read.refined is not None and read.disagreement is not None
    assert np.array_equal(read.disparity, p.disparity())
    for layer in (None, 0, 2):
        got, want = read.instances(0.5, layer), p.instances(0.5, layer=layer)
        assert np.array_equal(got.instances, want.instances) and np.array_equal(got.query_ids, want.query_ids)
    # the weights read the layers' mean: asking for it by name gives that read, combined over the inputs
    assert p.mask_read == ENSEMBLE and np.array_equal(read.instances(0.5, ENSEMBLE).instances,
                                                      read.instances(0.5).instances)
    assert read.probabilities(None).shape[-2:] == (240, 320)  # the refined masks, at half the input size
    assert read.attention_maps(None, None).shape == read.attention_maps(p.mask_layer, None).shape
