"""The viser app: server-side logic through real handles, and real-browser flows (Debian Chromium)."""

from __future__ import annotations

import socket
import time

import numpy as np
import pytest

from app import compose, fate_view
from app.image_plane import PLANE_WXYZ, ImagePlane
from app.inference import ModelService, PredictionBundle
from app.main import DEMO, build_server
from app.scene_view import panel_layout
from app.state import AppContext, eval_key
from instr.camera import Camera
from instr.predictor import Predictor
from instr.read.postprocess import token_coverage
from instr.stios import StiosDataset

from .conftest import ARGS, CHROMIUM  # noqa: F401  (re-exported for the other browser tests)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(cond, timeout: float = 60.0, what: str = "condition"):
    t0 = time.time()
    while time.time() - t0 < timeout:
        value = cond()
        if value:
            return value
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}")


def open_tab(browser, tabs: dict, url: str, **page_args):
    """A new page on the app, its tab's UI once the first prediction is drawn: (page, ui)."""
    page = browser.new_page(**page_args)
    before = set(tabs)
    page.goto(url)
    ui = wait_for(lambda: next((tabs[k] for k in tabs if k not in before), None), what="a new tab")
    wait_for(lambda: prediction_drawn(ui), what="prediction")
    return page, ui


def prediction_drawn(ui) -> bool:
    """The tab's chosen read is drawn and its figures are written (it is published before that)."""
    return ui.settled()


@pytest.fixture(scope="module")
def app_server(lite_checkpoint):
    ctx = AppContext(ModelService(Predictor.load(lite_checkpoint)), {"demo": StiosDataset(DEMO)})
    port = free_port()
    server, tabs = build_server(ctx, "127.0.0.1", port)
    yield server, tabs, f"http://127.0.0.1:{port}", ctx
    server.stop()


def test_image_plane_maps_rows_down_and_round_trips():
    shape = (480, 640)
    plane = panel_layout(shape)["left"]
    left, right, bottom, top = plane.bounds
    # a ray straight down the z axis through the top-left quarter point: row 120 is in the top half
    u, v = plane.pixel_from_ray((left + 0.25, top - 0.1875, 2.0), (0, 0, -1))
    assert u == pytest.approx(159.5, abs=1e-6) and v == pytest.approx(119.5, abs=1e-6)
    assert plane.pixel_from_ray((50, 50, 1), (0, 0, -1)) is None
    # an oblique ray from a camera off to the side, and a drag point on a camera-facing plane
    for u, v in [(0, 0), (639, 479), (100.25, 400.5)]:
        world = np.array(plane.world_from_pixel(u, v))
        cam = np.array([0.7, -0.4, 1.5])
        assert plane.pixel_from_ray(cam, world - cam) == pytest.approx((u, v), abs=1e-6)
        on_view_plane = cam + 0.6 * (world - cam)
        assert plane.pixel_from_view_point(cam, on_view_plane) == pytest.approx((u, v), abs=1e-6)
    # the drawn plane is turned so that texture row 0 (local -y) is at world +y
    w, x, y, z = PLANE_WXYZ
    assert (w, x, y, z) == (0.0, 1.0, 0.0, 0.0)
    big = ImagePlane((3.0, -2.0), 2.0, (1242, 2208))
    assert big.pixel_from_world(big.world_from_pixel(2207, 1241)) == pytest.approx((2207, 1241))


def test_frame_scores_follow_the_protocol_and_are_memoised():
    from instr.camera import Camera
    from instr.eval.metrics import stios_scores

    gt = np.zeros((32, 48), np.uint8)
    gt[4:12, 4:20], gt[16:28, 24:44] = 1, 2
    logits = np.full((2, 3, 32, 48), -8.0, np.float32)
    logits[:, 0][:, gt == 1] = 8.0  # query 0 finds object 1; query 1 finds half of object 2
    logits[:, 1, 16:28, 24:34] = 8.0
    b = PredictionBundle(np.zeros((32, 48, 3), np.uint8), np.zeros((32, 48, 3), np.uint8), Camera.preset("zed", 48, 32),
                         logits, np.zeros((2, 1, 3, 1, 1), np.float32), np.zeros((32, 48)), np.zeros((32, 48)),
                         latency_ms=1.0)
    sc = b.frame_scores(gt, -1)
    want = stios_scores(1 / (1 + np.exp(-logits[1])) >= 0.5, gt)
    assert sc["iou"] == pytest.approx(want["iou"]) and 0.5 < sc["iou"] < 1
    assert b.frame_scores(gt, 1) is sc  # same layer and gt: no recomputation
    gt2 = gt.copy()
    gt2[16:28, 34:44] = 0  # an edited gt is scored afresh
    assert b.frame_scores(gt2, 1)["iou"] == pytest.approx(1.0, abs=1e-6)


