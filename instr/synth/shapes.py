"""Procedural object meshes for synthetic table-top scenes, grouped in families.

Every mesh is returned in its own frame, resting on z = 0 and roughly centred on the z axis, as
(vertices (V, 3) float32, triangles (T, 3) int32).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import open3d as o3d

Mesh = tuple[np.ndarray, np.ndarray]


def _from_o3d(mesh: o3d.geometry.TriangleMesh) -> Mesh:
    v = np.asarray(mesh.vertices, dtype=np.float32)
    t = np.asarray(mesh.triangles, dtype=np.int32)
    return v, t


def _rest_on_ground(mesh: Mesh) -> Mesh:
    v, t = mesh
    v = v - np.array([v[:, 0].mean(), v[:, 1].mean(), v[:, 2].min()], dtype=np.float32)
    return v.astype(np.float32), t


def _size(rng: np.random.Generator, lo: float = 0.03, hi: float = 0.12) -> float:
    return float(rng.uniform(lo, hi))


def box(rng: np.random.Generator) -> Mesh:
    w, d, h = (_size(rng, 0.03, 0.14) for _ in range(3))
    return _rest_on_ground(_from_o3d(o3d.geometry.TriangleMesh.create_box(w, d, h)))


def ellipsoid(rng: np.random.Generator) -> Mesh:
    m = o3d.geometry.TriangleMesh.create_sphere(1.0, resolution=16)
    v, t = _from_o3d(m)
    return _rest_on_ground((v * np.array([_size(rng), _size(rng), _size(rng, 0.02, 0.08)], np.float32), t))


def cylinder(rng: np.random.Generator) -> Mesh:
    r, h = _size(rng, 0.02, 0.07), _size(rng, 0.03, 0.2)
    mesh = _from_o3d(o3d.geometry.TriangleMesh.create_cylinder(r, h, resolution=24))
    if rng.random() < 0.3:  # lying on its side
        v, t = mesh
        mesh = (v[:, [2, 1, 0]].copy(), t[:, ::-1].copy())
    return _rest_on_ground(mesh)


def cone(rng: np.random.Generator) -> Mesh:
    return _rest_on_ground(_from_o3d(o3d.geometry.TriangleMesh.create_cone(_size(rng, 0.03, 0.08), _size(rng, 0.04, 0.16))))


def torus(rng: np.random.Generator) -> Mesh:
    big = _size(rng, 0.03, 0.08)
    mesh = o3d.geometry.TriangleMesh.create_torus(big, big * rng.uniform(0.2, 0.5), 24, 12)
    return _rest_on_ground(_from_o3d(mesh))


def hull(rng: np.random.Generator) -> Mesh:
    pts = rng.normal(size=(int(rng.integers(8, 30)), 3)) * np.array([_size(rng), _size(rng), _size(rng)])
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    mesh, _ = pc.compute_convex_hull()
    return _rest_on_ground(_from_o3d(mesh))


def sweep(outline: np.ndarray, profile_r: np.ndarray, profile_z: np.ndarray) -> Mesh:
    """Stack an (S, 2) outline, scaled by profile_r at heights profile_z; caps at both ends.

    The outline must be star-shaped about the origin (the caps are fans from the axis).
    """
    n, segments = len(profile_r), len(outline)
    verts = [np.concatenate([outline * r, np.full((segments, 1), z)], axis=1) for r, z in zip(profile_r, profile_z)]
    v = np.concatenate(verts + [np.array([[0, 0, profile_z[0]], [0, 0, profile_z[-1]]])]).astype(np.float32)
    tris = []
    for i in range(n - 1):
        for j in range(segments):
            a, b = i * segments + j, i * segments + (j + 1) % segments
            c, d = a + segments, b + segments
            tris += [[a, b, d], [a, d, c]]
    bottom, top = n * segments, n * segments + 1
    for j in range(segments):
        tris.append([bottom, (j + 1) % segments, j])
        tris.append([top, (n - 1) * segments + j, (n - 1) * segments + (j + 1) % segments])
    return v, np.asarray(tris, dtype=np.int32)


def lathe(profile_r: np.ndarray, profile_z: np.ndarray, segments: int = 32) -> Mesh:
    """Revolve a (radius, height) profile about z; caps at both ends."""
    ang = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    return sweep(np.stack([np.cos(ang), np.sin(ang)], axis=1), profile_r, profile_z)


def bottle(rng: np.random.Generator) -> Mesh:
    r, h = _size(rng, 0.02, 0.05), _size(rng, 0.1, 0.25)
    z = np.linspace(0, h, 12)
    neck = rng.uniform(0.55, 0.8)
    radius = np.where(z < neck * h, r, r * (0.35 + 0.65 * np.cos(np.clip((z / h - neck) / (1 - neck), 0, 1) * np.pi / 2)))
    return lathe(radius, z)


def bowl(rng: np.random.Generator) -> Mesh:
    r, h = _size(rng, 0.04, 0.1), _size(rng, 0.03, 0.08)
    z = np.linspace(0, h, 10)
    return lathe(r * (0.5 + 0.5 * np.sqrt(z / h)), z)


def blob(rng: np.random.Generator) -> Mesh:
    m = o3d.geometry.TriangleMesh.create_sphere(1.0, resolution=20)
    v, t = _from_o3d(m)
    k = rng.normal(size=(4, 3))
    bump = sum(rng.uniform(0.05, 0.25) * np.sin(v @ kk * rng.uniform(1, 3) + rng.uniform(0, 6)) for kk in k)
    v = v * (1 + bump)[:, None] * np.array([_size(rng), _size(rng), _size(rng, 0.02, 0.08)])
    return _rest_on_ground((v.astype(np.float32), t))


def composite(rng: np.random.Generator) -> Mesh:
    """Two primitives fused into one object (a mug-like body and handle, a box with a lid...)."""
    parts = [FAMILIES[n](rng) for n in rng.choice(["box", "cylinder", "ellipsoid", "cone"], 2)]
    (v1, t1), (v2, t2) = parts
    shift = np.array([rng.uniform(-0.03, 0.03), rng.uniform(-0.03, 0.03), v1[:, 2].max() * rng.uniform(0.3, 1.0)])
    v2 = v2 * 0.7 + shift
    return _rest_on_ground((np.concatenate([v1, v2]).astype(np.float32), np.concatenate([t1, t2 + len(v1)])))


def capsule(rng: np.random.Generator) -> Mesh:
    """A pill or a sausage: a cylinder with hemispherical ends, standing or lying."""
    r, length = _size(rng, 0.015, 0.05), _size(rng, 0.03, 0.15)
    a = np.linspace(-np.pi / 2, np.pi / 2, 9)
    z = np.concatenate([r + r * np.sin(a[:5]), length + r + r * np.sin(a[4:])])
    radius = np.maximum(np.concatenate([r * np.cos(a[:5]), r * np.cos(a[4:])]), 1e-4)
    v, t = lathe(radius, z - z.min(), 24)
    if rng.random() < 0.6:  # lying on its side
        v, t = v[:, [2, 1, 0]].copy(), t[:, ::-1].copy()
    return _rest_on_ground((v, t))


def prism(rng: np.random.Generator) -> Mesh:
    """A 3-, 5- or 6-sided prism (a chocolate bar, a pencil box, a nut)."""
    sides = int(rng.choice([3, 5, 6]))
    r, h = _size(rng, 0.02, 0.07), _size(rng, 0.02, 0.15)
    return _rest_on_ground(lathe(np.array([r, r]), np.array([0.0, h]), sides))


def mug(rng: np.random.Generator) -> Mesh:
    """An open cup (inner wall and floor) with a ring handle."""
    r, h, wall = _size(rng, 0.03, 0.05), _size(rng, 0.06, 0.11), rng.uniform(0.003, 0.006)
    cup_r = np.array([r * 0.9, r, r, r - wall, r - wall])
    cup_z = np.array([0.0, 0.005, h, h, h * 0.1])
    v1, t1 = lathe(cup_r, cup_z, 32)
    handle = o3d.geometry.TriangleMesh.create_torus(h * 0.3, wall * 1.5, 20, 8)
    v2, t2 = _from_o3d(handle)
    v2 = v2[:, [0, 2, 1]] + np.array([r + h * 0.2, 0.0, h * 0.55], np.float32)  # upright ring beside the wall
    return _rest_on_ground((np.concatenate([v1, v2]).astype(np.float32), np.concatenate([t1, t2 + len(v1)])))


def superquadric(rng: np.random.Generator) -> Mesh:
    """A superellipsoid: exponents below 1 round a box's corners, above 1 pinch a diamond or a star."""
    v, t = _from_o3d(o3d.geometry.TriangleMesh.create_sphere(1.0, resolution=20))
    e = np.array([rng.uniform(0.3, 1.8)] * 2 + [rng.uniform(0.3, 1.8)], np.float32)
    v = np.sign(v) * np.abs(v) ** e * np.array([_size(rng), _size(rng), _size(rng, 0.02, 0.08)], np.float32)
    return _rest_on_ground((v.astype(np.float32), t))


