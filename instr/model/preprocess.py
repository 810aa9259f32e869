"""Stereo views as the network takes them: resized as the published ``process_im`` does, then
ImageNet-normalised."""

from __future__ import annotations

import numpy as np
import torch
from PIL import Image

MEAN = torch.tensor([0.485, 0.456, 0.406]).view(3, 1, 1)
STD = torch.tensor([0.229, 0.224, 0.225]).view(3, 1, 1)


def preprocess(rgb: np.ndarray, size: tuple[int, int]) -> torch.Tensor:
    """HxWx3 uint8 -> (1, 3, h, w) normalised float32, as the published ``process_im``: PIL bilinear
    resize (antialiased) on uint8, then to_tensor and ImageNet normalisation in float32."""
    h, w = size
    if rgb.shape[:2] != (h, w):
        rgb = np.array(Image.fromarray(rgb).resize((w, h), Image.BILINEAR))
    rgb = np.ascontiguousarray(rgb)
    if not rgb.flags.writeable:  # torch cannot share read-only memory (a caller's view, a loaded array)
        rgb = rgb.copy()
    x = torch.from_numpy(rgb).permute(2, 0, 1).float() / 255
    return ((x - MEAN) / STD).unsqueeze(0)
