"""A light learned refinement of the mask probabilities at half the input size.

INSTR's masks come from a stride-4 map of a 240x320 network input; snapped to the left image's
edges (``instr/read/edges.py``) they still miss object parts near their borders (the masks of the
shipped model miss ~15% of object pixels, mostly at the borders of objects they found) and
spill a little onto the table. The refiner sees, per query, what the network and the geometry
say around the mask at half the input size: the snapped probability, the strongest other
query's, the left image, the refined disparity relative to the mask's own and whether the
background planes claimed the pixel (``instr/read/background_planes.py``). It predicts a residual
on the mask's logit, so with a zero last layer it returns its input.

It runs on one crop per query (the mask's bounding box grown by ``CROP_MARGIN``), so its cost
grows with the objects' area, not the image's; outside the crop the probability is kept.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

CHANNELS = 7  # logit, strongest other query, RGB, relative disparity, planar
ACTIVE = 0.5  # queries whose snapped probability reaches this somewhere are refined
CROP_MARGIN = 24  # px at half the input size around a mask's bounding box
LOGIT_CLIP = 8.0
REL_DISPARITY_GAIN = 10.0  # (d - d_mask) / d_mask: 10% nearer or farther than the mask reads 1.0
# A refined mask that covers more than this many times its input's pixels falls back to its input:
# such growth spreads over neighbouring objects and the table rather than recovering a rim.
MAX_GROWTH = float("inf")
REFINER_KEY = "mask_refiner"  # where our checkpoints carry it: {"config": {...}, "state_dict": {...}}


class MaskRefiner(nn.Module):
    """(B, CHANNELS, h, w) features -> (B, 1, h, w) refined logits (input logit + residual).

    A two-level conv net: full-resolution features (the crop's own pixels) and a stride-2 level
    with dilated convs for context (receptive field ~70 px at half size, ~140 px at 640 width)."""

    def __init__(self, width: int = 16, context: int = 24) -> None:
        super().__init__()
        self.config = {"width": width, "context": context}
        self.fine = nn.Sequential(nn.Conv2d(CHANNELS, width, 3, padding=1), nn.ReLU(inplace=True),
                                  nn.Conv2d(width, width, 3, padding=1), nn.ReLU(inplace=True))
        self.coarse = nn.Sequential(
            nn.Conv2d(width, context, 3, stride=2, padding=1), nn.ReLU(inplace=True),
            *[m for d in (2, 4, 8) for m in (nn.Conv2d(context, context, 3, padding=d, dilation=d),
                                             nn.ReLU(inplace=True))])
        self.merge = nn.Sequential(nn.Conv2d(width + context, width, 3, padding=1), nn.ReLU(inplace=True))
        self.out = nn.Conv2d(width, 1, 1)
        nn.init.zeros_(self.out.weight)  # starts as the identity on the input logit
        nn.init.zeros_(self.out.bias)

    def forward(self, x: Tensor) -> Tensor:
        fine = self.fine(x)
        coarse = F.interpolate(self.coarse(fine), size=x.shape[-2:], mode="bilinear", align_corners=False)
        return x[:, :1] * LOGIT_CLIP + self.out(self.merge(torch.cat([fine, coarse], 1)))


def _logit(p: Tensor) -> Tensor:
    p = p.clamp(1e-4, 1 - 1e-4)
    return torch.log(p / (1 - p)).clamp(-LOGIT_CLIP, LOGIT_CLIP)


@dataclass
class PairFeatures:
    """What the refiner reads of a pair besides the masks, at half the input size: rgb (3, h, w)
    normalised, disparity (h, w) px and planar (h, w) float 0/1."""

    rgb: Tensor
    disparity: Tensor
    planar: Tensor

    @classmethod
    def from_numpy(cls, rgb: np.ndarray, disparity: np.ndarray, planar: np.ndarray | None,
                   size: tuple[int, int]) -> PairFeatures:
        """Full-size (H, W, 3) uint8, (H, W) px and (H, W) bool (None: nothing planar) -> ``size``."""
        import cv2

        h, w = size
        rgb = cv2.resize(rgb, (w, h), interpolation=cv2.INTER_AREA)
        finite = np.nan_to_num(disparity.astype(np.float32), nan=0.0, posinf=0.0, neginf=0.0)  # no NaN crop
        disp = cv2.resize(finite, (w, h), interpolation=cv2.INTER_AREA)
        plan = np.zeros((h, w), np.float32) if planar is None else \
            cv2.resize(planar.astype(np.float32), (w, h), interpolation=cv2.INTER_AREA)
        t = torch.from_numpy(rgb).permute(2, 0, 1).float().div_(255.0).sub_(0.45).div_(0.25)
        return cls(t, torch.from_numpy(disp), torch.from_numpy(plan))


def crop_box(mask: Tensor, margin: int = CROP_MARGIN) -> tuple[int, int, int, int]:
    """(y0, y1, x0, x1) of a (h, w) bool mask's bounding box grown by ``margin``, inside the map."""
    ys = torch.nonzero(mask.any(1)).flatten()
    xs = torch.nonzero(mask.any(0)).flatten()
    h, w = mask.shape
    return (max(0, int(ys[0]) - margin), min(h, int(ys[-1]) + 1 + margin),
            max(0, int(xs[0]) - margin), min(w, int(xs[-1]) + 1 + margin))


def query_features(probs: Tensor, k: int, others: OtherQueries, pair: PairFeatures,
                   box: tuple[int, int, int, int]) -> Tensor:
    """(CHANNELS, y1 - y0, x1 - x0) features of query k's crop. probs: (K, h, w)."""
    y0, y1, x0, x1 = box
    p = probs[k, y0:y1, x0:x1]
    d = pair.disparity[y0:y1, x0:x1]
    on = d[p >= ACTIVE]
    ref = float(on.median()) if on.numel() else float(d.median())
    rel = ((d - ref) / max(ref, 1.0) * REL_DISPARITY_GAIN).clamp(-3.0, 3.0)
    return torch.cat([(_logit(p) / LOGIT_CLIP)[None], others.crop(k, box)[None], pair.rgb[:, y0:y1, x0:x1],
                      rel[None], pair.planar[None, y0:y1, x0:x1]])


def active_queries(probs: Tensor) -> Tensor:
    """Indices of the queries of (K, h, w) probabilities whose mask fires somewhere."""
    return torch.nonzero(probs.flatten(1).amax(1) >= ACTIVE).flatten()


class OtherQueries:
    """The strongest probability among the active queries other than one, per pixel: the two
    largest over the active queries are found once, then each query's map is the largest where it
    is not the largest itself and the second largest where it is (ties give the same value)."""

    def __init__(self, probs: Tensor, active: Tensor) -> None:
        self.active = active.tolist()
        self.top = probs[active].topk(2, dim=0) if len(self.active) >= 2 else None

    def crop(self, k: int, box: tuple[int, int, int, int]) -> Tensor:
        """(y1 - y0, x1 - x0) for query k (an index into probs) on ``box``."""
        y0, y1, x0, x1 = box
        if self.top is None:
            return torch.zeros((y1 - y0, x1 - x0))
        values, indices = (t[:, y0:y1, x0:x1] for t in self.top)
        return torch.where(indices[0] == self.active.index(k), values[1], values[0])


@torch.inference_mode()
def refine_probabilities(refiner: MaskRefiner, probs: Tensor, pair: PairFeatures,
                         max_growth: float | None = None) -> Tensor:
    """(K, h, w) snapped probabilities -> the same with every active query's crop refined, except
    where the refined mask would cover more than ``max_growth`` (default ``MAX_GROWTH``) times the
    input mask's pixels."""
    limit = MAX_GROWTH if max_growth is None else max_growth
    out = probs.clone()
    active = active_queries(probs)
    others = OtherQueries(probs, active)
    for k in active.tolist():
        mask = probs[k] >= ACTIVE
        box = crop_box(mask)
        x = query_features(probs, k, others, pair, box)
        y0, y1, x0, x1 = box
        refined = torch.sigmoid(refiner(x[None])[0, 0])
        if int((refined >= ACTIVE).sum()) <= limit * int(mask.sum()):
            out[k, y0:y1, x0:x1] = refined
    return out


def refiner_entry(refiner: MaskRefiner, meta: dict[str, Any] | None = None) -> dict[str, Any]:
    """What a checkpoint stores under ``REFINER_KEY``."""
    return {"config": dict(refiner.config), "state_dict": refiner.state_dict(), "meta": meta or {}}


def load_refiner(checkpoint: Any, source: str = "checkpoint") -> MaskRefiner | None:
    """The refiner a loaded checkpoint carries under ``REFINER_KEY``, or None."""
    from instr.checkpoint import CheckpointError, load_strict

    entry = checkpoint.get(REFINER_KEY) if isinstance(checkpoint, dict) else None
    if entry is None:
        return None
    if not isinstance(entry, dict) or not isinstance(entry.get("state_dict"), dict):
        raise CheckpointError(f"{source}: its {REFINER_KEY!r} entry is not a refiner")
    try:
        refiner = MaskRefiner(**{k: int(v) for k, v in (entry.get("config") or {}).items()})
    except TypeError as exc:
        raise CheckpointError(f"{source}: its {REFINER_KEY!r} config is not a refiner's: {exc}") from None
    load_strict(refiner, entry["state_dict"], f"{source} ({REFINER_KEY})")
    return refiner.eval()