def test_shown_instances_are_the_predictors_snapped_and_filtered_ones():
    from instr.read.postprocess import default_min_area

    ds = StiosDataset(DEMO, "rc_visard")
    fr = ds.load(ds.frames[1])
    service = ModelService(Predictor.load("lite"))  # the shipped weights: random ones need not find anything
    b = service.predict(fr.left, fr.right, fr.camera)
    p = service.predictor
    assert b.guide is not None and b.guide.shape == (240, 320)
    shown, want = b.instances(0.5), p.instances(0.5)
    assert np.array_equal(shown.instances, want.instances) and np.array_equal(shown.query_ids, want.query_ids)
    everything = p.instances(0.5, min_area=0)
    areas = np.bincount(shown.instances.ravel())[1:]
    assert len(areas) and areas.min() >= default_min_area((480, 640)) and everything.instances.max() >= shown.instances.max()


def test_mean_of_all_layers_in_the_app_is_the_predictors_ensemble(lite_checkpoint, stereo_pair):
    """The "Decoder layer" choice "mean of all" reads the matched mean of every layer (the instances
    Predictor.instances(layer=ENSEMBLE) gives) and shows its reference layer's attention."""
    from app.scene_view import MEAN_OF_LAYERS, layer_label, layer_value
    from instr.read.layer_ensemble import ENSEMBLE

    assert layer_value(MEAN_OF_LAYERS) == ENSEMBLE and layer_label(ENSEMBLE) == MEAN_OF_LAYERS
    assert layer_value(layer_label(2)) == 2
    service = ModelService(Predictor.load(lite_checkpoint))
    p = service.predictor
    b = service.predict(*stereo_pair, Camera.preset("rc_visard", 640, 480))
    assert b.mask_read == p.mask_read == p.mask_layer  # these weights read one layer by default
    for k in (ENSEMBLE, 0):
        want = p.instances(0.3, layer=k)
        got = b.instances(0.3, k)
        assert np.array_equal(got.instances, want.instances) and np.array_equal(got.query_ids, want.query_ids)
    assert np.array_equal(b.attention_maps(ENSEMBLE, None), b.attention_maps(p.mask_layer, None))
    assert np.array_equal(b.layer_logits(ENSEMBLE), p.logits(ENSEMBLE))  # random weights: scores, not instances


