"""The classical baseline (SGBM + RANSAC table plane + connected components) and `instr eval` scoring
it beside INSTR on the same frames."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from instr.camera import Camera
from instr.eval.baseline import PlaneBaseline, classical_instances, table_plane
from instr.eval.metrics import gt_masks, stios_scores
from instr.stios import write_camera, write_frame
from instr.synth.generate import render_frame


def test_table_plane_is_found_with_its_normal_towards_the_camera():
    rng = np.random.default_rng(0)
    xy = rng.uniform(-0.3, 0.3, (5000, 2))
    z = 0.8 + 0.3 * xy[:, 1]  # a tilted table in front of the camera
    pts = np.c_[xy, z] + rng.normal(0, 0.001, (5000, 3))
    box = np.c_[rng.uniform(-0.05, 0.05, (800, 2)), rng.uniform(0.6, 0.7, 800)]  # clutter off the plane
    plane = table_plane(np.r_[pts, box], 0.004, 4000, 0)
    n = np.array([0.0, 0.3, -1.0]) / np.hypot(0.3, 1.0)
    assert plane is not None and abs(abs(plane[:3] @ n) - 1) < 1e-3
    assert plane[3] > 0  # the origin (camera) is on the positive side: heights above the table are > 0
    assert np.abs(pts @ plane[:3] + plane[3]).mean() < 0.002


def test_baseline_finds_rendered_objects():
    cam = Camera.preset("rc_visard", 640, 480)
    scores = []
    for seed in (2, 4):  # simple scenes: objects apart on a table
        fr = render_frame(seed, cam)
        inst = classical_instances(fr.left, fr.right, fr.camera)
        assert inst.dtype == np.uint8 and inst.shape == fr.gt.shape and inst.max() >= 1
        scores.append(stios_scores(gt_masks(inst), fr.gt)["iou"])
    assert np.mean(scores) > 0.3, scores


def test_protocol_scores_a_frame_with_nothing_predicted():
    """No instance at all (an empty baseline frame, threshold 1 in the app) scores like one empty mask."""
    gt = np.zeros((4, 5), np.uint8)
    gt[1:3, 1:3] = 1
    none = stios_scores(gt_masks(np.zeros((4, 5), np.uint8)), gt)
    assert none == stios_scores(np.zeros((1, 4, 5), bool), gt) and none["iou"] == 0.0
    assert stios_scores(np.zeros((0, 4, 5), bool), np.zeros((4, 5), np.uint8))["iou"] == 0.0


@pytest.fixture(scope="module")
def small_set(tmp_path_factory):
    root = tmp_path_factory.mktemp("evalset")
    cam = Camera.preset("rc_visard", 640, 480)
    for i, seed in enumerate((2, 3)):
        fr = render_frame(seed, cam)
        write_frame(root, "rc_visard", "surface_00", f"{i:02d}", fr.left, fr.right, fr.gt, fr.depth)
    write_camera(root, "rc_visard", cam)
    return root


def test_eval_scores_the_baseline_beside_instr(small_set, lite_checkpoint):
    from instr.eval.evaluate import evaluate, format_table
    from instr.predictor import Predictor

    res = evaluate(Predictor.load(lite_checkpoint), small_set, "rc_visard", progress=False)
    base = res["baseline"]
    assert res["frames"] == 2 and set(base["per_surface"]) == set(res["per_surface"]) == {"surface_00"}
    assert 0 <= base["miou"] <= 100 and 0 <= base["f1"] <= 100 and "overlap_f" in base["uois"]
    assert all("baseline_iou" in r and "iou" in r for r in res["per_frame"])
    assert base["miou"] == pytest.approx(100 * np.mean([r["baseline_iou"] for r in res["per_frame"]]))
    assert "base mIoU" in format_table(res)
    assert np.isnan(res["disparity"]["instr_agree_epe"])  # no mirrored pass: no agreement figure
    # INSTR is also scored on exactly the pixels SGBM answers, which SGBM's own figure counts
    assert all(r["disp_on_sgbm_pixels"] == r["sgbm_pixels"] < r["disp_pixels"] for r in res["per_frame"])
    assert np.isfinite(res["disparity"]["instr_on_sgbm_epe"]) and "on the pixels SGBM answers" in format_table(res)
    mirrored = evaluate(Predictor.load(lite_checkpoint, mirror=True), small_set, "rc_visard", progress=False,
                        baseline=None)
    assert mirrored["baseline"] is None
    d = mirrored["disparity"]
    assert 0 < d["instr_agree_coverage"] <= 100 and np.isfinite(d["instr_agree_epe"])
    # the figure is the EPE over the object pixels whose two views agree within AGREE_PX
    assert all(r["disp_agree_pixels"] <= r["disp_pixels"] for r in mirrored["per_frame"])
    assert "where its two views agree within 2 px" in format_table(mirrored)


def test_cli_eval_json_has_the_baseline(small_set, lite_checkpoint, tmp_path):
    out = tmp_path / "eval.json"
    res = subprocess.run([sys.executable, "-m", "instr.cli", "eval", "--data", small_set, "--sensor", "rc_visard",
                          "--weights", lite_checkpoint, "--json", out], capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    data = json.loads(out.read_text())
    assert data["baseline"]["method"].startswith("SGBM") and "miou" in data["baseline"]
    assert "classical baseline" in res.stdout
    assert PlaneBaseline().to_dict()["min_height"] > 0


def test_table_flatness_is_zero_on_gt_depth_and_grows_with_noise():
    """The point-cloud flatness metric of instr eval, on a rendered frame's gt depth."""
    import numpy as np

    from instr.camera import Camera
    from instr.eval.metrics import table_flatness
    from instr.synth.generate import render_frame

    cam = Camera.preset("rc_visard", 320, 240)
    fr = render_frame(900 * 1_000_003, cam, "val")
    exact = table_flatness(fr.depth, fr.depth, fr.gt, cam)
    assert exact["pixels"] > 1000 and exact["plane_rms_m"] < 0.002
    noisy = fr.depth * (1 + np.random.default_rng(0).normal(0, 0.02, fr.depth.shape)).astype(np.float32)
    assert table_flatness(noisy, fr.depth, fr.gt, cam)["plane_rms_m"] > 0.005


