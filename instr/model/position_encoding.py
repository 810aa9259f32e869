"""DETR's normalised sine position encoding (spec section 1.5)."""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn


class PositionEmbeddingSine(nn.Module):
    """Sine/cosine encoding of normalised (y, x), interleaved [sin, cos, sin, ...] per axis.

    Forward: a feature map (B, C, h, w) -> (B, 2 * num_pos_feats, h, w). Depends only on (h, w), so
    any resolution works; results are cached per size, device and dtype.
    """

    def __init__(self, num_pos_feats: int = 128, temperature: float = 10000.0, scale: float = 2 * math.pi):
        super().__init__()
        self.num_pos_feats, self.temperature, self.scale = num_pos_feats, temperature, scale
        self._cache: dict[tuple, Tensor] = {}

    def encode(self, h: int, w: int, device: torch.device, dtype: torch.dtype) -> Tensor:
        key = (h, w, str(device), dtype)
        if key not in self._cache:
            eps = 1e-6
            y = torch.arange(1, h + 1, dtype=torch.float32, device=device).view(h, 1).expand(h, w)
            x = torch.arange(1, w + 1, dtype=torch.float32, device=device).view(1, w).expand(h, w)
            y = y / (h + eps) * self.scale
            x = x / (w + eps) * self.scale
            k = torch.arange(self.num_pos_feats, dtype=torch.float32, device=device)
            dim_t = self.temperature ** (2 * torch.div(k, 2, rounding_mode="floor") / self.num_pos_feats)
            px, py = x[..., None] / dim_t, y[..., None] / dim_t
            px = torch.stack((px[..., 0::2].sin(), px[..., 1::2].cos()), dim=3).flatten(2)
            py = torch.stack((py[..., 0::2].sin(), py[..., 1::2].cos()), dim=3).flatten(2)
            self._cache[key] = torch.cat((py, px), dim=2).permute(2, 0, 1).to(dtype)
        return self._cache[key]

    def forward(self, x: Tensor) -> Tensor:
        b, _, h, w = x.shape
        return self.encode(h, w, x.device, x.dtype).unsqueeze(0).expand(b, -1, -1, -1)
