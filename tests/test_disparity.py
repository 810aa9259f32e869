"""The correlation read-out and refinement (instr/model/disparity.py), the training log, weight transfer."""

from __future__ import annotations

import math

import pytest
import torch

from instr.checkpoint import transfer_weights
from instr.model.correlation import SubpixelCorrelation
from instr.model.disparity import CostVolumeReadout, DisparityRefinement, RefinedDisparity
from instr.model.presets import build_model
from instr.train.log import append_log, plot_log, read_log, truncate_log


def test_readout_units_follow_the_level_and_input_width():
    """A peaked correlation at channel k reads out k * d_max / (c - 1) level px, in 640-px-width units."""
    r = CostVolumeReadout(channels=25, d_max_train=24.0, stride=4, temperature=1.0)
    corr = torch.full((1, 25, 2, 3), -1e4)
    corr[:, 10] = 1e4
    assert torch.allclose(r(corr, 256), torch.full((1, 1, 2, 3), 10 * 1.0 * 4 * 640 / 256))
    assert torch.allclose(r(corr, 640), torch.full((1, 1, 2, 3), 10 * 4.0))


def test_readout_is_subpixel_between_two_channels():
    r = CostVolumeReadout(channels=5, d_max_train=4.0, stride=1, temperature=1.0)
    corr = torch.full((1, 5, 1, 1), -1e4)
    corr[:, 1] = corr[:, 2] = 0.0  # equal evidence for channels 1 and 2
    assert math.isclose(float(r(corr, 640).detach()), 1.5, rel_tol=1e-6)


def test_new_refinement_stage_passes_the_upsampled_disparity_through():
    stage = DisparityRefinement(8)
    disp = torch.rand(2, 1, 6, 8) * 50
    image = torch.randn(2, 3, 12, 16)
    up = torch.nn.functional.interpolate(disp, size=(12, 16), mode="bilinear", align_corners=False)
    assert torch.allclose(stage(disp, image), up)


def test_refined_disparity_reaches_input_resolution_and_names_its_estimates():
    model = RefinedDisparity([CostVolumeReadout(6, 5.0, 4), CostVolumeReadout(4, 3.0, 8)],
                             [DisparityRefinement(8), DisparityRefinement(4)])
    image = torch.randn(1, 3, 32, 64)
    corrs = [torch.randn(1, 6, 8, 16), torch.randn(1, 4, 4, 8)]
    disp, est = model(corrs, torch.zeros(1, 1, 8, 16), image)
    assert disp.shape == (1, 1, 32, 64)
    assert set(est) == {"corr1", "corr2", "coarse"}
    assert torch.allclose(est["coarse"], est["corr1"])  # a zero head residual


def test_warp_right_undoes_a_known_shift_and_the_stage_reads_it_in_the_right_units():
    from instr.model.disparity import warp_right

    torch.manual_seed(0)
    left = torch.randn(2, 3, 16, 40)
    right = torch.zeros_like(left)
    right[..., :-5] = left[..., 5:]  # a scene 5 px away: left(x) = right(x - 5)
    warped = warp_right(right, torch.full((2, 1, 16, 40), 5.0))
    assert torch.allclose(warped[..., 5:], left[..., 5:], atol=1e-5)
    assert torch.all(warped[..., :4] == 0)  # outside the right view
    half = warp_right(right, torch.full((2, 1, 16, 40), 4.5))  # sub-pixel: the mean of two neighbours
    assert torch.allclose(half[..., 6:-1], 0.5 * (left[..., 6:-1] + left[..., 7:]), atol=1e-5)
    # a warping stage turns disparity units into its own pixels: 5 px at 40 px width is
    # 80 units at 640 for ratio 1, and 40 units for a camera with twice the f*b
    stage = DisparityRefinement(4, warp=True)
    seen = {}
    stage.inp.register_forward_hook(lambda m, i, o: seen.update(x=i[0]))
    for units, ratio in ((80.0, 1.0), (40.0, torch.tensor([2.0, 2.0], dtype=torch.float64))):  # as in training
        stage(torch.full((2, 1, 8, 20), units), left, right, ratio * 40 / 640)
        assert torch.allclose(seen["x"][:, 4:, :, 5:], 0 * left[..., 5:], atol=1e-5)  # image - warped = 0


def test_a_stage_that_gains_the_warp_input_starts_as_the_stage_it_was():
    from instr.checkpoint import transfer_weights

    torch.manual_seed(0)
    old, new = DisparityRefinement(8), DisparityRefinement(8, warp=True)
    with torch.no_grad():
        old.out.weight.normal_()  # a trained stage, not the zero-initialised one
    fresh = transfer_weights(new, old.state_dict())
    assert fresh == [] and torch.all(new.inp.weight[:, 4:] == 0)
    disp, image, right = torch.rand(1, 1, 6, 8) * 50, torch.randn(1, 3, 12, 16), torch.randn(1, 3, 12, 16)
    assert torch.allclose(new(disp, image, right, 0.02), old(disp, image), atol=1e-6)


