"""The published photometric augmentations, applied to each view independently (spec section 5)."""

from __future__ import annotations

import numpy as np
from PIL import Image, ImageEnhance, ImageFilter


def augment_view(rgb: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """HxWx3 uint8 -> augmented copy. Order and probabilities as published."""
    img = Image.fromarray(rgb)
    if rng.random() < 0.4:
        img = ImageEnhance.Sharpness(img).enhance(rng.uniform(0, 2))
    if rng.random() < 0.3:
        img = ImageEnhance.Contrast(img).enhance(rng.uniform(0.2, 1.0))
    if rng.random() < 0.5:
        img = ImageEnhance.Brightness(img).enhance(rng.uniform(0.1, 1.0))
    if rng.random() < 0.3:
        img = ImageEnhance.Color(img).enhance(rng.uniform(0, 0.5))
    out = np.asarray(img)
    if rng.random() < 0.3:
        out = out[:, :, rng.permutation(3)]
    if rng.random() < 0.2:
        out = np.asarray(Image.fromarray(np.ascontiguousarray(out)).filter(ImageFilter.GaussianBlur(int(rng.integers(1, 4)))))
    if rng.random() < 0.2:
        out = out.copy()
        u = rng.random(out.shape[:2])
        out[u < 0.0025] = 255
        out[(u >= 0.0025) & (u < 0.005)] = 0
    return np.ascontiguousarray(out)
