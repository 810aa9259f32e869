"""Random table-top scene layouts: objects on a table, a stereo camera looking at them, two lights."""

from __future__ import annotations

from collections.abc import Collection
from dataclasses import dataclass, field

import numpy as np

from . import shapes, textures
from .splits import CONDITIONS, SPLITS


@dataclass
class SceneObject:
    vertices: np.ndarray  # (V, 3) in the object frame
    triangles: np.ndarray  # (T, 3)
    rotation: np.ndarray  # (3, 3) object -> world
    translation: np.ndarray  # (3,)
    texture: np.ndarray  # (S, S, 3) albedo in [0, 1]
    texture_scale: float  # metres per texture repeat
    family: str = ""

    def world_vertices(self) -> np.ndarray:
        return (self.vertices @ self.rotation.T + self.translation).astype(np.float32)


@dataclass
class Scene:
    objects: list[SceneObject]
    table: SceneObject
    background: list[SceneObject]
    lights: list[tuple[np.ndarray, float]]  # (position, intensity)
    cam_rotation: np.ndarray  # (3, 3) camera -> world (x right, y down, z forward)
    cam_center: np.ndarray  # (3,) left camera centre in the world
    kind: str = "simple"
    meta: dict = field(default_factory=dict)


def rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def look_at(eye: np.ndarray, target: np.ndarray, roll: float) -> np.ndarray:
    """Camera-to-world rotation with z towards the target, image y pointing down, rolled."""
    z = target - eye
    z = z / np.linalg.norm(z)
    up = np.array([0.0, 0.0, 1.0])
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-6:  # looking straight down
        x = np.array([1.0, 0.0, 0.0])
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    r = np.stack([x, y, z], axis=1)
    c, s = np.cos(roll), np.sin(roll)
    return r @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def _more_variety(split: str) -> bool:
    return split in ("train2", "train3")


def _texture(rng: np.random.Generator, split: str) -> np.ndarray:
    if split == "domain2":  # mostly unseen photographs and pages, else the plain families
        names = list(textures.DOMAIN2_TEXTURES) if rng.random() < 0.6 else ["solid", "noise", "stripes", "dots"]
        return textures.make_texture(rng, str(rng.choice(names)))
    names = [n for n in textures.FAMILIES if n not in textures.DOMAIN2_TEXTURES
             and (split == "val" or n not in textures.HELD_OUT_TEXTURES)
             and (_more_variety(split) or n not in textures.TRAIN2_TEXTURES)]
    if split == "val" and rng.random() < 0.5:
        names = list(textures.HELD_OUT_TEXTURES)
    return textures.make_texture(rng, str(rng.choice(names)))


def _shape_family(rng: np.random.Generator, split: str) -> str:
    if split == "domain2":  # unseen families, with some held-out and common ones among them
        r = rng.random()
        names = shapes.DOMAIN2_SHAPES if r < 0.6 else shapes.HELD_OUT_SHAPES if r < 0.75 else ("box", "cylinder", "bottle")
        return str(rng.choice(names))
    names = [n for n in shapes.FAMILIES if n not in shapes.HELD_OUT_SHAPES and n not in shapes.DOMAIN2_SHAPES
             and (_more_variety(split) or n not in shapes.TRAIN2_SHAPES)]
    if split == "val" and rng.random() < 0.4:
        names = list(shapes.HELD_OUT_SHAPES)
    return str(rng.choice(names))


def _slab(size: tuple[float, float], z: float, texture: np.ndarray, scale: float) -> SceneObject:
    sx, sy = size
    v = np.array([[-sx, -sy, 0], [sx, -sy, 0], [sx, sy, 0], [-sx, sy, 0]], np.float32)
    t = np.array([[0, 1, 2], [0, 2, 3]], np.int32)
    return SceneObject(v, t, np.eye(3), np.array([0.0, 0.0, z]), texture, scale, "slab")


def split_conditions(rng: np.random.Generator, split: str) -> frozenset[str]:
    """The ``CONDITIONS`` a scene of ``split`` is rendered under: all for "domain2", each with
    probability 0.5 for "train3" (drawn from ``rng``), none for the others."""
    if split == "domain2":
        return frozenset(CONDITIONS)
    if split == "train3":
        return frozenset(c for c in CONDITIONS if rng.random() < 0.5)
    return frozenset()


