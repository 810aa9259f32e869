"""From per-query mask logits to scored instances (fixing the published query-0/background clash)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

MASK_THRESHOLD = 0.5  # sigmoid >= 0.5 is foreground, as in the published code and STIOS protocol


def query_scores(probs: Tensor, threshold: float = MASK_THRESHOLD) -> Tensor:
    """Confidence per query: mean probability over its foreground pixels, 0 for an empty query.

    probs: (Q, H, W) sigmoid outputs -> (Q,). INSTR has no class head; a query's confidence is how
    sure its own mask is where it claims an object.
    """
    fg = probs >= threshold
    area = fg.flatten(1).sum(1)
    total = (probs * fg).flatten(1).sum(1)
    return torch.where(area > 0, total / area.clamp(min=1), torch.zeros_like(total))


@dataclass
class Instances:
    """instances: (H, W) uint8, 0 = background, k + 1 = masks[k]; masks: (K, H, W) bool, exclusive;
    scores: (K,) float32; query_ids: (K,) the decoder query behind each instance."""

    instances: np.ndarray
    masks: np.ndarray
    scores: np.ndarray
    query_ids: np.ndarray


def instances_from_probs(probs: Tensor, score_threshold: float = 0.5, min_area: int = 0,
                         threshold: float = MASK_THRESHOLD) -> Instances:
    """Keep queries whose score passes ``score_threshold`` and whose mask has >= ``min_area`` px;
    each pixel goes to the most probable kept query above ``threshold``. Ids follow score order."""
    q, h, w = probs.shape
    scores = query_scores(probs, threshold)
    fg = probs >= threshold
    areas = fg.flatten(1).sum(1)
    keep = torch.nonzero((scores >= score_threshold) & (scores > 0) & (areas >= max(min_area, 1))).flatten()
    keep = keep[torch.argsort(scores[keep], descending=True)]
    instances = torch.zeros(h, w, dtype=torch.uint8)
    if keep.numel():
        kp = probs[keep]
        best = kp.argmax(0)
        winner_fg = kp.max(0).values >= threshold
        instances = torch.where(winner_fg, best + 1, 0).to(torch.uint8)
    ids = torch.arange(1, keep.numel() + 1, dtype=torch.uint8).view(-1, 1, 1)
    masks = instances.unsqueeze(0) == ids
    # A query can lose all its pixels to stronger overlapping queries: drop it, renumber densely.
    alive = masks.flatten(1).sum(1) >= max(min_area, 1)
    if not bool(alive.all()):
        keep, masks = keep[alive], masks[alive]
        instances = torch.zeros(h, w, dtype=torch.uint8)
        for k, m in enumerate(masks):
            instances[m] = k + 1
    return Instances(instances.numpy(), masks.numpy(), scores[keep].float().numpy(), keep.numpy())


def instances_from_logits(logits: Tensor, size: tuple[int, int], score_threshold: float = 0.5,
                          min_area: int = 0, with_masks: bool = True) -> Instances:
    """Fast path for the predictor: score all queries at the network resolution, then upsample only
    the kept queries' logits to ``size`` (bilinear) and assign pixels there. logits: (Q, h, w)."""
    probs = torch.sigmoid(logits)
    scores = query_scores(probs)
    keep = torch.nonzero((scores >= score_threshold) & (scores > 0)).flatten()
    keep = keep[torch.argsort(scores[keep], descending=True)]
    h, w = size
    if keep.numel() == 0:
        return Instances(np.zeros((h, w), np.uint8), np.zeros((0, h, w), bool), np.zeros(0, np.float32),
                         np.zeros(0, np.int64))
    up = logits[keep]
    if up.shape[-2:] != (h, w):
        up = torch.nn.functional.interpolate(up[None], size=(h, w), mode="bilinear", align_corners=False)[0]
    # sigmoid is monotonic: the most probable query is the largest logit, foreground is logit >= 0.
    return instances_from_probs_sorted(up, keep, scores[keep], min_area, with_masks)


def instances_from_probs_sorted(logits: Tensor, keep: Tensor, scores: Tensor, min_area: int,
                                with_masks: bool = True) -> Instances:
    """Assign pixels among already-kept, score-sorted queries (logits (K, H, W))."""
    best_val, best = logits.max(0)
    instances = torch.where(best_val >= 0, best + 1, 0).to(torch.uint8)
    counts = torch.bincount(instances.flatten().long(), minlength=len(keep) + 1)[1:]
    alive = counts >= max(min_area, 1)
    if not bool(alive.all()):  # renumber densely after dropping queries that lost their pixels
        remap = torch.zeros(len(keep) + 1, dtype=torch.uint8)
        remap[1:][alive] = torch.arange(1, int(alive.sum()) + 1, dtype=torch.uint8)
        instances = remap[instances.long()]
        keep, scores = keep[alive], scores[alive]
    if not with_masks:  # callers that only draw the id map skip the (K, H, W) stack
        return Instances(instances.numpy(), np.zeros((0, *instances.shape), bool), scores.float().numpy(), keep.numpy())
    ids = torch.arange(1, len(keep) + 1, dtype=torch.uint8).view(-1, 1, 1)
    masks = instances.unsqueeze(0) == ids
    return Instances(instances.numpy(), masks.numpy(), scores.float().numpy(), keep.numpy())


def query_index_map(logits: Tensor) -> np.ndarray:
    """The published ``_preds_to_map`` with its bug fixed: argmax query + 1, 0 where no query fires.

    logits: (Q, H, W) -> (H, W) int64.
    """
    probs = torch.sigmoid(logits)
    probs = torch.where(probs < MASK_THRESHOLD, torch.zeros_like(probs), probs)
    best = probs.argmax(0)
    return torch.where(probs.amax(0) > 0, best + 1, 0).numpy()
