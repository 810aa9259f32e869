"""Mask snapping to image edges (instr/read/edges.py)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from instr.read.edges import DEFAULT_RADIUS, gray_guide, guided_filter, radius_for


def _ramp_and_edge(h: int = 96, w: int = 160, edge: int = 80, centre: int = 90, width: float = 12.0):
    """An image with a vertical step at x = edge, and a soft mask whose 0.5 crossing is at x = centre."""
    x = torch.arange(w, dtype=torch.float32)
    guide = (x < edge).float().expand(h, w) * 0.6 + 0.2
    p = torch.sigmoid((centre - x) / (width / 4)).expand(h, w)[None]
    return p.contiguous(), guide.contiguous()


def _crossing(row: torch.Tensor) -> int:
    return int(torch.nonzero(row >= 0.5).max())


def test_the_mask_boundary_moves_towards_the_image_edge_and_steps_there():
    p, guide = _ramp_and_edge()  # image edge between columns 79 and 80, mask crossing at 90
    q = guided_filter(p, guide, radius=16, eps=1e-4)
    before, after = _crossing(p[0, 48]), _crossing(q[0, 48])
    assert before == 90 and 79 <= after <= before - 4
    assert float(p[0, 48, 79] - p[0, 48, 80]) < 0.05 < 0.15 < float(q[0, 48, 79] - q[0, 48, 80])


def test_flat_image_leaves_the_mask_where_it_was():
    p, _ = _ramp_and_edge()
    q = guided_filter(p, torch.full(p.shape[1:], 0.5), radius=16, eps=1e-4)
    assert abs(_crossing(q[0, 48]) - _crossing(p[0, 48])) <= 1
    assert q.min() >= 0 and q.max() <= 1


def test_many_maps_at_once_equal_one_at_a_time():
    p, guide = _ramp_and_edge()
    many = torch.cat([p, 1 - p, p * 0.5])
    q = guided_filter(many, guide)
    for k in range(3):
        assert torch.allclose(q[k], guided_filter(many[k : k + 1], guide)[0], atol=1e-5)


def test_shapes_are_checked_and_empty_input_passes():
    with pytest.raises(ValueError, match="must be"):
        guided_filter(torch.zeros(2, 10, 10), torch.zeros(10, 11))
    assert guided_filter(torch.zeros(0, 10, 10), torch.zeros(10, 10)).shape == (0, 10, 10)


def test_guide_and_radius_helpers():
    rgb = np.zeros((48, 64, 3), np.uint8)
    rgb[:, 32:] = 255
    g = gray_guide(rgb)
    assert g.shape == (48, 64) and float(g[0, 0]) == 0.0 and float(g[0, 63]) == 1.0
    assert radius_for(640) == DEFAULT_RADIUS and radius_for(1280) == 2 * DEFAULT_RADIUS and radius_for(64) >= 1


def test_predictor_snaps_at_half_size_and_returns_full_size_outputs():
    from pathlib import Path

    from instr.predictor import Predictor
    from instr.stios import StiosDataset

    ds = StiosDataset(Path(__file__).resolve().parents[1] / "assets" / "demo", "rc_visard")
    fr = ds.load(ds.frames[0])
    snapped, raw = Predictor.load("lite"), Predictor.load("lite", snap_edges=False)
    for p in (snapped, raw):
        p.set_stereo_pair(fr.left, fr.right, fr.camera)
    h, w = fr.left.shape[:2]
    assert snapped.guide().shape == (h // 2, w // 2)
    a, b = snapped.predict(), raw.predict()
    assert a.instances.shape == b.instances.shape == (h, w)
    assert all((a.instances == k + 1).sum() == a.masks[k].sum() for k in range(len(a.scores)))
    probs = snapped.probabilities()
    assert probs.shape[-2:] == (h, w) and float(probs.min()) >= 0 and float(probs.max()) <= 1
    # the same objects, with boundaries moved: most instance pixels agree
    assert (a.instances > 0).sum() > 0 and ((a.instances > 0) == (b.instances > 0)).mean() > 0.9
