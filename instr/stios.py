"""The STIOS folder layout: reading real STIOS, our rendered sets and annotator output; writing frames.

    ROOT/<sensor>/camera.yaml                        (ours; real STIOS falls back to the presets)
    ROOT/<sensor>/<surface>/left_rgb/NN.png
                           /right_rgb/NN.png
                           /gt/NN.png                (8-bit ids, 0 = background; optional)
                           /depth/NN.npy             (optional; real ZED depth is in mm)

Pure data code: no GUI, its own error type.
"""

from __future__ import annotations

import io
import os
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import yaml

from instr.camera import CAMERA_PRESETS, Camera, CameraError
from instr.image_io import ImageError, read_image

IMAGE_EXTS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
YCB_OBJECTS = (
    "003_cracker_box", "005_tomato_soup_can", "006_mustard_bottle", "007_tuna_fish_can", "008_pudding_box",
    "010_potted_meat_can", "011_banana", "019_pitcher_base", "021_bleach_cleanser", "024_bowl", "025_mug",
    "035_power_drill", "037_scissors", "052_extra_large_clamp", "061_foam_brick",
)


class StiosError(ValueError):
    """A dataset folder or frame that does not follow the layout."""


@dataclass(frozen=True)
class FrameRef:
    root: Path
    sensor: str
    surface: str
    name: str  # file stem, e.g. "07"
    left: Path
    right: Path
    gt: Path | None
    depth: Path | None

    @property
    def key(self) -> str:
        return f"{self.sensor}/{self.surface}/{self.name}"


@dataclass
class Frame:
    ref: FrameRef
    left: np.ndarray  # (H, W, 3) uint8 RGB
    right: np.ndarray
    gt: np.ndarray | None  # (H, W) uint8 at the left image's size
    depth: np.ndarray | None  # (H, W) float32 metres, 0 = invalid
    camera: Camera


def _find(folder: Path, stem: str, exts: tuple[str, ...]) -> Path | None:
    for ext in exts:
        p = folder / f"{stem}{ext}"
        if p.is_file():
            return p
    return None


def read_sensor_meta(sensor_dir: Path) -> dict:
    path = sensor_dir / "camera.yaml"
    if not path.is_file():
        return {}
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as exc:
        raise CameraError(f"cannot parse {path}: {str(exc).splitlines()[0]}") from None
    if not isinstance(data, dict):
        raise CameraError(f"{path} must hold a mapping")
    return data


class StiosDataset:
    """Index of a STIOS-layout root. Frames are sorted by sensor, surface and file name."""

    def __init__(self, root: str | Path, sensor: str | None = None):
        self.root = Path(root)
        if not self.root.is_dir():
            raise StiosError(f"dataset folder not found: {self.root}")
        self.frames: list[FrameRef] = []
        sensors = [sensor] if sensor else sorted(p.name for p in self.root.iterdir() if p.is_dir())
        for s in sensors:
            sdir = self.root / s
            if not sdir.is_dir():
                have = sorted(p.name for p in self.root.iterdir() if p.is_dir())
                raise StiosError(f"no sensor folder {s!r} in {self.root} (it has: {', '.join(have) or 'none'})")
            for surface in sorted(p.name for p in sdir.iterdir() if p.is_dir()):
                self.frames += self._scan(sdir / surface, s, surface)
        if not self.frames:
            raise StiosError(f"no frames found under {self.root} (expected <sensor>/<surface>/left_rgb/*.png)")

    def _scan(self, sdir: Path, sensor: str, surface: str) -> list[FrameRef]:
        left_dir = sdir / "left_rgb"
        if not left_dir.is_dir():
            return []  # an extra folder, not a surface
        refs = []
        for left in sorted(left_dir.iterdir()):
            if left.suffix.lower() not in IMAGE_EXTS:
                continue
            right = _find(sdir / "right_rgb", left.stem, (left.suffix,) + IMAGE_EXTS)
            if right is None:
                raise StiosError(f"{sensor}/{surface}: right image for {left.name} is missing")
            refs.append(FrameRef(self.root, sensor, surface, left.stem, left, right,
                                 _find(sdir / "gt", left.stem, (".png",)), _find(sdir / "depth", left.stem, (".npy",))))
        return refs

    def __len__(self) -> int:
        return len(self.frames)

    def sensors(self) -> list[str]:
        return sorted({f.sensor for f in self.frames})

    def surfaces(self, sensor: str) -> list[str]:
        return sorted({f.surface for f in self.frames if f.sensor == sensor})

    def frame_names(self, sensor: str, surface: str) -> list[str]:
        """The frames of one surface, in the order they are browsed."""
        return [f.name for f in self.frames if f.sensor == sensor and f.surface == surface]

    def find(self, key: str) -> FrameRef:
        for f in self.frames:
            if f.key == key:
                return f
        raise StiosError(f"no frame {key} in {self.root}")

    def camera(self, sensor: str) -> Camera:
        """camera.yaml of the sensor if present, else the STIOS preset of that name."""
        meta = read_sensor_meta(self.root / sensor)
        if meta:
            return Camera.from_dict(meta)
        if sensor in CAMERA_PRESETS:
            return Camera.preset(sensor)
        raise CameraError(f"sensor {sensor!r} has no camera.yaml and is not a STIOS preset")

    def depth_scale(self, sensor: str) -> float:
        """Metres per stored depth unit: real STIOS ZED stores millimetres."""
        unit = read_sensor_meta(self.root / sensor).get("depth_unit")
        if unit is None:
            unit = "mm" if sensor == "zed" else "m"
        return {"m": 1.0, "mm": 1e-3}.get(str(unit), 1.0)

    def labelled_frames(self) -> Iterator[Frame]:
        """Every frame with both gt labels and gt depth, loaded in order (what disparity and
        flatness scores need; frames missing either are skipped)."""
        for ref in self.frames:
            if ref.gt and ref.depth:
                fr = self.load(ref)
                if fr.gt is not None and fr.depth is not None:
                    yield fr

    def load(self, ref: FrameRef | int) -> Frame:
        ref = self.frames[ref] if isinstance(ref, int) else ref
        left, right = read_image(ref.left), read_image(ref.right)
        if left.shape != right.shape:
            raise StiosError(f"{ref.key}: left {left.shape[1]}x{left.shape[0]} and right "
                             f"{right.shape[1]}x{right.shape[0]} differ in size")
        h, w = left.shape[:2]
        gt = read_gt(ref.gt, (h, w)) if ref.gt else None
        depth = None
        if ref.depth:
            depth = np.load(ref.depth).astype(np.float32) * self.depth_scale(ref.sensor)
            depth = np.where(np.isfinite(depth) & (depth > 0), depth, 0).astype(np.float32)
            if depth.ndim == 3:
                depth = depth[..., 0]
            if depth.shape != (h, w):
                depth = cv2.resize(depth, (w, h), interpolation=cv2.INTER_NEAREST)
        return Frame(ref, left, right, gt, depth, self.camera(ref.sensor).scaled(w, h))


