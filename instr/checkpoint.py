"""Loading and saving INSTR weights without ever executing pickled code.

Accepted files:
- our own checkpoints: {"format": "instr", "config": {...}, "state_dict": {...}, "meta": {...}}
  (training checkpoints add optimizer state), so nothing else is needed to rebuild the model;
- the released model: a raw state_dict, or a PyTorch-Lightning checkpoint holding ``state_dict``.
Keys may carry ``module.`` / ``model.`` prefixes. Loading is always strict.

Lightning checkpoints pickle callback objects by class, which torch's weights-only unpickler
refuses. We list those globals and let the weights-only unpickler build inert placeholders for
them instead, so neither pytorch_lightning nor any of the file's code is imported or run.
"""

from __future__ import annotations

import pickle
from pathlib import Path
from typing import Any

import torch
from torch import nn

PREFIXES = ("module.", "model.", "net.")


class CheckpointError(ValueError):
    """A file that is not usable INSTR weights."""


class _Inert:
    """Stands in for any class a checkpoint names that is not a tensor or plain container."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self.args, self.kwargs = args, kwargs

    def __setstate__(self, state: Any) -> None:
        self.state = state

    def __call__(self, *args: Any, **kwargs: Any) -> _Inert:
        return _Inert(*args, **kwargs)


def _placeholder(qualified: str) -> type:
    module, _, name = qualified.rpartition(".")
    return type(name or "Inert", (_Inert,), {"__module__": module or "builtins"})


# Globals a state_dict legitimately needs; anything else becomes an inert placeholder.
_ALLOWED_MODULES = ("torch._utils", "torch._tensor", "torch.storage", "torch.serialization")
_ALLOWED = {("collections", "OrderedDict"), ("torch.nn.parameter", "Parameter"), ("torch", "Size"),
            ("builtins", "set"), ("builtins", "frozenset"), ("builtins", "slice"), ("builtins", "complex")}


class _RestrictedUnpickler(pickle.Unpickler):
    """For files the weights-only unpickler refuses outright (globals from blocked modules such as
    os/posix): tensors and containers are rebuilt, every other global is an inert placeholder."""

    def find_class(self, module: str, name: str) -> Any:
        if module in _ALLOWED_MODULES or (module, name) in _ALLOWED or (
                module == "torch" and (name.endswith("Storage") or isinstance(getattr(torch, name, None), torch.dtype))):
            return super().find_class(module, name)
        return _placeholder(f"{module}.{name}")


class _RestrictedPickle:
    Unpickler = _RestrictedUnpickler
    load = staticmethod(pickle.load)
    __name__ = "instr_restricted_pickle"


def safe_torch_load(path: str | Path) -> Any:
    """Load without executing pickled code: weights_only with inert placeholders for unknown
    classes, else (blocked globals) a restricted unpickler that never calls anything unknown."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint not found: {path}")
    try:
        try:
            unsafe = torch.serialization.get_unsafe_globals_in_checkpoint(str(path))
            with torch.serialization.safe_globals([(_placeholder(n), n) for n in unsafe]):
                return torch.load(str(path), map_location="cpu", weights_only=True)
        except pickle.UnpicklingError as exc:
            if "blocked" not in str(exc) and "Unsupported global" not in str(exc):
                raise
            return torch.load(str(path), map_location="cpu", weights_only=False, pickle_module=_RestrictedPickle)
    except CheckpointError:
        raise
    except Exception as exc:  # corrupt zip, not a torch file, truncated download, ...
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise CheckpointError(f"cannot read checkpoint {path}: {msg[:200]}") from None


