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


def _download(page, tmp_path, n: int) -> zipfile.ZipFile:
    with page.expect_download(timeout=60000) as dl:
        page.get_by_role("button", name="Download prediction (.zip)").click()
    path = tmp_path / f"{n}_{dl.value.suggested_filename}"
    dl.value.save_as(path)
    return zipfile.ZipFile(path)


def test_the_download_shares_the_failure_and_works_every_time(shipped_app, browser, tmp_path):  # noqa: F811
    """gt, every object's fate, the overlays and the settings are in the zip, after each of three
    rounds of layer, threshold and toggle changes in one session."""
    import json

    from app.scene_view import MEAN_OF_LAYERS

    tabs, url = shipped_app
    page, ui = open_tab(browser, tabs, url)
    page.get_by_text("Display", exact=True).first.click()
    fr = ui.state.frame
    rounds = [("0", 0.3, set()), ("1", 0.6, None), (MEAN_OF_LAYERS, 0.5, set())]
    for n, (layer, threshold, hidden) in enumerate(rounds):
        ui.layer.value, ui.threshold.value = layer, threshold
        b = ui.state.bundle
        inst = b.instances(threshold, ui.settings().layer)
        if hidden is None:  # switch the first instance off, as a user would
            hidden = {int(inst.query_ids[0])}
            page.get_by_text(f"#1 q{int(inst.query_ids[0])} score").click()
        else:
            ui.state.hidden = set(hidden)
        wait_for(lambda h=hidden: ui.state.hidden == h, timeout=10, what="the toggles")
        with _download(page, tmp_path, n) as zf:
            names = set(zf.namelist())
            assert {"gt.png", "fates.json", "objects.csv", "fates.png", "gt_objects.png", "overlay.png",
                    "settings.json", "left_instances.png"} <= names, names
            settings = json.loads(zf.read("settings.json"))
            fates = json.loads(zf.read("fates.json"))
            rows = zf.read("objects.csv").decode().strip().splitlines()
            gt = cv2.imdecode(np.frombuffer(zf.read("gt.png"), np.uint8), cv2.IMREAD_UNCHANGED)
            png = cv2.imdecode(np.frombuffer(zf.read("left_instances.png"), np.uint8), cv2.IMREAD_UNCHANGED)
        assert settings["score_threshold"] == threshold and settings["hidden_queries"] == sorted(hidden)
        assert settings["layer"] == ui.settings().layer and settings["frame"] == fr.key
        assert np.array_equal(gt, fr.gt)
        shown = shown_instances(b.instances(threshold, ui.settings().layer, with_masks=True), hidden)
        assert np.array_equal(png, shown.instances)
        assert sum(fates["counts"]["objects"].values()) == len(np.unique(fr.gt)) - 1
        assert sum(fates["counts"]["predictions"].values()) == len(np.unique(png)) - 1
        assert len(rows) == 1 + len(fates["objects"]) + len(fates["predictions"])
    page.close()


def test_the_frame_saves_to_a_recording_of_what_the_tab_shows_every_time(shipped_app, browser, tmp_path):  # noqa: F811
    """'Save this frame to rerun (.rrd)' after threshold, layer and toggle changes: each file opens with
    rerun's reader and holds the pair, gt, errors, attention and the instances on screen."""
    from .test_rerun import column, entities

    tabs, url = shipped_app
    page, ui = open_tab(browser, tabs, url)
    page.get_by_text("Display", exact=True).first.click()
    fr, b = ui.state.frame, ui.state.bundle
    for n, (layer, threshold) in enumerate((("0", 0.3), ("2", 0.7))):
        ui.layer.value, ui.threshold.value = layer, threshold
        inst = b.instances(threshold, ui.settings().layer, with_masks=True)
        ui.state.hidden = {int(inst.query_ids[0])}
        with page.expect_download(timeout=60000) as dl:
            page.get_by_role("button", name="Save this frame to rerun (.rrd)").click()
        path = tmp_path / f"{n}_{dl.value.suggested_filename}"
        dl.value.save_as(path)
        assert dl.value.suggested_filename == "rc_visard_demo_00.rrd"
        ent = entities(path)
        for name in ("/world/camera/left", "/world/camera/right", "/world/camera/instances", "/world/camera/gt",
                     "/world/points", "/attention/layer_0"):
            assert name in ent, (name, sorted(ent))
        seg = np.array(column(ent["/world/camera/instances"], "SegmentationImage:buffer").to_pylist()[0][0])
        expected = shown_instances(inst, ui.state.hidden).instances
        assert np.array_equal(seg.reshape(expected.shape), expected)
        assert not np.array_equal(expected, fr.gt)  # a real prediction, not the gt copied
    page.close()
