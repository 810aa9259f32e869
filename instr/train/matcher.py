"""Hungarian matching of query masks to target masks on the dice cost (spec section 5).

The published matcher pads targets with empty masks to a square Q x Q problem. An empty target
costs 0 for every query, so that optimum equals a rectangular assignment of the real targets,
with every other query matched to "empty"; we solve the rectangular one.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment
from torch import Tensor


@torch.no_grad()
def dice_cost(probs: Tensor, targets: Tensor) -> Tensor:
    """C[q, t] = -2 sum(p_q t_t) / (sum p_q + sum t_t). probs (Q, P), targets (T, P) -> (Q, T)."""
    probs, targets = probs.float(), targets.float()
    inter = probs @ targets.T
    denom = probs.sum(1)[:, None] + targets.sum(1)[None, :]
    denom = torch.where(denom == 0, torch.full_like(denom, 1e-10), denom)
    return -2 * inter / denom


@torch.no_grad()
def hungarian_match(probs: Tensor, targets: Tensor) -> tuple[np.ndarray, np.ndarray]:
    """Optimal one-to-one (query, target) pairs. probs (Q, P), targets (T, P), T <= Q.

    Returns (query_idx, target_idx) of the T matched real targets; the other queries are "empty".
    """
    if targets.shape[0] == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    if targets.shape[0] > probs.shape[0]:
        raise ValueError(f"{targets.shape[0]} objects but only {probs.shape[0]} queries")
    cost = dice_cost(probs, targets).cpu().numpy()
    q, t = linear_sum_assignment(cost)
    return q.astype(np.int64), t.astype(np.int64)


def one_hot_targets(segmap: Tensor) -> Tensor:
    """(H, W) integer ids (0 = background, gaps allowed) -> (T, H, W) float masks of present ids."""
    ids = torch.unique(segmap)
    ids = ids[ids > 0]
    return (segmap[None] == ids[:, None, None]).float()
