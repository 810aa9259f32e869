"""Predictions shared by every tab: each (pair, camera, network input) runs once per server.

A tab that opens a frame another tab (or itself, a minute ago) already predicted gets the bundle at
once; asking again while it runs joins the running prediction instead of queueing a second one.
Memory is bounded by bytes: the least recently used bundles go first.
"""

from __future__ import annotations

import hashlib
import threading
from collections import OrderedDict
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import astuple, fields, is_dataclass

import numpy as np

from instr.camera import Camera

DEFAULT_BUDGET = 768 * 2**20  # about 60 bundles at 640x480 with the shipped read


def pair_key(left: np.ndarray, right: np.ndarray, camera: Camera, network: str) -> str:
    """A key for what a prediction depends on: the pixels of both views, the camera and the read."""
    h = hashlib.blake2b(digest_size=16)
    for img in (left, right):
        a = np.ascontiguousarray(img)
        h.update(repr((a.shape, a.dtype.str)).encode())
        h.update(a.data)
    h.update(repr(astuple(camera)).encode())
    h.update(network.encode())
    return h.hexdigest()


def nbytes(bundle: object) -> int:
    """The bytes of a bundle's arrays (its memo included, roughly): what the budget counts."""
    total = 0
    for f in fields(bundle) if is_dataclass(bundle) else ():
        v = getattr(bundle, f.name)
        if isinstance(v, np.ndarray):
            total += v.nbytes
    return total


class PredictionCache:
    """Finished bundles by key (LRU, bounded by ``budget`` bytes) and the futures still running."""

    def __init__(self, budget: int = DEFAULT_BUDGET):
        self.budget = budget
        self._done: OrderedDict[str, tuple[object, int]] = OrderedDict()
        self._running: dict[str, Future] = {}
        self._lock = threading.Lock()
        self.hits = self.joins = self.misses = 0

    def __len__(self) -> int:
        return len(self._done)

    @property
    def used(self) -> int:
        return sum(n for _, n in self._done.values())

    def get(self, key: str) -> object | None:
        """The finished bundle for ``key`` (marked recently used), or None."""
        with self._lock:
            hit = self._done.get(key)
            if hit is None:
                return None
            self._done.move_to_end(key)
            return hit[0]

    def running(self, key: str) -> bool:
        """Whether the bundle for ``key`` is being computed now (asking for it joins that run)."""
        with self._lock:
            return key in self._running

    def put(self, key: str, bundle: object) -> None:
        with self._lock:
            self._store(key, bundle)

    def _store(self, key: str, bundle: object) -> None:
        size = nbytes(bundle)
        self._done[key] = (bundle, size)
        self._done.move_to_end(key)
        used = sum(n for _, n in self._done.values())
        while used > self.budget and len(self._done) > 1:  # the newest one stays, however large
            _, (_, n) = self._done.popitem(last=False)
            used -= n

    def fetch(self, key: str, start: Callable[[], Future]) -> Future:
        """A future of the bundle for ``key``: resolved at once when it is cached, the running one when
        it is being computed, else ``start()``'s (whose result is then cached; a failure is not)."""
        with self._lock:
            hit = self._done.get(key)
            if hit is not None:
                self._done.move_to_end(key)
                self.hits += 1
                fut: Future = Future()
                fut.set_result(hit[0])
                return fut
            if key in self._running:
                self.joins += 1
                return self._running[key]
            self.misses += 1
            fut = start()
            self._running[key] = fut

        def finished(f: Future, key: str = key) -> None:
            with self._lock:
                self._running.pop(key, None)
                if not f.cancelled() and f.exception() is None:
                    self._store(key, f.result())

        fut.add_done_callback(finished)
        return fut

    def clear(self) -> None:
        """Forget every finished bundle (running ones finish and are then kept)."""
        with self._lock:
            self._done.clear()
