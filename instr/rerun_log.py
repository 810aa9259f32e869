"""Rerun logging: one function per artifact; entity paths mirror the viser scene tree.

    world/camera                 rr.Pinhole from the Camera
    world/camera/left, /right    rr.Image
    world/camera/instances       rr.SegmentationImage (+ static rr.AnnotationContext)
    world/camera/gt              rr.SegmentationImage of the ground truth
    world/camera/errors          rr.SegmentationImage: 1 = false positive, 2 = false negative
    world/camera/depth           rr.DepthImage (uint16 millimetres, meter = 1000)
    world/camera/disagreement    rr.Image: the main and mirrored passes' disparity disagreement, 0-8 px
                                 turbo-coloured, black where one view alone sees the pixel
    world/points                 rr.Points3D
    attention/layer_k            rr.Tensor (query, height, width)
    metrics/*                    rr.Scalars
    annotator/edits              rr.TextLog on the "edit" timeline
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from instr.camera import Camera
from instr.palette import PALETTE, colorize
from instr.stios import YCB_OBJECTS

APP_ID = "instr"
DISAGREEMENT_RANGE_PX = 8.0  # beyond about 8 px the disparity is wrong on most pixels (model card)


def default_blueprint() -> rrb.Blueprint:
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial2DView(origin="world/camera", name="left + instances"),
                rrb.Spatial3DView(origin="world", name="point cloud"),
            ),
            rrb.Vertical(
                rrb.TensorView(origin="attention", name="attention"),
                rrb.TimeSeriesView(origin="metrics", name="metrics"),
                rrb.TextLogView(origin="annotator", name="edits"),
            ),
        ),
        collapse_panels=True,
    )


def new_recording(path: str | Path | None = None, grpc_url: str | None = None) -> rr.RecordingStream:
    """A recording written to ``path`` (.rrd) and/or streamed to a viewer at ``grpc_url``."""
    rec = rr.RecordingStream(APP_ID, recording_id=None)
    sinks = []
    if path is not None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        sinks.append(rr.FileSink(str(path)))
    if grpc_url is not None:
        sinks.append(rr.GrpcSink(grpc_url))
    if sinks:
        rec.set_sinks(*sinks, default_blueprint=default_blueprint())
    log_annotation_context(rec)
    return rec


def serve_viewer(grpc_port: int = 9876, web_port: int = 9090) -> tuple[subprocess.Popen, str, str]:
    """Start the viewer bundled with rerun-sdk, bound to 127.0.0.1 only (never 0.0.0.0).

    Returns (process, gRPC url for the SDK, web viewer url for a browser)."""
    exe = shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))
    proc = subprocess.Popen([exe, "--serve-web", "--bind", "127.0.0.1", "--port", str(grpc_port),
                             "--web-viewer-port", str(web_port)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)  # its own process group: the launcher spawns the binary
    grpc = f"rerun+http://127.0.0.1:{grpc_port}/proxy"
    web = f"http://127.0.0.1:{web_port}/?url={grpc.replace('+', '%2B')}"
    return proc, grpc, web


def log_annotation_context(rec: rr.RecordingStream, labels: dict[int, str] | None = None) -> None:
    """Static class colours: instance k gets the app's palette colour k; labels name gt ids."""
    names = labels or {i + 1: n for i, n in enumerate(YCB_OBJECTS)}
    info = [rr.AnnotationInfo(id=0, label="background", color=(0, 0, 0))]
    info += [rr.AnnotationInfo(id=i, label=names.get(i, f"object {i}"), color=tuple(int(c) for c in PALETTE[i]))
             for i in range(1, 256)]
    rec.log("world", rr.AnnotationContext(info), static=True)
    rec.log("world/camera/errors", rr.AnnotationContext([
        rr.AnnotationInfo(id=0, label="correct", color=(0, 0, 0)),
        rr.AnnotationInfo(id=1, label="false positive", color=(255, 60, 60)),
        rr.AnnotationInfo(id=2, label="false negative", color=(60, 120, 255))]), static=True)


def log_camera(rec: rr.RecordingStream, camera: Camera) -> None:
    rec.log("world/camera", rr.Pinhole(image_from_camera=camera.K, resolution=[camera.width, camera.height],
                                       camera_xyz=rr.ViewCoordinates.RDF))


def log_stereo(rec: rr.RecordingStream, left: np.ndarray, right: np.ndarray) -> None:
    rec.log("world/camera/left", rr.Image(left).compress(jpeg_quality=90))
    rec.log("world/camera/right", rr.Image(right).compress(jpeg_quality=90))


def log_instances(rec: rr.RecordingStream, instances: np.ndarray) -> None:
    rec.log("world/camera/instances", rr.SegmentationImage(instances.astype(np.uint8)))


