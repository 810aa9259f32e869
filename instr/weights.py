"""Resolving a weights argument ("lite", a path) to a model with its config."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from instr.checkpoint import CheckpointError, describe_mismatch, extract, load_strict, safe_torch_load
from instr.model.network import INSTR
from instr.model.presets import PRESETS, build_model
from instr.read.mask_refiner import MaskRefiner, load_refiner

ASSETS = Path(os.environ.get("INSTR_ASSETS", Path(__file__).resolve().parent.parent / "assets"))
SHIPPED = {"lite": "instr_lite.pt"}


def resolve_weights_path(weights: str | Path) -> Path:
    """A shipped name ("lite") -> its file in assets/, else the path itself."""
    if isinstance(weights, str) and weights in SHIPPED:
        path = ASSETS / SHIPPED[weights]
        if not path.is_file():
            raise CheckpointError(f"shipped weights {weights!r} are missing: {path}")
        return path
    if isinstance(weights, str) and weights in PRESETS:
        raise CheckpointError(f"no weights are bundled for preset {weights!r}; pass the path to a checkpoint "
                              "(e.g. the released pretrained_model.pth)")
    return Path(weights)


def load_model(weights: str | Path, corr_method: str | None = None) -> tuple[INSTR, dict[str, Any], dict]:
    """Build and strictly load a model. Our checkpoints carry their config; a released or raw
    state_dict is matched against the presets by key names and shapes."""
    return load_model_and_refiner(weights, corr_method)[:3]


def load_model_and_refiner(weights: str | Path, corr_method: str | None = None
                           ) -> tuple[INSTR, dict[str, Any], dict, MaskRefiner | None]:
    """``load_model``, plus the mask refiner our checkpoints may carry (``instr/read/mask_refiner.py``)."""
    path = resolve_weights_path(weights)
    raw = safe_torch_load(path)
    refiner = load_refiner(raw, str(path))
    sd, config, meta = extract(raw)
    model = None
    if config is None:
        problems = {}
        for name in PRESETS:
            candidate = build_model(name, corr_method)  # kept when it matches: no second build
            problem = describe_mismatch(candidate, sd)
            if problem is None:
                model, config = candidate, {**PRESETS[name], "preset": name}
                break
            problems[name] = problem
        else:
            raise CheckpointError(f"{path} matches no INSTR preset (paper: {problems['paper']})")
    if model is None:
        model = build_model(config, corr_method)
    load_strict(model, sd, str(path))
    return model.eval(), config, meta, refiner
