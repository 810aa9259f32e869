"""Build the bundled demo set (assets/demo) in the STIOS layout.

    python -m instr.synth.demo assets/demo

- rc_visard/demo, zed/demo: rendered table-top pairs with gt and depth (held-out validation seeds);
- middlebury/motorcycle: scikit-image's rectified Middlebury 2014 "Motorcycle" pair (shipped in
  its wheel) with its calibration scaled to the 741x500 images.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from skimage import data

from ..camera import Camera
from ..stios import write_camera, write_frame
from .generate import render_frame

# Middlebury 2014 Motorcycle calib.txt: cam0 f = 3979.911, cx = 1244.772, cy = 1019.507,
# baseline 193.001 mm at 2964x2000 (doffs 124.343 px between the principal points).
MOTORCYCLE = Camera(3979.911, 3979.911, 1244.772, 1019.507, 0.193001, 2964, 2000)


def build(root: Path, frames: int = 3) -> None:
    for sensor, seed in (("rc_visard", 424242), ("zed", 434343)):
        cam = Camera.preset(sensor, 640, 480)
        write_camera(root, sensor, cam)
        for i in range(frames):
            fr = render_frame(seed + i, cam, split="val", kind="difficult" if i % 2 else "simple")
            write_frame(root, sensor, "demo", f"{i:02d}", fr.left, fr.right, fr.gt, fr.depth.astype(np.float16))
    left, right, _ = data.stereo_motorcycle()
    cam = MOTORCYCLE.scaled(left.shape[1], left.shape[0])
    write_camera(root, "middlebury", cam)
    write_frame(root, "middlebury", "motorcycle", "00", left, right)


if __name__ == "__main__":
    build(Path(sys.argv[1] if len(sys.argv) > 1 else "assets/demo"))
