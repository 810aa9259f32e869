"""An exponential moving average of a model's weights (Polyak averaging), kept beside training.

The average of the last ~1/(1-decay) steps' weights sits nearer the middle of the loss valley the
optimiser is bouncing around in than any single step's weights, so it usually validates better and
more steadily at no cost to training: one lerp over the parameters per step. BatchNorm statistics
are averaged the same way. The training checkpoint holds it (resumable), `instr export-weights`
ships it, and in-training validation scores it.
"""

from __future__ import annotations

import copy

import torch
from torch import nn


class WeightAverage:
    """EMA of every floating-point tensor of ``model.state_dict()``; integer buffers are copied.

    The effective decay ramps up as min(decay, (1 + n) / (10 + n)) after n updates, so an average
    started from a checkpoint follows the early steps instead of clinging to its first value.
    """

    def __init__(self, model: nn.Module, decay: float = 0.999):
        if not 0.0 < decay < 1.0:
            raise ValueError(f"EMA decay must be in (0, 1), got {decay}")
        self.decay = decay
        self.updates = 0
        self.shadow = {k: v.detach().clone() for k, v in model.state_dict().items()}

    @torch.no_grad()
    def update(self, model: nn.Module) -> None:
        """Move the average towards the model's current weights (call after each optimiser step)."""
        self.updates += 1
        d = min(self.decay, (1 + self.updates) / (10 + self.updates))
        live = model.state_dict()
        avg, cur = [], []
        for k, v in self.shadow.items():
            if v.is_floating_point():
                avg.append(v)
                cur.append(live[k].detach())
            else:
                v.copy_(live[k])
        torch._foreach_lerp_(avg, cur, 1.0 - d)

    def state_dict(self) -> dict:
        """What a checkpoint stores: the averaged tensors and the update count."""
        return {"decay": self.decay, "updates": self.updates, "weights": self.shadow}

    def load_state_dict(self, state: dict) -> None:
        """Resume an average (``state_dict()`` of a run with the same model)."""
        weights = state["weights"]
        if set(weights) != set(self.shadow):
            raise ValueError("EMA weights do not match the model's keys")
        for k, v in weights.items():
            if v.shape != self.shadow[k].shape:
                raise ValueError(f"EMA tensor {k} has shape {tuple(v.shape)}, the model {tuple(self.shadow[k].shape)}")
            self.shadow[k].copy_(v)
        self.updates = int(state["updates"])

    def averaged_copy(self, model: nn.Module) -> nn.Module:
        """A copy of ``model`` carrying the averaged weights (the original is untouched)."""
        twin = copy.deepcopy(model)
        twin.load_state_dict(self.shadow)
        return twin
