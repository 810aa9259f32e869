"""Matcher, losses (with the published edge cases), a few training steps, resume, and 2-process DDP."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from instr.camera import Camera
from instr.checkpoint import safe_torch_load
from instr.model.presets import get_config
from instr.synth.generate import render_dataset
from instr.train.criterion import SetCriterion, empty_dice_loss, positive_dice_loss
from instr.train.loop import TrainOptions, train
from instr.train.matcher import dice_cost, hungarian_match

TINY = {**get_config("lite"), "input_size": [64, 96]}


def test_empty_dice_closed_form_values():
    for pbar, want in [(0.0, 0.158), (0.01, 0.322), (0.1, 0.512), (0.5, 0.741), (1.0, 0.929)]:
        p = torch.full((1, 100), pbar)
        assert float(empty_dice_loss(p)) == pytest.approx(want, abs=1e-3)
    p = torch.tensor([[1.0, 0.0]])
    assert float(positive_dice_loss(p, torch.tensor([[1.0, 0.0]]))) == pytest.approx(0.0)


def test_matcher_is_optimal_and_handles_no_targets():
    t = torch.zeros(3, 16)
    t[0, :4], t[1, 4:8], t[2, 8:12] = 1, 1, 1
    p = torch.zeros(5, 16)
    p[4, :4], p[0, 4:8], p[2, 8:12] = 1, 1, 1  # queries 4, 0, 2 own targets 0, 1, 2
    q, tt = hungarian_match(p, t)
    assert dict(zip(tt.tolist(), q.tolist())) == {0: 4, 1: 0, 2: 2}
    assert dice_cost(p, t)[4, 0] == pytest.approx(-1.0)
    assert hungarian_match(p, torch.zeros(0, 16))[0].size == 0


@pytest.mark.parametrize("case", ["batch1", "one_empty", "no_empty", "no_objects"])
def test_loss_edge_cases_are_finite(case):
    q = 4
    seg = torch.zeros(1 if case != "one_empty" else 2, 8, 8, dtype=torch.long)
    if case == "batch1":
        seg[0, :4, :4] = 1
    elif case == "one_empty":  # 4 + 3 objects for 4 queries: exactly one empty match in the batch
        for k in range(4):
            seg[0, k * 2:(k + 1) * 2, :] = k + 1
        for k in range(3):
            seg[1, k * 2:(k + 1) * 2, :] = k + 1
    elif case == "no_empty":
        for k in range(4):
            seg[0, k * 2:(k + 1) * 2, :] = k + 1
    logits = torch.randn(seg.shape[0], 2, q, 8, 8, requires_grad=True)
    disp = torch.rand(seg.shape[0], 1, 8, 8, requires_grad=True)
    terms = SetCriterion()(logits, seg, disp, torch.rand(seg.shape[0], 1, 8, 8) * 10)
    assert torch.isfinite(terms.total)
    terms.total.backward()
    assert torch.isfinite(logits.grad).all()


@pytest.fixture(scope="module")
def tiny_set(tmp_path_factory):
    root = tmp_path_factory.mktemp("tiny")
    render_dataset(root, Camera.preset("rc_visard", 96, 64), "rc_visard", 1, 4, seed=5, workers=1, progress=False)
    return root


def test_training_reduces_loss_and_resumes(tiny_set, tmp_path):
    torch.manual_seed(0)
    opts = TrainOptions(out=tmp_path / "run", data=tiny_set, preset=TINY, steps=30, batch_size=2, lr=1e-3, warmup=2,
                        workers=0, save_every=10, progress=False, disp_weight=0.1)
    train(opts)
    ck = safe_torch_load(tmp_path / "run" / "last.pt")
    hist = ck["meta"]["history"]
    first, last = np.mean([h["loss"] for h in hist[:5]]), np.mean([h["loss"] for h in hist[-5:]])
    assert last < first, (first, last)
    assert ck["step"] == 30 and ck["config"]["input_size"] == [64, 96] and "optimizer" in ck
    opts.steps = 33  # resume after an "interruption"
    train(opts)
    assert safe_torch_load(tmp_path / "run" / "last.pt")["step"] == 33


def test_training_at_another_input_size_runs_there_by_default(tiny_set, tmp_path):
    from instr.predictor import Predictor

    opts = TrainOptions(out=tmp_path / "run", data=tiny_set, preset=TINY, input_size=(64, 112), steps=2,
                        batch_size=2, warmup=1, workers=0, save_every=2, progress=False)
    train(opts)
    ck = safe_torch_load(tmp_path / "run" / "last.pt")
    assert ck["config"]["input_size"] == ck["config"]["infer_size"] == [64, 112]
    assert Predictor.load(tmp_path / "run" / "last.pt").input_size == (64, 112)
    with pytest.raises(ValueError, match="multiples of 16"):
        train(TrainOptions(out=tmp_path / "bad", data=tiny_set, preset=TINY, input_size=(60, 112), steps=1))


def test_two_process_ddp(tiny_set, tmp_path):
    script = tmp_path / "ddp.py"
    script.write_text(
        "import json, sys\nfrom pathlib import Path\nfrom instr.train.loop import TrainOptions, train\n"
        f"cfg = json.loads({__import__('json').dumps(__import__('json').dumps(TINY))})\n"
        f"train(TrainOptions(out=Path({str(tmp_path / 'ddp')!r}), data=Path({str(tiny_set)!r}), preset=cfg, steps=3,"
        " batch_size=1, workers=0, save_every=3, progress=False, threads=1))\n")
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    res = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_port",
                          str(29500 + os.getpid() % 1000), str(script)], capture_output=True, text=True, timeout=600,
                         env=env, cwd=Path(__file__).resolve().parents[1])
    assert res.returncode == 0, res.stderr[-2000:]
    ck = safe_torch_load(tmp_path / "ddp" / "last.pt")
    assert ck["step"] == 3 and ck["meta"]["world_size"] == 2 and ck["meta"]["batch_size"] == 2


def test_resumed_epoch_continues_where_the_checkpoint_left_it():
    """The data-stream position is the step: same order per (seed, epoch), the first k left out."""
    from instr.train.loop import ResumableSampler

    data = list(range(20))
    full = ResumableSampler(data, 1, 0, shuffle=True, seed=3)
    full.set_epoch(2)
    order = list(full)
    resumed = ResumableSampler(data, 1, 0, shuffle=True, seed=3)
    resumed.set_epoch(2)
    resumed.skip = 6
    assert list(resumed) == order[6:] and len(resumed) == 14
    other = ResumableSampler(data, 1, 0, shuffle=True, seed=3)
    other.set_epoch(3)
    assert list(other) != order


def test_object_pixels_can_weigh_more_in_the_disparity_loss():
    seg = torch.zeros(1, 8, 8, dtype=torch.long)
    seg[0, 2:4, 2:4] = 1  # 4 object pixels of 64
    gt = torch.full((1, 1, 8, 8), 10.0)
    off_on_objects = gt.clone()
    off_on_objects[0, 0, 2:4, 2:4] += 3.0
    logits = torch.zeros(1, 1, 2, 8, 8)
    plain = SetCriterion(object_disp_weight=1.0)(logits, seg, off_on_objects, gt).disparity
    heavy = SetCriterion(object_disp_weight=4.0)(logits, seg, off_on_objects, gt).disparity
    # Huber(3) = 2.5 on 4 of 64 pixels: mean 0.156 unweighted; 4 x 4 / (60 + 16) of 2.5 weighted
    assert float(plain) == pytest.approx(2.5 * 4 / 64)
    assert float(heavy) == pytest.approx(2.5 * 16 / 76)
    assert float(SetCriterion(object_disp_weight=4.0)(logits, seg, gt, gt).disparity) == 0.0


def test_disparity_targets_beyond_the_reach_count_nowhere():
    from instr.model.presets import build_model
    from instr.train.loop import disparity_reach

    assert disparity_reach(build_model(get_config("lite")), 320) == pytest.approx(24 * 4 * 2)
    assert disparity_reach(build_model(get_config("paper")), 640) is None
    seg = torch.zeros(1, 4, 4, dtype=torch.long)
    gt = torch.full((1, 1, 4, 4), 10.0)
    gt[0, 0, 0, 0] = 250.0  # beyond a reach of 192: its error of 240 is not a loss
    pred = torch.full((1, 1, 4, 4), 10.0)
    logits = torch.zeros(1, 1, 2, 4, 4)
    assert float(SetCriterion(max_disparity=192.0)(logits, seg, pred, gt).disparity) == 0.0
    assert float(SetCriterion()(logits, seg, pred, gt).disparity) > 10
