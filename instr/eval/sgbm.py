"""OpenCV StereoSGBM (3-way) disparity: the classical baseline scored beside INSTR."""

from __future__ import annotations

import cv2
import numpy as np


def sgbm_disparity(left: np.ndarray, right: np.ndarray, max_disparity: int = 128, block: int = 5) -> np.ndarray:
    """(H, W, 3) uint8 RGB pair -> (H, W) float32 disparity in pixels; 0 where SGBM found none."""
    num = int(np.ceil(max_disparity / 16) * 16)
    matcher = cv2.StereoSGBM_create(
        minDisparity=0, numDisparities=num, blockSize=block, P1=8 * 3 * block**2, P2=32 * 3 * block**2,
        disp12MaxDiff=1, uniquenessRatio=10, speckleWindowSize=100, speckleRange=2,
        mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY,
    )
    gl = cv2.cvtColor(left, cv2.COLOR_RGB2GRAY)
    gr = cv2.cvtColor(right, cv2.COLOR_RGB2GRAY)
    disp = matcher.compute(gl, gr).astype(np.float32) / 16.0
    disp[disp <= 0] = 0
    return disp
