"""The mirrored pass (instr/read/mirror.py): the geometry of the mirrored pair, the warp back to the left
view, and how a predictor reads it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from instr.model.preprocess import preprocess
from instr.predictor import Predictor
from instr.read.layer_ensemble import ENSEMBLE, match_queries, matched_mean
from instr.read.mirror import disagreement, mirrored_inputs, mirrored_pair, second_estimate, to_left_view
from instr.stios import StiosDataset

DEMO = Path(__file__).resolve().parent.parent / "assets" / "demo"


def test_the_mirrored_pair_is_both_views_flipped_and_swapped():
    left = np.arange(2 * 5 * 3, dtype=np.uint8).reshape(2, 5, 3)
    right = left + 100
    ml, mr = mirrored_pair(left, right)
    assert np.array_equal(ml, right[:, ::-1]) and np.array_equal(mr, left[:, ::-1])
    assert ml.flags.c_contiguous and mr.flags.c_contiguous
    # a point at left x = 7 with disparity 3 sits at right x = 4; mirrored (width 10) the new left view
    # has it at 9 - 4 = 5 and the new right view at 9 - 7 = 2: disparity 3 again, positive
    w, d = 10, 3
    x_left = 7
    assert (w - 1 - (x_left - d)) - (w - 1 - x_left) == d


@pytest.mark.parametrize("image_size", [(480, 640), (1242, 2208), (375, 450), (500, 667)])
def test_the_mirrored_inputs_are_the_mirrored_pair_preprocessed_bit_for_bit(image_size):
    """The predictor flips the preprocessed views instead of resizing the flipped ones: the same bits
    at every network input size, from even and odd, integer and fractional scale factors."""
    rng = np.random.default_rng(3)
    left, right = (rng.integers(0, 256, (*image_size, 3), dtype=np.uint8) for _ in range(2))
    for size in [(240, 320), (192, 256), (288, 384)]:
        ml, mr = mirrored_inputs(preprocess(left, size), preprocess(right, size))
        want_l, want_r = (preprocess(v, size) for v in mirrored_pair(left, right))
        assert torch.equal(ml, want_l) and torch.equal(mr, want_r)


def test_maps_of_the_mirrored_pair_land_where_the_disparity_says():
    """A blob at right-view column 10, read on the mirrored pair (where it is at w-1-10), comes back
    at left-view column 10 + d; left columns whose match lies left of the right view take its edge."""
    h, w, d = 4, 32, 6.0
    right_view = torch.zeros(1, h, w)
    right_view[0, :, 10] = 1.0
    mirrored = right_view.flip(-1)
    out = to_left_view(mirrored, torch.full((h, w), d))
    assert torch.allclose(out[0, :, 16], torch.ones(h)) and out[0].sum().item() == h
    half = to_left_view(mirrored, torch.full((h, w), d + 0.5))  # sub-pixel: split between two columns
    assert torch.allclose(half[0, :, 16], torch.full((h,), 0.5)) and torch.allclose(half[0, :, 17], torch.full((h,), 0.5))
    edge = torch.arange(w, dtype=torch.float32).expand(h, w)[None].flip(-1)  # the right view's column index
    assert torch.allclose(to_left_view(edge, torch.full((h, w), d))[0, 0, :3], torch.zeros(3))


def test_the_second_estimate_is_the_right_views_disparity_at_each_match():
    """Right-view disparity 5 everywhere, left-view disparity 3: left pixels x >= 3 match inside the
    right view and get 5; x < 3 match left of it and keep their own 3."""
    h, w = 2, 12
    right_view = torch.full((1, 1, h, w), 5.0)
    out = second_estimate(right_view.flip(-1), torch.full((1, 1, h, w), 3.0), 1.0)
    assert torch.equal(out[0, 0, :, 3:], torch.full((h, w - 3), 5.0))
    assert torch.equal(out[0, 0, :, :3], torch.full((h, 3), 3.0))
    half = second_estimate(right_view.flip(-1), torch.full((1, 1, h, w), 1.5), 2.0)  # 3 px at 2 px per unit
    assert torch.equal(half[0, 0, :, :3], torch.full((h, 3), 1.5)) and torch.equal(half[0, 0, :, 3:], torch.full((h, w - 3), 5.0))


def test_a_predictor_averages_the_mirrored_read_into_its_default_read(lite_checkpoint, stereo_pair):
    """mirror=True: the disparity is the mean of the main pass's and the mirrored pass's right-view
    estimate at x - d (the main one alone where that falls outside the right view), and the default
    read the matched mean of the main read and the mirrored pair's read warped with that disparity;
    explicit layers and attention are the main input's."""
    left, right = stereo_pair
    main = Predictor.load(lite_checkpoint, input_size=(96, 128), layer=ENSEMBLE)
    both = Predictor.load(lite_checkpoint, input_size=(96, 128), layer=ENSEMBLE, mirror=True)
    flipped = Predictor.load(lite_checkpoint, input_size=(96, 128), layer=ENSEMBLE)
    main.set_stereo_pair(left, right)
    both.set_stereo_pair(left, right)
    flipped.set_stereo_pair(*mirrored_pair(left, right))
    d_main, d_flip = main._out.disparity[0], flipped._out.disparity[0]  # (1, 96, 128) network units
    to_px = main._disparity_scale() * d_main.shape[-1] / 640
    px = d_main[0] * to_px
    inside = torch.arange(px.shape[-1], dtype=px.dtype) - px >= 0  # elsewhere no second estimate
    fused = 0.5 * (d_main + torch.where(inside, to_left_view(d_flip, px), d_main))
    assert torch.allclose(both._out.disparity[0], fused, atol=1e-5)
    assert both.disparity().shape == (480, 640) and not np.array_equal(both.disparity(), main.disparity())
    warped = to_left_view(torch.from_numpy(flipped.logits()), fused[0] * to_px)
    want = matched_mean(torch.from_numpy(main.logits()), [warped])
    assert torch.allclose(torch.from_numpy(both.logits()), want, atol=1e-4)
    # the main input's, up to the rounding of running the mirrored pair in the same batch
    assert np.allclose(both.logits(ENSEMBLE), main.logits(), atol=1e-4)
    assert np.allclose(both.logits(0), main.logits(0), atol=1e-4)
    assert np.allclose(both.attention(), main.attention(), atol=1e-5) and not main.mirror and both.mirror


