"""The INSTR training objective (spec section 5), with the published edge cases fixed.

Per decoder layer: Hungarian matching on dice, dice loss for queries matched to objects, the
exponential-log dice (gamma = 0.2) for queries matched to nothing; plus Huber loss on disparity.
Fixed: batch size 1, a single empty match, no empty match (the published code crashes or NaNs),
and invalid-depth pixels are left out of the disparity loss. Models with a correlation read-out
(instr/model/disparity.py) also have their intermediate estimates supervised (``estimate_weights``):
the soft-argmin of each correlation level is the matching signal the features learn from.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor

from instr.train.matcher import hungarian_match, one_hot_targets


def positive_dice_loss(p: Tensor, t: Tensor) -> Tensor:
    """1 - (2 sum pt + 1) / (sum p + sum t + 1) per pair. p, t: (N, P) -> (N,)."""
    return 1 - (2 * (p * t).sum(1) + 1) / (p.sum(1) + t.sum(1) + 1)


def empty_dice_loss(p: Tensor, gamma: float = 0.2) -> Tensor:
    """Exponential-log dice on inverted masks for queries matched to an empty target.

    With p' = 1 - p, t' = 1 and pixel means: (-log((2 mean(p') + 1) / (mean(p' + 1) + 1)) + 1e-4)^gamma.
    p: (N, P) -> (N,). 0.158 at p = 0, 0.741 at p = 0.5.
    """
    inv = 1 - p
    num = 2 * inv.mean(1)
    den = (inv + 1).mean(1)
    return (-torch.log((num + 1) / (den + 1)) + 1e-4) ** gamma


@dataclass
class LossTerms:
    total: Tensor
    mask: Tensor  # sum over decoder layers
    disparity: Tensor
    per_layer: list[float]


# Relative weights of the intermediate disparity estimates (the final one has weight 1).
ESTIMATE_WEIGHTS = {"corr1": 0.5, "corr2": 0.25, "coarse": 0.5}


def disparity_loss(pred: Tensor, gt: Tensor, weight: Tensor | None = None,
                   max_disparity: float | None = None) -> Tensor:
    """Huber (beta 1 px) over pixels with valid depth; pred is resized to gt's size first.
    weight: optional (B, 1, H, W) per-pixel weights (a weighted mean over the valid pixels).
    max_disparity: targets above it are left out (what the correlation cannot reach)."""
    if pred.shape[-2:] != gt.shape[-2:]:
        pred = F.interpolate(pred, size=gt.shape[-2:], mode="bilinear", align_corners=False)
    valid = gt > 0
    if max_disparity is not None:
        valid &= gt <= max_disparity
    if not valid.any():
        return pred.sum() * 0
    if weight is None:
        return F.smooth_l1_loss(pred.float()[valid], gt[valid], beta=1.0)
    w = weight[valid]
    return (F.smooth_l1_loss(pred.float()[valid], gt[valid], beta=1.0, reduction="none") * w).sum() / w.sum()


class SetCriterion(torch.nn.Module):
    """forward(logits (B, L, Q, H, W), segmap (B, H, W), disp_pred (B, 1, H, W), disp_gt (B, 1, H, W),
    estimates {name: (B, 1, h, w)} optional)."""

    def __init__(self, gamma: float = 0.2, pos_weight: float = 1.0, neg_weight: float = 1.0,
                 disp_weight: float = 1.0, estimate_weights: dict[str, float] | None = None,
                 object_disp_weight: float = 1.0, max_disparity: float | None = None):
        """object_disp_weight: how much an object pixel counts in the disparity loss against a
        background one (1: all alike, as published). Objects cover ~10-15% of a table-top frame,
        so with equal weights the loss is mostly the table, and the lite model learned to pull
        objects towards it (their disparity ~4% low on training frames, the table's within 1%).
        max_disparity: disparity targets above it count nowhere: the training passes the first
        correlation level's reach (192 px at 640 for lite at 240x320). 5% of the object pixels of
        the 240x320 training set lie beyond it (close cameras); their errors of 100+ px, which no
        weight can fix, would otherwise dominate an object-weighted loss."""
        super().__init__()
        self.gamma, self.pos_weight, self.neg_weight, self.disp_weight = gamma, pos_weight, neg_weight, disp_weight
        self.object_disp_weight, self.max_disparity = object_disp_weight, max_disparity
        self.estimate_weights = estimate_weights if estimate_weights is not None else ESTIMATE_WEIGHTS

    def layer_loss(self, probs: Tensor, targets: list[Tensor]) -> Tensor:
        """probs (B, Q, P); targets per image (T_b, P). Means over all pairs of the whole batch."""
        pos_p, pos_t, neg_p = [], [], []
        for b, tgt in enumerate(targets):
            qi, ti = hungarian_match(probs[b].detach(), tgt)
            matched = torch.zeros(probs.shape[1], dtype=torch.bool, device=probs.device)
            matched[torch.as_tensor(qi, device=probs.device)] = True
            if len(qi):
                pos_p.append(probs[b, qi])
                pos_t.append(tgt[ti])
            neg_p.append(probs[b, ~matched])
        loss = probs.new_zeros(())
        if pos_p:
            loss = loss + self.pos_weight * positive_dice_loss(torch.cat(pos_p), torch.cat(pos_t)).mean()
        neg = torch.cat(neg_p)
        if neg.shape[0]:
            loss = loss + self.neg_weight * empty_dice_loss(neg, self.gamma).mean()
        return loss

    def forward(self, logits: Tensor, segmap: Tensor, disp_pred: Tensor, disp_gt: Tensor,
                estimates: dict[str, Tensor] | None = None) -> LossTerms:
        b, n_layers = logits.shape[:2]
        size = logits.shape[-2:]
        targets = []
        for i in range(b):
            t = one_hot_targets(segmap[i])
            if t.shape[-2:] != size:  # loss at the decoder's stride: area-averaged (soft) targets
                t = F.adaptive_avg_pool2d(t[None], size)[0] if len(t) else t.new_zeros(0, *size)
            targets.append(t.flatten(1))
        probs = torch.sigmoid(logits.float()).flatten(3)  # (B, L, Q, P)
        per_layer = [self.layer_loss(probs[:, i], targets) for i in range(n_layers)]
        mask = torch.stack(per_layer).sum()
        weight = None
        if self.object_disp_weight != 1.0:
            obj = (segmap > 0).unsqueeze(1)
            if obj.shape[-2:] != disp_gt.shape[-2:]:
                obj = F.interpolate(obj.float(), size=disp_gt.shape[-2:], mode="nearest") > 0
            weight = 1.0 + (self.object_disp_weight - 1.0) * obj.float()
        disp = disparity_loss(disp_pred, disp_gt, weight, self.max_disparity)
        for name, est in (estimates or {}).items():
            disp = disp + self.estimate_weights.get(name, 0.0) * disparity_loss(est, disp_gt, weight, self.max_disparity)
        total = mask + self.disp_weight * disp
        return LossTerms(total, mask, disp, [float(x.detach()) for x in per_layer])