def log_gt(rec: rr.RecordingStream, gt: np.ndarray) -> None:
    rec.log("world/camera/gt", rr.SegmentationImage(gt.astype(np.uint8)))


def log_errors(rec: rr.RecordingStream, gt: np.ndarray, instances: np.ndarray) -> None:
    """1 = false positive (predicted on background), 2 = false negative."""
    errors = np.zeros(gt.shape, np.uint8)
    errors[(instances > 0) & (gt == 0)] = 1
    errors[(gt > 0) & (instances == 0)] = 2
    rec.log("world/camera/errors", rr.SegmentationImage(errors))


def log_depth(rec: rr.RecordingStream, depth: np.ndarray) -> None:
    """Depth in millimetres (uint16, meter = 1000): half the bytes of float metres, 1 mm steps."""
    mm = np.clip(np.nan_to_num(depth, nan=0.0, posinf=0.0) * 1000.0 + 0.5, 0, 65535).astype(np.uint16)
    rec.log("world/camera/depth", rr.DepthImage(mm, meter=1000.0))


def log_disagreement(rec: rr.RecordingStream, disagreement: np.ndarray) -> None:
    """(H, W) px, NaN where only one view sees the pixel (``Predictor.disparity_disagreement``):
    a colour image, so that the 3-D view does not back-project it as it would a depth image."""
    rec.log("world/camera/disagreement", rr.Image(colorize(disagreement, 0.0, DISAGREEMENT_RANGE_PX)))


def log_points(rec: rr.RecordingStream, points: np.ndarray, colors: np.ndarray) -> None:
    rec.log("world/points", rr.Points3D(points.astype(np.float32), colors=colors.astype(np.uint8), radii=0.002))


def log_attention(rec: rr.RecordingStream, layer: int, maps: np.ndarray) -> None:
    """maps: (Q, h, w) head-mean attention of one decoder layer."""
    rec.log(f"attention/layer_{layer}", rr.Tensor(maps.astype(np.float32), dim_names=["query", "height", "width"]))


def log_metrics(rec: rr.RecordingStream, **values: float) -> None:
    for name, value in values.items():
        if value is not None and np.isfinite(value):
            rec.log(f"metrics/{name}", rr.Scalars(float(value)))


def log_edit(rec: rr.RecordingStream, index: int, tool: str, instance: int, pixels: int) -> None:
    rec.set_time("edit", sequence=index)
    rec.log("annotator/edits", rr.TextLog(f"{tool} on instance {instance}: {pixels} px changed"))
    rec.log("metrics/edit_pixels", rr.Scalars(float(pixels)))


def log_prediction(rec: rr.RecordingStream, predictor, prediction, frame: int = 0, gt: np.ndarray | None = None,
                   points: tuple[np.ndarray, np.ndarray] | None = None) -> None:
    """Everything about one predicted frame, on the "frame" timeline."""
    rec.set_time("frame", sequence=frame)
    log_camera(rec, prediction.camera)
    log_stereo(rec, predictor.left_image, predictor.right_image)
    log_instances(rec, prediction.instances)
    log_depth(rec, prediction.depth)
    disagreement = predictor.disparity_disagreement()
    if disagreement is not None:
        log_disagreement(rec, disagreement)
    pts, cols = points if points is not None else predictor.point_cloud(stride=2)
    log_points(rec, pts, cols)
    for k in range(predictor.num_layers):
        log_attention(rec, k, predictor.attention(layer=k))
    if gt is not None:
        log_gt(rec, gt)
        log_errors(rec, gt, prediction.instances)
    log_metrics(rec, latency_ms=prediction.latency_ms)


def log_prediction_file(path: str | Path, predictor, prediction) -> None:
    rec = new_recording(path)
    log_prediction(rec, predictor, prediction)
    close_recording(rec)


def log_eval_file(path: str | Path, result: dict) -> None:
    rec = new_recording(path)
    for i, r in enumerate(result["per_frame"]):
        rec.set_time("frame", sequence=i)
        log_metrics(rec, iou=100 * r["iou"], f1=100 * r["f1"], latency_ms=r.get("latency_ms"))
        rec.log("eval/frames", rr.TextLog(f"{r['frame']}: IoU {100 * r['iou']:.1f} F1 {100 * r['f1']:.1f}"))
    log_metrics(rec, miou=result["miou"], f1=result["f1"])
    close_recording(rec)


def stop_viewer(proc: subprocess.Popen) -> None:
    """Stop the launcher and the viewer binary it spawned (the whole process group)."""
    import os
    import signal

    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            break
        try:
            proc.wait(3)
            break
        except subprocess.TimeoutExpired:
            continue


def close_recording(rec: rr.RecordingStream) -> None:
    """Flush and close the sinks so the .rrd gets its footer (readable without a full scan)."""
    rec.flush()
    rec.disconnect()
