"""The mask reads of ``Predictor`` (``instr/predictor.py``): one decoder layer's, the matched mean
of every layer's (``instr/read/layer_ensemble.py``) or the default read combined over the extra inputs
and the mirrored pair, as logits, probabilities and instances, and the pixels no read claims.

A mixin rather than a component: every read works on the predictor's current pair and may re-run
its network to decode more layers (``Predictor._run``), so it shares the predictor's state; this
module only keeps those methods in one place.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
import torch
import torch.nn.functional as F

from instr.read.background_planes import BACKGROUND_BELOW
from instr.read.edges import gray_guide, snap_logits
from instr.read.layer_ensemble import ENSEMBLE, ensemble_logits, matched_mean
from instr.read.mask_refiner import MaskRefiner, PairFeatures, refine_probabilities
from instr.read.postprocess import Instances, default_min_area, instances_from_logits

if TYPE_CHECKING:
    from instr.camera import Camera
    from instr.model.network import INSTROutput
    from instr.read.photometric import RefineSettings
    from instr.read.settings import ReadSettings

SIZES = "sizes"  # the key of the default read averaged over the extra inputs (sizes, mirrored pair)


class MaskReads:
    """Mask reads over the state a ``Predictor`` keeps for its current pair."""

    mask_layer: int
    mask_read: int | str
    snap_edges: bool
    _guide: torch.Tensor | None
    _probs_cache: dict[int | str, torch.Tensor]
    _ensemble: torch.Tensor | None
    _size_reads: list[torch.Tensor]
    _sizes_read: torch.Tensor | None
    _half_cache: dict[int | str, torch.Tensor]
    _instances_cache: dict[tuple, Instances]  # the last instances() of this pair, by its arguments
    mask_refiner: MaskRefiner | None
    read: ReadSettings  # what the predictor does to a pair (``instr/read/settings.py``)

    # provided by Predictor
    camera: Camera
    left_image: np.ndarray
    refine: RefineSettings | None

    def refiner_disparity(self) -> tuple[np.ndarray, np.ndarray | None]:  # pragma: no cover - Predictor's
        raise NotImplementedError

    def _require(self) -> INSTROutput:  # pragma: no cover - Predictor's
        raise NotImplementedError

    def _run(self, decode: str, extra_too: bool = True) -> None:  # pragma: no cover - Predictor's
        raise NotImplementedError

    @property
    def masks_refined(self) -> bool:
        """Whether the default read's masks go through the weights' mask refiner
        (``instr/read/mask_refiner.py``): it reads the refined disparity and the snapped masks, so it runs
        with the photometric refinement (``refine``) and edge snapping, like the data it learnt from;
        ``ReadSettings.refine_masks`` False leaves it out."""
        return self.mask_refiner is not None and self.read.masks_refined

    @property
    def reads_combined(self) -> bool:
        """Whether the last pair's default read averages further passes (extra input sizes or the
        mirrored pair) into ``mask_read``: then it is the ``SIZES`` read, not one layer's."""
        return bool(self._size_reads)

    def _layer_index(self, layer: int | str | None) -> int | str:
        """An index of a decoded layer (decoding every layer if it was not), or ``ENSEMBLE``."""
        out = self._require()
        if layer is None:
            if self.reads_combined:
                return SIZES
            layer = self.mask_read
        if layer == ENSEMBLE:
            if len(out.layers) < len(out.attention):
                self._run("all", extra_too=False)
            return ENSEMBLE
        if isinstance(layer, str):
            raise ValueError(f"decoder layer {layer!r}: expected an index or {ENSEMBLE!r}")
        n = len(out.attention)
        if not -n <= layer < n:
            raise IndexError(f"decoder layer {layer} out of range for {n} layers")
        idx = layer % n
        if idx not in out.layers:
            self._run("all", extra_too=False)
        return idx

    def _layer_logits(self, idx: int | str) -> torch.Tensor:
        """(Q, h, w) network-resolution logits of a decoded layer or of the ensemble."""
        out = self._require()
        if idx == SIZES:
            if self._sizes_read is None:
                self._sizes_read = matched_mean(self._layer_logits(self.mask_read), self._size_reads)
            return self._sizes_read
        if idx != ENSEMBLE:
            return out.logits[0, out.layers.index(idx)]
        if self._ensemble is None:
            self._ensemble = ensemble_logits(out.logits[0], out.layers.index(self.mask_layer))
        return self._ensemble

    def probabilities(self, layer: int | str | None = None) -> torch.Tensor:
        """(Q, H, W) mask probabilities of one decoder layer or ``ENSEMBLE`` (None: the default
        read, ``mask_read`` averaged over ``extra_sizes``) at the input resolution."""
        idx = self._layer_index(layer)
        if idx not in self._probs_cache:
            logits = self._layer_logits(idx)
            h, w = self.camera.height, self.camera.width
            if self.snap_edges:  # snapped at half size (as instances are), then brought to the input size
                probs = F.interpolate(self._half_probabilities(idx)[None], size=(h, w), mode="bilinear",
                                      align_corners=False)[0]
            else:
                if logits.shape[-2:] != (h, w):
                    logits = F.interpolate(logits[None], size=(h, w), mode="bilinear", align_corners=False)[0]
                probs = torch.sigmoid(logits)
            self._probs_cache = {idx: probs}
        return self._probs_cache[idx]

    def half_probabilities(self, layer: int | str | None = None) -> torch.Tensor:
        """(Q, H/2, W/2) mask probabilities snapped to the left image's edges at half the input size,
        where instances are assigned; the default read's (None) refined when ``masks_refined``."""
        return self._half_probabilities(self._layer_index(layer))

    def _half_probabilities(self, idx: int | str) -> torch.Tensor:
        if idx not in self._half_cache:
            probs = snap_logits(self._layer_logits(idx), self.guide())
            if self.masks_refined and idx == self._layer_index(None):
                assert self.mask_refiner is not None
                probs = refine_probabilities(self.mask_refiner, probs, self.refiner_features())
            self._half_cache = {idx: probs}
        return self._half_cache[idx]

    def refiner_features(self) -> PairFeatures:
        """What the mask refiner reads of this pair besides the masks, at the guide's (half) size:
        the left image, the disparity and the background planes' pixels (``refiner_disparity``:
        completed from the network's own masks, since the final ones are this refiner's)."""
        disparity, planar = self.refiner_disparity()
        return PairFeatures.from_numpy(self.left_image, disparity, planar, tuple(self.guide().shape))

    def guide(self) -> torch.Tensor:
        """The left image as gray in [0, 1] at half the input size: what masks are snapped to."""
        if self._guide is None:
            h, w = self.left_image.shape[:2]
            self._guide = gray_guide(self.left_image, (max(1, h // 2), max(1, w // 2)))
        return self._guide

    def logits(self, layer: int | str | None = None) -> np.ndarray:
        """(Q, h, w) raw mask logits at the network resolution (None: the default read,
        ``mask_read`` averaged over ``extra_sizes``)."""
        return self._layer_logits(self._layer_index(layer)).numpy()  # may re-run with all layers decoded

    def instances(self, score_threshold: float = 0.5, min_area: int | None = None,
                  layer: int | str | None = None) -> Instances:
        """Scored, exclusive instances at the input resolution (ids 1..K in score order) from one
        decoder layer or ``ENSEMBLE`` (None: the default read, ``mask_read`` averaged over
        ``extra_sizes``). min_area in pixels; None:
        ``postprocess.default_min_area`` of the image, 0: keep every fragment."""
        idx = self._layer_index(layer)  # may re-run with all layers decoded
        size = (self.camera.height, self.camera.width)
        key = (idx, float(score_threshold), min_area, self.snap_edges)
        if key not in self._instances_cache:  # predict() asks again after the disparity's completion did
            # every query snapped when the refiner needs them all (or they are at hand), else only the
            # kept ones: the filter treats each map on its own, so their instances are the same
            every = self.snap_edges and (self.masks_refined or idx in self._half_cache)
            self._instances_cache = {key: instances_from_logits(
                self._layer_logits(idx), size, score_threshold, default_min_area(size) if min_area is None else min_area,
                snapped=self._half_probabilities(idx) if every else None,
                guide=self.guide() if self.snap_edges and not every else None)}
        inst = self._instances_cache[key]
        return Instances(inst.instances.copy(), inst.masks.copy(), inst.scores.copy(), inst.query_ids.copy())

    def network_instances(self, score_threshold: float = 0.5) -> np.ndarray:
        """(H, W) uint8 instance ids of the default read straight from the network's logits, before
        edge snapping and the mask refiner (which read ``disparity``): what the objects' planes
        complete the disparity with (``instr/read/object_planes.py``)."""
        size = (self.camera.height, self.camera.width)
        return instances_from_logits(self._layer_logits(self._layer_index(None)), size, score_threshold,
                                     default_min_area(size), with_masks=False).instances

    def unclaimed_pixels(self, below: float = BACKGROUND_BELOW) -> np.ndarray:
        """(H, W) bool: the pixels where every query of the default read has a mask probability
        below ``below`` (the network's logits, bilinear to the image): the background planes'
        background (``instr/read/background_planes.py``)."""
        top = self._layer_logits(self._layer_index(None)).max(0).values
        top = F.interpolate(top[None, None], size=(self.camera.height, self.camera.width), mode="bilinear",
                            align_corners=False)[0, 0]
        return (top < math.log(below / (1 - below))).numpy()
