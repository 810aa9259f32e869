"""Photometric disparity refinement (instr/read/photometric.py): it finds the true match near a wrong
prior on a rendered frame, keeps the prior where it cannot, and how predictors and the CLI use it."""

from __future__ import annotations

import json

import numpy as np
import pytest

from instr.camera import Camera
from instr.cli import main as cli_main
from instr.predictor import Predictor
from instr.read.background_planes import complete_background
from instr.read.photometric import RefineSettings, refine_disparity, search_disparity, to_gray


@pytest.fixture(scope="module")
def rendered():
    from instr.synth.generate import render_frame

    return render_frame(11, Camera.preset("rc_visard", 640, 480))


def test_a_prior_a_few_pixels_off_moves_onto_the_rendered_frames_true_disparity(rendered):
    fr = rendered
    gt = fr.camera.depth_to_disparity(fr.depth)
    xs = np.arange(gt.shape[1])[None]
    prior = (gt + 2.5 + 0.5 * np.sin(xs / 30.0)).astype(np.float32)  # off by 2-3 px, smoothly, as a network is
    refined, moved = refine_disparity(to_gray(fr.left), to_gray(fr.right), prior)
    valid = gt > 0
    before = np.abs(prior - gt)[valid & moved]
    after = np.abs(refined - gt)[valid & moved]
    assert moved[valid].mean() > 0.4  # the rest: faint texture under sensor noise (ZNCC < 0.5)
    assert np.median(before) > 2.0 and np.median(after) < 0.3  # sub-pixel, and onto the match
    assert np.array_equal(refined[~moved], prior[~moved])  # where it did not move, the prior stays


def test_blank_views_and_priors_beyond_the_search_keep_the_prior(rendered):
    fr = rendered
    blank = np.full(fr.left.shape[:2], 128, np.float32)
    prior = np.full(blank.shape, 20.0, np.float32)
    refined, moved = refine_disparity(blank, blank, prior)
    assert not moved.any() and np.array_equal(refined, prior)
    gt = fr.camera.depth_to_disparity(fr.depth)
    far = (gt + 30).astype(np.float32)  # the match lies 30 px away, beyond the 8 px searched
    refined, moved = refine_disparity(to_gray(fr.left), to_gray(fr.right), far)
    assert moved[gt > 0].mean() < 0.2  # some patches look alike by chance; none moves past the search
    assert np.abs(refined - far).max() <= 8.5


def test_a_crop_of_the_left_view_searches_as_the_whole_view_does(rendered):
    """search_disparity on a left crop from column x0 against the right view's full rows gives
    what the full search gives there, wherever the crop holds a pixel's whole patch and the
    speckle check's neighbourhood (the objects' planes search such crops)."""
    fr = rendered
    left, right = to_gray(fr.left), to_gray(fr.right)
    prior = (fr.camera.depth_to_disparity(fr.depth) + 1.5).astype(np.float32)
    full = search_disparity(left, right, prior, 4)
    y0, y1, x0, x1 = 150, 300, 200, 420
    crop = search_disparity(left[y0:y1, x0:x1], right[y0:y1], prior[y0:y1, x0:x1], 4, x0=x0)
    m = 6 + 2  # half a patch and the speckle median's reach
    inner = (slice(y0 + m, y1 - m), slice(x0 + m, x1 - m))
    assert crop.accepted[m:-m, m:-m].mean() > 0.4
    np.testing.assert_array_equal(crop.accepted[m:-m, m:-m], full.accepted[inner])
    np.testing.assert_allclose(crop.refined[m:-m, m:-m], full.refined[inner], atol=1e-4)


def test_nan_priors_stay_nan_and_settings_round_trip_through_a_config():
    left = np.random.default_rng(1).uniform(0, 255, (40, 60)).astype(np.float32)
    prior = np.full(left.shape, 3.0, np.float32)
    prior[5, 7] = np.nan
    refined, moved = refine_disparity(left, left, prior)
    assert np.isnan(refined[5, 7]) and not moved[5, 7]
    s = RefineSettings(radius=6, window=11, min_zncc=0.6, min_texture=1.5)
    assert RefineSettings.from_config(s.to_config()) == s
    assert RefineSettings.from_config(True) == RefineSettings()
    assert RefineSettings.from_config(False) is None and RefineSettings.from_config(None) is None


def test_a_predictor_refines_when_its_weights_or_the_caller_say_so(lite_checkpoint, stereo_pair):
    left, right = stereo_pair
    plain = Predictor.load(lite_checkpoint)
    assert plain.refine is None  # a random checkpoint's config stores no refinement
    plain.set_stereo_pair(left, right)
    net = plain.disparity()
    refined = Predictor.load(lite_checkpoint, refine=True)
    assert refined.refine == RefineSettings()
    refined.set_stereo_pair(left, right)
    d = refined.disparity()
    gl, gr = to_gray(left), to_gray(right)
    found = search_disparity(gl, gr, net, 8)
    assert np.array_equal(found.refined, refine_disparity(gl, gr, net)[0])
    # then the background planes complete the pixels no mask claims (instr/read/background_planes.py)
    expected, planar = complete_background(gl, gr, net, found, refined.unclaimed_pixels())
    assert np.array_equal(d, expected) and not np.array_equal(d, net)
    assert np.array_equal(refined.planar_pixels(), planar)
    assert np.array_equal(refined.matched_pixels(), found.accepted) and plain.matched_pixels() is None
    assert np.array_equal(refined.network_disparity(), net)  # the map before the refinement
    assert np.array_equal(plain.network_disparity(), net)
    d[:] = 0  # callers get a copy of the cached map
    assert np.array_equal(refined.disparity(), expected)
    assert np.array_equal(refined.depth(), refined.camera.disparity_to_depth(expected))


