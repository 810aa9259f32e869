"""Camera presets, YAML, scaling, disparity <-> depth and (back-)projection."""

from __future__ import annotations

import numpy as np
import pytest

from instr.camera import Camera, CameraError
from instr.model.correlation import max_disparity_for


def test_stios_presets_scaled_to_network_size():
    rc = Camera.preset("rc_visard", 640, 480)
    assert rc.fx == pytest.approx(541.14) and rc.cx == pytest.approx(320) and rc.cy == pytest.approx(240)
    zed = Camera.preset("zed", 640, 480)
    assert zed.fx == pytest.approx(402.9066, abs=1e-3)
    assert zed.fy == pytest.approx(537.2088, abs=1e-3)
    assert zed.cx == pytest.approx(312.2078, abs=1e-3) and zed.cy == pytest.approx(251.9283, abs=1e-3)
    assert zed.focal_640 * zed.baseline == pytest.approx(48.349, abs=1e-3)


@pytest.mark.parametrize(("name", "d1", "d2"), [("rc_visard", 64.0203, 32.0101), ("zed", 87.9716, 43.9858)])
def test_intrinsics_adaptation_matches_paper(name, d1, d2):
    cam = Camera.preset(name, 1280, 720)  # any size: the focal is taken at 640-px width
    assert max_disparity_for(64, cam.focal_640, cam.baseline) == pytest.approx(d1, abs=1e-3)
    assert max_disparity_for(32, cam.focal_640, cam.baseline) == pytest.approx(d2, abs=1e-3)


def test_adaptation_for_arbitrary_focal_and_baseline():
    # step s = d_max / c_c grows with f*b; z_min = f*b / (4 * d_max) is invariant.
    for f, b in [(300.0, 0.03), (900.0, 0.2)]:
        d = max_disparity_for(64, f, b)
        assert f * b / (4 * d) == pytest.approx(541.14 * 0.065 / (4 * 64))
    with pytest.raises(ValueError):
        max_disparity_for(64, 500.0, 0.0)


def test_yaml_round_trip_and_errors(tmp_path):
    cam = Camera(500.0, 510.0, 320.5, 239.5, 0.1, 640, 480)
    cam.to_yaml(tmp_path / "c.yaml")
    assert Camera.from_yaml(tmp_path / "c.yaml") == cam
    (tmp_path / "nested.yaml").write_text("color: {fx: 1, cx: 2, cy: 3, baseline: 0.1, width: 4, height: 5}\n")
    assert Camera.from_yaml(tmp_path / "nested.yaml").fy == 1
    (tmp_path / "bad.yaml").write_text("fx: [1, 2\n")
    with pytest.raises(CameraError, match=r"cannot read camera file .*bad\.yaml, line 2, column 1: expected ','"):
        Camera.from_yaml(tmp_path / "bad.yaml")
    (tmp_path / "missing.yaml").write_text("fx: 500\n")
    with pytest.raises(CameraError, match="missing"):
        Camera.from_yaml(tmp_path / "missing.yaml")
    (tmp_path / "neg.yaml").write_text("fx: 500\ncx: 1\ncy: 1\nbaseline: -1\nwidth: 4\nheight: 4\n")
    with pytest.raises(CameraError, match="positive"):
        Camera.from_yaml(tmp_path / "neg.yaml")
    with pytest.raises(CameraError, match="not found"):
        Camera.from_yaml(tmp_path / "none.yaml")


def test_depth_from_disparity_handles_zero_and_negative():
    cam = Camera.preset("rc_visard", 640, 480)
    disp = np.array([[35.185, 0.0, -3.0, np.nan]], np.float32)
    depth = cam.disparity_to_depth(disp)
    assert depth[0, 0] == pytest.approx(1.0, abs=1e-3)
    assert (depth[0, 1:] == 0).all()
    assert cam.depth_to_disparity(np.array([[1.0, 0.0]]))[0].tolist() == pytest.approx([35.185, 0], abs=1e-3)


def test_backprojection_round_trip():
    cam = Camera.preset("zed", 736, 414)
    rng = np.random.default_rng(0)
    depth = rng.uniform(0.3, 2.0, (414, 736)).astype(np.float32)
    depth[::7] = 0
    points, pix = cam.backproject(depth)
    assert points.dtype == np.float32 and len(points) == (depth > 0).sum()
    uv = cam.project(points)
    assert np.abs(uv[:, 0] - pix[:, 1]).max() < 1e-3 and np.abs(uv[:, 1] - pix[:, 0]).max() < 1e-3


def test_training_cameras_near_sensors_keep_the_broad_draw_on_even_folders():
    from instr.synth.generate import random_camera, training_camera

    for c in range(8):
        cam = training_camera((33, c), 320, 240, near_sensors=True)
        if c % 2 == 0:  # unchanged: a set rendered without the flag resumes into these folders
            assert cam == random_camera(np.random.default_rng((33, c)), 320, 240)
            continue
        ref = Camera.preset("rc_visard" if c % 4 == 1 else "zed", 320, 240)
        assert abs(cam.focal_640 / ref.focal_640 - 1) <= 0.1 + 1e-9
        assert abs(cam.baseline / ref.baseline - 1) <= 0.1 + 1e-9
        assert abs((cam.fy / cam.fx) / (ref.fy / ref.fx) - 1) <= 0.03 + 1e-9
