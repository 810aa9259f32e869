"""`instr finetune` as a user runs it: labelled frames in, one weights file out that reads like the start
weights; a rerun resumes (and says it is finished); bad input is one line and exit code 2."""

from __future__ import annotations

import shutil
import subprocess
import sys

import numpy as np
import pytest

from instr.camera import Camera
from instr.synth.generate import render_dataset


def run(*args, timeout=600):
    return subprocess.run([sys.executable, "-m", "instr.cli", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout)


@pytest.fixture(scope="module")
def labelled(tmp_path_factory):
    """Two labelled frames (gt, no depth: what the annotator writes) and one unlabelled."""
    root = tmp_path_factory.mktemp("labelled")
    render_dataset(root, Camera.preset("zed", 320, 240), "zed", 1, 3, seed=11, workers=1, progress=False)
    surface = root / "zed" / "surface_00"
    shutil.rmtree(surface / "depth")
    (surface / "gt" / "02.png").unlink()
    return root


def test_finetune_writes_weights_that_read_like_the_start_weights(labelled, lite_checkpoint, tmp_path):
    from instr.predictor import Predictor
    from instr.train.log import read_log

    out = tmp_path / "mine.pt"
    res = run("finetune", "--data", labelled, "--out", out, "--weights", lite_checkpoint, "--minutes", "0.15",
              "--threads", "2", "--workers", "0")
    assert res.returncode == 0, res.stderr
    assert "fine-tuned on 2 labelled frames" in res.stdout and f"--weights {out}" in res.stdout
    rows = read_log(tmp_path / "mine.run" / "log.csv")
    assert rows and np.isfinite([r["loss"] for r in rows]).all()
    start, tuned = Predictor.load(lite_checkpoint), Predictor.load(out)
    assert tuned.read == start.read
    before = {k: v.clone() for k, v in start.model.state_dict().items()}
    changed = [k for k, v in tuned.model.state_dict().items() if k in before and not np.allclose(v, before[k])]
    assert changed, "fine-tuning changed no weight"
    again = run("finetune", "--data", labelled, "--out", out, "--weights", lite_checkpoint, "--minutes", "0.15")
    assert again.returncode == 0 and "this run is finished" in again.stdout


def test_finetune_bad_input_is_one_line_and_exit_2(labelled, tmp_path):
    empty = tmp_path / "unlabelled"
    render_dataset(empty, Camera.preset("zed", 160, 128), "zed", 1, 1, seed=3, workers=1, progress=False)
    shutil.rmtree(empty / "zed" / "surface_00" / "gt")
    res = run("finetune", "--data", empty, "--out", tmp_path / "x.pt", "--minutes", "0.1")
    assert res.returncode == 2 and "no labelled frame" in res.stderr and len(res.stderr.strip().splitlines()) == 1
    broken = tmp_path / "broken"
    shutil.copytree(labelled, broken)
    (broken / "zed" / "surface_00" / "gt" / "00.png").write_bytes(b"not a png")
    res = run("finetune", "--data", broken, "--out", tmp_path / "x.pt", "--minutes", "0.1")
    assert res.returncode == 2 and "zed/surface_00/00" in res.stderr and len(res.stderr.strip().splitlines()) == 1
    import cv2

    small = tmp_path / "small"
    shutil.copytree(labelled, small)
    gt = small / "zed" / "surface_00" / "gt" / "01.png"
    cv2.imwrite(str(gt), np.zeros((10, 17), np.uint8))  # a label image of another aspect than its views
    res = run("finetune", "--data", small, "--out", tmp_path / "x.pt", "--minutes", "0.1")
    assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1, res.stderr
    assert not (tmp_path / "x.pt").exists()


def test_a_budget_spent_before_the_next_step_still_saves_and_exports(labelled, lite_checkpoint, tmp_path):
    """The time budget runs out while the first batch loads: the run ends at step 0 and still leaves a
    checkpoint and the weights file (once, the budget ran out between two steps and nothing was saved)."""
    out = tmp_path / "quick.pt"
    res = run("finetune", "--data", labelled, "--out", out, "--weights", lite_checkpoint, "--minutes", "0.00001",
              "--threads", "2", "--workers", "0")
    assert res.returncode == 0, res.stderr
    assert out.is_file() and (tmp_path / "quick.run" / "last.pt").is_file()
