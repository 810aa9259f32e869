"""The command line a researcher meets, run as a user runs it (subprocess, signals included): Ctrl-C and
SIGTERM keep the work, a finished run says so, exported weights keep their read, every option is
explained, messages name the flag, same-named frames keep their own outputs."""

from __future__ import annotations

import argparse
import csv
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from instr.camera import Camera
from instr.checkpoint import safe_torch_load
from instr.synth.generate import render_dataset

ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}


def run(*args, timeout=600):
    return subprocess.run([sys.executable, "-m", "instr.cli", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, env=ENV)


def train_args(data, out, steps, *extra):
    return ["train", "--out", out, "--data", data, "--preset", "lite", "--input-size", "64x96", "--init", "none",
            "--steps", steps, "--batch-size", "2", "--workers", "1", "--threads", "1", "--save-every", "1000",
            "--save-minutes", "60", *extra]


def log_rows(path):
    if not path.is_file():
        return []
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def tiny_set(tmp_path_factory):
    root = tmp_path_factory.mktemp("tiny")
    render_dataset(root, Camera.preset("rc_visard", 96, 64), "rc_visard", 2, 3, seed=5, workers=1, progress=False)
    return root


@pytest.mark.parametrize("sig,code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)], ids=["SIGINT", "SIGTERM"])
def test_a_signal_checkpoints_the_current_step_and_the_run_resumes_there(tiny_set, tmp_path, sig, code):
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "instr.cli", *map(str, train_args(tiny_set, out, 5000))],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV,
                            start_new_session=True)
    try:
        t0 = time.time()
        while len(log_rows(out / "log.csv")) < 4 and time.time() - t0 < 300:  # a row per step as it runs
            assert proc.poll() is None, proc.communicate()
            time.sleep(0.2)
        assert len(log_rows(out / "log.csv")) >= 4, "the log gained no row per step"
        # as a terminal's Ctrl-C does: to the whole process group (the data-loader worker too)
        os.killpg(proc.pid, sig)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == code, err
    ck = safe_torch_load(out / "last.pt")
    rows = log_rows(out / "log.csv")
    assert ck["step"] >= 4 and int(rows[-1]["step"]) == ck["step"], (ck["step"], rows[-1]["step"])
    assert [int(r["step"]) for r in rows] == list(range(1, ck["step"] + 1))
    assert "checkpoint and log written to" in err and str(out) in err and "resume" in err
    # the same command with two more steps goes on from there, the log without a gap or a repeat
    step = ck["step"]
    res = run(*train_args(tiny_set, out, step + 2))
    assert res.returncode == 0, res.stderr
    assert [int(r["step"]) for r in log_rows(out / "log.csv")] == list(range(1, step + 3))


def test_a_finished_run_says_so_and_the_log_names_its_rates(tiny_set, tmp_path):
    out = tmp_path / "run"
    res = run(*train_args(tiny_set, out, 3, "--backbone-lr-scale", "0.5", "--lr", "1e-3", "--warmup", "2"))
    assert res.returncode == 0, res.stderr
    rows = log_rows(out / "log.csv")
    assert [float(r["lr"]) for r in rows[:2]] == pytest.approx([5e-4, 1e-3])  # the base rate, warm-up of 2
    assert [float(r["lr_backbone"]) for r in rows] == pytest.approx([0.5 * float(r["lr"]) for r in rows])
    t0 = time.time()
    again = run(*train_args(tiny_set, out, 3))
    assert again.returncode == 0 and "this run is finished: step 3, its 3 steps spent" in again.stdout
    assert time.time() - t0 < 60 and len(log_rows(out / "log.csv")) == 3