def test_export_stores_the_refinement_and_eval_reports_it(lite_checkpoint, tmp_path, capsys):
    from instr.stios import write_camera, write_frame
    from instr.synth.generate import render_frame

    out = tmp_path / "refined.pt"
    assert cli_main(["export-weights", str(lite_checkpoint), str(out), "--refine"]) == 0
    assert "refined photometrically" in capsys.readouterr().out
    assert Predictor.load(out).refine == RefineSettings()
    assert Predictor.load(out, refine=False).refine is None
    cam = Camera.preset("rc_visard", 640, 480)
    fr = render_frame(3, cam)
    write_camera(tmp_path / "data", "rc_visard", cam)
    write_frame(tmp_path / "data", "rc_visard", "surface_00", "00", fr.left, fr.right, fr.gt, fr.depth)
    res_json = tmp_path / "res.json"
    assert cli_main(["eval", "--data", str(tmp_path / "data"), "--sensor", "rc_visard", "--weights", str(out),
                     "--json", str(res_json), "--no-baseline", "--no-sgbm", "--input-size", "192x256",
                     "--extra-sizes", "none", "--no-mirror"]) == 0
    printed = capsys.readouterr().out
    assert "disparity refined photometrically (radius 8 px, window 13, up to 3 background planes)" in printed
    assert "the network's own disparity, before the photometric refinement" in printed
    res = json.loads(res_json.read_text())
    assert res["refine"] == RefineSettings().to_config()
    plain_json = tmp_path / "plain.json"  # the same frame unrefined: its EPE is the network figure above
    assert cli_main(["eval", "--data", str(tmp_path / "data"), "--sensor", "rc_visard", "--weights", str(out),
                     "--json", str(plain_json), "--no-baseline", "--no-sgbm", "--input-size", "192x256",
                     "--extra-sizes", "none", "--no-mirror", "--no-refine"]) == 0
    plain = json.loads(plain_json.read_text())
    assert plain["refine"] is None and np.isnan(plain["disparity"]["instr_network_epe"])
    assert res["disparity"]["instr_network_epe"] == pytest.approx(plain["disparity"]["instr_epe"], rel=1e-6)
    # instr predict writes the network's map beside the refined one, and only when it refines
    surface = tmp_path / "data" / "rc_visard" / "surface_00"
    lpath, rpath = next((surface / "left_rgb").iterdir()), next((surface / "right_rgb").iterdir())
    for flag, written in (("--refine", True), ("--no-refine", False)):
        pdir = tmp_path / f"pred{flag}"
        assert cli_main(["predict", str(lpath), str(rpath), "--weights", str(out), "--out", str(pdir), flag,
                         "--input-size", "192x256", "--extra-sizes", "none", "--no-mirror"]) == 0
        assert (pdir / f"rc_visard_surface_00_{lpath.stem}_network_disparity.npy").exists() == written
    net = np.load(tmp_path / "pred--refine" / f"rc_visard_surface_00_{lpath.stem}_network_disparity.npy")
    assert np.array_equal(net, np.load(tmp_path / "pred--no-refine" / f"rc_visard_surface_00_{lpath.stem}_disparity.npy"))


def test_the_shipped_weights_refine_and_it_lowers_the_object_error_on_every_demo_frame():
    """The shipped read refines (its config says so) and, on each demo frame with gt depth, the
    refined disparity has a lower object EPE than the network's own (measured: 0.28-9.13 against
    0.87-9.60 px; the frames were not used to choose the refinement)."""
    from pathlib import Path

    from instr.eval.metrics import disparity_errors
    from instr.stios import StiosDataset

    shipped = Predictor.load("lite")
    assert shipped.refine == RefineSettings()
    network = Predictor.load("lite", refine=False)
    demo = StiosDataset(Path(__file__).resolve().parent.parent / "assets" / "demo")
    ratios = []
    for fr in demo.labelled_frames():
        network.set_stereo_pair(fr.left, fr.right, fr.camera)
        net = network.disparity()
        refined, _ = refine_disparity(to_gray(fr.left), to_gray(fr.right), net, shipped.refine)
        gt = fr.camera.depth_to_disparity(fr.depth)
        before = disparity_errors(net, gt, fr.gt > 0)["epe"]
        after = disparity_errors(refined, gt, fr.gt > 0)["epe"]
        assert after < before, fr.ref.key
        ratios.append(after / before)
    assert len(ratios) >= 4 and np.mean(ratios) < 0.8
