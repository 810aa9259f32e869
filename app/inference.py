"""One model shared by every browser tab: runs off viser's event loop, one prediction at a time."""

from __future__ import annotations

import hashlib
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field, fields, replace

import numpy as np
import torch

from instr.camera import Camera
from instr.eval.metrics import gt_masks, stios_scores
from instr.model.presets import format_sizes, input_size_choices
from instr.predictor import Predictor
from instr.read.layer_ensemble import ENSEMBLE
from instr.read.postprocess import Instances, query_scores_from_logits
from instr.read.result import ReadResult

from . import compose
from .prediction_cache import PredictionCache, pair_key

PREFETCH_AFTER_S = 1.0  # how long a frame is looked at before the one after it is predicted
# Frames predicted ahead of the one looked at: the second is predicted once the first is, while the
# model is still idle, so that Next clicked twice in quick succession finds both. Once browsing, each
# Next adds one prediction (the frame two ahead), as one frame ahead would.
PREFETCH_AHEAD = 2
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
class PredictionBundle(ReadResult):
    """One prediction as a tab shows it: the read's result (``instr.read.result.ReadResult``: what it
    produced, and the instances, probabilities and attention of any layer choice), what the call ran
    the network on, its latency, and memoised figures, so tabs never read the shared predictor's
    state and a redraw never recomputes what the panels already did."""

    latency_ms: float = 0.0
    network: NetworkInput | None = None
    # tabs share bundles (``PredictionCache``): one memo computation at a time per bundle
    _memo_lock: threading.RLock = field(default_factory=threading.RLock, compare=False, repr=False)

    @classmethod
    def of(cls, read: ReadResult, latency_ms: float, network: NetworkInput | None) -> PredictionBundle:
        return cls(**{f.name: getattr(read, f.name) for f in fields(ReadResult) if f.name != "_cache"},
                   latency_ms=latency_ms, network=network)

    def instances(self, score_threshold: float, layer: int | str | None = None, with_masks: bool = False) -> Instances:
        """Memoised per (threshold, layer): the redraw and the panels share one computation."""
        with self._memo_lock:
            key = (round(float(score_threshold), 4), self.layer_key(layer), with_masks)
            if key not in self._cache:
                if len(self._cache) > 16:  # bounded; emptied in place (the bundle is frozen), the ensemble kept
                    for k in [k for k in self._cache if k != ENSEMBLE]:
                        del self._cache[k]
                self._cache[key] = super().instances(score_threshold, layer, with_masks)
            return self._cache[key]

    def frame_scores(self, gt: np.ndarray, layer: int | str | None = None) -> dict[str, float]:
        """The STIOS protocol (sigmoid >= 0.5 per query at gt resolution) for one decoder layer or the ensemble,
        memoised per (layer, gt content): threshold and display changes do not recompute it."""
        with self._memo_lock:
            import cv2

            key = ("stios", self.layer_key(layer), hashlib.blake2b(np.ascontiguousarray(gt)).hexdigest())
            if key not in self._cache:
                h, w = gt.shape
                probs = self.probabilities(layer)
                up = np.stack([cv2.resize(p, (w, h)) for p in probs]) >= 0.5
                self._cache[key] = stios_scores(up, gt)
            return self._cache[key]

    def shown_scores(self, gt: np.ndarray, score_threshold: float, layer: int | str | None = None) -> dict[str, float]:
        """The protocol's figures for what is on screen: the instances kept by the score threshold
        (exclusive masks at the input size; gt resized nearest if it differs), memoised."""
        with self._memo_lock:
            import cv2

            inst = self.instances(score_threshold, layer)
            key = ("shown", round(float(score_threshold), 4), self.layer_key(layer),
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
            key = ("fates", round(float(score_threshold), 4), self.layer_key(layer),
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
            key = ("gallery", self.layer_key(layer), head, active, large)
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
            key = ("query scores", self.layer_key(layer))
            logits = self.layer_logits(layer)
            if key not in self._cache:
                self._cache[key] = query_scores_from_logits(torch.from_numpy(logits)).numpy()
            return best_query(logits, self._cache[key], mask)


@dataclass(frozen=True)
class CachedPair:
    """A cached read as the pair a ``ClickSegmenter`` reads (``annotator.clicks.PairSource``)."""

    left_image: np.ndarray
    probs: torch.Tensor  # (Q, H, W) the default read's mask probabilities at the input size
    disp: np.ndarray  # (H, W) px

    def probabilities(self) -> torch.Tensor:
        return self.probs

    def disparity(self) -> np.ndarray:
        return self.disp


def next_pair(dataset, key: str, ahead: int = 1) -> tuple[np.ndarray, np.ndarray, Camera] | None:
    """The pair of the frame ``ahead`` Next clicks after ``key`` ("sensor/surface/name") in its
    surface, wrapping as the Next button does; None where that is ``key`` itself (the surface has
    too few frames) or it cannot be read (its error is shown when the user opens it). dataset: an
    ``instr.stios.StiosDataset``."""
    sensor, surface, name = key.split("/")
    names = dataset.frame_names(sensor, surface)
    if name not in names or ahead % len(names) == 0:
        return None
    try:
        fr = dataset.load(dataset.find(f"{sensor}/{surface}/{names[(names.index(name) + ahead) % len(names)]}"))
    except Exception:
        return None
    return fr.left, fr.right, fr.camera


class ModelService:
    """Owns the Predictor; ``submit`` returns a Future resolved on a worker thread. Every prediction
    is kept in ``cache`` (bounded), shared by all tabs: a pair is predicted once per network input."""

    def __init__(self, predictor: Predictor, cache: PredictionCache | None = None, click_refiner: object = "shipped",
                 prefetch: bool = True):
        self.predictor = predictor
        self.prefetching = prefetch  # predict the frame a tab's Next opens while the model is idle
        self.click_refiner = click_refiner  # the annotator's: "shipped", None (proposals only) or a ClickRefiner
        # what the predictor was set up with (the weights' or the command line's): the first choice
        self.default_input = NetworkInput.of(predictor)
        self.cache = cache or PredictionCache()
        self._lock = threading.Lock()
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="instr-infer")
        self._queued = 0  # jobs submitted to the pool and not finished
        self._queued_lock = threading.Lock()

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
            if self.cache.running(key):  # a prefetch or another tab's: wait for it, not a second run
                return self.submit(left, right, camera, network).result()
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
            read = p.snapshot()  # the refined disparity and masks too: part of what the user waits for
            return PredictionBundle.of(read, (time.perf_counter() - t0) * 1000, NetworkInput.of(p))

    def click_segmenter(self, left: np.ndarray, right: np.ndarray, camera: Camera):
        """An ``annotator.clicks.ClickSegmenter`` for a pair, with the default read: from the cached
        prediction (the pre-labels'), predicted once and cached where there is none yet."""
        from annotator.clicks import ClickSegmenter

        read = self.predict(left, right, camera)
        probs = read.input_probabilities()
        if probs is not None:
            return ClickSegmenter(CachedPair(read.left, probs, read.disparity), refiner=self.click_refiner)
        with self._lock:  # a read that did not refine its masks keeps no input-size probabilities
            self.use_input(None)
            self.predictor.set_stereo_pair(left, right, camera)
            return ClickSegmenter(self.predictor, refiner=self.click_refiner)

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
        return self._fetch(self.key(left, right, camera, network), left, right, camera, network)

    def _fetch(self, key: str, left: np.ndarray, right: np.ndarray, camera: Camera,
               network: NetworkInput | None) -> Future:
        """``submit`` for a pair whose key is known: the cached, the running or a new prediction."""
        return self.cache.fetch(key, lambda: self.run_job(self._predict, left, right, camera, network))

    def run_job(self, fn, *args) -> Future:
        """``fn(*args)`` on the model's worker thread, after what is queued there (counted for ``idle``)."""
        with self._queued_lock:
            self._queued += 1
        fut = self._pool.submit(fn, *args)
        fut.add_done_callback(lambda _: self._finished())
        return fut

    def _finished(self) -> None:
        with self._queued_lock:
            self._queued -= 1

    @property
    def idle(self) -> bool:
        """Nothing is running or queued on the model's worker thread, and no caller is predicting on
        its own thread (``predict``, ``click_segmenter``)."""
        with self._queued_lock:
            return self._queued == 0 and not self._lock.locked()

    def prefetch(self, left: np.ndarray, right: np.ndarray, camera: Camera,
                 network: NetworkInput | None = None) -> Future | None:
        """Predict a pair a tab is likely to open next (the frame its Next button opens), only while the
        model is idle, so that the full read is there when it is asked for; its Future, or None where
        nothing was started (prefetching off, the model busy, or the pair cached or running)."""
        if not self.prefetching or not self.idle:
            return None
        try:
            _check_size(left)
        except ValueError:
            return None  # refused when the user opens it, with its notice
        key = self.key(left, right, camera, network)
        if self.cache.get(key) is not None or self.cache.running(key):
            return None
        return self._fetch(key, left, right, camera, network)

    def prefetch_later(self, pair: Callable[[int], tuple[np.ndarray, np.ndarray, Camera] | None],
                       network: NetworkInput | None = None, after_s: float = PREFETCH_AFTER_S,
                       ahead: int = PREFETCH_AHEAD) -> None:
        """``prefetch`` the pairs ``pair(1)``, ... ``pair(ahead)`` give (the frames 1, 2, ... ahead;
        None: stop, e.g. the user has moved on), one after another while the model stays idle, from
        ``after_s`` on: a frame just opened is still being drawn in the browser, and a prediction
        beside it on 2 cores slows that drawing down."""
        if not self.prefetching:
            return

        def start(k: int = 1) -> None:
            while k <= ahead:
                got = pair(k)
                if got is None:
                    return
                fut = self.prefetch(*got, network)
                if fut is not None:  # the next one once this one is done, on a thread of its own
                    fut.add_done_callback(lambda _, k=k: threading.Thread(target=start, args=(k + 1,), daemon=True).start())
                    return
                if not self.idle:
                    return  # the model is busy: the user's own requests come first
                k += 1  # cached already

        timer = threading.Timer(after_s, start)
        timer.daemon = True
        timer.start()