def strip_prefixes(state_dict: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Remove DataParallel / Lightning wrappers' leading ``module.`` / ``model.`` from every key."""
    sd = dict(state_dict)
    changed = True
    while changed and sd:
        changed = False
        for prefix in PREFIXES:
            if all(k.startswith(prefix) for k in sd):
                sd = {k[len(prefix):]: v for k, v in sd.items()}
                changed = True
    return sd


def extract(obj: Any) -> tuple[dict[str, torch.Tensor], dict | None, dict]:
    """(state_dict, our config or None, meta) from whatever a checkpoint file held."""
    if not isinstance(obj, dict):
        raise CheckpointError(f"checkpoint holds a {type(obj).__name__}, not a state_dict")
    config, meta = None, {}
    if "state_dict" in obj and isinstance(obj["state_dict"], dict):
        config = obj.get("config") if isinstance(obj.get("config"), dict) else None
        meta = obj.get("meta") if isinstance(obj.get("meta"), dict) else {}
        obj = obj["state_dict"]
    tensors = {k: v for k, v in obj.items() if isinstance(k, str) and isinstance(v, torch.Tensor)}
    if not tensors:
        raise CheckpointError("checkpoint has no tensors")
    return strip_prefixes(tensors), config, meta


def describe_mismatch(model: nn.Module, state_dict: dict[str, torch.Tensor]) -> str | None:
    """None when keys and shapes match exactly, else one line naming missing/unexpected/shape keys."""
    own = model.state_dict()
    missing = [k for k in own if k not in state_dict]
    unexpected = [k for k in state_dict if k not in own]
    shapes = [k for k in own if k in state_dict and tuple(own[k].shape) != tuple(state_dict[k].shape)]
    if not (missing or unexpected or shapes):
        return None

    def few(keys: list[str]) -> str:
        return ", ".join(keys[:3]) + (f" (+{len(keys) - 3} more)" if len(keys) > 3 else "")

    parts = []
    if missing:
        parts.append(f"{len(missing)} missing [{few(missing)}]")
    if unexpected:
        parts.append(f"{len(unexpected)} unexpected [{few(unexpected)}]")
    if shapes:
        k = shapes[0]
        parts.append(f"{len(shapes)} wrong shape [{k}: file {tuple(state_dict[k].shape)} vs model {tuple(own[k].shape)}]")
    return "; ".join(parts)


def load_strict(model: nn.Module, state_dict: dict[str, torch.Tensor], source: str = "checkpoint") -> None:
    problem = describe_mismatch(model, state_dict)
    if problem:
        raise CheckpointError(f"{source} does not fit this model: {problem}")
    model.load_state_dict(state_dict, strict=True)


def transfer_weights(model: nn.Module, state_dict: dict[str, torch.Tensor],
                     skip: tuple[str, ...] = ()) -> list[str]:
    """Fine-tuning across an architecture change: copy every tensor whose key and shape the model
    shares (keys starting with a ``skip`` prefix excepted). A conv that gained input channels
    (same key, more channels in dim 1) keeps its old ones and gets zero weights on the new ones, so
    it computes what it did until training uses the new inputs. Returns the model keys left at
    their initialisation. Never used to load weights for inference, which is always strict."""
    own = model.state_dict()
    take = {}
    for k, v in state_dict.items():
        if k not in own or k.startswith(skip):
            continue
        mine = own[k]
        if tuple(v.shape) == tuple(mine.shape):
            take[k] = v
        elif (v.dim() == 4 and mine.dim() == 4 and v.shape[0] == mine.shape[0] and v.shape[2:] == mine.shape[2:]
              and v.shape[1] < mine.shape[1]):
            grown = torch.zeros_like(mine)
            grown[:, :v.shape[1]] = v
            take[k] = grown
    model.load_state_dict(take, strict=False)
    return [k for k in own if k not in take]


def atomic_torch_save(obj: Any, path: str | Path) -> None:
    """``torch.save`` to a temp file beside ``path``, then rename: a reader never sees half a file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(obj, tmp)
    tmp.replace(path)


def save_checkpoint(path: str | Path, model: nn.Module, config: dict, meta: dict | None = None,
                    extra: dict | None = None) -> None:
    """Write our self-describing checkpoint atomically (temp file, then rename)."""
    payload = {"format": "instr", "config": config, "meta": meta or {}, "state_dict": model.state_dict()}
    payload.update(extra or {})
    atomic_torch_save(payload, path)
