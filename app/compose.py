"""Pure image composition for the app: overlays, error maps, attention gallery. numpy in, numpy out."""

from __future__ import annotations

import cv2
import numpy as np

from instr.palette import PALETTE, colorize
from instr.read.postprocess import Instances


def instance_overlay(left: np.ndarray, inst: Instances, opacity: float, hidden: set[int]) -> np.ndarray:
    """Instances over the left image with stable per-query colours (a query keeps its colour across
    thresholds and frames) and 1-px outlines; instances whose query id is in ``hidden`` are skipped.
    Vectorised: one colour lookup and one morphological gradient for the whole image."""
    lut = np.zeros((256, 3), np.float32)
    show = np.zeros(256, bool)
    for k, q in enumerate(inst.query_ids):
        if int(q) not in hidden:
            lut[k + 1] = PALETTE[int(q) + 1]
            show[k + 1] = True
    ids = np.where(show[inst.instances], inst.instances, 0).astype(np.uint8)
    fg = ids > 0
    out = left.astype(np.float32)
    color = lut[ids]
    out[fg] = (1 - opacity) * out[fg] + opacity * color[fg]
    edge = cv2.morphologyEx(ids, cv2.MORPH_GRADIENT, np.ones((3, 3), np.uint8)) > 0
    edge &= fg
    out[edge] = color[edge]
    return out.clip(0, 255).astype(np.uint8)


def _text(img: np.ndarray, text: str, org: tuple[int, int], scale: float = 0.9) -> None:
    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, (20, 20, 20), 2, cv2.LINE_AA)


def colorbar(vmin: float, vmax: float, unit: str, width: int = 560, height: int = 72, ticks: int = 5) -> np.ndarray:
    """The map colour scale from ``vmin`` to ``vmax`` with tick values and the unit, on white."""
    out = np.full((height, width, 3), 255, np.uint8)
    ramp = np.linspace(vmin, vmax, width - 20, dtype=np.float32)[None].repeat(26, 0)
    out[4:30, 10:width - 10] = colorize(ramp, vmin, vmax)
    digits = 2 if abs(vmax - vmin) < 5 else (1 if abs(vmax - vmin) < 50 else 0)
    for k in range(ticks):
        x = 10 + int(round(k / (ticks - 1) * (width - 21)))
        cv2.line(out, (x, 30), (x, 38), (20, 20, 20), 2)
        label = f"{vmin + k / (ticks - 1) * (vmax - vmin):.{digits}f}" + (f" {unit}" if k == ticks - 1 else "")
        (tw, _), _ = cv2.getTextSize(label, cv2.FONT_HERSHEY_SIMPLEX, 0.75, 2)
        _text(out, label, (int(np.clip(x - tw // 2, 0, width - tw)), 64), 0.75)
    return out


def fit_into(image: np.ndarray, shape: tuple[int, int], width: int = 1024) -> np.ndarray:
    """``image`` scaled to fit, centred on a dark canvas with the aspect of ``shape`` (h, w)."""
    h = int(round(width * shape[0] / shape[1]))
    canvas = np.full((h, width, 3), 30, np.uint8)
    s = min(width / image.shape[1], h / image.shape[0])
    nw, nh = max(1, int(image.shape[1] * s)), max(1, int(image.shape[0] * s))
    small = cv2.resize(image, (nw, nh), interpolation=cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR)
    y0, x0 = (h - nh) // 2, (width - nw) // 2
    canvas[y0:y0 + nh, x0:x0 + nw] = small
    return canvas


def attention_overlay(left: np.ndarray, attn: np.ndarray, opacity: float = 0.6,
                      coverage: tuple[float, float] = (1.0, 1.0)) -> np.ndarray:
    """One query's (th, tw) attention map, bilinearly upsampled and colour-mapped over the image.
    coverage: the fraction of the token grid the image covers (``postprocess.token_coverage``):
    the map is stretched past the image by its inverse and cropped, so each token lies where it looked."""
    h, w = left.shape[:2]
    full = (max(w, round(w / coverage[1])), max(h, round(h / coverage[0])))
    a = cv2.resize(attn.astype(np.float32), full, interpolation=cv2.INTER_LINEAR)[:h, :w]
    heat = colorize(a, 0.0, float(a.max()) + 1e-9, cv2.COLORMAP_INFERNO)
    return (left * (1 - opacity) + heat * opacity).clip(0, 255).astype(np.uint8)


def attention_gallery(left: np.ndarray, maps: np.ndarray, active: set[int], cols: int = 5,
                      tile_w: int = 192, coverage: tuple[float, float] = (1.0, 1.0)) -> np.ndarray:
    """All queries side by side (Q tiles), each labelled with its query id; queries that produced
    an instance get a frame in their instance colour, so one sees which query found which object."""
    q = maps.shape[0]
    h, w = left.shape[:2]
    tile_h = int(round(tile_w * h / w))
    small = cv2.resize(left, (tile_w, tile_h), interpolation=cv2.INTER_AREA)
    rows = (q + cols - 1) // cols
    canvas = np.full((rows * (tile_h + 4), cols * (tile_w + 4), 3), 30, np.uint8)
    for i in range(q):
        tile = attention_overlay(small, maps[i], 0.7, coverage)
        if i in active:
            cv2.rectangle(tile, (0, 0), (tile_w - 1, tile_h - 1), tuple(int(c) for c in PALETTE[i + 1]), 3)
        # the index on a dark patch, a fifth of the tile high: readable on a bright map and at panel size
        scale = tile_h / 150
        (tw, th), _ = cv2.getTextSize(str(i), cv2.FONT_HERSHEY_SIMPLEX, scale, 2)
        pad = max(2, int(4 * scale))
        cv2.rectangle(tile, (3, 3), (3 + tw + 2 * pad, 3 + th + 2 * pad), (0, 0, 0), -1)
        cv2.putText(tile, str(i), (3 + pad, 3 + pad + th), cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255),
                    max(1, round(2 * scale)), cv2.LINE_AA)
        r, c = divmod(i, cols)
        canvas[r * (tile_h + 4) + 2: r * (tile_h + 4) + 2 + tile_h, c * (tile_w + 4) + 2: c * (tile_w + 4) + 2 + tile_w] = tile
    return canvas


def depth_image(values: np.ndarray, vmin: float, vmax: float) -> np.ndarray:
    return colorize(np.where(values > 0, values, np.nan), vmin, vmax)


def matched_ious(inst: Instances, gt: np.ndarray) -> dict[int, float]:
    """IoU of each predicted instance (by query id) with its Hungarian-matched gt object."""
    from scipy.optimize import linear_sum_assignment

    ids = [i for i in np.unique(gt) if i > 0]
    if not ids or not len(inst.query_ids):
        return {int(q): 0.0 for q in inst.query_ids}
    pm = np.stack([(inst.instances == k + 1).ravel() for k in range(len(inst.query_ids))]).astype(np.float32)
    gm = np.stack([(gt == i).ravel() for i in ids]).astype(np.float32)
    inter = pm @ gm.T
    union = pm.sum(1)[:, None] + gm.sum(1)[None] - inter
    iou = inter / np.maximum(union, 1)
    r, c = linear_sum_assignment(-iou)
    out = {int(q): 0.0 for q in inst.query_ids}
    for i, j in zip(r, c):
        out[int(inst.query_ids[i])] = float(iou[i, j])
    return out
