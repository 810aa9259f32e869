"""Pixel helpers for the browser tests: an asymmetric stereo test pattern with known features, and
finding its corner marks in a screenshot, so a test knows where the image is on screen from the
pixels alone (not from the app's own geometry)."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from app import screenshots
from instr.camera import Camera
from instr.stios import write_camera, write_frame

# pure colours of the corner marks: top-left, top-right, bottom-left, bottom-right
MARKS = {"tl": (255, 0, 0), "tr": (0, 255, 0), "bl": (0, 0, 255), "br": (255, 255, 0)}


@dataclass
class Feature:
    """A filled shape of the pattern: a disk (cx, cy, r) or a box (x0, y0, x1, y1), in pixels."""

    kind: str
    geom: tuple[float, ...]
    color: tuple[int, int, int]
    disparity: float

    def mask(self, shape: tuple[int, int], shift: float = 0.0) -> np.ndarray:
        h, w = shape
        yy, xx = np.mgrid[:h, :w]
        if self.kind == "disk":
            cx, cy, r = self.geom
            return (xx - cx + shift) ** 2 + (yy - cy) ** 2 <= r * r
        x0, y0, x1, y1 = self.geom
        return (xx + shift >= x0) & (xx + shift < x1) & (yy >= y0) & (yy < y1)

    @property
    def centre(self) -> tuple[float, float]:
        if self.kind == "disk":
            return self.geom[0], self.geom[1]
        x0, y0, x1, y1 = self.geom
        return (x0 + x1 - 1) / 2, (y0 + y1 - 1) / 2

    def inner(self, shape: tuple[int, int], inset: float) -> np.ndarray:
        """The shape shrunk by ``inset`` px: pixels that must carry the label."""
        return cv2.erode(self.mask(shape).astype(np.uint8), np.ones((2 * int(inset) + 1,) * 2, np.uint8)) > 0

    def outer(self, shape: tuple[int, int], outset: float) -> np.ndarray:
        return cv2.dilate(self.mask(shape).astype(np.uint8), np.ones((2 * int(outset) + 1,) * 2, np.uint8)) > 0


def features(shape: tuple[int, int]) -> dict[str, Feature]:
    h, w = shape
    s = w / 640
    return {
        "disk_a": Feature("disk", (0.25 * w, 0.30 * h, 0.07 * w), (30, 40, 170), 20 * s),
        "box_b": Feature("box", (0.55 * w, 0.18 * h, 0.76 * w, 0.40 * h), (200, 40, 200), 24 * s),
        "disk_c": Feature("disk", (0.30 * w, 0.72 * h, 0.08 * w), (235, 140, 30), 28 * s),
        "disk_d": Feature("disk", (0.70 * w, 0.70 * h, 0.08 * w), (40, 170, 70), 40 * s),
        "disk_e": Feature("disk", (0.50 * w, 0.52 * h, 0.05 * w), (150, 60, 30), 16 * s),
    }


def mark_boxes(shape: tuple[int, int]) -> dict[str, tuple[int, int, int, int]]:
    """(x0, y0, x1, y1) of each corner mark."""
    h, w = shape
    side, inset = int(w / 14), int(w / 40)
    return {"tl": (inset, inset, inset + side, inset + side), "tr": (w - inset - side, inset, w - inset, inset + side),
            "bl": (inset, h - inset - side, inset + side, h - inset), "br": (w - inset - side, h - inset - side,
                                                                           w - inset, h - inset)}


def mark_centres(shape: tuple[int, int]) -> dict[str, tuple[float, float]]:
    """Centre of each mark in pixel-centre coordinates (col, row)."""
    return {k: ((x0 + x1 - 1) / 2, (y0 + y1 - 1) / 2) for k, (x0, y0, x1, y1) in mark_boxes(shape).items()}


def stereo_pattern(shape: tuple[int, int], seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(left, right, disparity): a textured grey table at 12 px (at 640 width), textured coloured
    features at their own disparities, corner marks at 0 px in both views."""
    h, w = shape
    rng = np.random.default_rng(seed)
    pad = int(0.1 * w)
    noise = cv2.GaussianBlur(rng.normal(0, 1, (h, w + pad)).astype(np.float32), (0, 0), 2.0 * w / 640)
    tex = noise / noise.std()
    table_d = 12 * w / 640
    td = int(round(table_d))  # right(x) = left(x + d)
    left = np.clip(125 + 45 * tex[:, :w, None], 0, 255).repeat(3, 2)
    right = np.clip(125 + 45 * tex[:, td:w + td, None], 0, 255).repeat(3, 2)
    disparity = np.full(shape, table_d, np.float32)
    for f in features(shape).values():
        col = np.array(f.color, np.float32)
        for img, shift in ((left, 0.0), (right, f.disparity)):
            m = f.mask(shape, shift)
            yy, xx = np.nonzero(m)
            img[m] = np.clip(col + 30 * tex[yy, np.clip(xx + int(round(shift)), 0, w + pad - 1)][:, None], 0, 255)
        disparity[f.mask(shape)] = f.disparity
    for k, (x0, y0, x1, y1) in mark_boxes(shape).items():
        left[y0:y1, x0:x1] = right[y0:y1, x0:x1] = MARKS[k]
    return left.astype(np.uint8), right.astype(np.uint8), disparity


