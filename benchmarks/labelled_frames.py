"""The rendered frames the disparity tuning benchmarks read (every frame with gt masks and depth),
and the refining predictor they read them with.

Shared by ``tune_object_planes.py`` and ``disparity_error_breakdown.py``: both walk rendered
TRAINING-split roots sensor by sensor, need each frame's gt disparity and study the photometric
refinement.
"""

from __future__ import annotations

import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from instr.predictor import Predictor  # noqa: E402
from instr.stios import Frame, StiosDataset  # noqa: E402

SENSORS = ("rc_visard", "zed")


def labelled_frames(roots: list[str]) -> Iterator[tuple[str, Frame, np.ndarray]]:
    """(sensor, frame, gt disparity (H, W) px) for every frame with gt masks and depth, per root
    rc_visard then ZED (a root may hold one of them)."""
    for root in roots:
        for sensor in [s for s in SENSORS if (Path(root) / s).is_dir()]:
            ds = StiosDataset(root, sensor)
            for ref in [f for f in ds.frames if f.gt is not None and f.depth is not None]:
                fr = ds.load(ref)
                yield sensor, fr, fr.camera.depth_to_disparity(fr.depth)


def refining_predictor(weights: str, threads: int) -> Predictor:
    """The weights' predictor on ``threads`` intra-op threads; SystemExit for weights that do not
    refine their disparity (nothing for these benchmarks to study)."""
    torch.set_num_threads(threads)
    pred = Predictor.load(weights)
    if pred.refine is None:
        raise SystemExit(f"{weights} does not refine its disparity: these benchmarks study that refinement")
    return pred
