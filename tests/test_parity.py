"""The paper preset against the published implementation's outputs (../shared/reference/parity)."""

from __future__ import annotations

import glob
import os

import numpy as np
import pytest
import torch

from instr.predictor import preprocess
from instr.presets import build_model

from .conftest import REFERENCE, reference_module


def fixture_files() -> list[str]:
    pattern = os.environ.get("INSTR_PARITY_FIXTURES")
    if pattern:
        return sorted(glob.glob(pattern)) if any(c in pattern for c in "*?[") else [pattern]
    return sorted(glob.glob(str(REFERENCE / "parity" / "*.npz")))


FILES = fixture_files()


@pytest.fixture(scope="module")
def paper_model():
    # The random parity weights are chaotic: even the number of intra-op threads (how oneDNN splits
    # its sums) moves the logits by ~0.47 (1 thread) against 4e-6 (2 threads, as the fixtures were
    # made), so the comparison runs with 2 threads whatever the machine has.
    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    make_weights = reference_module("make_weights")
    model = build_model("paper").eval()
    model.load_state_dict(make_weights.make_state_dict(0), strict=True)
    yield model, make_weights
    torch.set_num_threads(threads)


@pytest.mark.skipif(not FILES, reason="no parity fixtures (set INSTR_PARITY_FIXTURES or provide ../shared/reference/parity)")
@pytest.mark.parametrize("path", FILES, ids=[os.path.basename(f) for f in FILES])
def test_paper_matches_published_outputs(paper_model, path):
    model, make_weights = paper_model
    ref = np.load(path)
    model.load_state_dict(make_weights.make_state_dict(int(ref["seed"])), strict=True)
    model.adapt_to_intrinsics(float(ref["focal"]), float(ref["baseline"]))
    with torch.inference_mode():
        out = model(preprocess(ref["left"], (480, 640)), preprocess(ref["right"], (480, 640)), decode="last")
    logits = out.logits[0, 0].numpy()
    disparity = out.disparity[0, 0].numpy()
    attention = torch.stack([a[0].flatten(-2) for a in out.attention]).numpy()
    assert logits.shape == ref["logits"].shape and attention.shape == ref["cross_attention"].shape
    assert np.abs(logits - ref["logits"]).max() < 1e-3
    assert np.abs(disparity - ref["disparity"]).max() < 1e-3
    assert np.abs(attention - ref["cross_attention"]).max() < 1e-3


def test_strict_load_of_published_key_set():
    """Every key and shape in official_state_dict.tsv, nothing more, loads strictly."""
    tsv = REFERENCE / "official_state_dict.tsv"
    if not tsv.is_file():
        pytest.skip("official_state_dict.tsv not found")
    rows = [line.split("\t") for line in tsv.read_text().splitlines() if line.strip() and not line.startswith("#")]
    model = build_model("paper")
    own = model.state_dict()
    assert [r[0] for r in rows] == list(own.keys())
    for name, shape, dtype in rows:
        dims = tuple(int(d) for d in shape.strip("()").split(",") if d.strip())
        assert tuple(own[name].shape) == dims, name
        assert str(own[name].dtype).endswith(dtype), name
    assert sum(p.numel() for p in model.parameters()) == 61_372_194
