"""The rendered frames the disparity tuning benchmarks read: every frame with gt masks and depth.

Shared by ``tune_object_planes.py`` and ``disparity_error_breakdown.py``: both walk rendered
TRAINING-split roots sensor by sensor and need each frame's gt disparity.
"""

from __future__ import annotations

import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from instr.stios import Frame, StiosDataset  # noqa: E402

SENSORS = ("rc_visard", "zed")


def labelled_frames(roots: list[str]) -> Iterator[tuple[str, Frame, np.ndarray]]:
    """(sensor, frame, gt disparity (H, W) px) for every frame with gt masks and depth, per root
    rc_visard then ZED."""
    for root in roots:
        for sensor in SENSORS:
            ds = StiosDataset(root, sensor)
            for ref in [f for f in ds.frames if f.gt is not None and f.depth is not None]:
                fr = ds.load(ref)
                yield sensor, fr, fr.camera.depth_to_disparity(fr.depth)