def extrusion(rng: np.random.Generator) -> Mesh:
    """A flat-topped solid over a random star-shaped outline (stars, gears, crescents' cousins)."""
    k = int(rng.integers(5, 14))
    ang = np.sort(rng.uniform(0, 2 * np.pi, k))
    radius = rng.uniform(0.35, 1.0, k)
    outline = np.stack([np.cos(ang), np.sin(ang)], axis=1) * radius[:, None]
    r, h = _size(rng, 0.03, 0.08), _size(rng, 0.015, 0.12)
    taper = rng.uniform(0.6, 1.0)
    return _rest_on_ground(sweep(outline, np.array([r, r * taper]), np.array([0.0, h])))


def deform(mesh: Mesh, rng: np.random.Generator) -> Mesh:
    """Taper, twist and lean a mesh about its vertical axis (training variety for any family)."""
    v, t = mesh
    h = max(float(v[:, 2].max()), 1e-4)
    u = v[:, 2:3] / h  # 0 at the table, 1 at the top
    a = rng.uniform(-0.8, 0.8) * u[:, 0]
    c, s = np.cos(a), np.sin(a)
    xy = v[:, :2] * (1 + rng.uniform(-0.5, 0.4) * u)
    xy = np.stack([c * xy[:, 0] - s * xy[:, 1], s * xy[:, 0] + c * xy[:, 1]], axis=1)
    xy = xy + rng.uniform(-0.25, 0.25, 2) * h * u
    return _rest_on_ground((np.concatenate([xy, v[:, 2:3]], axis=1).astype(np.float32), t))


FAMILIES: dict[str, Callable[[np.random.Generator], Mesh]] = {
    "box": box, "ellipsoid": ellipsoid, "cylinder": cylinder, "cone": cone, "torus": torus,
    "hull": hull, "bottle": bottle, "bowl": bowl, "blob": blob, "composite": composite,
    "capsule": capsule, "prism": prism, "mug": mug, "superquadric": superquadric, "extrusion": extrusion,
}
# Whole families kept out of training so validation measures generalisation to unseen shapes.
HELD_OUT_SHAPES = ("torus", "bowl")
# Families only the second held-out domain (split "domain2") draws: neither training nor validation.
DOMAIN2_SHAPES = ("capsule", "prism", "mug")
# Families only the broader training generators (splits "train2", "train3") draw; added after the validation and
# domain-2 sets were fixed, so neither of those draws them.
TRAIN2_SHAPES = ("superquadric", "extrusion")
