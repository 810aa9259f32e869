"""Shared fixtures: the reference folder and small random-weight checkpoints."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np
import pytest

from app.screenshots import CHROMIUM_ARGS

ROOT = Path(__file__).resolve().parents[1]
REFERENCE = Path(os.environ.get("INSTR_REFERENCE", ROOT.parent / "shared" / "reference"))
CHROMIUM = Path("/usr/bin/chromium")
ARGS = CHROMIUM_ARGS


def reference_module(name: str):
    """Import a helper (make_weights) from the reference parity folder, or skip."""
    folder = REFERENCE / "parity"
    if not (folder / f"{name}.py").is_file():
        pytest.skip(f"reference parity folder not found at {folder}")
    if str(folder) not in sys.path:
        sys.path.insert(0, str(folder))
    return __import__(name)


@pytest.fixture(scope="session")
def lite_checkpoint(tmp_path_factory) -> Path:
    """A randomly initialised lite model saved in our checkpoint format."""
    import torch

    from instr.checkpoint import save_checkpoint
    from instr.model.presets import build_model, get_config

    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("ckpt") / "lite_random.pt"
    save_checkpoint(path, build_model("lite"), {**get_config("lite"), "preset": "lite"})
    return path


@pytest.fixture(scope="session")
def stereo_pair() -> tuple[np.ndarray, np.ndarray]:
    """A rendered 480x640 pair with ground truth, deterministic."""
    from instr.camera import Camera
    from instr.synth.generate import render_frame

    fr = render_frame(7, Camera.preset("rc_visard", 640, 480))
    return fr.left, fr.right


@pytest.fixture(scope="module")
def browser():
    """Debian's Chromium driven by Playwright (never a downloaded browser), one per test module."""
    if not CHROMIUM.exists():
        pytest.skip("Debian chromium not installed")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
        yield b
        b.close()


@pytest.fixture(scope="session")
def service():
    """The app's model service on the shipped weights (random ones need not predict an instance to
    pre-label or segment), loaded once."""
    from app.inference import ModelService
    from instr.predictor import Predictor

    return ModelService(Predictor.load("lite", fuse=True))
