"""CPU stereo rendering of a Scene with open3d's ray casting.

Both views are shaded with the same view-independent model (Lambertian albedo from triplanar
textures, ambient + two point lights with ray-cast shadows), so the pair is photo-consistent and
disparity is recoverable. Per pixel we get exact instance ids and metric z-depth for the left view.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import open3d as o3d

from ..camera import Camera
from .scene import Scene, SceneObject

# sRGB-like gamma (1/2.2) of linear intensity in [0, 1], tabulated: 4096 levels are finer than 8 bits.
_GAMMA = (np.linspace(0, 1, 4096, dtype=np.float32) ** (1 / 2.2) * 255).astype(np.float32)


@dataclass
class StereoFrame:
    left: np.ndarray  # (H, W, 3) uint8 RGB
    right: np.ndarray
    gt: np.ndarray  # (H, W) uint8 instance ids, 0 = table/background
    depth: np.ndarray  # (H, W) float32 metres, 0 where nothing was hit
    camera: Camera


def _directions(camera: Camera, rot: np.ndarray) -> np.ndarray:
    """(H*W, 3) world ray directions whose camera-z is 1 (so t_hit is z-depth); both views share them."""
    u = (np.arange(camera.width, dtype=np.float32) - np.float32(camera.cx)) / np.float32(camera.fx)
    v = (np.arange(camera.height, dtype=np.float32) - np.float32(camera.cy)) / np.float32(camera.fy)
    r = rot.astype(np.float32)
    # d = u * r[:, 0] + v * r[:, 1] + r[:, 2], built by broadcasting instead of a (N, 3) @ (3, 3).
    d = u[None, :, None] * r[:, 0] + v[:, None, None] * r[:, 1] + r[:, 2]
    return d.reshape(-1, 3)


def _rays(directions: np.ndarray, center: np.ndarray) -> np.ndarray:
    """(N, 6) float32 rays [origin, direction] for open3d."""
    rays = np.empty((len(directions), 6), np.float32)
    rays[:, :3] = center.astype(np.float32)
    rays[:, 3:] = directions
    return rays


def _rowdot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise dot product (N, 3) x (N, 3) -> (N,) without an (N, 3) temporary."""
    return np.einsum("ij,ij->i", a, b)


def _times3x3(x: np.ndarray, m: np.ndarray) -> np.ndarray:
    """(N, 3) @ (3, 3) as three broadcast multiply-adds: BLAS threads only contend for so thin a product."""
    m = m.astype(np.float32)
    out = x[:, :1] * m[0]
    out += x[:, 1:2] * m[1]
    out += x[:, 2:3] * m[2]
    return out


