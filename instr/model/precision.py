"""Run-time choice of fp32 or bf16 (AMX / AVX512-BF16) inference on the CPU."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from functools import lru_cache
from pathlib import Path

import torch

PRECISIONS = ("fp32", "bf16", "auto")


@lru_cache(maxsize=1)
def cpu_has_fast_bf16() -> bool:
    """True when the CPU has AMX-BF16 or AVX512-BF16 (bf16 matmuls faster than fp32)."""
    try:
        flags = Path("/proc/cpuinfo").read_text()
    except OSError:
        return False
    return "amx_bf16" in flags or "avx512_bf16" in flags


def resolve_precision(precision: str, device: str = "cpu") -> str:
    """"auto" -> bf16 where the hardware makes it fast, else fp32; "bf16" falls back likewise."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")
    if precision == "fp32":
        return "fp32"
    if device.startswith("cuda"):
        return "bf16" if torch.cuda.is_available() and torch.cuda.is_bf16_supported() else "fp32"
    return "bf16" if cpu_has_fast_bf16() else "fp32"


@contextlib.contextmanager
def autocast(precision: str, device: str = "cpu") -> Iterator[None]:
    if precision == "bf16":
        with torch.autocast(device_type=device.split(":")[0], dtype=torch.bfloat16):
            yield
    else:
        yield


@torch.no_grad()
def cast_weights_bf16(model: torch.nn.Module) -> torch.nn.Module:
    """Store conv and linear weights in bf16, in place, for a model that only runs under bf16
    autocast: autocast would cast them on every call (the same values; 4% of the paper preset's
    bf16 forward, measured interleaved). That includes the axial attention's 1-d convs and the
    attention input projections, which the transformer slices per call (54 casts of 256x256 per
    paper forward). Norms and everything else stay fp32, and so does every part that turns
    autocast off for itself (``runs_fp32 = True`` on the module)."""
    if getattr(model, "runs_fp32", False):
        return model
    if isinstance(model, (torch.nn.Conv1d, torch.nn.Conv2d, torch.nn.Linear)):
        return model.to(torch.bfloat16)
    if isinstance(model, torch.nn.MultiheadAttention) and model.in_proj_weight is not None:
        model.in_proj_weight.data = model.in_proj_weight.data.to(torch.bfloat16)
    for child in model.children():
        cast_weights_bf16(child)
    return model
