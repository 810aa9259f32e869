"""Stable instance colours and disparity colouring shared by the CLI, the app and rerun logging."""

from __future__ import annotations

import cv2
import numpy as np

# Instance colours, chosen once (greedily, farthest-first in CIEDE2000) from an RGB grid of step 15
# restricted to saturated mid-light colours (L* 40-88, chroma > 35), away from the colours reserved
# below: every two of the first 15 (one per query of the shipped weights) are >= 19.8 apart, the
# first 48 >= 11.8 (tests/test_palette.py measures it). Ids past 48 repeat the table.
INSTANCE_TABLE = (
    (210, 75, 0), (75, 135, 0), (30, 120, 195), (225, 180, 0), (0, 255, 75), (180, 30, 90), (255, 150, 165),
    (180, 180, 255), (120, 90, 0), (0, 150, 135), (105, 45, 255), (60, 195, 255), (255, 165, 105),
    (135, 105, 165), (210, 225, 150), (255, 30, 75), (105, 210, 165), (165, 135, 75), (255, 165, 255),
    (240, 75, 150), (150, 180, 0), (180, 0, 165), (120, 120, 255), (150, 75, 60), (15, 120, 75), (0, 180, 60),
    (210, 120, 0), (0, 180, 195), (225, 225, 0), (75, 90, 165), (255, 120, 90), (255, 210, 150),
    (105, 165, 255), (0, 150, 195), (180, 135, 225), (150, 75, 0), (135, 135, 0), (90, 105, 45),
    (135, 75, 120), (210, 0, 30), (210, 135, 180), (195, 105, 105), (90, 165, 120), (255, 165, 15),
    (165, 90, 225), (165, 240, 0), (135, 210, 105), (195, 180, 105),
)
# Colours no instance takes: the background (black), the viewer's background and outlines (white),
# the 3-D reference cloud (magenta) and the annotator's preview of a fill or click (cyan).
REFERENCE_COLOR = (255, 0, 255)
PREVIEW_COLOR = (0, 255, 255)
RESERVED = ((0, 0, 0), (255, 255, 255), REFERENCE_COLOR, PREVIEW_COLOR)


def palette(n: int = 256) -> np.ndarray:
    """(n, 3) uint8 colours; index 0 (background) is black, id k >= 1 takes ``INSTANCE_TABLE[(k - 1) %
    48]``, so instance k keeps its colour whatever else is shown."""
    table = np.asarray(INSTANCE_TABLE, np.uint8)
    rgb = np.zeros((n, 3), np.uint8)
    if n > 1:
        rgb[1:] = table[np.arange(n - 1) % len(table)]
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
