"""What one read of a stereo pair produced, as one immutable object: every decoder layer's masks and
attention, the combined and refined masks of the read the weights chose, the disparity and its
confidence. Asked for instances at a threshold and a decoder layer, it answers them as the
Predictor would, so a caller (the app, a test) renders a prediction without knowing which inputs
were combined, whether the masks were refined or snapped: those are this module's business.

numpy fields, torch inside the computations; ``Predictor.snapshot`` builds it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
import torch.nn.functional as F

from instr.camera import Camera
from instr.read.layer_ensemble import ENSEMBLE, ensemble_logits
from instr.read.mask_reads import SIZES
from instr.read.postprocess import Instances, default_min_area, instances_from_logits, token_coverage


@dataclass(frozen=True)
class ReadResult:
    """logits: (L, Q, h, w) network-resolution mask logits of every decoder layer; attention: (L,
    heads, Q, th, tw); disparity / depth: (H, W) px / m at the input resolution. guide: the (H/2, W/2)
    grey edge guide when the read snaps masks to edges, else None. mask_layer: the weights' decoder
    layer; mask_read: what ``layer=None`` reads, that layer or ``ENSEMBLE`` (None: mask_layer).
    sizes_logits: (Q, h, w) the default read combined over the extra inputs and the mirrored pair
    when the read ran them, else None. disagreement: (H, W) px between the main and mirrored passes'
    disparities (NaN where only one exists) when the read ran the mirrored pass, else None. refined:
    (Q, H/2, W/2) the default read's probabilities snapped and refined by the mask refiner when the
    read refined masks, else None."""

    left: np.ndarray
    right: np.ndarray
    camera: Camera
    logits: np.ndarray
    attention: np.ndarray
    disparity: np.ndarray
    depth: np.ndarray
    guide: np.ndarray | None = None
    mask_layer: int = -1
    mask_read: int | str | None = None
    sizes_logits: np.ndarray | None = None
    disagreement: np.ndarray | None = None
    refined: np.ndarray | None = None
    _cache: dict = field(default_factory=dict, compare=False, repr=False)  # the layers' mean, once

    @property
    def num_layers(self) -> int:
        return len(self.logits)

    def layer_key(self, layer: int | str | None) -> int | str:
        """Which masks a layer choice reads: a layer index, ``ENSEMBLE``, or ``SIZES`` (the default
        read combined over inputs) for the weights' own choice when the read combined any."""
        if layer is None:
            layer = self.mask_layer if self.mask_read is None else self.mask_read
        if self.sizes_logits is not None and layer == self.mask_read:
            return SIZES
        return ENSEMBLE if layer == ENSEMBLE else int(layer) % len(self.logits)

    def layer_logits(self, layer: int | str | None) -> np.ndarray:
        """(Q, h, w) the logits a layer choice reads (the layers' mean computed once)."""
        key = self.layer_key(layer)
        if key == SIZES:
            return self.sizes_logits
        if key != ENSEMBLE:
            return self.logits[key]
        if ENSEMBLE not in self._cache:
            self._cache[ENSEMBLE] = ensemble_logits(torch.from_numpy(self.logits),
                                                    self.mask_layer % len(self.logits)).numpy()
        return self._cache[ENSEMBLE]

    def refined_probabilities(self, layer: int | str | None) -> np.ndarray | None:
        """(Q, H/2, W/2) the refined probabilities when ``layer`` is the default read and the read
        refined its masks, else None."""
        return self.refined if self.refined is not None and self.layer_key(layer) == self.layer_key(None) else None

    def probabilities(self, layer: int | str | None) -> np.ndarray:
        """(Q, h', w') every query's mask probabilities in a layer choice: the refined ones where
        they exist (half the input size), else the sigmoid of the network's logits."""
        refined = self.refined_probabilities(layer)
        return 1 / (1 + np.exp(-self.layer_logits(layer))) if refined is None else refined

    def input_probabilities(self) -> torch.Tensor | None:
        """(Q, H, W) the default read's probabilities at the input size, as ``Predictor.probabilities``
        gives them, where the read refined its masks (None otherwise: the edge-snapped half-size
        probabilities of an unrefined read are not kept)."""
        if self.refined is None:
            return None
        half = torch.from_numpy(self.refined)[None]
        return F.interpolate(half, size=self.left.shape[:2], mode="bilinear", align_corners=False)[0]

    def instances(self, score_threshold: float, layer: int | str | None = None, with_masks: bool = False) -> Instances:
        """The instances of a layer choice at the input size, as ``Predictor.instances`` gives them."""
        size = self.left.shape[:2]
        guide = None if self.guide is None else torch.from_numpy(self.guide)
        snapped = self.refined_probabilities(layer)
        return instances_from_logits(torch.from_numpy(self.layer_logits(layer)), size, score_threshold,
                                     default_min_area(size), with_masks=with_masks, guide=guide,
                                     snapped=None if snapped is None else torch.from_numpy(snapped))

    def attention_maps(self, layer: int | str | None, head: int | None) -> np.ndarray:
        """(Q, th, tw) head mean or one head of a decoder layer (None: what masks are read from; a
        combined read's maps are its reference layer's, whose query order it keeps)."""
        key = self.layer_key(layer)
        a = self.attention[self.mask_layer % len(self.attention) if key in (ENSEMBLE, SIZES) else key]
        return a.mean(0) if head is None else a[head]

    @property
    def attention_coverage(self) -> tuple[float, float]:
        """The fraction of the token grid the image covers (``postprocess.token_coverage``)."""
        return token_coverage(self.logits.shape[-2:], self.attention.shape[-2:])

    def agreeing(self, max_disagreement: float) -> np.ndarray | None:
        """(H, W) bool: the pixels whose two views' disparities agree within ``max_disagreement`` px
        (those only one view sees left out too); None when no filter applies (0, or no mirrored pass)."""
        if max_disagreement <= 0 or self.disagreement is None:
            return None
        return self.disagreement <= max_disagreement