def test_weights_extra_sizes_are_the_apps_default_network_input(lite_checkpoint, stereo_pair, tmp_path):
    """Weights that average masks over extra network inputs offer that as the first "Network input"
    choice; the shown instances are then the Predictor's default read, and a single size reads one."""
    from instr.cli import main as cli_main

    out = tmp_path / "sizes.pt"
    assert cli_main(["export-weights", str(lite_checkpoint), str(out), "--extra-sizes", "192x256"]) == 0
    service = ModelService(Predictor.load(out))
    choices = service.input_choices
    assert [c.label for c in choices] == ["240x320+192x256", "240x320", "192x256", "288x384"]
    cam = Camera.preset("rc_visard", 640, 480)
    b = service.predict(*stereo_pair, cam)
    p = service.predictor
    assert b.network.sizes == ((240, 320), (192, 256)) and b.sizes_logits is not None
    assert np.array_equal(b.sizes_logits, p.logits()) and not np.array_equal(b.sizes_logits, p.logits(p.mask_layer))
    assert np.array_equal(b.instances(0.0).instances, p.instances(0.0).instances)
    assert np.array_equal(b.instances(0.0, 0).instances, p.instances(0.0, layer=0).instances)
    single = service.predict(*stereo_pair, cam, choices[1])
    assert single.sizes_logits is None and single.network.sizes == ((240, 320),) and p.extra_sizes == []
    assert service.predict(*stereo_pair, cam).network == choices[0]  # None: the default again
    one = ModelService(Predictor.load(out, extra_sizes=[]))  # instr-app --extra-sizes none
    assert [c.label for c in one.input_choices] == ["240x320", "192x256", "288x384"]
    # with the mirrored pass (the shipped lite's read) the default names it, and a single size drops it
    mirrored = ModelService(Predictor.load(out, extra_sizes=[], mirror=True))
    labels = [c.label for c in mirrored.input_choices]
    assert labels == ["240x320+mirrored", "240x320", "192x256", "288x384"]
    b = mirrored.predict(*stereo_pair, cam)
    assert b.network.mirror and np.array_equal(b.sizes_logits, mirrored.predictor.logits())
    plain = mirrored.predict(*stereo_pair, cam, mirrored.input_choices[1])
    assert plain.sizes_logits is None and not mirrored.predictor.mirror
    # with the photometric refinement (the shipped lite's too) the default names it, and the second
    # choice is the same read without it: the network's own disparity, the masks unchanged
    refined = ModelService(Predictor.load(out, extra_sizes=[], mirror=True, refine=True))
    labels = [c.label for c in refined.input_choices]
    assert labels == ["240x320+mirrored+refined", "240x320+mirrored", "240x320", "192x256", "288x384"]
    b = refined.predict(*stereo_pair, cam)
    unrefined = refined.predict(*stereo_pair, cam, refined.input_choices[1])
    assert b.network.refine and not unrefined.network.refine and refined.predictor.refine is None
    assert np.array_equal(b.sizes_logits, unrefined.sizes_logits)
    assert not np.array_equal(b.disparity, unrefined.disparity)
    assert np.array_equal(b.depth, b.camera.disparity_to_depth(b.disparity))


def test_gallery_and_overlays_shapes(stereo_pair):
    left, _ = stereo_pair
    maps = np.random.default_rng(0).random((15, 6, 8)).astype(np.float32)
    g = compose.attention_gallery(left, maps, {0, 3})
    assert g.shape[2] == 3 and g.shape[1] == 5 * (192 + 4) and g.shape[0] == 3 * (144 + 4)
    fitted = compose.fit_into(g, (480, 640))  # the gallery fills a panel of the frame's aspect
    assert fitted.shape == (768, 1024, 3)
    bar = compose.colorbar(10.0, 50.0, "px")
    assert bar.shape[2] == 3 and (bar[4:30, 10:-10].std(axis=(0, 2)) > 0).all()  # a real gradient
    # a 240x320 input gives an 8x10 grid of 32-px tokens covering 256 rows: the last token row
    # lies over image rows 448-479 (of 480), not 420-479
    assert token_coverage((240, 320), (8, 10)) == (0.9375, 1.0)
    assert token_coverage((480, 640), (30, 40)) == (1.0, 1.0) == token_coverage((192, 256), (6, 8))
    one = np.zeros((8, 10), np.float32)
    one[7, 4] = 1.0
    dark = np.zeros((480, 640, 3), np.uint8)
    def onset(coverage):  # first image row at half the brightest
        rows = compose.attention_overlay(dark, one, 1.0, coverage).max(axis=(1, 2)).astype(int)
        return int(np.argmax(rows >= rows.max() / 2))

    assert onset(token_coverage((240, 320), (8, 10))) - onset((1.0, 1.0)) == pytest.approx(28, abs=3)
    from app.fate_view import FATE_COLORS, fate_overlay
    from instr.eval.fates import object_fates

    pred, gt = np.zeros((480, 640), np.uint8), np.zeros((480, 640), np.uint8)
    pred[100:200, 100:200] = 1  # on no object: a false detection, filled blue inside its white outline
    err = fate_overlay(left, pred, gt, object_fates(pred, gt))
    inside = err[120:180, 120:180].reshape(-1, 3).astype(float)
    assert np.abs(inside - (0.4 * 0.45 * left[120:180, 120:180].reshape(-1, 3) + 0.6 * np.array(FATE_COLORS["false"]))).max() <= 1
    assert (err[100, 150] == 255).all() and (err[300, 300] <= left[300, 300]).all()