def make_scene(rng: np.random.Generator, kind: str = "simple", split: str = "train",
               n_objects: tuple[int, int] | None = None, conditions: Collection[str] | None = None) -> Scene:
    """kind: "simple" (objects apart) or "difficult" (touching and stacked), as in STIOS.

    split "domain2" is the second held-out domain: unseen shape families and photographs, more
    clutter (8-16 objects), one to three lights with less ambient light, and a lower, more tilted
    camera (elevation 15-40 degrees instead of 30-89, roll up to 60 degrees instead of 45).
    conditions: which of those scene ``CONDITIONS`` apply, whatever the split's shapes and textures
    (None: the split's own, ``split_conditions``); how the domain gap is taken apart
    (``benchmarks/domain_gap.py``).
    """
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; choose one of {', '.join(SPLITS)}")
    unknown = set(conditions or ()) - set(CONDITIONS)
    if unknown:
        raise ValueError(f"unknown scene condition {sorted(unknown)[0]!r}; choose from {', '.join(CONDITIONS)}")
    shifted = split_conditions(rng, split) if conditions is None else frozenset(conditions)
    n_objects = n_objects or ((8, 16) if "clutter" in shifted else (4, 12))
    n = int(rng.integers(n_objects[0], n_objects[1] + 1))
    spread = rng.uniform(0.15, 0.4)
    placed: list[tuple[np.ndarray, float, float]] = []  # (xy, radius, top z)
    objects: list[SceneObject] = []
    for _ in range(n):
        family = _shape_family(rng, split)
        v, t = shapes.FAMILIES[family](rng)
        if _more_variety(split) and rng.random() < 0.5:
            v, t = shapes.deform((v, t), rng)
        rot = rot_z(rng.uniform(0, 2 * np.pi))
        radius = float(np.linalg.norm(v[:, :2], axis=1).max())
        height = float(v[:, 2].max())
        pos, z = None, 0.0
        for _attempt in range(30):
            if kind == "difficult" and placed and rng.random() < 0.7:
                base_xy, base_r, base_top = placed[int(rng.integers(len(placed)))]
                if rng.random() < 0.3 and radius < 0.08:  # stack on top
                    pos, z = base_xy + rng.normal(0, 0.01, 2), base_top
                    break
                ang = rng.uniform(0, 2 * np.pi)
                cand = base_xy + (base_r + radius) * rng.uniform(0.85, 1.0) * np.array([np.cos(ang), np.sin(ang)])
                margin = 0.8
            else:
                cand = rng.uniform(-spread, spread, 2)
                margin = 1.05
            if all(np.linalg.norm(cand - p) > margin * (r + radius) for p, r, _ in placed):
                pos = cand
                break
        if pos is None:
            continue
        placed.append((pos, radius, z + height))
        objects.append(SceneObject(v, t, rot, np.array([pos[0], pos[1], z]), _texture(rng, split),
                                   rng.uniform(0.05, 0.4), family))
    table = _slab((rng.uniform(0.6, 1.2), rng.uniform(0.6, 1.2)), 0.0, _texture(rng, split), rng.uniform(0.1, 1.0))
    floor = _slab((6.0, 6.0), -rng.uniform(0.6, 0.9), _texture(rng, split), rng.uniform(0.3, 2.0))
    if "lights" in shifted:  # low, raking lights: long shadows and dark sides
        lights = [(np.array([rng.uniform(-1.5, 1.5), rng.uniform(-1.5, 1.5), rng.uniform(0.3, 1.2)]),
                   rng.uniform(0.4, 2.0)) for _ in range(int(rng.integers(1, 4)))]
    else:
        lights = [(np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(1.0, 1.5)]), rng.uniform(0.6, 1.4))
                  for _ in range(2)]
    target = (placed[int(rng.integers(len(placed)))][0] if placed else np.zeros(2)) + rng.normal(0, 0.05, 2)
    target = np.array([target[0], target[1], 0.02])
    elev_deg, roll = ((15, 40), 1.05) if "camera" in shifted else ((30, 89), 0.785)
    dist, elev, azim = rng.uniform(0.3, 1.5), np.deg2rad(rng.uniform(*elev_deg)), rng.uniform(0, 2 * np.pi)
    eye = target + dist * np.array([np.cos(elev) * np.cos(azim), np.cos(elev) * np.sin(azim), np.sin(elev)])
    rot = look_at(eye, target, rng.uniform(-roll, roll))
    meta = {"distance": float(dist), "elevation_deg": float(np.rad2deg(elev))}
    if "lights" in shifted:
        meta["ambient"] = (0.05, 0.2)
    return Scene(objects, table, [floor], lights, rot, eye, kind, meta)
