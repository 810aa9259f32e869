"""Masks read as the mean of every decoder layer's, each layer's queries matched to one layer's.

Every decoder layer predicts a full set of masks (each layer has its own Hungarian matching in the
loss), so the layers are an ensemble the network already pays for. Their query slots do not line up:
on the shipped lite weights only 2 of 15 slots of layer 0 hold the same object as in layer 2. So
each layer's queries are matched to the reference layer's by the soft IoU of their masks (Hungarian,
as in the loss), and the matched logits are averaged. The result keeps the reference layer's query
order, so query ids, scores and attention maps still refer to that layer's slots.

Why: on 72 rendered training-split frames (``benchmarks/tune.py layer``, never validation) the mean
of lite's three layers scored 2.5 (rc_visard) and 3.3 (ZED) mIoU above its last layer, with fewer instances
that are not an object; no single layer was better on both frame sets.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment
from torch import Tensor

ENSEMBLE = "ensemble"  # the pseudo-layer a predictor reads for the matched mean of all layers
# The mask logits are bilinear upsamplings of the decoder's stride-4 maps, so every 4th pixel holds
# what matching needs: 1 ms instead of 4.5 per layer pair at 240x320 (the ensemble 14 -> 4 ms).
MATCH_STRIDE = 4


def match_queries(reference: Tensor, other: Tensor, stride: int = 1) -> Tensor:
    """The permutation that lines ``other``'s queries up with ``reference``'s.

    reference, other: (Q, h, w) mask logits of two decoder layers; stride: compare every
    ``stride``-th pixel only. Returns (Q,) int64 ``perm`` with ``other[perm][k]`` the query of
    ``other`` whose mask best overlaps reference query k (a one-to-one assignment maximising the
    summed soft IoU of the sigmoid masks).
    """
    a = torch.sigmoid(reference[:, ::stride, ::stride].float()).flatten(1)
    b = torch.sigmoid(other[:, ::stride, ::stride].float()).flatten(1)
    inter = a @ b.T
    union = a.sum(1, keepdim=True) + b.sum(1)[None] - inter
    rows, cols = linear_sum_assignment((inter / union.clamp(min=1e-6)).numpy(), maximize=True)
    perm = np.empty(len(rows), dtype=np.int64)
    perm[rows] = cols
    return torch.from_numpy(perm)


def matched_mean(reference: Tensor, others: list[Tensor], stride: int = MATCH_STRIDE) -> Tensor:
    """(Q, h, w) mean of ``reference`` and ``others`` (each (Q, h, w)), every one of ``others``'
    queries matched to ``reference``'s (``match_queries`` on every ``stride``-th pixel) and in its order."""
    total = reference.clone()
    for other in others:
        total += other[match_queries(reference, other, stride)]
    return total.div_(1 + len(others))


def ensemble_logits(logits: Tensor, reference: int, stride: int = MATCH_STRIDE) -> Tensor:
    """(L, Q, h, w) logits of L decoder layers -> (Q, h, w): their mean, every layer's queries
    matched to layer ``reference``'s (an index into the L layers) and in its order."""
    if logits.dim() != 4:
        raise ValueError(f"expected (layers, queries, h, w) logits, got shape {tuple(logits.shape)}")
    ref_index = reference % len(logits)
    return matched_mean(logits[ref_index], [logits[k] for k in range(len(logits)) if k != ref_index], stride)
