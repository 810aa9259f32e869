"""Released-checkpoint loading: raw, Lightning, prefixed; strict errors; no pickled code runs."""

from __future__ import annotations

import sys
import types

import pytest
import torch

from instr.checkpoint import CheckpointError, describe_mismatch, extract, safe_torch_load, strip_prefixes
from instr.model.presets import build_model
from instr.predictor import Predictor
from instr.weights import load_model

from .conftest import reference_module


@pytest.fixture(scope="module")
def paper_sd():
    return reference_module("make_weights").make_state_dict(0)


def _lightning_like(sd, tmp_path, evil_marker):
    """A PL-1.3-style file: callbacks keyed by class, a class from a package we do not have, and
    an object whose unpickling would run a shell command."""
    mod = types.ModuleType("pytorch_lightning.callbacks.model_checkpoint")

    class ModelCheckpoint:
        def __init__(self):
            self.best_model_score = torch.tensor(0.5)

    ModelCheckpoint.__module__ = mod.__name__
    ModelCheckpoint.__qualname__ = "ModelCheckpoint"
    mod.ModelCheckpoint = ModelCheckpoint
    names = ["pytorch_lightning", "pytorch_lightning.callbacks", mod.__name__]
    for name in names[:-1]:
        sys.modules[name] = types.ModuleType(name)
    sys.modules[mod.__name__] = mod

    class Evil:
        def __reduce__(self):
            import os

            return (os.system, (f"touch {evil_marker}",))

    payload = {"epoch": 3, "global_step": 100, "pytorch-lightning_version": "1.3.8",
               "state_dict": {f"model.{k}": v for k, v in sd.items()},
               "callbacks": {ModelCheckpoint: ModelCheckpoint()}, "evil": Evil()}
    path = tmp_path / "pl.ckpt"
    torch.save(payload, path)
    for name in names:
        del sys.modules[name]
    return path


def test_lightning_checkpoint_loads_without_lightning_and_runs_no_code(paper_sd, tmp_path):
    marker = tmp_path / "pwned"
    path = _lightning_like(paper_sd, tmp_path, marker)
    model, config, _ = load_model(path)
    assert config["preset"] == "paper"
    assert not marker.exists(), "unpickling executed code"
    own = model.state_dict()
    assert all(torch.equal(own[k], paper_sd[k]) for k in paper_sd)


def test_raw_and_prefixed_state_dicts(paper_sd, tmp_path):
    torch.save(paper_sd, tmp_path / "raw.pth")
    torch.save({f"module.{k}": v for k, v in paper_sd.items()}, tmp_path / "dp.pth")
    for name in ("raw.pth", "dp.pth"):
        sd, config, _ = extract(safe_torch_load(tmp_path / name))
        assert config is None and describe_mismatch(build_model("paper"), sd) is None
    assert list(strip_prefixes({"model.module.a": torch.zeros(1)})) == ["a"]


def test_wrong_checkpoint_errors_name_the_keys(paper_sd, tmp_path):
    bad = dict(paper_sd)
    bad.pop("query_embed.weight")
    bad["extra.weight"] = torch.zeros(3)
    bad["backbone_reduction.bias"] = torch.zeros(7)
    torch.save(bad, tmp_path / "bad.pth")
    with pytest.raises(CheckpointError) as err:
        load_model(tmp_path / "bad.pth")
    msg = str(err.value)
    assert "query_embed.weight" in msg and "extra.weight" in msg and "backbone_reduction.bias" in msg
    assert "\n" not in msg


def test_corrupt_and_missing_files(tmp_path):
    (tmp_path / "junk.pth").write_bytes(b"not a checkpoint at all")
    with pytest.raises(CheckpointError, match="cannot read"):
        load_model(tmp_path / "junk.pth")
    with pytest.raises(CheckpointError, match="not found"):
        load_model(tmp_path / "nope.pth")
    torch.save([1, 2, 3], tmp_path / "list.pth")
    with pytest.raises(CheckpointError, match="not a state_dict"):
        load_model(tmp_path / "list.pth")


def test_our_checkpoint_carries_its_config(lite_checkpoint):
    p = Predictor.load(lite_checkpoint)
    assert p.config["preset"] == "lite" and tuple(p.config["input_size"]) == (192, 256)
    assert p.input_size == (240, 320)  # trained at 192x256, run at its inference size