def test_exported_weights_carry_the_mirror_choice(lite_checkpoint, tmp_path, capsys):
    from instr.cli import main as cli_main

    out = tmp_path / "mirror.pt"
    assert cli_main(["export-weights", str(lite_checkpoint), str(out), "--mirror"]) == 0
    assert "also mirrored" in capsys.readouterr().out
    assert Predictor.load(out).mirror and not Predictor.load(out, mirror=False).mirror


def test_on_the_shipped_weights_the_mirrored_read_finds_the_same_objects():
    """The flip, swap and warp put the objects back where they are: on a demo frame the main read's
    instances overlap their mirrored counterparts (matched by soft IoU; median IoU > 0.75), far more
    than the mirrored masks left in the right view do."""
    ds = StiosDataset(DEMO, "rc_visard")
    fr = ds.load(ds.frames[0])
    p = Predictor.load("lite", extra_sizes=[], mirror=True)
    p.set_stereo_pair(fr.left, fr.right, fr.camera)
    raw = Predictor.load("lite", extra_sizes=[], mirror=False)
    raw.set_stereo_pair(*mirrored_pair(fr.left, fr.right), fr.camera)
    ref, mirrored = torch.from_numpy(p.logits(p.mask_read)), torch.from_numpy(raw.logits())
    d = p._out.disparity  # both views' mean, in network units: what the masks are warped with
    assert d.shape[-2:] == ref.shape[-2:]
    px = d[0, 0] * p._disparity_scale() * ref.shape[-1] / fr.left.shape[1]
    warped = to_left_view(mirrored, px)
    assert torch.allclose(warped, p._size_reads[0], atol=1e-3)  # float rounding of the px scale
    kept = list(p.instances(0.5).query_ids)
    assert len(kept) >= 4

    def ious(other: torch.Tensor) -> list[float]:
        a, b = torch.sigmoid(ref) > 0.5, torch.sigmoid(other[match_queries(ref, other, 4)]) > 0.5
        return [(a[q] & b[q]).sum().item() / max((a[q] | b[q]).sum().item(), 1) for q in kept]

    good, unwarped = ious(warped), ious(mirrored.flip(-1))
    assert np.median(good) > 0.75 and np.mean(good) > np.mean(unwarped) + 0.4, (good, unwarped)


def test_disagreement_is_the_gap_between_the_estimates_and_nan_where_only_one_exists():
    main = torch.full((3, 8), 2.5)
    second = main + torch.linspace(-1, 1, 8)
    out = disagreement(main, second)
    assert torch.isnan(out[:, :3]).all()  # x - 2.5 < 0 for x <= 2: the match lies left of the right view
    assert torch.allclose(out[:, 3:], (main - second).abs()[:, 3:])


def test_on_the_shipped_weights_disagreement_marks_the_wrong_disparities():
    """On every demo frame with gt depth, pixels whose two views disagree by more than 4 px are
    off by far more than those that agree within 1 px in the network's disparity, which the two
    views estimate (the refinement and the background planes fix many of them: on rc_visard/00 the
    refined map is off by 0.15 px where they disagree); the point cloud can drop them."""
    p = Predictor.load("lite", extra_sizes=[])
    assert p.mirror
    for sensor in ("rc_visard", "zed"):
        ds = StiosDataset(DEMO, sensor)
        for ref in ds.frames:
            fr = ds.load(ref)
            p.set_stereo_pair(fr.left, fr.right, fr.camera)
            dis = p.disparity_disagreement()
            assert dis.shape == fr.left.shape[:2] and np.isnan(dis[:, 0]).all()
            assert 0.02 < np.isnan(dis).mean() < 0.3  # the left band only the left view sees
            err = np.abs(p.network_disparity() - fr.camera.depth_to_disparity(fr.depth))
            agree, apart = dis <= 1, dis > 4
            assert agree.mean() > 0.05 and apart.mean() > 0.02
            assert err[apart].mean() > 1.5 * err[agree].mean(), ref.key
            pts, cols = p.point_cloud(max_disagreement=2.0)
            assert len(pts) == len(cols) == int(((dis <= 2) & (p.depth() > 0)).sum())
    single = Predictor.load("lite", extra_sizes=[], mirror=False)
    single.set_stereo_pair(fr.left, fr.right, fr.camera)
    assert single.disparity_disagreement() is None
    with pytest.raises(ValueError, match="mirrored pass"):
        single.point_cloud(max_disagreement=2.0)
