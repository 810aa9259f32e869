"""The classical baseline scored beside INSTR: what a user could write in an afternoon.

OpenCV SGBM disparity -> 3-D points -> RANSAC table plane (open3d) -> pixels above the plane ->
cuts at depth edges -> connected components. Its parameters are tuned on validation frames only
(``benchmarks/tune.py baseline``, 48 rendered validation frames of seeds 900/901): the defaults are
the best of that grid, 51.8 / 41.8 mIoU on rc_visard / ZED there.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import cv2
import numpy as np

from instr.camera import Camera
from instr.eval.sgbm import sgbm_disparity


@dataclass(frozen=True)
class PlaneBaseline:
    """Parameters of the classical pipeline (lengths in metres, areas as fractions of the frame)."""

    plane_tolerance: float = 0.006  # RANSAC inlier distance to the table plane
    min_height: float = 0.025  # a pixel above the plane by more than this is object
    max_height: float = 0.40  # higher than this above the table: background (walls, people)
    depth_edge: float = 0.01  # relative depth jump between neighbours that cuts two objects apart
    min_area: float = 0.002  # components smaller than this are dropped
    close_px: int = 1  # closing at 640 width (1: none); fills SGBM holes inside an object
    min_depth: float = 0.15  # nearest depth searched: sets SGBM's disparity range
    ransac_points: int = 30000
    seed: int = 0

    def to_dict(self) -> dict:
        return asdict(self)


def table_plane(points: np.ndarray, tolerance: float, n: int, seed: int) -> np.ndarray | None:
    """(a, b, c, d) of the dominant plane (unit normal towards the camera at the origin), or None."""
    import open3d as o3d

    if len(points) < 50:
        return None
    rng = np.random.default_rng(seed)
    sub = points[rng.choice(len(points), min(n, len(points)), replace=False)]
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(sub.astype(np.float64)))
    o3d.utility.random.seed(seed)
    # One thread: open3d's parallel RANSAC draws its hypotheses from the one seeded generator in
    # whatever order its threads run, so the same frame now and then got another plane (validation
    # rc_visard surface_01/03: baseline IoU 0.27 or 0.35; the set's mean moved by 0.4 mIoU between
    # two evaluations of the same frames). 300 hypotheses on 30k points take milliseconds.
    threads = o3d.utility.get_max_threads()
    o3d.utility.set_max_threads(1)
    try:
        plane, inliers = pcd.segment_plane(distance_threshold=tolerance, ransac_n=3, num_iterations=300)
    finally:
        o3d.utility.set_max_threads(threads)
    if len(inliers) < 0.1 * len(sub):
        return None
    plane = np.asarray(plane, np.float64)
    plane /= np.linalg.norm(plane[:3])
    return plane if plane[3] > 0 else -plane  # the camera (origin) on the positive side


def baseline_max_disparity(camera: Camera, params: PlaneBaseline) -> int:
    """SGBM's search range: the disparity of ``min_depth``, at least 16 px."""
    return int(max(16, camera.fx * camera.baseline / params.min_depth))


def padded_sgbm(left: np.ndarray, right: np.ndarray, max_disparity: int) -> np.ndarray:
    """SGBM with both views padded on the left by the search range (edge pixels repeated): SGBM
    leaves that many columns at the left edge without disparity, which would cut off every object
    there (near scenes need ranges of 200+ px)."""
    pad = int(np.ceil(max_disparity / 16) * 16)
    lp = cv2.copyMakeBorder(left, 0, 0, pad, 0, cv2.BORDER_REPLICATE)
    rp = cv2.copyMakeBorder(right, 0, 0, pad, 0, cv2.BORDER_REPLICATE)
    return sgbm_disparity(lp, rp, max_disparity=pad)[:, pad:]


def classical_instances(left: np.ndarray, right: np.ndarray, camera: Camera, params: PlaneBaseline = PlaneBaseline(),
                        disparity: np.ndarray | None = None) -> np.ndarray:
    """(H, W) uint8 instance ids (0 = background) from a rectified RGB pair."""
    h, w = left.shape[:2]
    disp = padded_sgbm(left, right, baseline_max_disparity(camera, params)) if disparity is None else disparity
    depth = camera.disparity_to_depth(disp)
    valid = depth > 0
    pts, pix = camera.backproject(depth, valid)
    plane = table_plane(pts, params.plane_tolerance, params.ransac_points, params.seed)
    out = np.zeros((h, w), np.uint8)
    if plane is None:
        return out
    height = np.zeros((h, w), np.float32)
    height[pix[:, 0], pix[:, 1]] = pts @ plane[:3] + plane[3]
    above = valid & (height > params.min_height) & (height < params.max_height)
    k = max(1, int(round(params.close_px * w / 640)))
    above = cv2.morphologyEx(above.astype(np.uint8), cv2.MORPH_CLOSE, np.ones((k, k), np.uint8)) > 0
    # depth edges: a neighbour whose depth differs by more than depth_edge (relative) separates objects
    z = np.where(valid, depth, 0).astype(np.float32)
    edge = np.zeros((h, w), bool)
    for dy, dx in ((0, 1), (1, 0)):
        a, b = z[: h - dy, : w - dx], z[dy:, dx:]
        jump = (a > 0) & (b > 0) & (np.abs(a - b) > params.depth_edge * np.minimum(a, b))
        edge[: h - dy, : w - dx] |= jump
        edge[dy:, dx:] |= jump
    n, labels, stats, _ = cv2.connectedComponentsWithStats((above & ~edge).astype(np.uint8), connectivity=4)
    order = np.argsort(-stats[1:, cv2.CC_STAT_AREA]) + 1  # largest first, at most 255
    k = 0
    for i in order:
        if stats[i, cv2.CC_STAT_AREA] < params.min_area * h * w or k == 255:
            break
        k += 1
        out[labels == i] = k
    # edge pixels go to the neighbouring component (a cut must not cost the objects their rims)
    if k:
        grown = cv2.dilate(out, np.ones((3, 3), np.uint8))
        fill = (out == 0) & above & edge
        out[fill] = grown[fill]
    return out

