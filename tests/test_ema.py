"""The moving average of the weights: its arithmetic, its resume through a training checkpoint, and
that `instr export-weights` ships it (``--raw``: the last step's weights)."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from instr.checkpoint import safe_torch_load
from instr.cli import main as cli_main
from instr.train.ema import WeightAverage
from instr.train.loop import TrainOptions, train
from instr.weights import load_model

from .test_training import TINY, tiny_set  # noqa: F401  (fixture)


def test_average_follows_the_ramped_decay_and_copies_integer_buffers():
    model = nn.Sequential(nn.Linear(2, 2), nn.BatchNorm1d(2))
    with torch.no_grad():
        model[0].weight.fill_(0.0)
    ema = WeightAverage(model, decay=0.9)
    expected = torch.zeros(2, 2)
    for n in range(1, 40):
        with torch.no_grad():
            model[0].weight.fill_(float(n))
        model[1].num_batches_tracked.fill_(n)
        ema.update(model)
        d = min(0.9, (1 + n) / (10 + n))
        expected = d * expected + (1 - d) * n
    assert torch.allclose(ema.shadow["0.weight"], expected, atol=1e-4)
    assert int(ema.shadow["1.num_batches_tracked"]) == 39
    twin = ema.averaged_copy(model)
    assert torch.equal(twin[0].weight, ema.shadow["0.weight"]) and float(model[0].weight[0, 0]) == 39.0
    with pytest.raises(ValueError, match="decay"):
        WeightAverage(model, decay=1.0)


def test_training_keeps_resumes_and_exports_the_average(tiny_set, tmp_path):  # noqa: F811
    opts = TrainOptions(out=tmp_path / "run", data=tiny_set, preset=TINY, steps=6, batch_size=2, lr=1e-3, warmup=1,
                        workers=0, save_every=3, progress=False, ema=0.99)
    train(opts)
    ck = safe_torch_load(tmp_path / "run" / "last.pt")
    assert ck["ema"]["updates"] == 6
    live, avg = ck["state_dict"], ck["ema"]["weights"]
    moved = [k for k in live if live[k].is_floating_point() and not torch.equal(live[k], avg[k])]
    assert moved, "the average should lag behind the trained weights"
    opts.steps = 8
    train(opts)
    assert safe_torch_load(tmp_path / "run" / "last.pt")["ema"]["updates"] == 8  # resumed, not restarted

    ck = safe_torch_load(tmp_path / "run" / "last.pt")
    assert cli_main(["export-weights", str(tmp_path / "run" / "last.pt"), str(tmp_path / "ema.pt")]) == 0
    assert cli_main(["export-weights", "--raw", str(tmp_path / "run" / "last.pt"), str(tmp_path / "raw.pt")]) == 0
    ema_model, _, meta = load_model(tmp_path / "ema.pt")
    raw_model, _, _ = load_model(tmp_path / "raw.pt")
    assert meta["ema"] == {"decay": 0.99, "updates": 8}
    k = moved[0]
    assert torch.equal(ema_model.state_dict()[k], ck["ema"]["weights"][k])
    assert torch.equal(raw_model.state_dict()[k], ck["state_dict"][k])
