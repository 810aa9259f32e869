"""Instance ids start at 1 (query 0 is kept), empty queries are dropped, scores threshold."""

from __future__ import annotations

import numpy as np
import torch

from instr.read.postprocess import instances_from_probs, query_index_map, query_scores, query_scores_from_logits


def probs_with(objects: dict[int, tuple[slice, slice, float]], q: int = 5) -> torch.Tensor:
    p = torch.full((q, 20, 30), 0.05)
    for qi, (ys, xs, v) in objects.items():
        p[qi, ys, xs] = v
    return p


def test_query_zero_is_not_background():
    p = probs_with({0: (slice(0, 5), slice(0, 5), 0.9)})
    inst = instances_from_probs(p)
    assert inst.instances.max() == 1 and (inst.instances == 1).sum() == 25
    assert inst.query_ids.tolist() == [0]
    logits = torch.logit(p)
    assert query_index_map(logits)[0, 0] == 1 and query_index_map(logits)[10, 10] == 0


def test_empty_queries_dropped_and_threshold():
    p = probs_with({1: (slice(0, 5), slice(0, 5), 0.95), 3: (slice(10, 15), slice(10, 20), 0.6)})
    s = query_scores(p)
    assert s[0] == 0 and s[2] == 0 and abs(float(s[1]) - 0.95) < 1e-6
    logits = torch.randn(6, 20, 30) * 3
    assert torch.allclose(query_scores_from_logits(logits), query_scores(torch.sigmoid(logits)), atol=1e-6)
    assert instances_from_probs(p, score_threshold=0.5).scores.shape == (2,)
    high = instances_from_probs(p, score_threshold=0.8)
    assert high.query_ids.tolist() == [1] and high.masks.shape == (1, 20, 30)


def test_masks_are_exclusive_and_match_ids():
    p = probs_with({2: (slice(0, 10), slice(0, 10), 0.7), 4: (slice(5, 15), slice(5, 15), 0.9)})
    inst = instances_from_probs(p, min_area=1)
    assert inst.masks.sum(0).max() == 1
    for k, m in enumerate(inst.masks):
        assert np.array_equal(m, inst.instances == k + 1)
    assert inst.query_ids[0] == 4  # higher score first, and it owns the overlap
