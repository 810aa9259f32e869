"""The paper preset against the published implementation's outputs (../shared/reference/parity)."""

from __future__ import annotations

import copy
import glob
import os

import numpy as np
import pytest
import torch

from instr.model.fusion import fuse_for_inference
from instr.model.preprocess import preprocess
from instr.model.presets import build_model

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


def _outputs(model, left: torch.Tensor, right: torch.Tensor) -> dict[str, np.ndarray]:
    with torch.inference_mode():
        out = model(left, right, decode="last")
    return {"logits": out.logits[0, 0].numpy(), "disparity": out.disparity[0, 0].numpy(),
            "cross_attention": torch.stack([a[0].flatten(-2) for a in out.attention]).numpy()}


def _corr(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.corrcoef(a.ravel(), b.ravel())[0, 1])


@pytest.mark.skipif(not FILES, reason="no parity fixtures (set INSTR_PARITY_FIXTURES or provide ../shared/reference/parity)")
@pytest.mark.parametrize("path", FILES, ids=[os.path.basename(f) for f in FILES])
@pytest.mark.parametrize("folded", [False, True], ids=["exact", "folded"])
def test_paper_matches_published_outputs(paper_model, path, folded):
    """exact: the default paper fp32 path. folded: BatchNorm folded and the other inference
    rewrites (instr/model/fusion.py, what the app runs): the same function up to float rounding, which
    the chaotic weights amplify, so it is held to the rounding-noise criterion below everywhere."""
    model, make_weights = paper_model
    ref = np.load(path)
    model.load_state_dict(make_weights.make_state_dict(int(ref["seed"])), strict=True)
    if folded:
        model = fuse_for_inference(copy.deepcopy(model))
    model.adapt_to_intrinsics(float(ref["focal"]), float(ref["baseline"]))
    left, right = preprocess(ref["left"], (480, 640)), preprocess(ref["right"], (480, 640))
    ours = _outputs(model, left, right)
    assert all(ours[k].shape == ref[k].shape for k in ours)
    err = {k: float(np.abs(ours[k] - ref[k]).max()) for k in ours}
    if max(err.values()) < 1e-3 and not folded:
        return  # 4e-6 on the CPUs the fixtures were made on: the published arithmetic up to rounding
    # A CPU whose kernels round differently (seen: an AMD EPYC with AVX2 only, 0.42 off). The random
    # parity weights are chaotic: the axial similarity logits reach ~2000, each softmax row is nearly
    # an argmax, and a 1e-7 change grows ~10x per axial block. No arithmetic reaches 1e-3 there but
    # the fixtures' machine's own; what holds is that ours is as close to the fixtures as this
    # machine's rounding noise allows: a 1e-7 relative change of the left input moves it as far.
    g = torch.Generator().manual_seed(0)
    noisy = _outputs(model, left * (1 + 1e-7 * torch.randn(left.shape, generator=g)), right)
    for k in ours:
        floor = np.abs(noisy[k] - ours[k])
        assert floor.max() > 1e-3, f"{k}: {err[k]:.3g} off the fixtures on a machine whose noise is {floor.max():.3g}"
        assert np.abs(ours[k] - ref[k]).mean() <= 1.5 * floor.mean(), k
        assert _corr(ours[k], ref[k]) >= _corr(ours[k], noisy[k]) - 0.03, k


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