def test_table_flatness_at_06_m_uses_the_table_pixels_about_06_m_away():
    """A table tilted away from 0.4 to 1.2 m with the same disparity noise everywhere: the RMS over
    the whole table grows with its far end, the figure at 0.5-0.7 m is that band's own; a table
    nowhere near 0.6 m has none."""
    from instr.camera import Camera
    from instr.eval.metrics import table_flatness

    cam = Camera.preset("rc_visard", 320, 240)
    noise = np.random.default_rng(1).normal(0, 0.5, (240, 320)).astype(np.float32)  # disparity error, px
    gt = np.zeros((240, 320), np.int32)
    # a plane has inverse depth linear in the image coordinates: far at the top, near at the bottom
    rows = 1 / np.linspace(1 / 1.2, 1 / 0.4, 240, dtype=np.float32)[:, None]
    tilted = np.broadcast_to(rows, (240, 320)).copy()
    pred = cam.disparity_to_depth(cam.depth_to_disparity(tilted) + noise)
    res = table_flatness(pred, tilted, gt, cam)
    band = np.abs(tilted - 0.6) <= 0.1
    pts = cam.backproject(np.where(band, pred, 0))[0]
    c = pts.mean(0)
    n = np.linalg.svd(pts - c, full_matrices=False)[2][-1]
    assert res["plane_rms_06_m"] == pytest.approx(float(np.sqrt(np.mean(((pts - c) @ n) ** 2))), rel=1e-4)
    assert res["plane_rms_m"] > 1.1 * res["plane_rms_06_m"]
    far = np.full((240, 320), 1.2, np.float32)
    assert np.isnan(table_flatness(cam.disparity_to_depth(cam.depth_to_disparity(far) + noise), far, gt,
                                   cam)["plane_rms_06_m"])


def test_false_instances_counts_what_is_not_an_object():
    import numpy as np

    from instr.eval.metrics import false_instances

    gt = np.zeros((20, 20), np.uint8)
    gt[:10, :10], gt[:10, 10:] = 1, 2
    pred = np.zeros_like(gt)
    pred[:10, :10] = 1  # object 1
    pred[15:, :] = 2  # background
    pred[5:15, 5:15] = 3  # a quarter on each object, half background: not an object
    assert false_instances(pred, gt) == 2


def test_eval_writes_the_fates_of_every_frame(small_set, lite_checkpoint):
    from instr.eval.evaluate import evaluate, format_table
    from instr.eval.fates import total_counts
    from instr.predictor import Predictor

    res = evaluate(Predictor.load(lite_checkpoint), small_set, "rc_visard", progress=False, baseline=None,
                   with_sgbm=False)
    for r in res["per_frame"]:
        f = r["fates"]
        assert len(f["objects"]) == r["num_gt"] == sum(f["counts"]["objects"].values())
        assert len(f["predictions"]) == r["num_pred"] == sum(f["counts"]["predictions"].values())
    assert res["fates"] == total_counts(res["per_frame"])
    assert "objects: " in format_table(res) and "predictions: " in format_table(res)