def _triplanar(obj: SceneObject, points: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Albedo (N, 3) from the object's texture projected along the dominant local normal axis
    (box mapping: one texture lookup per pixel, fixed to the object, so both views agree)."""
    size = obj.texture.shape[0]
    local = _times3x3(points - obj.translation.astype(np.float32), obj.rotation * (size / obj.texture_scale))
    axis = np.abs(_times3x3(normals, obj.rotation)).argmax(1)
    coords = local.astype(np.int64) % size
    # axis 0 -> (y, z) plane, 1 -> (x, z), 2 -> (x, y)
    u = np.where(axis == 0, coords[:, 1], coords[:, 0])
    v = np.where(axis == 2, coords[:, 1], coords[:, 2])
    return obj.texture[v, u]


class StereoRenderer:
    """Builds the ray-casting scene once, then renders the left and right views."""

    def __init__(self, scene: Scene):
        self.scene = scene
        self.rc = o3d.t.geometry.RaycastingScene()
        self.owners: list[tuple[SceneObject, int]] = []  # (object, instance id) by geometry id
        for i, obj in enumerate(scene.objects):
            self._add(obj, i + 1)
        self._add(scene.table, 0)
        for bg in scene.background:
            self._add(bg, 0)

    def _add(self, obj: SceneObject, instance: int) -> None:
        gid = self.rc.add_triangles(o3d.core.Tensor(obj.world_vertices()), o3d.core.Tensor(obj.triangles.astype(np.uint32)))
        assert gid == len(self.owners)
        self.owners.append((obj, instance))

    def render_view(self, camera: Camera, directions: np.ndarray, center: np.ndarray, rng: np.random.Generator,
                    ambient: float, noise_sigma: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """RGB (H, W, 3) uint8, instance ids (H, W) uint8 and z-depth (H, W) float32 of one view."""
        rays = _rays(directions, center)
        hit = self.rc.cast_rays(o3d.core.Tensor(rays))
        t = hit["t_hit"].numpy()
        valid = np.isfinite(t)
        idx = np.flatnonzero(valid)
        g = hit["geometry_ids"].numpy()[idx].astype(np.int64)
        n = hit["primitive_normals"].numpy()[idx]
        d = directions[idx]
        pts = d * t[idx, None]
        pts += center.astype(np.float32)
        n[_rowdot(n, d) > 0] *= -1  # face the camera
        # Group hit points by geometry once, so each object shades one contiguous slice.
        order = np.argsort(g, kind="stable")
        bounds = np.searchsorted(g[order], np.arange(len(self.owners) + 1))
        pts_sorted, n_sorted = pts[order], n[order]
        albedo_sorted = np.empty((len(idx), 3), np.float32)
        inst_sorted = np.zeros(len(idx), np.uint8)
        for gid, (obj, inst) in enumerate(self.owners):
            a, b = bounds[gid], bounds[gid + 1]
            if b > a:
                albedo_sorted[a:b] = _triplanar(obj, pts_sorted[a:b], n_sorted[a:b])
                inst_sorted[a:b] = inst
        albedo = np.empty_like(albedo_sorted)
        albedo[order] = albedo_sorted
        ids = np.zeros(len(t), np.uint8)
        ids[idx[order]] = inst_sorted
        light = np.full(len(idx), ambient, np.float32)
        srays = np.empty((len(idx), 6), np.float32)  # [origin just off the surface, direction to light]
        np.multiply(n, np.float32(1e-4), out=srays[:, :3])
        srays[:, :3] += pts
        for pos, power in self.scene.lights:
            ldir = srays[:, 3:]
            np.subtract(pos.astype(np.float32), srays[:, :3], out=ldir)
            dist = np.sqrt(_rowdot(ldir, ldir))
            ldir /= dist[:, None]
            lam = np.maximum(_rowdot(n, ldir), 0)
            occluded = self.rc.test_occlusions(o3d.core.Tensor(srays), tnear=1e-4, tfar=float(dist.max(initial=0))).numpy()
            # test_occlusions has one tfar for all rays: re-check occluders beyond the light.
            occluded &= lam > 0
            if occluded.any():
                far = self.rc.cast_rays(o3d.core.Tensor(srays[occluded]))
                occluded[occluded] = far["t_hit"].numpy() < dist[occluded]
            lam[occluded] = 0
            light += np.float32(power) * lam / np.maximum(dist * dist, np.float32(0.5))
        color = np.full((len(t), 3), 0.5, np.float32)
        color[idx] = albedo * light[:, None]
        np.clip(color, 0, 1, out=color)
        img = _GAMMA[(color * (len(_GAMMA) - 1)).astype(np.int32)]
        noise = np.empty(img.shape, np.float32)
        cv2.setRNGSeed(int(rng.integers(2**31)))  # OpenCV's generator, seeded from ours: deterministic
        cv2.randn(noise, 0.0, float(noise_sigma))
        img += noise
        depth = np.where(valid, t, 0).astype(np.float32).reshape(camera.height, camera.width)
        rgb = np.clip(img, 0, 255).astype(np.uint8).reshape(camera.height, camera.width, 3)
        return rgb, ids.reshape(camera.height, camera.width), depth

    def render(self, camera: Camera, rng: np.random.Generator) -> StereoFrame:
        ambient = float(rng.uniform(*self.scene.meta.get("ambient", (0.15, 0.4))))
        sigma = float(rng.uniform(0.5, 4.0))
        directions = _directions(camera, self.scene.cam_rotation)
        left, gt, depth = self.render_view(camera, directions, self.scene.cam_center, rng, ambient, sigma)
        right_center = self.scene.cam_center + self.scene.cam_rotation[:, 0] * camera.baseline
        right, _, _ = self.render_view(camera, directions, right_center, rng, ambient, sigma)
        if rng.random() < 0.3:  # slight defocus, same for both views
            k = float(rng.uniform(0.4, 1.0))
            left, right = (cv2.GaussianBlur(im, (0, 0), k) for im in (left, right))
        return StereoFrame(left, right, gt, depth, camera)
