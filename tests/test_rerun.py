"""Rerun recordings read back with rerun's own reader: entity paths, shapes, class ids, depth scale."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pyarrow as pa
import rerun as rr

from instr.stios import encode_png


def entities(path) -> dict[str, list]:
    """entity path -> list of (column name -> pyarrow column) record batches."""
    store = rr.chunk.RrdReader(str(path)).store()
    out: dict[str, list] = {}
    for chunk in store.stream():
        rb = chunk.to_record_batch()
        out.setdefault(chunk.entity_path, []).append(rb)
    return out


def column(batches, suffix: str):
    for rb in batches:
        for name in rb.schema.names:
            if name.endswith(suffix):
                return rb.column(name)
    raise KeyError(suffix)


def test_predict_recording(tmp_path, stereo_pair, lite_checkpoint):
    left, right = stereo_pair
    (tmp_path / "l.png").write_bytes(encode_png(left))
    (tmp_path / "r.png").write_bytes(encode_png(right))
    rrd = tmp_path / "predict.rrd"
    res = subprocess.run([sys.executable, "-m", "instr.cli", "predict", tmp_path / "l.png", tmp_path / "r.png",
                          "--weights", lite_checkpoint, "--out", tmp_path / "o", "--rerun", rrd, "--score-threshold", "0",
                          "--mirror"],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    ent = entities(rrd)
    for path in ("/world/camera", "/world/camera/left", "/world/camera/right", "/world/camera/instances",
                 "/world/camera/depth", "/world/camera/disagreement", "/world/points", "/attention/layer_0",
                 "/attention/layer_2", "/world"):
        assert path in ent, path
    meter = column(ent["/world/camera/depth"], "DepthImage:meter")
    assert pa.array(meter).flatten().to_pylist() == [1000.0]  # uint16 millimetres
    fmt = column(ent["/world/camera/instances"], "SegmentationImage:format").to_pylist()[0][0]
    assert fmt["width"] == 640 and fmt["height"] == 480
    tensor = column(ent["/attention/layer_0"], "Tensor:data").to_pylist()[0][0]
    # the token grid of lite's default 240x320 input: 8x10 tokens of 32 px
    assert tensor["names"] == ["query", "height", "width"] and tensor["shape"] == [15, 8, 10]
    fmt = column(ent["/world/camera/disagreement"], "Image:format").to_pylist()[0][0]
    assert fmt["width"] == 640 and fmt["height"] == 480
    dis = np.array(column(ent["/world/camera/disagreement"], "Image:buffer").to_pylist()[0][0]).reshape(480, 640, 3)
    assert (dis[:, 0] == 0).all() and dis.max() > 0  # black where only the left view sees the pixel
    seg = np.array(column(ent["/world/camera/instances"], "SegmentationImage:buffer").to_pylist()[0][0])
    assert seg.size == 480 * 640 and seg.max() <= 15
    ctx = column(ent["/world"], "AnnotationContext:context").to_pylist()[0][0]
    ids = {c["class_id"]: c["class_description"]["info"]["label"] for c in ctx}
    assert ids[1] == "003_cracker_box" and ids[0] == "background"


def test_annotator_edits_recorded(tmp_path):
    from app.recording import Recorder

    rec = Recorder(tmp_path / "s.rrd")
    for k in range(5):
        rec.log_edit("brush", 3, 100 + k)
    rec.close()
    ent = entities(tmp_path / "s.rrd")
    logs = column(ent["/annotator/edits"], "TextLog:text").to_pylist()
    assert sum(len(x) for x in logs) == 5
    assert rec.error is None


def test_app_session_logs_each_artifact_of_a_tab_prediction(tmp_path, stereo_pair, lite_checkpoint):
    """The app's recorder (a background thread) writes what a tab's prediction shows, the mirrored
    pass's disagreement included, and closes the file readable."""
    from types import SimpleNamespace

    from app.inference import ModelService
    from app.recording import Recorder
    from instr.camera import Camera
    from instr.predictor import Predictor

    left, right = stereo_pair
    cam = Camera.preset("rc_visard", 640, 480)
    bundle = ModelService(Predictor.load(lite_checkpoint, mirror=True)).predict(left, right, cam)
    assert bundle.disagreement is not None
    rec = Recorder(tmp_path / "session.rrd")
    rec.log_bundle(SimpleNamespace(bundle=bundle, frame=SimpleNamespace(gt=None)))
    rec.close(timeout=60)
    assert rec.error is None
    ent = entities(tmp_path / "session.rrd")
    for path in ("/world/camera", "/world/camera/left", "/world/camera/instances", "/world/camera/depth",
                 "/world/camera/disagreement", "/world/points", "/attention/layer_0"):
        assert path in ent, (path, sorted(ent))


def test_recording_failure_is_reported_not_fatal(tmp_path):
    from app.recording import Recorder

    rec = Recorder(tmp_path / "f.rrd")
    rec._put(lambda: (_ for _ in ()).throw(RuntimeError("disk full")))
    rec.log_edit("brush", 1, 1)
    rec.close()
    assert rec.error and "disk full" in rec.error
    assert np.isfinite(1.0)


def test_served_viewer_binds_loopback_only(tmp_path):
    import socket
    import time

    from instr.rerun_log import close_recording, log_metrics, new_recording, serve_viewer, stop_viewer

    ports = []
    for _ in range(2):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            ports.append(s.getsockname()[1])
    proc, grpc, web = serve_viewer(*ports)
    try:
        time.sleep(2.0)
        assert "127.0.0.1" in grpc and web.startswith("http://127.0.0.1:")
        listening = open("/proc/net/tcp").read().split("\n")[1:]
        local = {line.split()[1] for line in listening if line.split() and line.split()[3] == "0A"}
        for port in ports:
            assert f"0100007F:{port:04X}" in local  # 127.0.0.1
            assert f"00000000:{port:04X}" not in local  # never 0.0.0.0
        rec = new_recording(tmp_path / "both.rrd", grpc)
        log_metrics(rec, miou=50.0)
        close_recording(rec)
        assert "/metrics/miou" in entities(tmp_path / "both.rrd")
    finally:
        stop_viewer(proc)
    assert proc.poll() is not None
