"""One model shared by every browser tab: runs off viser's event loop, one prediction at a time."""

from __future__ import annotations

import hashlib
import threading
import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field, replace

import numpy as np

from instr.camera import Camera
from instr.eval.metrics import gt_masks, stios_scores
from instr.model.presets import format_sizes, input_size_choices
from instr.predictor import SIZES, Predictor
from instr.read.layer_ensemble import ENSEMBLE, ensemble_logits
from instr.read.postprocess import (
    Instances,
    default_min_area,
    instances_from_logits,
    query_scores_from_logits,
    token_coverage,
)

from . import compose
from .prediction_cache import PredictionCache, pair_key

MAX_SIDE = 4096  # larger uploads are refused with a notification


def _check_size(image: np.ndarray) -> None:
    if max(image.shape[:2]) > MAX_SIDE:
        raise ValueError(f"image is {image.shape[1]}x{image.shape[0]}; the largest side may be {MAX_SIDE} px")


@dataclass(frozen=True)
class NetworkInput:
    """What a tab runs the network on: the main input size, then extra sizes whose masks are averaged
    in (``Predictor.set_extra_sizes``), whether the mirrored pair is too (``Predictor.set_mirror``),
    and whether its disparity is then refined photometrically (``Predictor.set_refine``)."""

    sizes: tuple[tuple[int, int], ...]
    mirror: bool = False
    refine: bool = False

    @classmethod
    def of(cls, predictor: Predictor) -> NetworkInput:
        """What ``predictor`` is set to run on."""
        return cls((predictor.input_size, *predictor.extra_sizes), predictor.mirror, predictor.refine is not None)

    @property
    def label(self) -> str:
        """'240x320+192x256+mirrored+refined': the form the app shows and keys evaluations by."""
        return format_sizes(self.sizes) + ("+mirrored" if self.mirror else "") + ("+refined" if self.refine else "")


