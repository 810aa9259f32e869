"""Reading images into HxWx3 uint8 RGB, whatever their depth and channel count."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np


class ImageError(ValueError):
    """An image that cannot be used: missing, not an image, corrupt, or of an unusable shape."""


MAX_PIXELS = 40_000_000  # refuse absurd images before they exhaust memory


def to_rgb_uint8(image: np.ndarray, name: str = "image") -> np.ndarray:
    """Grayscale, RGB or RGBA; uint8, uint16 or float -> HxWx3 uint8 RGB (alpha dropped)."""
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if img.ndim not in (2, 3) or (img.ndim == 3 and img.shape[2] not in (3, 4)):
        raise ImageError(f"{name} has shape {img.shape}; expected HxW, HxWx3 or HxWx4")
    if img.shape[0] < 2 or img.shape[1] < 2:
        raise ImageError(f"{name} is too small ({img.shape[1]}x{img.shape[0]})")
    if img.shape[0] * img.shape[1] > MAX_PIXELS:
        raise ImageError(f"{name} is too large ({img.shape[1]}x{img.shape[0]} pixels)")
    if img.dtype == np.uint16:
        img = (img.astype(np.float32) / 257.0 + 0.5).astype(np.uint8)
    elif img.dtype in (np.float32, np.float64):
        scale = 255.0 if np.nanmax(img) <= 1.0 else 1.0
        img = np.clip(np.nan_to_num(img) * scale + 0.5, 0, 255).astype(np.uint8)
    elif img.dtype == np.bool_:
        img = img.astype(np.uint8) * 255
    elif img.dtype != np.uint8:
        raise ImageError(f"{name} has unsupported dtype {img.dtype}")
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
    return np.ascontiguousarray(img[:, :, :3])


def read_image(path: str | Path) -> np.ndarray:
    """Read a file as HxWx3 uint8 RGB. Raises ImageError with a one-line reason."""
    path = Path(path)
    if not path.is_file():
        raise ImageError(f"image not found: {path}")
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ImageError(f"cannot read {path}: {exc.strerror}") from None
    return decode_image(data, name=str(path))


def decode_image(data: bytes, name: str = "upload") -> np.ndarray:
    """Decode image bytes (an upload) as HxWx3 uint8 RGB."""
    arr = np.frombuffer(data, dtype=np.uint8)
    img = cv2.imdecode(arr, cv2.IMREAD_UNCHANGED) if arr.size else None
    if img is None:
        raise ImageError(f"not a readable image: {name}")
    if img.ndim == 3 and img.shape[2] == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    elif img.ndim == 3 and img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGBA)
    return to_rgb_uint8(img, name=name)


def write_rgb(path: str | Path, image: np.ndarray) -> None:
    """Write an HxWx3 RGB uint8 image (cv2 wants BGR; the published demo got this wrong)."""
    if not cv2.imwrite(str(path), cv2.cvtColor(image, cv2.COLOR_RGB2BGR)):
        raise ImageError(f"cannot write {path}")
