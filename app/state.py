"""Per-tab state (a small dataclass per browser tab) and the server-wide shared context."""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from instr.camera import Camera
from instr.stios import StiosDataset

from .inference import ModelService, PredictionBundle


@dataclass
class FrameInput:
    """What the tab is looking at: a stereo pair, its camera, optional gt/depth, where it came from."""

    left: np.ndarray
    right: np.ndarray
    camera: Camera
    gt: np.ndarray | None = None
    depth: np.ndarray | None = None
    label: str = ""
    key: str | None = None  # "sensor/surface/frame" when it comes from a dataset
    own_camera: Camera | None = None  # the frame's own calibration (its file's), kept when another is applied

    def __post_init__(self) -> None:
        if self.own_camera is None:
            self.own_camera = self.camera

    def gt_disparity(self) -> np.ndarray | None:
        """(H, W) px: the gt depth as disparity, through the frame's own calibration (the depth was measured
        with it, whatever camera the user applies), or None without gt depth."""
        return None if self.depth is None else self.own_camera.depth_to_disparity(self.depth)


@dataclass
class ClientState:
    frame: FrameInput | None = None
    bundle: PredictionBundle | None = None
    drawn: PredictionBundle | None = None  # the prediction whose panels and figures are on screen
    hidden: set[int] = field(default_factory=set)  # query ids the user switched off
    selected: tuple[str, int] | None = None  # ("prediction", query id) or ("object", gt id): app.selection
    sgbm: np.ndarray | None = None
    single_pass: PredictionBundle | None = None  # the frame's single-pass read, once "Compare with" asks for it
    busy: bool = False
    upload_left: np.ndarray | None = None
    upload_right: np.ndarray | None = None
    upload_camera: Camera | None = None
    upload_names: dict[str, str] = field(default_factory=dict)  # "left"/"right"/"camera" -> file name
    shown: dict[str, np.ndarray] = field(default_factory=dict)  # 2-D panel name -> image sent to the browser


def eval_key(dataset: str, sensor: str, network: str) -> str:
    """Where an evaluation's rows are kept: one result per dataset, sensor and network input
    (``NetworkInput.label``)."""
    return f"{dataset}/{sensor} at {network}"


@dataclass
class AppContext:
    service: ModelService
    datasets: dict[str, StiosDataset]  # name -> dataset ("demo", and --data)
    eval_results: dict[str, list[dict]] = field(default_factory=dict)  # eval_key(...) -> per-frame rows
    recorder: object | None = None  # app.recording.Recorder
    lock: threading.Lock = field(default_factory=threading.Lock)
    annotate_root: Path | None = None
    jobs: dict = field(default_factory=dict)  # dataset root -> its fine-tuning job (app.finetune_job)
    services: dict = field(default_factory=dict)  # fine-tuned weights file@mtime -> its ModelService
