"""The process allocator tuned for inference: freed tensor memory is kept for the next pass.

glibc serves every allocation above its mmap threshold (at most 32 MB, adjusted at run time) with
a fresh ``mmap`` and gives it back on free, so each forward pass of the paper preset (many 10-40 MB
activations) touches new pages and pays a page fault per 4 KB: measured here, 1.25x the time of
the same pass with the memory kept (paper fp32 exact 1762 -> 1418 ms, folded 1293 -> 1199 ms,
interleaved medians, ``benchmarks/bench_inference.py``). With mmap off and trimming effectively off,
freed blocks stay in the heap and the next pass reuses them. The cost: the process keeps its peak
memory instead of returning it (peak RSS itself does not grow; see the benchmark table).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import platform

M_TRIM_THRESHOLD = -1  # glibc mallopt parameters (malloc.h)
M_MMAP_MAX = -4
_applied: bool | None = None


def keep_freed_memory() -> bool:
    """Tell glibc malloc to keep freed memory for reuse (no mmap-backed blocks, no trimming). Once
    per process; returns whether it applies (False off glibc, where nothing changes)."""
    global _applied
    if _applied is None:
        _applied = False
        if platform.system() == "Linux" and platform.libc_ver()[0] == "glibc":
            libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
            _applied = bool(libc.mallopt(M_MMAP_MAX, 0)) and bool(libc.mallopt(M_TRIM_THRESHOLD, 2**31 - 1))
    return _applied