@dataclass(frozen=True)
class PredictionBundle:
    """An immutable snapshot of one prediction, so tabs never read the shared predictor's state.

    logits: (L, Q, h, w) network-resolution mask logits of every decoder layer;
    attention: (L, heads, Q, th, tw); disparity/depth: (H, W) at the input resolution;
    guide: the predictor's (H/2, W/2) gray edge guide when it snaps masks to edges (the instances
    shown are then the ones ``Predictor.instances`` gives), else None. mask_layer: the weights'
    decoder layer (``Predictor.mask_layer``); mask_read: what ``layer=None`` reads, that layer or
    ``ENSEMBLE`` (the matched mean of every layer, in mask_layer's query order; ``Predictor.mask_read``).
    sizes_logits: (Q, h, w) that read averaged over the extra network inputs when the call ran any
    (``Predictor.set_extra_sizes``, ``set_mirror``): what asking for ``mask_read`` (or None) then
    shows, else None. network: what the call ran the network on. disagreement: (H, W) how far the
    main and mirrored passes' disparities disagree, in px (NaN where only one exists), when the
    call ran the mirrored pass (``Predictor.disparity_disagreement``), else None. refined: (Q,
    H/2, W/2) the default read's probabilities snapped and refined by the weights' mask refiner
    when the call refined masks (``Predictor.masks_refined``): its instances and scores come from
    them, as ``Predictor.instances`` does; else None.
    """

    left: np.ndarray
    right: np.ndarray
    camera: Camera
    logits: np.ndarray
    attention: np.ndarray
    disparity: np.ndarray
    depth: np.ndarray
    latency_ms: float
    guide: np.ndarray | None = None
    mask_layer: int = -1
    mask_read: int | str | None = None  # None: mask_layer
    sizes_logits: np.ndarray | None = None
    network: NetworkInput | None = None
    disagreement: np.ndarray | None = None
    refined: np.ndarray | None = None
    _cache: dict = field(default_factory=dict, compare=False, repr=False)
    # tabs share bundles (``PredictionCache``): one memo computation at a time per bundle
    _memo_lock: threading.RLock = field(default_factory=threading.RLock, compare=False, repr=False)

    def agreeing(self, max_disagreement: float) -> np.ndarray | None:
        """(H, W) bool: the pixels whose two views' disparities agree within ``max_disagreement`` px
        (those only one view sees are left out too); None when no filter applies (0, or no mirrored pass)."""
        if max_disagreement <= 0 or self.disagreement is None:
            return None
        return self.disagreement <= max_disagreement

    def _layer(self, layer: int | str | None) -> int | str:
        if layer is None:
            layer = self.mask_layer if self.mask_read is None else self.mask_read
        if self.sizes_logits is not None and layer == self.mask_read:
            return SIZES
        return ENSEMBLE if layer == ENSEMBLE else int(layer) % len(self.logits)

    def _logits(self, key: int | str) -> np.ndarray:
        """(Q, h, w) logits of one decoder layer or of the ensemble (computed once)."""
        if key == SIZES:
            return self.sizes_logits
        if key != ENSEMBLE:
            return self.logits[key]
        if ENSEMBLE not in self._cache:
            import torch

            self._cache[ENSEMBLE] = ensemble_logits(torch.from_numpy(self.logits),
                                                    self.mask_layer % len(self.logits)).numpy()
        return self._cache[ENSEMBLE]

    def _refined(self, key: int | str) -> np.ndarray | None:
        """The refined half-size probabilities when ``key`` is the default read and they exist."""
        return self.refined if self.refined is not None and key == self._layer(None) else None

    def instances(self, score_threshold: float, layer: int | str | None = None, with_masks: bool = False) -> Instances:
        """Memoised per (threshold, layer): the redraw and the panels share one computation."""
        with self._memo_lock:
            import torch

            key = (round(float(score_threshold), 4), self._layer(layer), with_masks)
            if key not in self._cache:
                if len(self._cache) > 16:  # bounded; emptied in place (the bundle is frozen), the ensemble kept
                    for k in [k for k in self._cache if k != ENSEMBLE]:
                        del self._cache[k]
                size = self.left.shape[:2]
                guide = None if self.guide is None else torch.from_numpy(self.guide)
                snapped = self._refined(key[1])
                self._cache[key] = instances_from_logits(torch.from_numpy(self._logits(key[1])), size, score_threshold,
                                                         default_min_area(size), with_masks=with_masks, guide=guide,
                                                         snapped=None if snapped is None else torch.from_numpy(snapped))
            return self._cache[key]

    def frame_scores(self, gt: np.ndarray, layer: int | str | None = None) -> dict[str, float]:
        """The STIOS protocol (sigmoid >= 0.5 per query at gt resolution) for one decoder layer or the ensemble,
        memoised per (layer, gt content): threshold and display changes do not recompute it."""
        with self._memo_lock:
            import cv2

            key = ("stios", self._layer(layer), hashlib.blake2b(np.ascontiguousarray(gt)).hexdigest())
            if key not in self._cache:
                h, w = gt.shape
                refined = self._refined(key[1])
                probs = 1 / (1 + np.exp(-self._logits(key[1]))) if refined is None else refined
                up = np.stack([cv2.resize(p, (w, h)) for p in probs]) >= 0.5
                self._cache[key] = stios_scores(up, gt)
            return self._cache[key]

    def shown_scores(self, gt: np.ndarray, score_threshold: float, layer: int | str | None = None) -> dict[str, float]:
        """The protocol's figures for what is on screen: the instances kept by the score threshold
        (exclusive masks at the input size; gt resized nearest if it differs), memoised."""
        with self._memo_lock:
            import cv2

            inst = self.instances(score_threshold, layer)
            key = ("shown", round(float(score_threshold), 4), self._layer(layer),
                   hashlib.blake2b(np.ascontiguousarray(gt)).hexdigest())
            if key not in self._cache:
                ids = inst.instances
                if ids.shape != gt.shape:
                    ids = cv2.resize(ids, (gt.shape[1], gt.shape[0]), interpolation=cv2.INTER_NEAREST)
                self._cache[key] = stios_scores(gt_masks(ids), gt)
            return self._cache[key]

    def fates(self, gt: np.ndarray, score_threshold: float, layer: int | str | None = None) -> dict:
        """Every gt object's and shown instance's fate (``instr.eval.fates``), memoised like ``shown_scores``."""
        with self._memo_lock:
            from instr.eval.fates import object_fates

            inst = self.instances(score_threshold, layer)
            key = ("fates", round(float(score_threshold), 4), self._layer(layer),
                   hashlib.blake2b(np.ascontiguousarray(gt)).hexdigest())
            if key not in self._cache:
                self._cache[key] = object_fates(inst.instances, gt, inst.scores)
            return self._cache[key]

    def gallery(self, layer: int | str | None, head: int | None, active: frozenset[int],
                large: bool = False) -> np.ndarray:
        """Every query's attention over the left image (``compose.attention_gallery``) fitted to the
        frame's aspect (large: 320-px tiles as they are, for the whole view), memoised: redraws for
        opacity, maps or the query slider reuse it (~20 ms)."""
        with self._memo_lock:
            key = ("gallery", self._layer(layer), head, active, large)
            if key not in self._cache:
                g = compose.attention_gallery(self.left, self.attention_maps(layer, head), set(active),
                                              tile_w=320 if large else 192, coverage=self.attention_coverage)
                self._cache[key] = g if large else compose.fit_into(g, self.left.shape[:2])
            return self._cache[key]

    def query_fit(self, mask: np.ndarray, layer: int | str | None = None) -> tuple[int, float, float]:
        """(query, IoU, score) of the query whose own mask best fits ``mask`` (an (H, W) bool gt object)
        in this read, every query shown or not (``selection.best_query``)."""
        import torch

        from .selection import best_query

        with self._memo_lock:
            key = ("query scores", self._layer(layer))
            logits = self._logits(key[1])
            if key not in self._cache:
                self._cache[key] = query_scores_from_logits(torch.from_numpy(logits)).numpy()
            return best_query(logits, self._cache[key], mask)

    @property
    def attention_coverage(self) -> tuple[float, float]:
        """The fraction of the token grid the image covers (``postprocess.token_coverage``)."""
        return token_coverage(self.logits.shape[-2:], self.attention.shape[-2:])

    def attention_maps(self, layer: int | str | None, head: int | None) -> np.ndarray:
        """(Q, th, tw) head mean or one head of a decoder layer (None: what masks are read from; the
        ensemble's maps are its reference layer's, whose query order it keeps)."""
        key = self._layer(layer)
        a = self.attention[self.mask_layer % len(self.attention) if key in (ENSEMBLE, SIZES) else key]
        return a.mean(0) if head is None else a[head]


