"""The Display tab's download: clicked in a real browser, the zip it saves holds the instances on
screen (threshold, switched-off ones dropped) and ``instr predict``'s other files."""

from __future__ import annotations

import io
import zipfile

import cv2
import numpy as np

from app.download import archive_name, shown_instances
from instr.camera import Camera
from instr.read.postprocess import Instances

from .test_app import open_tab, wait_for
from .test_pixels_cloud import shipped_app  # noqa: F401  (fixture: the app on the shipped weights)


def test_shown_instances_drop_the_hidden_ones_and_renumber():
    ids = np.array([[0, 1, 2], [3, 3, 0]], np.uint8)
    inst = Instances(ids, np.stack([ids == k for k in (1, 2, 3)]), np.array([0.9, 0.8, 0.7], np.float32),
                     np.array([4, 7, 9]))
    out = shown_instances(inst, {7})
    assert out.instances.tolist() == [[0, 1, 0], [2, 2, 0]]
    assert out.query_ids.tolist() == [4, 9] and out.scores.tolist() == [np.float32(0.9), np.float32(0.7)]
    assert out.masks.shape == (2, 2, 3) and (out.masks[1] == (out.instances == 2)).all()
    assert archive_name("rc_visard/demo/00") == "rc_visard_demo_00_prediction.zip"


def test_the_download_button_saves_what_the_tab_shows(shipped_app, browser, tmp_path):  # noqa: F811
    tabs, url = shipped_app
    page, ui = open_tab(browser, tabs, url)
    b = ui.state.bundle
    inst = b.instances(0.5, None)
    assert len(inst.query_ids) >= 4  # the demo frame's objects
    hidden = int(inst.query_ids[0])
    ui.max_disagreement.value = 2.0  # the 3-D view's filter: the PLY leaves those points out too
    page.get_by_text("Display", exact=True).first.click()
    page.get_by_text(f"#1 q{hidden} score").click()  # switch the best instance off, as a user would
    wait_for(lambda: ui.state.hidden == {hidden}, timeout=10, what="the instance switched off")
    with page.expect_download(timeout=60000) as dl:
        page.get_by_role("button", name="Download prediction (.zip)").click()
    path = tmp_path / dl.value.suggested_filename
    dl.value.save_as(path)
    page.close()
    assert path.name == archive_name(ui.state.frame.key)
    with zipfile.ZipFile(path) as zf:
        names = set(zf.namelist())
        assert {"left_instances.png", "left_masks.npz", "left_disparity.npy", "left_disparity.png", "left_depth.npy",
                "left_points.ply", "camera.yaml"} <= names
        png = cv2.imdecode(np.frombuffer(zf.read("left_instances.png"), np.uint8), cv2.IMREAD_UNCHANGED)
        masks = np.load(io.BytesIO(zf.read("left_masks.npz")))
        disparity = np.load(io.BytesIO(zf.read("left_disparity.npy")))
        camera = Camera.from_yaml_text(zf.read("camera.yaml"))
        ply = zf.read("left_points.ply")
    header = ply[:ply.index(b"end_header")].decode()
    vertices = int(next(ln.split()[-1] for ln in header.splitlines() if ln.startswith("element vertex")))
    assert vertices == int(((b.disagreement <= 2.0) & (b.depth > 0)).sum()) < b.depth.size
    expected = shown_instances(b.instances(0.5, None, with_masks=True), {hidden})
    assert np.array_equal(png, expected.instances) and png.max() == len(inst.query_ids) - 1
    assert hidden not in masks["query_ids"].tolist() and len(masks["scores"]) == len(inst.query_ids) - 1
    assert np.array_equal(disparity, b.disparity) and "left_disagreement.npy" in names  # it reads the mirrored pair
    assert camera == b.camera