def test_cosine_correlation_is_bounded():
    corr = SubpixelCorrelation(8, 4, 5, 4.0, normalize=True, match_kernel=3)
    out = corr(torch.randn(2, 8, 6, 10) * 100, torch.randn(2, 8, 6, 10) * 100)
    assert out.abs().max() <= 1 + 1e-5


def test_lite_preset_outputs_disparity_at_input_size_with_estimates():
    model = build_model("lite").eval()
    x = torch.randn(1, 3, 64, 96)
    out = model(x, x, full_res=False)
    assert out.disparity.shape == (1, 1, 64, 96)
    assert out.disparity_estimates["corr1"].shape == (1, 1, 16, 24)


def test_a_masks_only_pass_gives_the_same_masks_and_no_disparity():
    """The Predictor's extra input sizes read masks alone (``disparity=False``): their pass skips the
    disparity decoder and its refinement, and its masks and attention are the full pass's bit for bit."""
    torch.manual_seed(0)
    model = build_model("lite").eval()
    left, right = torch.randn(1, 3, 64, 96), torch.randn(1, 3, 64, 96)
    with torch.inference_mode():
        full = model(left, right, decode="all")
        masks = model(left, right, decode="all", disparity=False)
    assert masks.disparity is None and masks.item(0).disparity is None and not masks.disparity_estimates
    assert full.disparity is not None and torch.equal(masks.logits, full.logits) and masks.layers == full.layers
    assert all(torch.equal(a, b) for a, b in zip(masks.attention, full.attention, strict=True))


def test_transfer_weights_copies_what_fits_and_reports_the_rest():
    old = build_model("lite_scratch")
    new = build_model("lite_scratch")
    with torch.no_grad():
        for p in old.parameters():
            p.fill_(0.5)
    sd = {k: v for k, v in old.state_dict().items() if not k.startswith("query_embed")}
    fresh = transfer_weights(new, sd, skip=("disp_decoder.out_lay.",))
    assert "query_embed.weight" in fresh and "disp_decoder.out_lay.weight" in fresh
    assert torch.all(new.layer1[0].weight == 0.5)
    assert not torch.all(new.query_embed.weight == 0.5)


def test_training_log_appends_truncates_on_resume_and_plots(tmp_path):
    path = tmp_path / "log.csv"
    append_log(path, [{"step": 1, "loss": 3.0, "mask": 2.0, "disp": 10.0}])
    append_log(path, [{"step": 2, "loss": 2.5, "mask": 1.5, "disp": 9.0, "val_miou": 40.0, "val_f1": 55.0,
                       "val_epe": 7.5}, {"step": 3, "loss": 2.0, "mask": 1.0, "disp": 8.0}])
    rows = read_log(path)
    assert [r["step"] for r in rows] == [1, 2, 3] and rows[1]["val_epe"] == 7.5 and "val_miou" not in rows[0]
    truncate_log(path, 2)  # the checkpoint was at step 2: row 3 came from a run that died before saving
    assert [r["step"] for r in read_log(path)] == [1, 2]
    png = plot_log(path, tmp_path / "curve.png")
    assert png.stat().st_size > 5000


def test_plotting_an_empty_log_is_an_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="no training log"):
        plot_log(tmp_path / "none.csv", tmp_path / "x.png")
    (tmp_path / "empty.csv").write_text("step,loss\n")
    with pytest.raises(ValueError, match="no rows"):
        plot_log(tmp_path / "empty.csv", tmp_path / "x.png")


def test_deeper_decoder_starts_as_the_model_it_grows_from(tmp_path):
    """lite_deep from lite weights: decoder layers 0-2 see only what lite's did, so they predict
    exactly what lite did; only the three layers on top start fresh."""
    from instr.checkpoint import save_checkpoint
    from instr.model.presets import get_config
    from instr.train.loop import init_weights

    torch.manual_seed(0)
    lite = build_model("lite").eval()
    save_checkpoint(tmp_path / "lite.pt", lite, {**get_config("lite"), "preset": "lite"})
    deep = build_model("lite_deep").eval()
    fresh = init_weights(deep, tmp_path / "lite.pt")
    assert fresh and all(k.startswith(("transformer.decoder.layers.3.", "transformer.decoder.layers.4.",
                                       "transformer.decoder.layers.5.")) for k in fresh)
    x, y = torch.randn(1, 3, 64, 96), torch.randn(1, 3, 64, 96)
    with torch.no_grad():
        a, b = deep(x, y, decode=[0, 1, 2], full_res=False), lite(x, y, decode=[0, 1, 2], full_res=False)
    assert torch.equal(a.logits, b.logits) and torch.equal(a.disparity, b.disparity)
    assert len(deep.transformer.decoder.layers) == 6
