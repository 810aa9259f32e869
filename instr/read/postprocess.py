"""From per-query mask logits to scored instances (fixing the published query-0/background clash)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import torch
from torch import Tensor

MASK_THRESHOLD = 0.5  # sigmoid >= 0.5 is foreground, as in the published code and STIOS protocol
# Instances smaller than this fraction of the image are fragments, not objects: dropped by default.
# Chosen on 24 rendered training-split frames (benchmarks/tune.py instances, never validation): at
# 5e-4 (154 px at 640x480) the shipped lite model gives 6.21 instead of 6.79 instances per frame for
# 6.29 objects, with overlap F (76.2), boundary F (39.7) and non-object instances (0.29) unchanged.
MIN_AREA_FRACTION = 5e-4


def default_min_area(size: tuple[int, int]) -> int:
    """The default minimum instance area in pixels for an (H, W) image."""
    return round(MIN_AREA_FRACTION * size[0] * size[1])


def token_coverage(input_size: tuple[int, int], grid: tuple[int, int]) -> tuple[float, float]:
    """Which fraction (rows, columns) of a stride-s token grid the network input covers. A
    (th, tw) grid from an (h, w) input has s = 2**round(log2(h / th)) and covers th * s rows:
    more than h when h is not a multiple of s (240 rows give 8 tokens of 32 = 256 rows, 0.9375).
    A map on the grid lies over the image when stretched by 1 / coverage and cropped."""
    (h, w), (th, tw) = input_size, grid
    s = 2.0 ** round(np.log2(h / th))
    return h / (th * s), w / (tw * s)


def query_scores(probs: Tensor, threshold: float = MASK_THRESHOLD) -> Tensor:
    """Confidence per query: mean probability over its foreground pixels, 0 for an empty query.

    probs: (Q, H, W) sigmoid outputs -> (Q,). INSTR has no class head; a query's confidence is how
    sure its own mask is where it claims an object.
    """
    fg = probs >= threshold
    area = fg.flatten(1).sum(1)
    total = (probs * fg).flatten(1).sum(1)
    return torch.where(area > 0, total / area.clamp(min=1), torch.zeros_like(total))


def query_scores_from_logits(logits: Tensor) -> Tensor:
    """``query_scores(sigmoid(logits))`` without the (Q, H, W) comparison of probabilities: the
    foreground is logit >= 0, its probabilities summed where it holds. logits: (Q, H, W) -> (Q,)."""
    fg = logits >= 0
    area = fg.flatten(1).sum(1)
    total = torch.sigmoid(logits).mul_(fg).flatten(1).sum(1)
    return torch.where(area > 0, total / area.clamp(min=1), torch.zeros_like(total))


@dataclass
class Instances:
    """instances: (H, W) uint8, 0 = background, k + 1 = masks[k]; masks: (K, H, W) bool, exclusive;
    scores: (K,) float32; query_ids: (K,) the decoder query behind each instance."""

    instances: np.ndarray
    masks: np.ndarray
    scores: np.ndarray
    query_ids: np.ndarray


def kept_queries(scores: Tensor, score_threshold: float, extra: Tensor | None = None) -> Tensor:
    """Indices of queries with a non-zero score >= ``score_threshold`` (and ``extra``), best first."""
    ok = (scores >= score_threshold) & (scores > 0)
    keep = torch.nonzero(ok if extra is None else ok & extra).flatten()
    return keep[torch.argsort(scores[keep], descending=True)]


def assign_pixels(margins: Tensor, keep: Tensor, scores: Tensor, size: tuple[int, int], min_area: int = 0,
                  with_masks: bool = True) -> Instances:
    """Each pixel goes to the kept query with the largest margin, if that margin is >= 0.

    margins: (K, H, W) for the kept, score-sorted queries (logits, or probabilities minus the mask
    threshold). A query that loses its pixels to stronger overlapping ones is dropped and the ids
    1..K renumbered densely.
    """
    h, w = size
    if keep.numel() == 0:
        return Instances(np.zeros((h, w), np.uint8), np.zeros((0, h, w), bool), np.zeros(0, np.float32),
                         np.zeros(0, np.int64))
    best_val, best = margins.max(0)
    instances = torch.where(best_val >= 0, best + 1, 0).to(torch.uint8)
    counts = torch.bincount(instances.flatten().long(), minlength=len(keep) + 1)[1:]
    alive = counts >= max(min_area, 1)
    if not bool(alive.all()):
        remap = torch.zeros(len(keep) + 1, dtype=torch.uint8)
        remap[1:][alive] = torch.arange(1, int(alive.sum()) + 1, dtype=torch.uint8)
        instances = remap[instances.long()]
        keep, scores = keep[alive], scores[alive]
    if not with_masks:  # callers that only draw the id map skip the (K, H, W) stack
        return Instances(instances.numpy(), np.zeros((0, h, w), bool), scores.float().numpy(), keep.numpy())
    ids = torch.arange(1, len(keep) + 1, dtype=torch.uint8).view(-1, 1, 1)
    masks = instances.unsqueeze(0) == ids
    return Instances(instances.numpy(), masks.numpy(), scores.float().numpy(), keep.numpy())


def instances_from_probs(probs: Tensor, score_threshold: float = 0.5, min_area: int = 0,
                         threshold: float = MASK_THRESHOLD) -> Instances:
    """Keep queries whose score passes ``score_threshold`` and whose mask has >= ``min_area`` px;
    each pixel goes to the most probable kept query above ``threshold``. Ids follow score order."""
    scores = query_scores(probs, threshold)
    areas = (probs >= threshold).flatten(1).sum(1)
    keep = kept_queries(scores, score_threshold, areas >= max(min_area, 1))
    return assign_pixels(probs[keep] - threshold, keep, scores[keep], probs.shape[-2:], min_area)


def instances_from_logits(logits: Tensor, size: tuple[int, int], score_threshold: float = 0.5,
                          min_area: int = 0, with_masks: bool = True, guide: Tensor | None = None,
                          snapped: Tensor | None = None) -> Instances:
    """Fast path for the predictor: score all queries at the network resolution, then upsample only
    the kept queries' logits to ``size`` (bilinear) and assign pixels there. logits: (Q, h, w).
    guide: the left image as (h', w') gray in [0, 1]: the kept queries' probabilities are snapped to
    its edges at the guide's size (``instr.read.edges.guided_filter``; the predictor passes half the
    input size, which keeps boundaries within a pixel at 640 width for a quarter of the cost) and
    the id map is brought to ``size`` by nearest neighbour. snapped: (Q, h', w') every query's
    probabilities already snapped (and refined, ``instr/read/mask_refiner.py``) at that size, used
    instead of snapping with ``guide``; queries are still kept by their logits' scores."""
    scores = query_scores_from_logits(logits)
    keep = kept_queries(scores, score_threshold)
    if (guide is not None or snapped is not None) and keep.numel():
        if snapped is None:
            from instr.read.edges import snap_logits

            assert guide is not None
            snapped = snap_logits(logits[keep], guide)
        else:
            snapped = snapped[keep]
        work = tuple(snapped.shape[-2:])
        margins = snapped - MASK_THRESHOLD
        scale = work[0] * work[1] / (size[0] * size[1])
        # rounded up: each work pixel becomes 1/scale pixels at ``size``, so a kept fragment stays
        # >= min_area there (int() let a fragment of 38 half-size pixels through as 152 < 154)
        inst = assign_pixels(margins, keep, scores[keep], work, math.ceil(min_area * scale), with_masks=False)
        return _resized(inst, size, with_masks)
    up = logits[keep]
    if keep.numel() and up.shape[-2:] != tuple(size):
        up = torch.nn.functional.interpolate(up[None], size=tuple(size), mode="bilinear", align_corners=False)[0]
    # sigmoid is monotonic: the most probable query has the largest logit; foreground is logit >= 0.
    return assign_pixels(up, keep, scores[keep], tuple(size), min_area, with_masks)


def _resized(inst: Instances, size: tuple[int, int], with_masks: bool) -> Instances:
    """The id map brought to ``size`` (nearest), masks rebuilt from it."""
    ids = inst.instances
    if ids.shape != tuple(size):
        ids = cv2.resize(ids, (size[1], size[0]), interpolation=cv2.INTER_NEAREST)
    k = len(inst.scores)
    masks = (ids[None] == np.arange(1, k + 1, dtype=np.uint8)[:, None, None]) if with_masks else \
        np.zeros((0, *size), bool)
    return Instances(ids, masks, inst.scores, inst.query_ids)


def query_index_map(logits: Tensor) -> np.ndarray:
    """The published ``_preds_to_map`` with its bug fixed: argmax query + 1, 0 where no query fires.

    logits: (Q, H, W) -> (H, W) int64.
    """
    probs = torch.sigmoid(logits)
    probs = torch.where(probs < MASK_THRESHOLD, torch.zeros_like(probs), probs)
    best = probs.argmax(0)
    return torch.where(probs.amax(0) > 0, best + 1, 0).numpy()
