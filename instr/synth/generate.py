"""Seeded frames and whole STIOS-layout data sets from the procedural renderer."""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Collection
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ..camera import Camera
from ..stios import write_camera, write_frame
from .render import StereoFrame, StereoRenderer
from .scene import make_scene


def random_camera(rng: np.random.Generator, width: int, height: int) -> Camera:
    """Varied intrinsics for training: focal 380-720 px at 640 width, baseline 5-13 cm."""
    f640 = rng.uniform(380, 720)
    fx = f640 * width / 640
    fy = fx * rng.uniform(0.95, 1.35) * (height / width) / 0.75  # squashed sensors like ZED's
    cx = width / 2 + rng.normal(0, width * 0.02)
    cy = height / 2 + rng.normal(0, height * 0.02)
    return Camera(fx, fy, cx, cy, float(rng.uniform(0.05, 0.13)), width, height)


def sensor_like_camera(rng: np.random.Generator, width: int, height: int, sensor: str) -> Camera:
    """A camera near a STIOS sensor's calibration (``Camera.preset``) resized to (width, height): focal
    and baseline each within +-10 %, aspect within +-3 %, principal point jittered as in
    ``random_camera``. Why: the broad draw covers ZED (f 403 px at 640 width, fy/fx 1.33, baseline
    12 cm) only at a corner of its ranges, so few training cameras look like the sensor users run."""
    base = Camera.preset(sensor, width, height)
    scale = rng.uniform(0.9, 1.1)
    fx = base.fx * scale
    fy = base.fy * scale * rng.uniform(0.97, 1.03)
    cx = width / 2 + rng.normal(0, width * 0.02)
    cy = height / 2 + rng.normal(0, height * 0.02)
    return Camera(fx, fy, cx, cy, base.baseline * float(rng.uniform(0.9, 1.1)), width, height)


def training_camera(seed: tuple[int, int], width: int, height: int, near_sensors: bool = False) -> Camera:
    """Camera ``c`` of a training set with seed ``s`` (``seed = (s, c)``): the broad ``random_camera``;
    with ``near_sensors``, cameras c = 1 and 3 (mod 4) are drawn near rc_visard and ZED instead
    (half the set; the even ones stay exactly what the broad draw gives)."""
    rng = np.random.default_rng(seed)
    c = seed[1]
    if near_sensors and c % 2:
        return sensor_like_camera(rng, width, height, "rc_visard" if c % 4 == 1 else "zed")
    return random_camera(rng, width, height)


def render_frame(seed: int, camera: Camera, split: str = "train", kind: str | None = None,
                 conditions: Collection[str] | None = None) -> StereoFrame:
    """One deterministic stereo frame for a seed; kind None alternates simple/difficult by seed;
    conditions: the scene conditions (``scene.CONDITIONS``; None: the split's own)."""
    rng = np.random.default_rng(seed)
    kind = kind or ("difficult" if seed % 2 else "simple")
    scene = make_scene(rng, kind, split, conditions=conditions)
    return StereoRenderer(scene).render(camera, rng)


def _render_job(args: tuple) -> tuple:
    root, sensor, surface, name, seed, camera, split, conditions = args
    frame = render_frame(seed, camera, split, conditions=conditions)
    write_frame(Path(root), sensor, surface, name, frame.left, frame.right, frame.gt, frame.depth)
    return name


def render_dataset(root: Path, camera: Camera, sensor: str, surfaces: int, frames_per_surface: int,
                   seed: int, split: str = "train", workers: int = 2, progress: bool = True,
                   start_method: str = "spawn", resume: bool = False,
                   conditions: Collection[str] | None = None) -> int:
    """Render surfaces x frames into ROOT/<sensor>/surface_KK/..., writing camera.yaml; returns count.

    resume: skip frames already complete (their depth map, written last and atomically, exists),
    so an interrupted render continues where it stopped and ends with the same set.

    Frame seeds are seed * 1_000_003 + index, so sets with different seeds never share a scene, and
    the output does not depend on the number of workers. start_method "fork" saves each worker the
    ~2 s of imports, but only a process that has not ray-cast yet may fork (open3d's TBB threads do
    not survive a fork); `instr render` is such a process. conditions: as in ``render_frame``.
    """
    write_camera(root, sensor, camera)
    jobs = []
    for s in range(surfaces):
        for f in range(frames_per_surface):
            index = s * frames_per_surface + f
            surface, name = f"surface_{s:02d}", f"{f:02d}"
            if resume and (Path(root) / sensor / surface / "depth" / f"{name}.npy").is_file():
                continue
            jobs.append((str(root), sensor, surface, name, seed * 1_000_003 + index, camera, split,
                         None if conditions is None else frozenset(conditions)))
    bar = tqdm(total=len(jobs), desc=f"render {sensor}", unit="pair", disable=not progress)
    if workers > 1:
        with mp.get_context(start_method).Pool(workers) as pool:
            for _ in pool.imap_unordered(_render_job, jobs):
                bar.update()
    else:
        for job in jobs:
            _render_job(job)
            bar.update()
    bar.close()
    return surfaces * frames_per_surface