def test_exported_weights_read_as_the_weights_the_run_started_from(tiny_set, tmp_path):
    from instr.predictor import Predictor

    out = tmp_path / "run"
    res = run("train", "--out", out, "--data", tiny_set, "--init", "lite", "--input-size", "64x96", "--steps", "1",
              "--batch-size", "1", "--workers", "0", "--threads", "2")
    assert res.returncode == 0, res.stderr
    exported = tmp_path / "tuned.pt"
    res = run("export-weights", out / "last.pt", exported)
    assert res.returncode == 0, res.stderr
    shipped, tuned = Predictor.load("lite"), Predictor.load(exported)
    assert tuned.mask_refiner is not None and tuned.masks_refined
    assert tuned.read.changed(input_size=shipped.read.input_size) == shipped.read  # trained at 64x96, runs there
    assert f"read: {tuned.read.describe()}" in res.stdout and "mask refiner" in res.stdout
    plain = tmp_path / "plain.pt"
    res = run("export-weights", out / "last.pt", plain, "--plain-read")
    p = Predictor.load(plain)
    assert res.returncode == 0 and p.mask_refiner is None and not p.mirror and not p.extra_sizes and p.refine is None
    again = run("export-weights", exported, tmp_path / "again.pt")  # already exported: said, and kept as it is
    assert again.returncode == 0 and "already exported" in again.stdout
    assert Predictor.load(tmp_path / "again.pt").read == tuned.read


def test_every_option_is_explained_and_bad_values_name_their_flag(tmp_path):
    from instr.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    for name, cmd in sub.choices.items():
        for action in cmd._actions:
            if not isinstance(action, argparse._HelpAction):
                assert action.help, f"instr {name} {action.option_strings or action.dest}: no help text"
    train_help = run("train", "--help").stdout
    assert "(default: 10000)" in train_help and "lite_scratch" in train_help and "lite (shipped)" in train_help
    assert "instr-app" in run("--help").stdout
    res = run("render", "--out", tmp_path / "r", "--sensor", "kinect")
    assert res.returncode == 2 and "kinect" in res.stderr and "rc_visard" in res.stderr and "zed" in res.stderr
    res = run("render", "--out", tmp_path / "r", "--width", "-5")
    assert res.returncode == 2 and "--width" in res.stderr
    res = run("plot-log", tmp_path / "missing.csv", tmp_path / "x.png")
    assert res.returncode == 2 and "no training log" in res.stderr


def test_eval_without_sgbm_and_predict_keeps_same_named_frames_apart(tmp_path, lite_checkpoint):
    root = tmp_path / "set"
    render_dataset(root, Camera.preset("rc_visard", 160, 128), "rc_visard", 2, 1, seed=9, workers=1, progress=False)
    res = run("eval", "--data", root, "--sensor", "rc_visard", "--weights", lite_checkpoint, "--no-sgbm",
              "--no-baseline")
    assert res.returncode == 0, res.stderr
    assert "SGBM" not in res.stdout and "nan" not in res.stdout.split("instances")[0], res.stdout
    out = tmp_path / "out"
    lefts = sorted(root.glob("rc_visard/*/left_rgb/00.png"))
    assert len(lefts) == 2
    for left in lefts:
        right = left.parent.parent / "right_rgb" / left.name
        assert run("predict", left, right, "--weights", lite_checkpoint, "--out", out).returncode == 0
    names = sorted(p.name for p in out.glob("*_instances.png"))
    assert names == [f"rc_visard_{left.parent.parent.name}_00_instances.png" for left in lefts]
    # plain folders: the second image of the same name gets its folder's name
    for folder in ("a", "b"):
        (tmp_path / folder).mkdir()
        for side in ("left", "right"):
            (tmp_path / folder / f"{side}.png").write_bytes((lefts[0].parent.parent / f"{side}_rgb" / "00.png")
                                                            .read_bytes())
        assert run("predict", tmp_path / folder / "left.png", tmp_path / folder / "right.png", "--weights",
                   lite_checkpoint, "--out", out).returncode == 0
    assert (out / "left_instances.png").is_file() and (out / "b_left_instances.png").is_file()
    masks = np.load(out / "b_left_masks.npz")
    assert str(masks["source"]) == str((tmp_path / "b" / "left.png").resolve())
