"""Session recording to rerun: a background thread so logging never blocks the UI; failures are
reported once and never fatal."""

from __future__ import annotations

import hashlib
import logging
import queue
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from instr import rerun_log

log = logging.getLogger(__name__)


class Recorder:
    """Writes one .rrd per session (and/or streams to a served viewer)."""

    def __init__(self, path: Path | None, serve: bool = False, sessions: Path | None = None):
        self.path = path
        self.sessions = sessions
        self.url: str | None = None
        self.grpc: str | None = None
        self.viewer = None
        self.error: str | None = None
        self.enabled = True
        self.frame = 0
        self.edits = 0
        self._last: dict[str, object] = {}  # what was logged last: frame content, camera, prediction
        self._q: queue.Queue = queue.Queue(maxsize=32)
        if serve:
            self.viewer, self.grpc, self.url = rerun_log.serve_viewer()
            time.sleep(1.0)  # let the viewer's server bind before the SDK connects
        self.rec = rerun_log.new_recording(path, self.grpc)
        self._thread = threading.Thread(target=self._loop, daemon=True, name="rerun-recorder")
        self._thread.start()

    def _loop(self) -> None:
        while True:
            job = self._q.get()
            if job is None:
                return
            try:
                job()
            except Exception as exc:  # reported, not fatal
                self.error = f"{type(exc).__name__}: {exc}"
                log.warning("rerun recording failed: %s", self.error)

    def new_recording(self) -> Path | None:
        """Close the current file and start a fresh one in the sessions folder (GUI control)."""
        old = self.rec
        self.path = session_path(self.sessions) if self.sessions else self.path
        self.frame = self.edits = 0
        self._last = {}
        self._put(lambda: rerun_log.close_recording(old))
        self.rec = rerun_log.new_recording(self.path, self.grpc)
        return self.path

    def _put(self, job) -> None:
        if not self.enabled:
            return
        try:
            self._q.put_nowait(job)
        except queue.Full:
            self.error = "recorder queue full; frame skipped"

    def log_bundle(self, state) -> None:
        """Log what changed with the tab's new prediction: the stereo pair and gt only for a new frame,
        the camera only when it changed, nothing at all when the same frame is predicted again with
        the same camera (the outputs would be identical)."""
        b, fr = state.bundle, state.frame
        if b is None or fr is None:
            return
        content = _digest(b.left, b.right, fr.gt)
        if self._last.get("content") == content and self._last.get("camera") == b.camera:
            return
        new_frame = self._last.get("content") != content
        new_camera = self._last.get("camera") != b.camera
        self._last.update(content=content, camera=b.camera)
        self.frame += 1
        frame = self.frame

        def job() -> None:
            self.rec.set_time("frame", sequence=frame)
            log_frame(self.rec, b, b.instances(0.5).instances, fr.gt, camera=new_camera, stereo=new_frame,
                      gt_image=new_frame)

        self._put(job)

    def log_edit(self, tool: str, instance: int, pixels: int) -> None:
        self.edits += 1
        index = self.edits
        self._put(lambda: rerun_log.log_edit(self.rec, index, tool, instance, pixels))

    def close(self, timeout: float = 5.0) -> None:
        self._q.put(None)
        self._thread.join(timeout)
        rerun_log.close_recording(self.rec)
        if self.viewer is not None:
            rerun_log.stop_viewer(self.viewer)


def log_frame(rec, b, instances: np.ndarray, gt: np.ndarray | None, camera: bool = True, stereo: bool = True,
              gt_image: bool = True) -> None:
    """One prediction as rerun artifacts (``instr.rerun_log``; entity paths match the viser scene):
    the camera, the pair, the instances, depth, the mirrored passes' disagreement, a point cloud, every
    layer's attention and, with gt, the gt and the errors. camera / stereo / gt_image: whether to log
    those again (a session logs them only when they change)."""
    if camera:
        rerun_log.log_camera(rec, b.camera)
    if stereo:
        rerun_log.log_stereo(rec, b.left, b.right)
    rerun_log.log_instances(rec, instances)
    rerun_log.log_depth(rec, b.depth)
    if b.disagreement is not None:
        rerun_log.log_disagreement(rec, b.disagreement)
    grid = np.zeros(b.depth.shape, bool)
    step = max(2, int(np.sqrt(b.depth.size / 20_000)))  # about 20k points (the depth image has them all)
    grid[::step, ::step] = True
    pts, pix = b.camera.backproject(b.depth, grid)
    rerun_log.log_points(rec, pts, b.left[pix[:, 0], pix[:, 1]])
    for k in range(b.attention.shape[0]):
        rerun_log.log_attention(rec, k, b.attention_maps(k, None))
    if gt is not None:
        if gt_image:
            rerun_log.log_gt(rec, gt)
        rerun_log.log_errors(rec, gt, instances)
    rerun_log.log_metrics(rec, latency_ms=b.latency_ms)


def frame_recording(b, instances: np.ndarray, gt: np.ndarray | None) -> bytes:
    """One frame's prediction as the bytes of a .rrd a colleague opens with ``rerun FILE.rrd``:
    ``instances`` are the ones the tab shows (its threshold, layer and toggles)."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "frame.rrd"
        rec = rerun_log.new_recording(path)
        rec.set_time("frame", sequence=0)
        log_frame(rec, b, instances, gt)
        rerun_log.close_recording(rec)
        return path.read_bytes()


def _digest(*arrays: np.ndarray | None) -> str:
    h = hashlib.blake2b(digest_size=16)
    for a in arrays:
        h.update(b"-" if a is None else np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def session_path(folder: Path) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    return folder / time.strftime("session-%Y%m%d-%H%M%S.rrd")
