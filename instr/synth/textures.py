"""Procedural and photographic textures (scikit-image ships its sample photos in the wheel)."""

from __future__ import annotations

from collections.abc import Callable
from functools import cache

import cv2
import numpy as np
from skimage import data as skdata

SIZE = 256


def _color(rng: np.random.Generator) -> np.ndarray:
    hsv = np.array([[[rng.uniform(0, 179), rng.uniform(40, 255), rng.uniform(60, 255)]]], np.uint8)
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)[0, 0].astype(np.float32)


def solid(rng: np.random.Generator) -> np.ndarray:
    noise = rng.normal(0, 6, (SIZE, SIZE, 1))
    return _color(rng) + noise


def noise(rng: np.random.Generator) -> np.ndarray:
    n = cv2.GaussianBlur(rng.normal(size=(SIZE, SIZE)).astype(np.float32), (0, 0), rng.uniform(2, 12))
    n = (n - n.min()) / (np.ptp(n) + 1e-6)
    return _color(rng) * n[..., None] + _color(rng) * (1 - n[..., None])


def stripes(rng: np.random.Generator) -> np.ndarray:
    y, x = np.mgrid[0:SIZE, 0:SIZE]
    a = rng.uniform(0, np.pi)
    s = (np.sin((x * np.cos(a) + y * np.sin(a)) * rng.uniform(0.05, 0.4)) > 0)[..., None]
    return np.where(s, _color(rng), _color(rng))


def checker(rng: np.random.Generator) -> np.ndarray:
    y, x = np.mgrid[0:SIZE, 0:SIZE]
    k = int(rng.integers(8, 64))
    s = (((x // k) + (y // k)) % 2 == 0)[..., None]
    return np.where(s, _color(rng), _color(rng))


def dots(rng: np.random.Generator) -> np.ndarray:
    img = np.broadcast_to(_color(rng), (SIZE, SIZE, 3)).copy()
    for _ in range(int(rng.integers(10, 60))):
        c = tuple(int(v) for v in _color(rng))
        cv2.circle(img, (int(rng.integers(0, SIZE)), int(rng.integers(0, SIZE))), int(rng.integers(3, 25)), c, -1)
    return img


@cache
def _photo(name: str) -> np.ndarray:
    img = getattr(skdata, name)()
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    return img[..., :3].astype(np.float32)


PHOTOS_TRAIN = ("astronaut", "rocket", "brick", "grass", "gravel", "camera", "coins")
PHOTOS_VAL = ("coffee", "chelsea")
# The second held-out domain: photographs and printed pages no other split sees.
PHOTOS_DOMAIN2 = ("hubble_deep_field", "immunohistochemistry", "retina", "page", "text", "moon")


def _photo_crop(rng: np.random.Generator, names: tuple[str, ...]) -> np.ndarray:
    img = _photo(str(rng.choice(names)))
    h, w = img.shape[:2]
    s = int(rng.integers(min(h, w) // 4, min(h, w)))
    y, x = int(rng.integers(0, h - s + 1)), int(rng.integers(0, w - s + 1))
    crop = cv2.resize(img[y : y + s, x : x + s], (SIZE, SIZE))
    if rng.random() < 0.5:  # tint so photos do not all read as the same few colours
        crop = crop * (_color(rng) / 255 * 0.6 + 0.4)
    return crop


def photo(rng: np.random.Generator) -> np.ndarray:
    return _photo_crop(rng, PHOTOS_TRAIN)


def photo_val(rng: np.random.Generator) -> np.ndarray:
    return _photo_crop(rng, PHOTOS_VAL)


def photo_domain2(rng: np.random.Generator) -> np.ndarray:
    return _photo_crop(rng, PHOTOS_DOMAIN2)


def voronoi(rng: np.random.Generator) -> np.ndarray:
    """Flat-coloured cells (pebbles, crackle glaze, a patchwork)."""
    pts = rng.uniform(0, SIZE, (int(rng.integers(6, 48)), 2))
    y, x = np.mgrid[0:SIZE, 0:SIZE]
    nearest = np.argmin((x[..., None] - pts[:, 0]) ** 2 + (y[..., None] - pts[:, 1]) ** 2, axis=2)
    palette = np.stack([_color(rng) for _ in range(len(pts))])
    return palette[nearest]


def marble(rng: np.random.Generator) -> np.ndarray:
    """Veins: a sine wave along a random direction, warped by smooth noise (marble, wood grain)."""
    y, x = np.mgrid[0:SIZE, 0:SIZE].astype(np.float32)
    warp = cv2.GaussianBlur(rng.normal(size=(SIZE, SIZE)).astype(np.float32), (0, 0), rng.uniform(6, 20))
    warp = warp / (np.abs(warp).max() + 1e-6)
    a = rng.uniform(0, np.pi)
    v = 0.5 + 0.5 * np.sin((x * np.cos(a) + y * np.sin(a)) * rng.uniform(0.03, 0.2) + warp * rng.uniform(2, 8))
    v = v[..., None] ** rng.uniform(0.5, 3)
    return _color(rng) * v + _color(rng) * (1 - v)


def gradient(rng: np.random.Generator) -> np.ndarray:
    """A smooth two-colour ramp with little texture (the hard case for matching)."""
    y, x = np.mgrid[0:SIZE, 0:SIZE].astype(np.float32) / SIZE
    a = rng.uniform(0, 2 * np.pi)
    v = np.clip((x - 0.5) * np.cos(a) + (y - 0.5) * np.sin(a) + 0.5, 0, 1)[..., None]
    return _color(rng) * v + _color(rng) * (1 - v) + rng.normal(0, 3, (SIZE, SIZE, 1))


def polygons(rng: np.random.Generator) -> np.ndarray:
    """Overlapping filled polygons (labels, prints, packaging)."""
    img = np.broadcast_to(_color(rng), (SIZE, SIZE, 3)).copy()
    for _ in range(int(rng.integers(3, 25))):
        c = rng.uniform(0, SIZE, 2)
        k = int(rng.integers(3, 7))
        ang = np.sort(rng.uniform(0, 2 * np.pi, k))
        r = rng.uniform(8, 70)
        pts = (c + np.stack([np.cos(ang), np.sin(ang)], axis=1) * r * rng.uniform(0.5, 1, (k, 1))).astype(np.int32)
        cv2.fillPoly(img, [pts], tuple(float(v) for v in _color(rng)))
    return img


FAMILIES: dict[str, Callable[[np.random.Generator], np.ndarray]] = {
    "solid": solid, "noise": noise, "stripes": stripes, "checker": checker, "dots": dots, "photo": photo,
    "photo_val": photo_val, "photo_domain2": photo_domain2, "voronoi": voronoi, "marble": marble,
    "gradient": gradient, "polygons": polygons,
}
HELD_OUT_TEXTURES = ("checker", "photo_val")
DOMAIN2_TEXTURES = ("photo_domain2",)
# Only the broader training generators (splits "train2", "train3") draw these (see shapes.TRAIN2_SHAPES).
TRAIN2_TEXTURES = ("voronoi", "marble", "gradient", "polygons")


def make_texture(rng: np.random.Generator, family: str) -> np.ndarray:
    """(SIZE, SIZE, 3) float32 albedo in [0, 1]."""
    return np.clip(FAMILIES[family](rng), 0, 255).astype(np.float32) / 255.0