def test_end_to_end_flow_in_browser(app_server, browser, tmp_path):
    server, tabs, url, ctx = app_server
    page = browser.new_page(viewport={"width": 1280, "height": 800})
    page.goto(url)
    ui = wait_for(lambda: next(iter(tabs.values()), None), what="a tab")
    wait_for(lambda: prediction_drawn(ui), what="the first prediction")
    assert ui.sensor.value == "rc_visard" and ui.state.frame.gt is not None
    first = ui.state.bundle
    assert first.logits.shape[0] == ctx.service.num_layers
    # load another demo scene through the GUI handle (runs the same callbacks as the browser)
    ui.frame.value = "01"
    wait_for(lambda: prediction_drawn(ui) and ui.state.bundle is not first, what="second prediction")
    assert ui.state.frame.key == "rc_visard/demo/01"
    # change the attention query: the attention plane is redrawn with that query's map
    ui.query.value = 7
    assert ui.settings().query == 7
    # switch to the point cloud by clicking in the real page
    page.get_by_text("3D", exact=True).first.click()
    page.get_by_role("button", name="3D").click()
    wait_for(lambda: ui.settings_mode == "3D", what="3-D mode")
    ui.cloud_colors.value = "instances"  # instance-coloured cloud
    ui.reference_cloud.value = "gt"
    time.sleep(1.0)
    shot = tmp_path / "app.png"
    page.screenshot(path=str(shot))
    import cv2

    img = cv2.imread(str(shot))
    assert img is not None and img.std() > 5, "screenshot is blank"
    assert "instances" in ui.metrics.content and " ms at 240x320" in ui.metrics.content  # the lite default
    page.close()


def test_bad_upload_notifies_and_server_keeps_running(app_server, browser):
    server, tabs, url, ctx = app_server
    page, ui = open_tab(browser, tabs, url)
    ui.state.upload_left = np.zeros((100, 120, 3), np.uint8)
    ui.state.upload_right = np.zeros((90, 120, 3), np.uint8)
    page.get_by_role("button", name="Run on uploaded pair").click()
    page.get_by_text("Mismatched pair").wait_for(timeout=10000)
    ui.state.upload_right = np.zeros((100, 120, 3), np.uint8)
    huge = np.zeros((5000, 200, 3), np.uint8)
    ui.state.upload_left = ui.state.upload_right = huge
    page.get_by_role("button", name="Run on uploaded pair").click()
    page.get_by_text("Prediction failed").wait_for(timeout=10000)
    ui.frame.value = "02"  # still serving
    wait_for(lambda: ui.state.frame.key == "rc_visard/demo/02" and prediction_drawn(ui), what="recovery")
    page.close()


def test_eight_tabs_each_with_own_state(app_server, browser):
    server, tabs, url, ctx = app_server
    before = set(tabs)
    context = browser.new_context()
    pages = [context.new_page() for _ in range(8)]
    for p in pages:
        p.goto(url)
    new = wait_for(lambda: [tabs[k] for k in tabs if k not in before] if len(set(tabs) - before) >= 8 else None,
                   timeout=120, what="8 tabs")
    wait_for(lambda: all(prediction_drawn(t) for t in new), timeout=180, what="8 predictions")
    new[0].opacity.value = 0.9
    assert new[1].opacity.value == 0.5 and len({id(t.state) for t in new}) == 8
    context.close()


def test_a_frame_without_gt_depth_gets_sgbm_as_its_reference(app_server, browser):
    server, tabs, url, ctx = app_server
    page, ui = open_tab(browser, tabs, url)
    ui.sensor.value = "middlebury"  # no gt depth: SGBM fills the reference panel
    wait_for(lambda: ui.state.frame.key.startswith("middlebury") and prediction_drawn(ui), what="middlebury")
    label = ui.client.scene._handle_from_node_name["/images/titles/reference"].text
    assert label == "SGBM disparity (px)" and ui.state.sgbm is not None and "reference" in ui.state.shown
    assert ui.state.sgbm.shape == ui.state.frame.left.shape[:2]
    page.close()


