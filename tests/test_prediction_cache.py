"""The server-wide prediction cache: one prediction per (pair, camera, read), shared by every tab."""

from __future__ import annotations

import threading
from concurrent.futures import Future, ThreadPoolExecutor

import numpy as np
import pytest

from app.prediction_cache import PredictionCache, nbytes, pair_key
from instr.camera import Camera


def pair(seed: int = 0):
    rng = np.random.default_rng(seed)
    return rng.integers(0, 255, (48, 64, 3), np.uint8), rng.integers(0, 255, (48, 64, 3), np.uint8)


def test_the_key_follows_pixels_camera_and_read():
    left, right = pair()
    cam = Camera.preset("rc_visard", 64, 48)
    k = pair_key(left, right, cam, "240x320")
    assert k == pair_key(left.copy(), right.copy(), cam, "240x320")
    changed = left.copy()
    changed[5, 5, 0] ^= 1
    assert len({k, pair_key(changed, right, cam, "240x320"), pair_key(left, right, cam, "240x320+mirrored"),
                pair_key(left, right, Camera.preset("zed", 64, 48), "240x320"),
                pair_key(right, left, cam, "240x320")}) == 5


def test_a_running_prediction_is_joined_and_a_finished_one_returned_at_once():
    cache, pool, gate, calls = PredictionCache(), ThreadPoolExecutor(1), threading.Event(), []

    def start():
        calls.append(1)
        return pool.submit(lambda: (gate.wait(5), "bundle")[1])

    a = cache.fetch("k", start)
    b = cache.fetch("k", start)  # a second tab while it runs
    assert b is a and len(calls) == 1 and not a.done()
    gate.set()
    assert a.result(5) == "bundle"
    c = cache.fetch("k", start)
    assert c.done() and c.result() == "bundle" and len(calls) == 1
    assert (cache.hits, cache.joins, cache.misses) == (1, 1, 1)
    pool.shutdown()


def test_a_failure_is_not_cached():
    cache = PredictionCache()

    def failing():
        f: Future = Future()
        f.set_exception(ValueError("bad pair"))
        return f

    with pytest.raises(ValueError):
        cache.fetch("k", failing).result()
    assert cache.get("k") is None and len(cache) == 0
    ok: Future = Future()
    ok.set_result("fine")
    assert cache.fetch("k", lambda: ok).result() == "fine" and cache.get("k") == "fine"


def test_memory_is_bounded_least_recently_used_first():
    from dataclasses import dataclass

    @dataclass
    class B:
        a: np.ndarray

    one = 1000 * 8
    cache = PredictionCache(budget=3 * one)
    for k in "abc":
        cache.put(k, B(np.zeros(1000)))
    assert nbytes(B(np.zeros(1000))) == one and cache.used == 3 * one
    cache.get("a")  # a is used again: b is now the oldest
    cache.put("d", B(np.zeros(1000)))
    assert [k for k in "abcd" if cache.get(k) is not None] == ["a", "c", "d"]
    cache.put("huge", B(np.zeros(10_000)))  # larger than the budget: kept alone
    assert cache.get("huge") is not None and len(cache) == 1
