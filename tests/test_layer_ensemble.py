"""The layer ensemble: queries matched across decoder layers, their logits averaged in one layer's order."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from instr.predictor import Predictor
from instr.read.layer_ensemble import ENSEMBLE, ensemble_logits, match_queries
from instr.read.postprocess import instances_from_logits


def blob_logits(centres: list[tuple[int, int]], size: int = 40, r: int = 5) -> torch.Tensor:
    """(Q, size, size) logits: +8 inside a disk per query, -8 outside."""
    yy, xx = torch.meshgrid(torch.arange(size), torch.arange(size), indexing="ij")
    return torch.stack([torch.where((yy - cy) ** 2 + (xx - cx) ** 2 <= r * r, 8.0, -8.0) for cy, cx in centres])


CENTRES = [(6, 6), (6, 30), (20, 18), (33, 8), (33, 32)]


def test_match_queries_recovers_a_permutation_of_the_slots():
    ref = blob_logits(CENTRES)
    perm = torch.tensor([3, 0, 4, 1, 2])
    other = ref[perm]  # other's slot k holds ref's object perm[k]
    found = match_queries(ref, other)
    assert torch.equal(other[found], ref)
    assert torch.equal(match_queries(ref, other, stride=4), found)  # every 4th pixel tells them apart too


def test_ensemble_is_the_mean_of_matched_layers_in_the_reference_order():
    ref = blob_logits(CENTRES)
    moved = blob_logits([(cy + 1, cx) for cy, cx in CENTRES])  # the same objects, a pixel lower
    perm = torch.tensor([2, 4, 0, 3, 1])
    layers = torch.stack([moved[perm], ref, ref.flip(0)])
    out = ensemble_logits(layers, reference=1, stride=1)
    assert out.shape == ref.shape
    assert torch.allclose(out, (moved + ref + ref) / 3)  # every layer lined up with layer 1's slots
    assert torch.equal(ensemble_logits(torch.stack([ref, ref[perm]]), reference=0), ref)
    assert torch.equal(ensemble_logits(ref[None], reference=-1), ref)
    with pytest.raises(ValueError, match="layers, queries"):
        ensemble_logits(ref, reference=0)


def test_weights_with_mask_ensemble_read_the_matched_mean_by_default(lite_checkpoint, stereo_pair, tmp_path):
    """export-weights --mask-ensemble stores the choice; predictors then decode every layer and read
    the ensemble, while an explicit layer still reads that layer."""
    from instr.cli import main as cli_main

    left, right = stereo_pair
    out = tmp_path / "ens.pt"
    assert cli_main(["export-weights", str(lite_checkpoint), str(out), "--mask-ensemble"]) == 0
    p = Predictor.load(out)
    n = len(p.model.transformer.decoder.layers)
    assert p.config["mask_ensemble"] is True and p.mask_read == ENSEMBLE and p.mask_layer == n - 1
    p.set_stereo_pair(left, right)
    assert p._require().layers == list(range(n))  # the ensemble needs every layer
    want = ensemble_logits(p._require().logits[0], n - 1)
    assert np.array_equal(p.logits(), want.numpy())
    inst = instances_from_logits(want, left.shape[:2], 0.0, 0, guide=p.guide())
    assert np.array_equal(p.instances(0.0, min_area=0).instances, inst.instances)
    assert np.array_equal(p.predict(0.0, min_area=0).instances, inst.instances)
    assert np.array_equal(p.attention(), p.attention(layer=n - 1))  # the reference layer's slots
    assert np.array_equal(p.logits(layer=0), p._require().logits[0, 0].numpy())

    single = Predictor.load(out, layer=n - 1)  # an explicit layer wins over the weights' ensemble
    assert single.mask_read == n - 1
    single.set_stereo_pair(left, right)
    assert single._require().layers == [n - 1]
    assert np.array_equal(single.logits(ENSEMBLE), p.logits())  # decodes the rest when asked

    with pytest.raises(ValueError, match="expected an index or 'ensemble'"):
        p.logits("avg")
    with pytest.raises(ValueError, match="expected an index or 'ensemble'"):
        Predictor.load(lite_checkpoint, layer="avg")
    plain = Predictor.load(lite_checkpoint, layer=ENSEMBLE)  # and the ensemble on request for any weights
    assert plain.mask_read == ENSEMBLE and "mask_ensemble" not in plain.config
    assert cli_main(["export-weights", str(out), str(tmp_path / "off.pt"), "--no-mask-ensemble"]) == 0
    assert Predictor.load(tmp_path / "off.pt").mask_read == n - 1


def test_tune_layer_recommends_the_ensemble_only_when_it_wins_everywhere():
    from benchmarks.tuning.tune_layer import recommend

    def rows(miou: float, false: float) -> np.ndarray:
        return np.array([[miou, 0.8, 0.5, false]] * 4)

    scores = {("a", 0): rows(0.70, 0.3), ("a", 1): rows(0.70, 0.3), ("a", ENSEMBLE): rows(0.75, 0.2),
              ("b", 0): rows(0.60, 0.3), ("b", 1): rows(0.60, 0.3), ("b", ENSEMBLE): rows(0.64, 0.3)}
    assert recommend(scores, ["a", "b"], 2, 0.01) == ENSEMBLE
    scores[("b", ENSEMBLE)] = rows(0.605, 0.3)  # within the margin on one sensor: keep the last layer
    assert recommend(scores, ["a", "b"], 2, 0.01) == 1
    scores[("b", ENSEMBLE)] = rows(0.64, 0.5)  # more non-object instances on one sensor
    assert recommend(scores, ["a", "b"], 2, 0.01) == 1


def test_extra_sizes_average_their_reads_into_the_default_read(lite_checkpoint, stereo_pair):
    """A scale ensemble: each extra network input's read, resized to the main one's and matched to
    it, is averaged into layer=None; explicit layers, attention and disparity stay the main input's."""
    import torch.nn.functional as F

    from instr.read.layer_ensemble import matched_mean

    left, right = stereo_pair
    main = Predictor.load(lite_checkpoint, input_size=(96, 128), layer=ENSEMBLE)
    small = Predictor.load(lite_checkpoint, input_size=(64, 96), layer=ENSEMBLE)
    both = Predictor.load(lite_checkpoint, input_size=(96, 128), layer=ENSEMBLE, extra_sizes=[(64, 96)])
    for p in (main, small, both):
        p.set_stereo_pair(left, right)
    other = F.interpolate(torch.from_numpy(small.logits())[None], size=(96, 128), mode="bilinear",
                          align_corners=False)[0]
    want = matched_mean(torch.from_numpy(main.logits()), [other])
    assert torch.allclose(torch.from_numpy(both.logits()), want, atol=1e-5)
    assert np.array_equal(both.logits(ENSEMBLE), main.logits()) and np.array_equal(both.logits(0), main.logits(0))
    assert np.array_equal(both.disparity(), main.disparity()) and np.array_equal(both.attention(), main.attention())
    inst = instances_from_logits(torch.from_numpy(both.logits()), left.shape[:2], 0.0, 0, guide=both.guide())
    assert np.array_equal(both.instances(0.0, min_area=0).instances, inst.instances)
    single = Predictor.load(lite_checkpoint, input_size=(96, 128), layer=-1, extra_sizes=[(64, 96)])
    single.set_stereo_pair(left, right)
    calls, network = [], single._network
    single._network = lambda left, *a, **k: calls.append(tuple(left.shape)) or network(left, *a, **k)
    assert single._require().layers == [2] and single.logits(0).shape == (15, 96, 128)
    assert calls == [(1, 3, 96, 128)]  # decoding more layers of the same pair: the main pass only
    with pytest.raises(ValueError, match="multiples of 16"):
        both.set_extra_sizes([(100, 100)])
    both.set_extra_sizes([])
    both.set_stereo_pair(left, right)
    assert np.array_equal(both.logits(), main.logits())