def test_network_input_choice_reruns_the_frame_and_keys_its_evaluation(app_server, browser):
    server, tabs, url, ctx = app_server
    page, ui = open_tab(browser, tabs, url)
    assert list(ui.net_size.options) == ["240x320", "192x256", "288x384"] and ui.net_size.value == "240x320"
    assert ui.state.bundle.logits.shape[-2:] == (240, 320)
    ctx.eval_results[eval_key("demo", "rc_visard", "240x320")] = [{"frame": "rc_visard/demo/00", "iou": 0.5, "f1": 0.6}]
    ui.eval.fill()
    assert "at 240x320, 1 frame" in ui.eval.info.content
    ui.net_size.value = "192x256"
    wait_for(lambda: prediction_drawn(ui) and ui.state.bundle.logits.shape[-2:] == (192, 256), what="the re-run")
    page.get_by_text("Display", exact=True).first.click()
    page.get_by_text("ms at 192x256").wait_for(timeout=10000)  # what the user reads
    # the result stays, marked as computed with the other input
    assert ui.eval.info.content.startswith("demo/rc_visard at 240x320, 1 frame (computed with another network "
                                           "input than 192x256)")
    other, ui2 = open_tab(browser, tabs, url)  # another tab keeps the default
    assert ui2.state.bundle.logits.shape[-2:] == (240, 320)
    for pg in (page, other):
        pg.close()


def test_panels_titles_legend_metrics_and_eval_follow_the_settings(app_server, browser):
    server, tabs, url, ctx = app_server
    page, ui = open_tab(browser, tabs, url, viewport={"width": 1400, "height": 860})
    assert ui.state.frame.gt is not None
    ui.update_panels()
    # panel titles with units
    def title(name: str) -> str:
        return ui.client.scene._handle_from_node_name[f"/images/titles/{name}"].text

    assert set(panel_layout((480, 640))) == {"left", "right", "attention", "disparity", "reference", "gallery"}
    assert title("disparity") == "INSTR disparity (px)" and title("reference") == "gt disparity (px)"
    ui.map_kind.value = "depth"
    wait_for(lambda: title("disparity") == "INSTR depth (m)", what="units follow the map kind")
    assert "colorbars/disparity" in " ".join(ui.client.scene._handle_from_node_name)
    # the fates overlay, the gt objects beside it, the legend with counts in the Display tab
    ui.errors.value = True
    wait_for(lambda: title("left") == "left: each object's fate", what="the fates shown")
    assert title("left") == "left: each object's fate" and title("right") == "gt objects: id and fate"
    fr, b = ui.state.frame, ui.state.bundle
    inst = b.instances(ui.threshold.value)
    fates = b.fates(fr.gt, ui.threshold.value)
    assert np.array_equal(ui.state.shown["left"], fate_view.fate_overlay(fr.left, inst.instances, fr.gt, fates))
    assert np.array_equal(ui.state.shown["right"], fate_view.gt_panel(fr.left, fr.gt, fates))
    assert ui.fate_legend.content == fate_view.legend_html(fates["counts"]) and ui.fate_legend.visible
    # frame figures: the protocol's stays, the figure for what is shown follows the threshold
    ui.threshold.value = 0.0
    wait_for(lambda: "score >= 0.00" in ui.metrics.content, what="metrics at threshold 0")
    protocol = ui.metrics.content.split("  \n")[1]
    ui.threshold.value = 1.0
    wait_for(lambda: "score >= 1.00, 0 masks" in ui.metrics.content, what="metrics at threshold 1")
    assert ui.metrics.content.split("  \n")[1] == protocol and "mIoU **0.0**" in ui.metrics.content.split("  \n")[2]
    # an evaluation result belongs to its dataset/sensor; a sensor without gt says so
    ctx.eval_results[eval_key("demo", "rc_visard", ui.input_size().label)] = [{"frame": "rc_visard/demo/00", "iou": 0.5,
                                                                        "f1": 0.6}]
    ui.eval.fill()
    assert "mIoU **50.0**" in ui.eval.info.content
    ui.sensor.value = "middlebury"
    wait_for(lambda: "has no ground truth" in ui.eval.info.content, what="stale eval cleared")
    assert ui.eval.worst.options == ("-",) or list(ui.eval.worst.options) == ["-"]
    # a broken camera YAML names the file, the line and what is expected
    from instr.camera import Camera, CameraError

    with pytest.raises(CameraError, match=r"camera file cam\.yaml, line 2, column \d+: .*expected YAML lines like 'fx: 541\.14'"):
        Camera.from_yaml_text(b"fx: [541.1, 2\ncy: 3\n", "cam.yaml")
    page.close()