class ModelService:
    """Owns the Predictor; ``submit`` returns a Future resolved on a worker thread. Every prediction
    is kept in ``cache`` (bounded), shared by all tabs: a pair is predicted once per network input."""

    def __init__(self, predictor: Predictor, cache: PredictionCache | None = None):
        self.predictor = predictor
        # what the predictor was set up with (the weights' or the command line's): the first choice
        self.default_input = NetworkInput.of(predictor)
        self.cache = cache or PredictionCache()
        self._lock = threading.Lock()
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="instr-infer")

    def quick_input(self, network: NetworkInput | None = None) -> NetworkInput | None:
        """The single-pass read of ``network`` (its main input alone: no extra sizes, no mirrored pair,
        no refinements), the app's first answer; None when ``network`` is already that."""
        network = self.default_input if network is None else network
        quick = NetworkInput(network.sizes[:1])
        return None if quick == network else quick

    def key(self, left: np.ndarray, right: np.ndarray, camera: Camera, network: NetworkInput | None = None) -> str:
        """The cache key of a prediction (``prediction_cache.pair_key``)."""
        return pair_key(left, right, camera, (self.default_input if network is None else network).label)

    def cached(self, left: np.ndarray, right: np.ndarray, camera: Camera,
               network: NetworkInput | None = None) -> PredictionBundle | None:
        """The finished prediction of this pair with this input, if any tab asked for it before."""
        return self.cache.get(self.key(left, right, camera, network))

    @property
    def num_layers(self) -> int:
        return len(self.predictor.model.transformer.decoder.layers)

    @property
    def mask_layer(self) -> int:
        """The decoder layer these weights read masks from, or match the ensemble to (``Predictor.mask_layer``)."""
        return self.predictor.mask_layer

    @property
    def mask_read(self) -> int | str:
        """What these weights read masks from by default: ``mask_layer`` or ``ENSEMBLE``."""
        return self.predictor.mask_read

    @property
    def input_choices(self) -> list[NetworkInput]:
        """Network inputs a tab may choose: the default first (then without its photometric
        refinement, if it has one), then each single size alone."""
        default = self.default_input
        choices = [default, *([replace(default, refine=False)] if default.refine else [])]
        singles = [NetworkInput((s,)) for s in input_size_choices(self.predictor.config)]
        return [*choices, *(c for c in singles if c not in choices)]

    def predict(self, left: np.ndarray, right: np.ndarray, camera: Camera,
                network: NetworkInput | None = None) -> PredictionBundle:
        """network: what this call runs the network on (None: ``default_input``); each tab picks its own.
        A pair predicted before with the same input comes from the cache."""
        _check_size(left)
        key = self.key(left, right, camera, network)
        hit = self.cache.get(key)
        if hit is None:
            hit = self._predict(left, right, camera, network)
            self.cache.put(key, hit)
        return hit

    def _predict(self, left: np.ndarray, right: np.ndarray, camera: Camera,
                 network: NetworkInput | None) -> PredictionBundle:
        with self._lock:
            p = self.predictor
            self.use_input(network)
            t0 = time.perf_counter()
            p.set_stereo_pair(left, right, camera, decode="all")
            out = p._require()
            disparity = p.disparity()  # refined here when the read refines: part of what the user waits for
            refined = p.half_probabilities().numpy().copy() if p.masks_refined else None  # so are the masks
            latency_ms = (time.perf_counter() - t0) * 1000
            return PredictionBundle(
                left=p.left_image, right=p.right_image, camera=p.camera,
                logits=out.logits[0].numpy().copy(),
                attention=np.stack([a[0].numpy() for a in out.attention]),
                disparity=disparity, depth=p.camera.disparity_to_depth(disparity), latency_ms=latency_ms,
                guide=p.guide().numpy() if p.snap_edges else None, mask_layer=p.mask_layer, mask_read=p.mask_read,
                sizes_logits=p.logits().copy() if p.reads_combined else None,
                network=NetworkInput.of(p), disagreement=p.disparity_disagreement(),
                refined=refined,
            )

    def click_segmenter(self, left: np.ndarray, right: np.ndarray, camera: Camera):
        """An ``annotator.clicks.ClickSegmenter`` for a pair, with the default read."""
        from annotator.clicks import ClickSegmenter

        with self._lock:
            self.use_input(None)
            self.predictor.set_stereo_pair(left, right, camera)
            return ClickSegmenter(self.predictor)

    def use_input(self, network: NetworkInput | None) -> None:
        """Set the predictor's main and extra network inputs (None: ``default_input``); hold ``_lock``."""
        network = self.default_input if network is None else network
        self.predictor.set_input_size(network.sizes[0])
        self.predictor.set_extra_sizes(list(network.sizes[1:]))
        self.predictor.set_mirror(network.mirror)
        self.predictor.set_refine(network.refine)

    def shutdown(self) -> None:
        """No new work; a prediction that is running finishes on its own thread."""
        self._pool.shutdown(wait=False, cancel_futures=True)

    def submit(self, left: np.ndarray, right: np.ndarray, camera: Camera,
               network: NetworkInput | None = None) -> Future:
        """A Future of ``predict``: resolved at once for a cached pair, the running one for a pair
        another tab is waiting on; a failure (bad input) is not cached."""
        try:
            _check_size(left)  # refused before it is hashed or queued
        except ValueError as exc:
            fut: Future = Future()
            fut.set_exception(exc)
            return fut
        key = self.key(left, right, camera, network)
        return self.cache.fetch(key, lambda: self._pool.submit(self._predict, left, right, camera, network))