def write_pattern_dataset(root: Path, shapes: list[tuple[int, int]], gt: bool = True) -> Path:
    """A STIOS folder 'pattern' with one surface per size ('s640x480', ...), frame 00; gt labels each
    feature (ids 1..4) and depth is the pattern's exact depth."""
    cam = Camera.preset("rc_visard")
    for shape in shapes:
        h, w = shape
        c = cam.scaled(w, h)
        left, right, disp = stereo_pattern(shape)
        labels = np.zeros(shape, np.uint8)
        for k, f in enumerate(features(shape).values()):
            labels[f.mask(shape)] = k + 1
        write_frame(root, "pattern", f"s{w}x{h}", "00", left, right, labels if gt else None,
                    c.disparity_to_depth(disp))
    write_camera(root, "pattern", cam)
    return root


def find_marks(shot: np.ndarray, count: int = 1, tol: int = 40, min_area: int = 30
               ) -> dict[str, list[tuple[float, float, float]]]:
    """Per mark colour, the ``count`` largest solid blobs of that colour in an RGB screenshot:
    (x, y, area) with (x, y) the centroid in screenshot pixels, sorted left to right."""
    out = {}
    img = shot.astype(np.int16)
    for k, col in MARKS.items():
        close = (np.abs(img - np.array(col, np.int16)).max(axis=2) <= tol).astype(np.uint8)
        n, _, stats, cents = cv2.connectedComponentsWithStats(close, connectivity=8)
        blobs = []
        for i in range(1, n):
            x, y, bw, bh, area = stats[i]
            if area >= min_area and area >= 0.7 * bw * bh and 0.6 < bw / bh < 1.6:  # solid squares only
                blobs.append((float(cents[i][0]), float(cents[i][1]), float(area)))
        blobs = sorted(blobs, key=lambda b: -b[2])[:count]
        out[k] = sorted(blobs, key=lambda b: b[0])
    return out


def fit_image_to_screen(found: dict[str, tuple[float, float]], shape: tuple[int, int]) -> np.ndarray:
    """Least-squares affine (2 x 3) from image pixel-centre coordinates to screen pixels, from the
    four marks found on screen."""
    centres = mark_centres(shape)
    src = np.array([[*centres[k], 1.0] for k in MARKS])
    dst = np.array([found[k] for k in MARKS])
    sol, *_ = np.linalg.lstsq(src, dst, rcond=None)
    return sol.T


def to_screen(affine: np.ndarray, u: float, v: float) -> tuple[float, float]:
    x, y = affine @ np.array([u, v, 1.0])
    return float(x), float(y)


def correlation(a: np.ndarray, b: np.ndarray) -> float:
    a = a.astype(np.float64).ravel() - a.mean()
    b = b.astype(np.float64).ravel() - b.mean()
    return float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b) + 1e-9))


def screenshot(page) -> np.ndarray:
    """The page as RGB pixels."""
    buf = page.screenshot()
    return cv2.cvtColor(cv2.imdecode(np.frombuffer(buf, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


def steady_screenshot(page, tries: int = 20, interval: float = 0.5, tol: float = 0.5) -> np.ndarray:
    """The page once two screenshots ``interval`` s apart agree (mean absolute difference <= tol
    grey levels): a view still re-aiming its camera or swapping a texture is not measured half-way.
    Up to 10 s: late in a full test run, on 2 loaded cores, 4 s was not always enough (an annotator
    pixel test then measured a half-aimed view)."""
    last = screenshot(page)
    for _ in range(tries):
        time.sleep(interval)
        shot = screenshot(page)
        if np.abs(shot.astype(np.int16) - last.astype(np.int16)).mean() <= tol:
            return shot
        last = shot
    return last


dismiss_notifications = screenshots.dismiss_notifications  # the app's screenshots close them the same way