def test_camera_presets_show_their_own_values_and_fy_is_used(app_server, browser):
    """After 'zed' is applied, the preset 'frame' shows the frame's calibration again (in the page's
    fields too); fy is the panel's own number, and the gt disparity stays the frame's."""
    server, tabs, url, ctx = app_server
    page, ui = open_tab(browser, tabs, url)
    fr = ui.state.frame
    own, h, w = fr.own_camera, *fr.left.shape[:2]
    gt_disp = fr.gt_disparity()
    zed = Camera.preset("zed", w, h)
    assert ui.cam_preset.value == "frame" and ui.fx.value == pytest.approx(own.fx)
    ui.cam_preset.value = "zed"
    assert (ui.fx.value, ui.fy.value, ui.baseline.value) == pytest.approx((zed.fx, zed.fy, zed.baseline))
    ui.fy.value = zed.fx * 1.01
    page.get_by_text("Camera", exact=True).first.click()
    page.get_by_role("button", name="Apply and re-run").click()
    wait_for(lambda: ui.state.frame.camera.fx == pytest.approx(zed.fx) and ui.settled(), what="the re-run")
    assert ui.state.frame.camera.fy == pytest.approx(zed.fx * 1.01)
    assert np.allclose(ui.state.frame.gt_disparity(), gt_disp, equal_nan=True)  # measured with the frame's camera
    ui.cam_preset.value = "frame"
    assert (ui.fx.value, ui.fy.value, ui.baseline.value) == pytest.approx((own.fx, own.fy, own.baseline))

    def page_numbers() -> list[float]:
        values = page.locator("input").evaluate_all("els => els.map(e => e.value)")
        return [float(v) for v in values if v.replace(".", "", 1).isdigit()]

    wait_for(lambda: any(abs(v - own.fx) < 0.01 for v in page_numbers()), what="the frame's fx in the page")
    assert not any(abs(v - zed.fx) < 0.01 for v in page_numbers())
    page.close()


def test_an_uploaded_pair_is_named_in_the_status_and_the_frame_dropdown(app_server, browser, tmp_path):
    """Uploads through the page's file choosers: the status names every file so far and what is
    missing; the run shows the pair under its files' names and the Frame dropdown says an uploaded
    pair is shown; choosing a frame goes back to the dataset."""
    import shutil

    server, tabs, url, ctx = app_server
    page, ui = open_tab(browser, tabs, url)
    src = DEMO / "rc_visard" / "demo"
    files = {"Left image": tmp_path / "scene_L.png", "Right image": tmp_path / "scene_R.png"}
    shutil.copy(src / "left_rgb" / "01.png", files["Left image"])
    shutil.copy(src / "right_rgb" / "01.png", files["Right image"])
    for button, path in files.items():
        with page.expect_file_chooser() as chooser:
            page.get_by_role("button", name=button).click()
        chooser.value.set_files(str(path))
        wait_for(lambda path=path: path.name in ui.status.content, what=f"{path.name} in the status")
        if button == "Left image":
            page.get_by_text("still needed: right").wait_for(timeout=10000)
    page.get_by_text("left scene_L.png, right scene_R.png").wait_for(timeout=10000)
    page.get_by_role("button", name="Run on uploaded pair").click()
    wait_for(lambda: ui.state.frame.label == "upload: scene_L.png + scene_R.png" and ui.settled(), what="the pair")
    assert ui.frame.value == "(uploaded pair)" and ui.state.frame.key is None
    page.get_by_text("scene_L.png (left) + scene_R.png (right)").wait_for(timeout=10000)
    ui.frame.value = "02"
    wait_for(lambda: ui.state.frame.key == "rc_visard/demo/02" and ui.settled(), what="back to the dataset")
    page.close()


