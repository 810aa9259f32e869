"""INSTR assembled from injected parts (DETR style: modules never read a config object).

Data flow for a stereo pair (B, 3, H, W) x2, strides relative to the input:
    layer1 (shared, /4) -> corr_layer1 -> l1_cat = [left1, corr1]
    layer2 (shared, /8) -> corr_layer2 -> l2_cat = [left2, corr2] -> corr_reduction
    layer3 (/16) -> layer4 (/32) -> backbone_reduction -> transformer (+ sine positions)
    decoder cross-attention (expanded) -> query_decoder -> per-query mask logits
    encoder memory -> disp_decoder -> disparity
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from instr.model.correlation import SubpixelCorrelation
from instr.model.disparity import RefinedDisparity
from instr.model.heads import FPNDecoder
from instr.model.position_encoding import PositionEmbeddingSine
from instr.model.transformer import Transformer, expand_attention


def _like(t: Tensor, ref: Tensor) -> Tensor:
    """t in ref's dtype and memory layout. For the skips [features, correlation]: under bf16
    autocast the correlation comes out fp32 and NCHW beside channels-last bf16 features, and a
    mixed cat would be converted again by each of the convs that read it (three for l2_cat)."""
    fmt = torch.channels_last if ref.dim() == 4 and ref.is_contiguous(memory_format=torch.channels_last) \
        and not ref.is_contiguous() else torch.contiguous_format
    return t.to(ref.dtype).contiguous(memory_format=fmt)


class CorrReduction(nn.Module):
    """1x1 conv (with bias) + BN + ReLU on l2_cat. (B, Cin, H, W) -> (B, Cout, H, W)."""

    def __init__(self, cin: int, cout: int):
        super().__init__()
        self.conv = nn.Conv2d(cin, cout, 1)
        self.norm = nn.BatchNorm2d(cout)

    def forward(self, x: Tensor) -> Tensor:
        return F.relu_(self.norm(self.conv(x)))


class CorrInjection(nn.Module):
    """The pretrained-backbone counterpart of CorrReduction: a 1x1 conv (with bias) from l2_cat =
    [left2, corr2] to the next level's width, initialised to pass left2 through unchanged and the
    correlation not at all, so pretrained stride-16 blocks start from the input they were trained on
    and learn how much correlation to mix in. (B, Cin, H, W) -> (B, Cout, H, W), Cout <= Cin."""

    def __init__(self, cin: int, cout: int):
        super().__init__()
        self.conv = nn.Conv2d(cin, cout, 1)
        with torch.no_grad():
            self.conv.weight.zero_()
            self.conv.weight[:, :cout, 0, 0] = torch.eye(cout)
            self.conv.bias.zero_()

    def forward(self, x: Tensor) -> Tensor:
        return self.conv(x)


@dataclass
class INSTROutput:
    """What one forward pass returns.

    logits: (B, L, Q, H, W) mask logits at input resolution for the decoded decoder layers.
    layers: indices (0 = first decoder layer) of the L decoded layers, in ``logits`` order.
    disparity: (B, 1, H, W) in pixels of the training camera at 640-px-equivalent width; None
        for a pass asked for masks alone (``INSTR.forward``'s ``disparity=False``).
    attention: one (B, heads, Q, h, w) softmax map per decoder layer, first to last.
    disparity_estimates: intermediate disparities (B, 1, h, w) by name, same unit (models with a
        correlation read-out; the training loss supervises them too).
    """

    logits: Tensor
    layers: list[int]
    disparity: Tensor | None
    attention: list[Tensor] = field(default_factory=list)
    disparity_estimates: dict[str, Tensor] = field(default_factory=dict)

    def item(self, i: int) -> INSTROutput:
        """Batch element ``i`` as a batch of one (logits, disparity and attention)."""
        disparity = None if self.disparity is None else self.disparity[i:i + 1]
        return INSTROutput(self.logits[i:i + 1], self.layers, disparity,
                           [a[i:i + 1] for a in self.attention])


class INSTR(nn.Module):
    """Instance Stereo Transformer. Parameter names follow the released checkpoint."""

    def __init__(self, layer1: nn.Module, layer2: nn.Module, corr_layer1: SubpixelCorrelation,
                 corr_layer2: SubpixelCorrelation, corr_reduction: nn.Module, layer3: nn.Module,
                 layer4: nn.Module, backbone_reduction: nn.Module, transformer: Transformer,
                 num_queries: int, query_decoder: FPNDecoder, disp_decoder: FPNDecoder,
                 disparity_scale: float = 1.0, disparity: RefinedDisparity | None = None):
        super().__init__()
        # Registration order = the released checkpoint's key order.
        self.layer1, self.layer2 = layer1, layer2
        self.layer3, self.layer4 = layer3, layer4
        self.backbone_reduction = backbone_reduction
        self.transformer = transformer
        self.query_embed = nn.Embedding(num_queries, transformer.d_model)
        self.corr_layer1, self.corr_layer2 = corr_layer1, corr_layer2
        self.corr_reduction = corr_reduction
        self.disp_decoder, self.query_decoder = disp_decoder, query_decoder
        self.pos_embed = PositionEmbeddingSine(transformer.d_model // 2)
        # Multiplies the disparity head's output: lets a lite model regress O(1) numbers.
        self.disparity_scale = disparity_scale
        # None (paper): the FPN head's output is the disparity. Else the head adds a residual to a
        # read-out of the correlation, refined to the input size (instr/model/disparity.py).
        self.disparity = disparity

    @property
    def num_queries(self) -> int:
        return self.query_embed.num_embeddings

    def adapt_to_intrinsics(self, focal: float, baseline: float) -> None:
        """Rescale both correlation ranges for a camera (focal at 640-px-equivalent width, metres)."""
        self.corr_layer1.adapt(focal, baseline)
        self.corr_layer2.adapt(focal, baseline)

    def forward(self, left: Tensor, right: Tensor, decode: str | list[int] = "last",
                ratio: Tensor | None = None, full_res: bool = True, disparity: bool = True) -> INSTROutput:
        """left, right: (B, 3, H, W) normalised. decode: "last", "all" or decoder layer indices.

        ratio: optional (B,) f*b / (f_train*b_train) per sample, overriding the adapted ranges.
        full_res: upsample masks and disparity to (H, W); False keeps the decoders' stride-4 output
        (training computes its loss there: 16x fewer pixels). disparity False: skip the disparity
        decoder and its refinement (``INSTROutput.disparity`` None), for a read that takes only the
        masks (the Predictor's extra input sizes: a fifth of their pass).
        """
        b, _, h, w = left.shape
        l1 = self.layer1(torch.cat([left, right], 0))  # shared weights: one pass for both views
        l2 = self.layer2(l1)
        l1l, l1r = l1[:b], l1[b:]
        l2l, l2r = l2[:b], l2[b:]
        d1 = self.corr_layer1.d_max if ratio is None else ratio * self.corr_layer1.d_max_train
        d2 = self.corr_layer2.d_max if ratio is None else ratio * self.corr_layer2.d_max_train
        corr1 = self.corr_layer1.forward_with(l1l, l1r, d1)
        corr2 = self.corr_layer2.forward_with(l2l, l2r, d2)
        l1_cat = torch.cat([l1l, _like(corr1, l1l)], 1)
        l2_cat = torch.cat([l2l, _like(corr2, l2l)], 1)
        x3 = self.layer3(self.corr_reduction(l2_cat))
        src = self.backbone_reduction(self.layer4(x3))
        th, tw = src.shape[-2:]
        out = self.transformer(src, self.pos_embed(src), self.query_embed.weight)
        skips = [x3, l2_cat, l1_cat]

        n_layers = len(out.attn)
        if decode == "last":
            layers = [n_layers - 1]
        elif decode == "all":
            layers = list(range(n_layers))
        else:
            layers = [i % n_layers for i in decode]
        q = self.num_queries
        if torch.is_grad_enabled():  # training: the published arithmetic
            maps = torch.cat([expand_attention(out.attn[i], out.values[i]) for i in layers], 1)
            maps = maps.reshape(b * len(layers) * q, -1, th, tw)  # batch-major, then layer, then query
            masks = self.query_decoder(maps, skips)
        else:  # the same function in fewer multiply-adds (instr/model/factored_conv.py)
            masks = self.query_decoder.infer_attention([out.attn[i] for i in layers],
                                                       [out.values[i] for i in layers], (th, tw), skips)
        if full_res:
            # in fp32 under bf16 autocast: the caller wants fp32 logits, and ATen's bf16 bilinear
            # kernel took 13.7 against 5.1 ms for the paper preset's 15 masks at 480x640 (measured)
            masks = F.interpolate(masks.float(), size=(h, w), mode="bilinear", align_corners=True)
        logits = masks.view(b, len(layers), q, *masks.shape[-2:])

        attention = [a.view(b, a.shape[1], q, th, tw) for a in out.attn]
        if not disparity:
            return INSTROutput(logits, layers, None, attention)
        mem = out.memory.permute(1, 2, 0).reshape(b, -1, th, tw)
        # one map per image: nothing for the factored convs to share (FPNDecoder.infer_attention)
        disp = self.disp_decoder(mem, skips) * self.disparity_scale
        estimates: dict[str, Tensor] = {}
        if self.disparity is not None:  # always at the input resolution: the refinement is the upsampling
            # the cameras' f*b ratio, per sample or as adapted, for the stages that warp the right view
            cam_ratio = d1 / self.corr_layer1.d_max_train
            disp, estimates = self.disparity([corr1, corr2], disp, left, right, cam_ratio)
        elif full_res:
            disp = F.interpolate(disp, size=(h, w), mode="bilinear", align_corners=False)
        return INSTROutput(logits, layers, disp, attention, estimates)
