"""Rectified stereo pinhole camera: presets, YAML, scaling, disparity <-> depth, (back-)projection."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import yaml


class CameraError(ValueError):
    """A camera that cannot be used: bad file, missing or non-positive parameters."""


# STIOS calibrations (spec section 6) at the colour resolution of each sensor.
CAMERA_PRESETS: dict[str, dict[str, float]] = {
    "rc_visard": {"fx": 1082.28, "fy": 1082.28, "cx": 640.0, "cy": 480.0, "baseline": 0.0650206,
                  "width": 1280, "height": 960},
    "zed": {"fx": 1390.0277099609375, "fy": 1390.0277099609375, "cx": 1077.1168212890625,
            "cy": 651.8643798828125, "baseline": 0.12, "width": 2208, "height": 1242},
    # The synthetic training camera of the published model (BlenderProc, 640x480).
    "train": {"fx": 541.14, "fy": 541.14, "cx": 320.0, "cy": 240.0, "baseline": 0.065,
              "width": 640, "height": 480},
}

_FIELDS = ("fx", "fy", "cx", "cy", "baseline", "width", "height")


@dataclass(frozen=True)
class Camera:
    """Left camera of a rectified pair: intrinsics in pixels at (width, height), baseline in metres."""

    fx: float
    fy: float
    cx: float
    cy: float
    baseline: float
    width: int
    height: int

    def __post_init__(self) -> None:
        for name in _FIELDS:
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise CameraError(f"camera parameter {name} must be a finite number, got {value!r}")
        for name in ("fx", "fy", "baseline", "width", "height"):
            if getattr(self, name) <= 0:
                raise CameraError(f"camera parameter {name} must be positive, got {getattr(self, name)}")

    @classmethod
    def preset(cls, name: str, width: int | None = None, height: int | None = None) -> Camera:
        """A STIOS preset ("rc_visard", "zed") or "train", optionally scaled to an image size."""
        if name not in CAMERA_PRESETS:
            raise CameraError(f"unknown camera preset {name!r}; choose one of {sorted(CAMERA_PRESETS)}")
        cam = cls(**CAMERA_PRESETS[name])
        return cam if width is None or height is None else cam.scaled(width, height)

    @classmethod
    def from_dict(cls, data: dict) -> Camera:
        """Flat keys, or STIOS-style nesting with the values under ``color``."""
        if not isinstance(data, dict):
            raise CameraError("camera file must hold a mapping of fx, fy, cx, cy, baseline, width, height")
        if "color" in data and isinstance(data["color"], dict):
            data = {**data["color"], **{k: v for k, v in data.items() if k != "color"}}
        if "fy" not in data and "fx" in data:
            data = {**data, "fy": data["fx"]}
        missing = [k for k in _FIELDS if k not in data]
        if missing:
            raise CameraError(f"camera file is missing {', '.join(missing)}")
        try:
            values = {k: float(data[k]) for k in _FIELDS}
        except (TypeError, ValueError) as exc:
            raise CameraError(f"camera parameters must be numbers ({exc})") from None
        values["width"], values["height"] = int(values["width"]), int(values["height"])
        return cls(**values)

    @classmethod
    def from_yaml(cls, path: str | Path) -> Camera:
        try:
            text = Path(path).read_bytes()
        except FileNotFoundError:
            raise CameraError(f"camera file not found: {path}") from None
        except OSError as exc:
            raise CameraError(f"cannot read camera file {path}: {exc.strerror or exc}") from None
        return cls.from_yaml_text(text, str(path))

    @classmethod
    def from_yaml_text(cls, text: bytes | str, name: str = "camera file") -> Camera:
        """Parse camera YAML; a syntax error names the file, the line and what was expected."""
        try:
            data = yaml.safe_load(text.decode("utf-8") if isinstance(text, bytes) else text)
        except UnicodeDecodeError:
            raise CameraError(f"cannot read camera file {name}: not text (expected YAML with {', '.join(_FIELDS)})") from None
        except yaml.YAMLError as exc:
            mark = getattr(exc, "problem_mark", None)
            where = f"line {mark.line + 1}, column {mark.column + 1}" if mark is not None else "somewhere"
            problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
            raise CameraError(f"cannot read camera file {name}, {where}: {problem}; expected YAML lines like 'fx: 541.14' for "
                              f"{', '.join(_FIELDS)}") from None
        try:
            return cls.from_dict(data)
        except CameraError as exc:
            raise CameraError(f"{name}: {exc}") from None

    def to_dict(self) -> dict[str, float]:
        return asdict(self)

    def to_yaml(self, path: str | Path) -> None:
        Path(path).write_text(yaml.safe_dump(self.to_dict(), sort_keys=False))

    def scaled(self, width: int, height: int) -> Camera:
        """The same camera after resizing its images to (width, height); aspect may change."""
        sx, sy = width / self.width, height / self.height
        return replace(self, fx=self.fx * sx, fy=self.fy * sy, cx=self.cx * sx, cy=self.cy * sy,
                       width=int(width), height=int(height))

    @property
    def focal_640(self) -> float:
        """fx at a 640-px-wide image: the focal the paper's intrinsics adaptation takes."""
        return self.fx * 640.0 / self.width

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1]], dtype=np.float64)

    def disparity_to_depth(self, disparity: np.ndarray, min_disparity: float = 1e-3) -> np.ndarray:
        """Depth (m) from disparity (px at this camera's width); 0 where disparity <= min or invalid."""
        disp = np.asarray(disparity, dtype=np.float32)
        valid = np.isfinite(disp) & (disp > min_disparity)
        # where= instead of boolean indexing: the same float32 division, no gather and scatter
        return np.divide(np.float32(self.fx * self.baseline), disp, out=np.zeros_like(disp), where=valid)

    def depth_to_disparity(self, depth: np.ndarray) -> np.ndarray:
        """Disparity (px) from depth (m); 0 where depth is zero, negative or invalid."""
        z = np.asarray(depth, dtype=np.float32)
        valid = np.isfinite(z) & (z > 0)
        return np.divide(np.float32(self.fx * self.baseline), z, out=np.zeros_like(z), where=valid)

    def backproject(self, depth: np.ndarray, mask: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Pixels with valid depth -> (N, 3) float32 points in the left camera frame (x right, y down,
        z forward) and their (N, 2) int (row, col) pixel indices."""
        z = np.asarray(depth, dtype=np.float32)
        if z.shape != (self.height, self.width):
            raise CameraError(f"depth is {z.shape[1]}x{z.shape[0]} but the camera is {self.width}x{self.height}")
        valid = np.isfinite(z) & (z > 0)
        if mask is not None:
            valid &= mask.astype(bool)
        rows, cols = np.nonzero(valid)
        zz = z[rows, cols]
        x = (cols.astype(np.float32) - self.cx) * zz / self.fx
        y = (rows.astype(np.float32) - self.cy) * zz / self.fy
        return np.stack([x, y, zz], axis=1).astype(np.float32), np.stack([rows, cols], axis=1)

    def project(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) points in the left camera frame -> (N, 2) float (u, v) pixel coordinates."""
        p = np.asarray(points, dtype=np.float64)
        return np.stack([self.fx * p[:, 0] / p[:, 2] + self.cx, self.fy * p[:, 1] / p[:, 2] + self.cy], axis=1)