def test_a_prefetched_pair_is_predicted_once_and_only_while_the_model_is_idle(lite_checkpoint, stereo_pair):
    """``prefetch_later`` predicts a pair in the background; asking for it while that runs waits for
    it (no second prediction); a busy model, a cached pair or a pair no longer wanted starts nothing."""
    import threading

    service = ModelService(Predictor.load(lite_checkpoint))
    cam = Camera.preset("rc_visard", 640, 480)
    runs, release = [], threading.Event()
    original = service._predict

    def slow(*a):
        runs.append(a)
        release.wait(10)
        return original(*a)

    service._predict = slow
    service.prefetch_later(lambda ahead: (*stereo_pair, cam), after_s=0.0)
    wait_for(lambda: runs, what="the prefetch")
    assert not service.idle and not service.prefetch(stereo_pair[1], stereo_pair[0], cam)  # busy: nothing more
    got: list = []
    asked = threading.Thread(target=lambda: got.append(service.predict(*stereo_pair, cam)))
    asked.start()
    time.sleep(0.3)
    release.set()
    asked.join(30)
    assert len(runs) == 1 and got and got[0] is service.cached(*stereo_pair, cam)  # joined, not run again
    assert not service.prefetch(*stereo_pair, cam)  # cached
    service.prefetch_later(lambda ahead: None, after_s=0.0)  # the user has moved on
    time.sleep(0.3)
    assert len(runs) == 1 and service.idle
    service.prefetching = False
    service.prefetch_later(lambda ahead: (stereo_pair[1], stereo_pair[0], cam), after_s=0.0)
    time.sleep(0.3)
    assert len(runs) == 1


def test_prefetch_goes_frames_ahead_one_after_another(lite_checkpoint, stereo_pair):
    """``prefetch_later`` predicts the frame one ahead, then, once that is done and the model is still
    idle, the frame two ahead; a frame already cached is passed over."""
    service = ModelService(Predictor.load(lite_checkpoint))
    cam = Camera.preset("rc_visard", 640, 480)
    pairs = {1: (*stereo_pair, cam), 2: (stereo_pair[1], stereo_pair[0], cam)}
    order, asked = [], []
    original = service._predict
    service._predict = lambda *a: order.append(a[0] is stereo_pair[0]) or original(*a)
    service.prefetch_later(lambda ahead: asked.append(ahead) or pairs[ahead], after_s=0.0)
    wait_for(lambda: len(order) == 2 and service.idle, what="both prefetches")
    assert order == [True, False] and asked == [1, 2]
    assert all(service.cached(*p) is not None for p in pairs.values())
    service.prefetch_later(lambda ahead: asked.append(ahead) or pairs[ahead], after_s=0.0)
    time.sleep(0.3)
    assert len(order) == 2 and asked == [1, 2, 1, 2]  # both cached: nothing predicted


def test_a_panel_is_not_sent_again_while_its_pixels_and_place_stay_the_same():
    """``ImagePlane.show(resend=False)`` sends an image once while the same pixels stay on the same
    plane; new pixels, another plane or ``forget`` (a frame or a mode switch replaced the name) send it."""
    from app.image_plane import ImagePlane, forget

    class Scene:
        def __init__(self):
            self.sent = []

        def add_image(self, name, image, *args, **kwargs):
            self.sent.append(name)
            return object()

    scene, plane = Scene(), ImagePlane((0.0, 0.0), 1.0, (4, 6))
    img = np.zeros((4, 6, 3), np.uint8)
    first = plane.show(scene, "/images/right", img, resend=False)
    assert plane.show(scene, "/images/right", img.copy(), resend=False) is first and scene.sent == ["/images/right"]
    img[0, 0] = 1
    plane.show(scene, "/images/right", img, resend=False)
    ImagePlane((0.5, 0.0), 1.0, (4, 6)).show(scene, "/images/right", img, resend=False)
    assert len(scene.sent) == 3
    forget(scene, "/images")
    ImagePlane((0.5, 0.0), 1.0, (4, 6)).show(scene, "/images/right", img, resend=False)
    plane.show(scene, "/other", img)
    plane.show(scene, "/other", img)  # resend True (the default): always sent
    assert len(scene.sent) == 6
