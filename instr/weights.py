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


def export_weights(checkpoint: str | Path, out: str | Path, raw: bool = False, plain_read: bool = False,
                   refine_masks: bool | None = None, mask_layer: int | None = None, mask_ensemble: bool | None = None,
                   extra_sizes: list[tuple[int, int]] | None = None, mirror: bool | None = None,
                   refine: bool | None = None) -> dict[str, Any]:
    """Strip a training checkpoint to weights + config (what assets/ ships): its moving average of
    the weights when the run kept one (``raw``: the last step's), with the read and the mask refiner
    it carries from the weights it started from (``plain_read``: neither; ``refine_masks`` False:
    no refiner), and each read choice given changed. Exported weights pass through the same way.
    Returns what was written: training (it was a training checkpoint), steps, ema, read
    (``ReadSettings``), phrase (how the command line names the read)."""
    from instr.checkpoint import save_checkpoint
    from instr.read.mask_refiner import REFINER_KEY
    from instr.read.photometric import RefineSettings
    from instr.read.settings import READ_KEYS, ReadSettings, read_phrase, resolve_extra_sizes
    from instr.read.settings import mask_layer as resolve_layer

    model, config, meta = load_model(checkpoint)
    payload = safe_torch_load(resolve_weights_path(checkpoint))
    meta = {k: v for k, v in (extract(payload)[2] or {}).items() if k != "history"}
    training = isinstance(payload, dict) and "optimizer" in payload
    meta["steps"] = int(payload.get("step", meta.get("steps", 0))) if isinstance(payload, dict) else 0
    ema = payload.get("ema") if isinstance(payload, dict) and not raw else None
    if ema is not None:  # the run's moving average of the weights is what it validated
        model.load_state_dict(ema["weights"])
        meta["ema"] = {"decay": float(ema["decay"]), "updates": int(ema["updates"])}
    extra = {REFINER_KEY: payload[REFINER_KEY]} if isinstance(payload, dict) and REFINER_KEY in payload else {}
    if plain_read:  # the published read: one input, the last layer, nothing refined
        config = {k: v for k, v in config.items() if k not in READ_KEYS}
        extra = {}
    if refine_masks is False:
        extra = {}
    elif refine_masks and not extra:
        raise ValueError(f"{checkpoint} carries no mask refiner to keep (instr train-refiner adds one)")
    n_layers = len(model.transformer.decoder.layers)
    if mask_layer is not None:
        config = {**config, "mask_layer": resolve_layer(config, n_layers, mask_layer)}
    if mask_ensemble is not None:
        config = {**config, "mask_ensemble": mask_ensemble}
    if extra_sizes is not None:
        config = {**config, "extra_sizes": [list(sz) for sz in resolve_extra_sizes(config, extra_sizes)]}
    if mirror is not None:
        config = {**config, "mirror_read": mirror}
    if refine is not None:
        config = {**config, "photometric_refine": RefineSettings().to_config() if refine else False}
    save_checkpoint(out, model, config, meta, extra)
    phrase = read_phrase(bool(config.get("mask_ensemble")), config.get("mask_layer"))
    if config.get("extra_sizes"):
        phrase += ", also at " + ", ".join(f"{h}x{w}" for h, w in config["extra_sizes"])
    if config.get("mirror_read"):
        phrase += ", also mirrored"
    if config.get("photometric_refine"):
        phrase += ", disparity refined photometrically"
    return {"training": training, "steps": meta["steps"], "ema": ema is not None, "phrase": phrase,
            "read": ReadSettings.of_weights(config, n_layers, bool(extra))}
