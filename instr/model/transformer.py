"""DETR-style post-norm transformer whose decoder cross-attention yields one 2-D map per query.

The "expanded" cross-attention (spec section 1.4) keeps, per head and per query, the attention
weights times the value projection before the head sum and the output projection:

    expanded[b, q, h*dh + n, s] = A[b, h, q, s] * V[b, h, s, n]

Its head sum through ``out_proj`` is exactly ordinary multi-head attention, so the module keeps
``nn.MultiheadAttention``'s parameter names and shapes.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn


class ExpandedAttention(nn.MultiheadAttention):
    """Cross-attention that also returns per-head weights; the expanded map is built on demand.

    forward(query (Q, B, D), key (S, B, D), value (S, B, D)) -> (out (Q, B, D), A (B, H, Q, S), V (B, H, S, dh))
    """

    def forward(self, query: Tensor, key: Tensor, value: Tensor) -> tuple[Tensor, Tensor, Tensor]:  # type: ignore[override]
        nq, b, d = query.shape
        h, dh = self.num_heads, d // self.num_heads
        w, bias = self.in_proj_weight, self.in_proj_bias
        q = F.linear(query, w[:d], bias[:d]) * dh**-0.5
        k = F.linear(key, w[d : 2 * d], bias[d : 2 * d])
        v = F.linear(value, w[2 * d :], bias[2 * d :])
        q = q.view(nq, b, h, dh).permute(1, 2, 0, 3)  # (B, H, Q, dh)
        k = k.view(-1, b, h, dh).permute(1, 2, 3, 0)  # (B, H, dh, S)
        v = v.view(-1, b, h, dh).permute(1, 2, 0, 3)  # (B, H, S, dh)
        attn = torch.softmax(torch.matmul(q, k), dim=-1)
        if self.training and self.dropout > 0:
            attn = F.dropout(attn, p=self.dropout)
        out = torch.matmul(attn, v).permute(2, 0, 1, 3).reshape(nq, b, d)
        return self.out_proj(out), attn, v


def expand_attention(attn: Tensor, v: Tensor) -> Tensor:
    """(B, H, Q, S) weights and (B, H, S, dh) values -> (B, Q, H*dh, S) expanded maps."""
    b, h, nq, s = attn.shape
    dh = v.shape[-1]
    # (B, H, Q, 1, S) * (B, H, 1, dh, S): channel index = head * dh + n, the usual concatenation.
    x = attn.unsqueeze(3) * v.transpose(2, 3).unsqueeze(2)
    return x.permute(0, 2, 1, 3, 4).reshape(b, nq, h * dh, s)


class EncoderLayer(nn.Module):
    """Post-norm DETR encoder layer. (S, B, D) -> (S, B, D)."""

    def __init__(self, d_model: int, nhead: int, dim_ff: int, dropout: float):
        super().__init__()
        self.self_attn = nn.MultiheadAttention(d_model, nhead, dropout=dropout)
        self.linear1 = nn.Linear(d_model, dim_ff)
        self.linear2 = nn.Linear(dim_ff, d_model)
        self.norm1 = nn.LayerNorm(d_model)
        self.norm2 = nn.LayerNorm(d_model)
        self.dropout = nn.Dropout(dropout)

    def forward(self, src: Tensor, pos: Tensor) -> Tensor:
        qk = src + pos
        src = self.norm1(src + self.dropout(self.self_attn(qk, qk, src, need_weights=False)[0]))
        ff = self.linear2(self.dropout(F.relu(self.linear1(src))))
        return self.norm2(src + self.dropout(ff))


class DecoderLayer(nn.Module):
    """Post-norm DETR decoder layer with expanded cross-attention.

    forward(tgt (Q, B, D), memory (S, B, D), pos (S, B, D), query_pos (Q, B, D), last) ->
    (tgt, A (B, H, Q, S), V (B, H, S, dh)). With ``last`` the residual/FFN after the cross-attention
    is skipped: nothing downstream reads it (the published last layer's FFN feeds no output).
    """

    def __init__(self, d_model: int, nhead: int, dim_ff: int, dropout: float):
        super().__init__()
        self.self_attn = nn.MultiheadAttention(d_model, nhead, dropout=dropout)
        self.multihead_attn = ExpandedAttention(d_model, nhead, dropout=dropout)
        self.linear1 = nn.Linear(d_model, dim_ff)
        self.linear2 = nn.Linear(dim_ff, d_model)
        self.norm1 = nn.LayerNorm(d_model)
        self.norm2 = nn.LayerNorm(d_model)
        self.norm3 = nn.LayerNorm(d_model)
        self.dropout = nn.Dropout(dropout)

    def forward(self, tgt: Tensor, memory: Tensor, pos: Tensor, query_pos: Tensor,
                last: bool = False) -> tuple[Tensor, Tensor, Tensor]:
        qk = tgt + query_pos
        tgt = self.norm1(tgt + self.dropout(self.self_attn(qk, qk, tgt, need_weights=False)[0]))
        out, attn, v = self.multihead_attn(tgt + query_pos, memory + pos, memory)
        if last:
            return tgt, attn, v
        tgt = self.norm2(tgt + self.dropout(out))
        ff = self.linear2(self.dropout(F.relu(self.linear1(tgt))))
        return self.norm3(tgt + self.dropout(ff)), attn, v


@dataclass
class TransformerOutput:
    """memory: (S, B, D) encoder output; attn: per decoder layer (B, H, Q, S); values: (B, H, S, dh)."""

    memory: Tensor
    attn: list[Tensor]
    values: list[Tensor]


class TransformerDecoder(nn.Module):
    """A stack of decoder layers plus the (published, output-free) final LayerNorm ``norm``."""

    def __init__(self, layers: list[DecoderLayer], d_model: int):
        super().__init__()
        self.layers = nn.ModuleList(layers)
        self.norm = nn.LayerNorm(d_model)


class TransformerEncoder(nn.Module):
    def __init__(self, layers: list[EncoderLayer]):
        super().__init__()
        self.layers = nn.ModuleList(layers)


class Transformer(nn.Module):
    """Encoder over the (h*w) token grid, decoder of Q learned queries starting from zeros.

    forward(src (B, D, h, w), pos (B, D, h, w), query_embed (Q, D)) -> TransformerOutput
    """

    def __init__(self, d_model: int = 256, nhead: int = 8, num_encoder_layers: int = 6,
                 num_decoder_layers: int = 6, dim_feedforward: int = 2048, dropout: float = 0.1):
        super().__init__()
        self.d_model, self.nhead = d_model, nhead
        self.encoder = TransformerEncoder(
            [EncoderLayer(d_model, nhead, dim_feedforward, dropout) for _ in range(num_encoder_layers)])
        self.decoder = TransformerDecoder(
            [DecoderLayer(d_model, nhead, dim_feedforward, dropout) for _ in range(num_decoder_layers)], d_model)
        for p in self.parameters():
            if p.dim() > 1:
                nn.init.xavier_uniform_(p)

    def forward(self, src: Tensor, pos: Tensor, query_embed: Tensor) -> TransformerOutput:
        b = src.shape[0]
        src = src.flatten(2).permute(2, 0, 1)
        pos = pos.flatten(2).permute(2, 0, 1)
        for layer in self.encoder.layers:
            src = layer(src, pos)
        query_pos = query_embed.unsqueeze(1).expand(-1, b, -1)
        tgt = torch.zeros_like(query_pos)
        attn, values = [], []
        n = len(self.decoder.layers)
        for i, layer in enumerate(self.decoder.layers):
            tgt, a, v = layer(tgt, src, pos, query_pos, last=i == n - 1)
            attn.append(a)
            values.append(v)
        return TransformerOutput(src, attn, values)
