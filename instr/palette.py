"""Stable instance colours and disparity colouring shared by the CLI, the app and rerun logging."""

from __future__ import annotations

import cv2
import numpy as np


def palette(n: int = 256) -> np.ndarray:
    """(n, 3) uint8 distinct colours; index 0 (background) is black. Golden-ratio hues stay stable
    per id, so instance k keeps its colour whatever else is shown."""
    hues = (np.arange(n) * 0.618033988749895) % 1.0
    hsv = np.stack([hues * 179, np.full(n, 200), np.full(n, 255)], axis=1).astype(np.uint8)
    rgb = cv2.cvtColor(hsv[None], cv2.COLOR_HSV2RGB)[0]
    rgb[0] = 0
    return rgb


PALETTE = palette()


def instance_colors(instances: np.ndarray) -> np.ndarray:
    """(H, W) integer ids -> (H, W, 3) uint8 colours."""
    return PALETTE[np.asarray(instances).astype(np.int64) % len(PALETTE)]


def overlay(image: np.ndarray, instances: np.ndarray, alpha: float = 0.5) -> np.ndarray:
    """Blend instance colours over an RGB image where instances > 0."""
    out = image.astype(np.float32).copy()
    fg = instances > 0
    out[fg] = (1 - alpha) * out[fg] + alpha * instance_colors(instances)[fg]
    return out.clip(0, 255).astype(np.uint8)


def colorize(values: np.ndarray, vmin: float | None = None, vmax: float | None = None,
             colormap: int = cv2.COLORMAP_TURBO) -> np.ndarray:
    """(H, W) float map -> (H, W, 3) uint8 RGB; invalid (non-finite) pixels black."""
    v = np.asarray(values, dtype=np.float32)
    valid = np.isfinite(v)
    if vmin is None:
        vmin = float(np.percentile(v[valid], 1)) if valid.any() else 0.0
    if vmax is None:
        vmax = float(np.percentile(v[valid], 99)) if valid.any() else 1.0
    scaled = np.clip((np.nan_to_num(v) - vmin) / max(vmax - vmin, 1e-6), 0, 1)
    rgb = cv2.cvtColor(cv2.applyColorMap((scaled * 255).astype(np.uint8), colormap), cv2.COLOR_BGR2RGB)
    rgb[~valid] = 0
    return rgb
