"""Pushing a tab's state into its viser scene. Scene tree:

    /images/left        left image with instance overlay (or errors vs gt)
    /images/right       right image
    /images/disparity   predicted disparity (or depth), colour-mapped
    /images/attention   the selected query's attention over the left image
    /images/reference   gt depth or SGBM disparity, when available
    /cloud/points       back-projected predicted disparity
    /cloud/reference    SGBM or gt cloud
    /cloud/camera       the left camera frustum
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import viser

from instr.palette import instance_colors

from . import compose
from .state import ClientState

IMAGE_W = 1.0  # world width of one image plane in the 2-D view
GAP = 0.06
JPEG_Q = 85
# camera frame (x right, y down, z forward) -> viewer world (x right, y up, z towards the viewer)
CAM_TO_WORLD_WXYZ = (0.0, 1.0, 0.0, 0.0)


@dataclass
class DisplaySettings:
    opacity: float = 0.5
    score_threshold: float = 0.5
    layer: int = -1
    head: int | None = None
    query: int = 0
    show_errors: bool = False
    map_kind: str = "disparity"  # or "depth"
    map_min: float = 0.0
    map_max: float = 0.0  # 0 = automatic
    mode: str = "2D"
    point_size: float = 0.003
    cloud_colors: str = "rgb"
    reference_cloud: str = "none"  # "sgbm", "gt" or "none"
    max_depth: float = 3.0


def image_layout(aspect: float) -> dict[str, tuple[float, float]]:
    """Centres of the four/five image planes in the 2-D view (left-right, then maps)."""
    h = IMAGE_W * aspect
    dx, dy = IMAGE_W / 2 + GAP / 2, h / 2 + GAP / 2
    return {"left": (-dx, dy), "right": (dx, dy), "disparity": (-dx, -dy), "attention": (dx, -dy),
            "reference": (3 * dx, -dy)}


def pixel_from_world(point: tuple[float, float, float], shape: tuple[int, int]) -> tuple[float, float] | None:
    """World point on the /images/left plane -> (col, row) in the left image, or None outside."""
    h, w = shape
    aspect = h / w
    cx, cy = image_layout(aspect)["left"]
    u = (point[0] - (cx - IMAGE_W / 2)) / IMAGE_W * w
    v = ((cy + IMAGE_W * aspect / 2) - point[1]) / (IMAGE_W * aspect) * h
    return (u, v) if 0 <= u < w and 0 <= v < h else None


def pixel_from_ray(origin, direction, shape: tuple[int, int]) -> tuple[float, float] | None:
    """Intersect a click ray with the z = 0 image plane and map it to left-image pixels."""
    o, d = np.asarray(origin, float), np.asarray(direction, float)
    if abs(d[2]) < 1e-9:
        return None
    t = -o[2] / d[2]
    return pixel_from_world(tuple(o + t * d), shape)


def _map_range(values: np.ndarray, s: DisplaySettings) -> tuple[float, float]:
    if s.map_max > s.map_min:
        return s.map_min, s.map_max
    sub = values[::4, ::4]  # percentiles of a subsample: same range, 16x less sorting
    valid = sub[sub > 0]
    if not valid.size:
        return 0.0, 1.0
    return float(np.percentile(valid, 2)), float(np.percentile(valid, 98))


def reference_map(state: ClientState, s: DisplaySettings) -> np.ndarray | None:
    """gt depth/disparity when the frame has it, else SGBM disparity, in the chosen kind."""
    fr = state.frame
    if fr is None:
        return None
    if fr.depth is not None:
        return fr.depth if s.map_kind == "depth" else fr.camera.depth_to_disparity(fr.depth)
    if state.sgbm is not None:
        return fr.camera.disparity_to_depth(state.sgbm) if s.map_kind == "depth" else state.sgbm
    return None


def show_images(client: viser.ClientHandle, state: ClientState, s: DisplaySettings) -> None:
    fr, b = state.frame, state.bundle
    if fr is None:
        return
    h, w = fr.left.shape[:2]
    pos = image_layout(h / w)
    ih = IMAGE_W * h / w

    def put(name: str, img: np.ndarray) -> None:
        x, y = pos[name]
        client.scene.add_image(f"/images/{name}", img, IMAGE_W, ih, format="jpeg", jpeg_quality=JPEG_Q,
                               position=(x, y, 0.0))

    left = fr.left
    if b is not None:
        inst = b.instances(s.score_threshold, s.layer)
        left = (compose.error_overlay(fr.left, inst.instances, fr.gt) if s.show_errors and fr.gt is not None
                else compose.instance_overlay(fr.left, inst, s.opacity, state.hidden))
        values = b.depth if s.map_kind == "depth" else b.disparity
        lo, hi = _map_range(values, s)
        put("disparity", compose.depth_image(values, lo, hi))
        maps = b.attention_maps(s.layer, s.head)
        put("attention", compose.attention_overlay(fr.left, maps[min(s.query, len(maps) - 1)]))
        ref = reference_map(state, s)
        if ref is not None:
            put("reference", compose.depth_image(ref, lo, hi))
        else:
            client.scene.add_frame("/images/reference", show_axes=False, visible=False)
    put("left", left)
    put("right", fr.right)


def show_cloud(client: viser.ClientHandle, state: ClientState, s: DisplaySettings) -> None:
    fr, b = state.frame, state.bundle
    if fr is None or b is None:
        return
    cam = b.camera
    depth = np.where(b.depth <= s.max_depth, b.depth, 0)
    stride = max(1, int(np.sqrt(fr.left.shape[0] * fr.left.shape[1] / 150_000)))
    mask = np.zeros(depth.shape, bool)
    mask[::stride, ::stride] = True
    pts, pix = cam.backproject(depth, mask)
    if s.cloud_colors == "instances":
        inst = b.instances(s.score_threshold, s.layer)
        ids = inst.instances.astype(np.int64)
        colors = instance_colors(np.where(ids > 0, inst.query_ids[np.maximum(ids - 1, 0)] + 1, 0))
        cols = np.where((inst.instances[pix[:, 0], pix[:, 1]] > 0)[:, None], colors[pix[:, 0], pix[:, 1]],
                        fr.left[pix[:, 0], pix[:, 1]] // 3)
    else:
        cols = fr.left[pix[:, 0], pix[:, 1]]
    client.scene.add_point_cloud("/cloud/points", pts.astype(np.float32), cols.astype(np.uint8),
                                 point_size=s.point_size, precision="float32", wxyz=CAM_TO_WORLD_WXYZ)
    ref = None
    if s.reference_cloud == "gt" and fr.depth is not None:
        ref = fr.depth
    elif s.reference_cloud == "sgbm" and state.sgbm is not None:
        ref = cam.disparity_to_depth(state.sgbm)
    if ref is not None:
        rpts, _ = cam.backproject(np.where(ref <= s.max_depth, ref, 0), mask)
        client.scene.add_point_cloud("/cloud/reference", rpts.astype(np.float32), (255, 200, 0),
                                     point_size=s.point_size, precision="float32", wxyz=CAM_TO_WORLD_WXYZ)
    else:
        client.scene.add_frame("/cloud/reference", show_axes=False)
    fov = 2 * np.arctan2(cam.height / 2, cam.fy)
    client.scene.add_camera_frustum("/cloud/camera", fov=float(fov), aspect=cam.width / cam.height, scale=0.08,
                                    image=fr.left[::4, ::4], format="jpeg", wxyz=CAM_TO_WORLD_WXYZ)


def place_camera(client: viser.ClientHandle, position, look_at) -> None:
    """Point the viewer's camera; re-applied once when the browser first reports its camera, since a
    freshly connected client can overwrite an earlier setting with its own initial view."""
    def apply() -> None:
        client.camera.up_direction = (0.0, 1.0, 0.0)
        client.camera.position = position
        client.camera.look_at = look_at

    apply()
    if not getattr(client, "_instr_camera_hooked", False):
        client._instr_camera_hooked = True
        pending = {"n": 1}

        @client.camera.on_update
        def _(_cam) -> None:
            if pending["n"] > 0:
                pending["n"] -= 1
                apply()


def show_mode(client: viser.ClientHandle, mode: str, aspect: float) -> None:
    """Switch between the 2-D image grid and the 3-D point cloud, moving the viewer's camera."""
    client.scene.add_frame("/images", show_axes=False, visible=mode == "2D")
    client.scene.add_frame("/cloud", show_axes=False, visible=mode == "3D")
    if mode == "2D":
        place_camera(client, (0.0, 0.0, 1.2 + aspect), (0.0, 0.0, 0.0))
    else:
        place_camera(client, (0.0, 0.15, 0.35), (0.0, 0.0, -0.8))


def refresh(client: viser.ClientHandle, state: ClientState, s: DisplaySettings) -> None:
    """Everything for the current prediction in one batched message."""
    with client.atomic():
        if s.mode == "3D":
            show_cloud(client, state, s)  # the image planes are hidden: they are redrawn on the way back
        else:
            show_images(client, state, s)
