"""A small learned refiner for click segmentation: one object's mask from the clicks, the image, the
refined disparity and INSTR's mask probabilities, on a crop around the object.

``annotator/clicks.py`` proposes a mask from INSTR's queries (and GrabCut on the left image); its
misses are mostly thin rims, an object's part that another query holds, and small objects that the
stride-4 masks blur. The refiner sees, in a crop around the proposal and the clicks resized to
``SIZE`` x ``SIZE`` (small objects are enlarged, so they get as many cells as large ones):

    0 proposal        the proposed mask (0/1)
    1 positive        disks at the positive clicks
    2 negative        disks at the negative clicks
    3-5 rgb           the left image, in [-0.5, 0.5]
    6 disparity       (d - d_clicks) / d_clicks * DISPARITY_GAIN, clipped: d_clicks is the median
                      disparity at the positive clicks
    7 objectness      the strongest query's probability at each pixel
    8 query           the proposal's query's probability (0 where the proposal has none)
    9 previous        the mask shown before this click (0 at an object's first click), so a click
                      can correct what the user sees instead of a new proposal (as RITM feeds back
                      its previous mask); refiners saved with 9 channels read channels 0-8

and predicts a residual on the proposal's logit, so with a zero last layer it returns the proposal.
Trained on rendered training-split frames by ``annotator/click_training.py``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

SIZE = 128  # the crop's side, in refiner cells
CHANNELS = 10
GROW = 0.4  # the crop: the proposal's and the clicks' box grown by this share of its side on each side
MIN_SIDE = 48  # px at 640 width: the crop is never smaller (a click on a tiny object sees its context)
DISK = 3  # click disks' radius in refiner cells
DISPARITY_GAIN = 10.0
PROPOSAL_LOGIT = 4.0
MARGIN = 2.0  # refined logits nearer 0 than this keep the proposal (its boundary is at the image's resolution)
WEIGHTS_NAME = "click_refiner.pt"  # in assets/


@dataclass(frozen=True)
class Box:
    """A crop of the image: rows y0:y1, cols x0:x1."""

    y0: int
    y1: int
    x0: int
    x1: int


def crop_box(proposal: np.ndarray, clicks: list[tuple[int, int, bool]], shape: tuple[int, int]) -> Box:
    """The proposal's and the clicks' bounding box, grown by ``GROW`` and to at least ``MIN_SIDE``."""
    h, w = shape
    rows = [r for r, _, _ in clicks]
    cols = [c for _, c, _ in clicks]
    if proposal.any():
        ys, xs = np.nonzero(proposal.any(1))[0], np.nonzero(proposal.any(0))[0]
        rows += [int(ys[0]), int(ys[-1])]
        cols += [int(xs[0]), int(xs[-1])]
    side = MIN_SIDE * w / 640

    def span(lo: int, hi: int, n: int) -> tuple[int, int]:
        size = hi - lo + 1
        grow = max(GROW * size, (side - size) / 2)
        a, b = int(np.floor(lo - grow)), int(np.ceil(hi + 1 + grow))
        return max(0, a), min(n, b)

    y0, y1 = span(min(rows), max(rows), h)
    x0, x1 = span(min(cols), max(cols), w)
    return Box(y0, y1, x0, x1)


def _resize(a: np.ndarray, interpolation: int = cv2.INTER_LINEAR) -> np.ndarray:
    return cv2.resize(a, (SIZE, SIZE), interpolation=interpolation)


def features(left: np.ndarray, disparity: np.ndarray, objectness: np.ndarray, query: np.ndarray | None,
             proposal: np.ndarray, clicks: list[tuple[int, int, bool]], box: Box,
             previous: np.ndarray | None = None) -> np.ndarray:
    """(CHANNELS, SIZE, SIZE) float32 features of one crop (see the module docstring).

    left (H, W, 3) uint8; disparity, objectness, query (H, W) float; proposal, previous (H, W) bool;
    clicks (row, col, positive) in image pixels."""
    ys, xs = slice(box.y0, box.y1), slice(box.x0, box.x1)
    out = np.zeros((CHANNELS, SIZE, SIZE), np.float32)
    out[0] = _resize(proposal[ys, xs].astype(np.float32))
    sy, sx = SIZE / (box.y1 - box.y0), SIZE / (box.x1 - box.x0)
    pos_disp = []
    for r, c, positive in clicks:
        disk = np.zeros((SIZE, SIZE), np.uint8)
        cv2.circle(disk, (int((c - box.x0 + 0.5) * sx), int((r - box.y0 + 0.5) * sy)), DISK, 1, -1)
        out[1 if positive else 2] = np.maximum(out[1 if positive else 2], disk)
        if positive and disparity[r, c] > 0:
            pos_disp.append(float(disparity[r, c]))
    out[3:6] = _resize(left[ys, xs]).transpose(2, 0, 1) / 255.0 - 0.5
    if pos_disp:
        ref = float(np.median(pos_disp))
        d = _resize(disparity[ys, xs].astype(np.float32))
        out[6] = np.where(d > 0, np.clip((d - ref) / ref * DISPARITY_GAIN, -3, 3), 0)
    out[7] = _resize(objectness[ys, xs].astype(np.float32))
    if query is not None:
        out[8] = _resize(query[ys, xs].astype(np.float32))
    if previous is not None:
        out[9] = _resize(previous[ys, xs].astype(np.float32))
    return out


def _block(cin: int, cout: int, dilation: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, padding=dilation, dilation=dilation), nn.ReLU(inplace=True),
                         nn.Conv2d(cout, cout, 3, padding=1), nn.ReLU(inplace=True))


class ClickRefiner(nn.Module):
    """(B, CHANNELS, SIZE, SIZE) features -> (B, 1, SIZE, SIZE) mask logits: the proposal's logit plus a
    residual from a four-level U-Net (receptive field about the whole crop)."""

    def __init__(self, widths: tuple[int, ...] = (16, 24, 32, 48), channels: int = CHANNELS) -> None:
        super().__init__()
        self.config = {"widths": list(widths), "channels": channels}
        self.channels = channels  # the first ``channels`` features (older refiners read fewer)
        w = widths
        self.enc = nn.ModuleList([_block(channels, w[0])] + [_block(w[i - 1], w[i]) for i in range(1, len(w) - 1)])
        self.bottom = _block(w[-2], w[-1], dilation=2)
        self.dec = nn.ModuleList([_block(w[i + 1] + w[i], w[i]) for i in reversed(range(len(w) - 1))])
        self.out = nn.Conv2d(w[0], 1, 1)
        nn.init.zeros_(self.out.weight)  # starts as the proposal
        nn.init.zeros_(self.out.bias)

    def forward(self, x: Tensor) -> Tensor:
        skips = []
        h = x
        for enc in self.enc:
            h = enc(h)
            skips.append(h)
            h = F.max_pool2d(h, 2)
        h = self.bottom(h)
        for dec, skip in zip(self.dec, reversed(skips)):
            h = dec(torch.cat([F.interpolate(h, size=skip.shape[-2:], mode="bilinear", align_corners=False), skip], 1))
        return (x[:, :1] * 2 - 1) * PROPOSAL_LOGIT + self.out(h)


def refine(model: ClickRefiner, feats: np.ndarray, box: Box, proposal: np.ndarray, margin: float = 0.0) -> np.ndarray:
    """The refined (H, W) bool mask: the refiner's logits on the crop, resized back. Where the logit is
    within ``margin`` of 0 the proposal (at the image's own resolution) stays; outside the crop, False."""
    with torch.inference_mode():
        logits = model(torch.from_numpy(feats[: model.channels])[None])[0, 0].numpy()
    crop = cv2.resize(logits, (box.x1 - box.x0, box.y1 - box.y0), interpolation=cv2.INTER_LINEAR)
    keep = proposal[box.y0:box.y1, box.x0:box.x1]
    out = np.zeros(proposal.shape, bool)
    out[box.y0:box.y1, box.x0:box.x1] = np.where(np.abs(crop) < margin, keep, crop > 0)
    return out


def widened(model: ClickRefiner, channels: int = CHANNELS) -> ClickRefiner:
    """A refiner reading ``channels`` features that computes what ``model`` does: the new inputs'
    first-layer weights are zero (training then learns what they add)."""
    out = ClickRefiner(tuple(model.config["widths"]), channels)
    state = model.state_dict()
    first = "enc.0.0.weight"
    w = torch.zeros_like(out.state_dict()[first])
    w[:, : model.channels] = state[first]
    out.load_state_dict({**state, first: w})
    return out.eval()


def save_refiner(model: ClickRefiner, path: str | Path, meta: dict | None = None) -> None:
    from instr.checkpoint import atomic_torch_save

    atomic_torch_save({"config": model.config, "state_dict": model.state_dict(), "meta": meta or {}}, Path(path))


def load_refiner(path: str | Path) -> ClickRefiner:
    """A refiner written by ``save_refiner``; ValueError for a file that is not one."""
    from instr.checkpoint import safe_torch_load

    payload = safe_torch_load(Path(path))
    if not isinstance(payload, dict) or "state_dict" not in payload or "config" not in payload:
        raise ValueError(f"{path} is not a click refiner (no config / state_dict)")
    model = ClickRefiner(tuple(payload["config"]["widths"]), int(payload["config"].get("channels", 9)))
    try:
        model.load_state_dict(payload["state_dict"])
    except RuntimeError as e:
        raise ValueError(f"{path} is not a click refiner of this version: {str(e).splitlines()[0]}") from None
    return model.eval()