def read_gt(path: Path, size: tuple[int, int] | None = None) -> np.ndarray:
    """8-bit id image; resized with nearest neighbour to (H, W) when stored at another resolution."""
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ImageError(f"not a readable label image: {path}")
    if img.ndim == 3:
        img = img[..., 0]
    if img.dtype != np.uint8:
        if img.max() > 255:
            raise StiosError(f"{path}: ids above 255 cannot be STIOS labels")
        img = img.astype(np.uint8)
    if size is not None and img.shape != size:
        img = cv2.resize(img, (size[1], size[0]), interpolation=cv2.INTER_NEAREST)
    return img


_UMASK = os.umask(0o022)  # read the process umask once (setting it is the only way), then restore it
os.umask(_UMASK)


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Temporary file in the same folder, flush + fsync, then rename: never a half-written file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, 0o666 & ~_UMASK)  # mkstemp makes 0600; a saved file gets the usual mode (0644)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def encode_png(image: np.ndarray, level: int = 3) -> bytes:
    """RGB or grey uint8 -> PNG bytes; level is zlib's 0-9 (1 is ~1.7x faster for noisy renders, ~4% larger)."""
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
    ok, buf = cv2.imencode(".png", image, [cv2.IMWRITE_PNG_COMPRESSION, level])
    if not ok:
        raise StiosError("PNG encoding failed")
    return buf.tobytes()


def write_gt(path: Path, gt: np.ndarray) -> None:
    atomic_write_bytes(Path(path), encode_png(np.asarray(gt, dtype=np.uint8)))


def write_frame(root: Path, sensor: str, surface: str, name: str, left: np.ndarray, right: np.ndarray,
                gt: np.ndarray | None = None, depth: np.ndarray | None = None) -> FrameRef:
    base = Path(root) / sensor / surface
    # Fast zlib level: sensor noise makes the colour images nearly incompressible anyway.
    atomic_write_bytes(base / "left_rgb" / f"{name}.png", encode_png(left, 1))
    atomic_write_bytes(base / "right_rgb" / f"{name}.png", encode_png(right, 1))
    gt_path = depth_path = None
    if gt is not None:
        gt_path = base / "gt" / f"{name}.png"
        write_gt(gt_path, gt)
    if depth is not None:  # written last, atomically: a resumed render trusts a frame that has it
        depth_path = base / "depth" / f"{name}.npy"
        buf = io.BytesIO()
        np.save(buf, depth.astype(np.float32))
        atomic_write_bytes(depth_path, buf.getvalue())
    return FrameRef(Path(root), sensor, surface, name, base / "left_rgb" / f"{name}.png",
                    base / "right_rgb" / f"{name}.png", gt_path, depth_path)


def write_camera(root: Path, sensor: str, camera: Camera, depth_unit: str = "m") -> None:
    data = {**camera.to_dict(), "depth_unit": depth_unit}
    atomic_write_bytes(Path(root) / sensor / "camera.yaml", yaml.safe_dump(data, sort_keys=False).encode())
