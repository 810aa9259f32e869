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


@dataclass
class StereoFrame:
    left: np.ndarray  # (H, W, 3) uint8 RGB
    right: np.ndarray
    gt: np.ndarray  # (H, W) uint8 instance ids, 0 = table/background
    depth: np.ndarray  # (H, W) float32 metres, 0 where nothing was hit
    camera: Camera


def _rays(camera: Camera, rot: np.ndarray, center: np.ndarray) -> np.ndarray:
    """(H*W, 6) rays with un-normalised directions whose camera-z is 1, so t_hit is z-depth."""
    v, u = np.mgrid[0 : camera.height, 0 : camera.width].astype(np.float32)
    d = np.stack([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, np.ones_like(u)], -1).reshape(-1, 3)
    d = d @ rot.T.astype(np.float32)
    o = np.broadcast_to(center.astype(np.float32), d.shape)
    return np.concatenate([o, d], axis=1).astype(np.float32)


def _triplanar(obj: SceneObject, points: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Albedo (N, 3) from the object's texture projected along the dominant local normal axis
    (box mapping: one texture lookup per pixel, fixed to the object, so both views agree)."""
    local = (points - obj.translation) @ obj.rotation
    axis = np.abs(normals @ obj.rotation).argmax(1)
    size = obj.texture.shape[0]
    coords = (local / obj.texture_scale * size).astype(np.int64) % size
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

    def render_view(self, camera: Camera, center: np.ndarray, rng: np.random.Generator,
                    ambient: float, noise_sigma: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        rays = _rays(camera, self.scene.cam_rotation, center)
        hit = self.rc.cast_rays(o3d.core.Tensor(rays))
        t = hit["t_hit"].numpy()
        gids = hit["geometry_ids"].numpy().astype(np.int64)
        normals = hit["primitive_normals"].numpy()
        valid = np.isfinite(t)
        color = np.full((len(t), 3), 0.5, np.float32)
        ids = np.zeros(len(t), np.uint8)
        idx = np.nonzero(valid)[0]
        pts = rays[idx, :3] + rays[idx, 3:] * t[idx, None]
        n = normals[idx]
        n = np.where(((n * rays[idx, 3:]).sum(1) > 0)[:, None], -n, n)  # face the camera
        albedo = np.zeros((len(idx), 3), np.float32)
        g = gids[idx]
        order = np.argsort(g, kind="stable")
        bounds = np.searchsorted(g[order], np.arange(len(self.owners) + 1))
        for gid, (obj, inst) in enumerate(self.owners):
            sel = order[bounds[gid]:bounds[gid + 1]]
            if len(sel):
                albedo[sel] = _triplanar(obj, pts[sel], n[sel])
                ids[idx[sel]] = inst
        light = np.full((len(idx), 1), ambient, np.float32)
        origin = pts + n * 1e-4
        for pos, power in self.scene.lights:
            to_l = pos.astype(np.float32) - origin
            dist = np.linalg.norm(to_l, axis=1, keepdims=True)
            ldir = to_l / dist
            lam = np.clip((n * ldir).sum(1, keepdims=True), 0, None)
            srays = o3d.core.Tensor(np.concatenate([origin, ldir], 1).astype(np.float32))
            occluded = self.rc.test_occlusions(srays, tnear=1e-4, tfar=dist[:, 0].max()).numpy()
            # test_occlusions has one tfar for all rays: re-check occluders beyond the light.
            if occluded.any():
                far = self.rc.cast_rays(o3d.core.Tensor(np.concatenate([origin[occluded], ldir[occluded]], 1)))
                occluded[occluded] = far["t_hit"].numpy() < dist[occluded, 0]
            light += power * lam * (~occluded)[:, None] / np.maximum(dist**2, 0.5)
        color[idx] = albedo * light
        img = np.clip(color.reshape(camera.height, camera.width, 3), 0, 1) ** (1 / 2.2)
        img = img * 255 + rng.normal(0, noise_sigma, img.shape)
        depth = np.where(valid, t, 0).astype(np.float32).reshape(camera.height, camera.width)
        return np.clip(img, 0, 255).astype(np.uint8), ids.reshape(camera.height, camera.width), depth

    def render(self, camera: Camera, rng: np.random.Generator) -> StereoFrame:
        ambient = float(rng.uniform(0.15, 0.4))
        sigma = float(rng.uniform(0.5, 4.0))
        left, gt, depth = self.render_view(camera, self.scene.cam_center, rng, ambient, sigma)
        right_center = self.scene.cam_center + self.scene.cam_rotation[:, 0] * camera.baseline
        right, _, _ = self.render_view(camera, right_center, rng, ambient, sigma)
        if rng.random() < 0.3:  # slight defocus, same for both views
            k = float(rng.uniform(0.4, 1.0))
            left, right = (cv2.GaussianBlur(im, (0, 0), k) for im in (left, right))
        return StereoFrame(left, right, gt, depth, camera)
