"""Opt-in CPU speed settings of a training process: torch threads, denormals flushed, freed memory kept.

Building, loading or running an agent changes none of these: they act on the whole process (numpy and
MuJoCo included), so only the program that owns the process applies them, with :func:`configure`.
``gmdp-bench`` does so in every worker before it builds an env or an agent (``--threads`` is the one thread
setting of a run), and so does the agent-step benchmark (``benchmarks.speed.agent_step``)::

    from agents import runtime
    runtime.configure(threads=1)   # what a gmdp-bench worker with --threads 1 runs with

Why denormals are flushed: late in an update, gradients of tiny magnitude (< 1.2e-38) reach MKL's GEMMs,
which then run microcode assists and slow down many-fold. Flushing them to zero changes results only below
float32's normal range, as on GPUs, but it reaches every float op of the process: afterwards
``np.array([1e-310]) * 1 == 0``.

Why the allocator: glibc's malloc serves large blocks with ``mmap`` and returns freed heap memory to the
kernel, so every multi-megabyte activation of a training step is page-faulted in again, 4 KiB at a time.
At TD-MPC's ``paper`` size (batches of 512-3072 rows) that made elementwise ops and small-K GEMMs several
times slower than the memory traffic they need. Keeping freed memory (like PyTorch's GPU caching allocator
does) costs holding the process's peak memory; ``GMDP_KEEP_FREED_MEMORY=0`` leaves the allocator alone.
It is a no-op where glibc is absent.

Together, the two took an icosahedral eq-tdmpc update at preset ``paper`` from 10.0 s to 3.5 s
(``python -m benchmarks.speed.agent_step``, before and after they were added).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
from typing import Any

__all__ = ["configure", "settings", "keep_freed_memory"]

# mallopt parameters (glibc malloc.h).
_M_TRIM_THRESHOLD = -1
_M_MMAP_MAX = -4

_state = {"done": False, "active": False}


def keep_freed_memory() -> bool:
    """Serve every allocation from the heap and never trim it (glibc ``mallopt``); idempotent.

    Returns whether the setting is active in this process (False where ``GMDP_KEEP_FREED_MEMORY=0`` or
    without glibc).
    """
    if _state["done"]:
        return _state["active"]
    _state["done"] = True
    if os.environ.get("GMDP_KEEP_FREED_MEMORY", "1").strip().lower() in ("0", "false", "no", "off"):
        return False
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # not glibc (macOS, musl without mallopt): nothing to tune
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    # No mmap-served blocks (they are unmapped on free), and no trimming of the heap top.
    ok = mallopt(_M_MMAP_MAX, 0) == 1 and mallopt(_M_TRIM_THRESHOLD, 2**31 - 1) == 1
    _state["active"] = bool(ok)
    return _state["active"]


def configure(threads: int | None = None, *, flush_denormal: bool = True, keep_memory: bool = True
              ) -> dict[str, Any]:
    """Apply the CPU settings training runs with to this whole process; returns :func:`settings`.

    ``threads``: ``torch.set_num_threads(threads)`` (None leaves torch's thread count alone);
    ``flush_denormal``: flush denormal floats to zero (``torch.set_flush_denormal``);
    ``keep_memory``: :func:`keep_freed_memory` (cannot be undone within the process).
    """
    if threads is not None and (isinstance(threads, bool) or not isinstance(threads, int) or threads < 1):
        raise ValueError(f"threads must be a positive int or None (leave torch's default), got {threads!r}")
    import numpy as np
    import torch

    if keep_memory:
        keep_freed_memory()
    if flush_denormal:
        # NumPy measures (and caches) each float type's limits on first use and warns when the smallest
        # subnormal reads as zero, which it does once denormals are flushed: measure them before.
        for t in (np.float16, np.float32, np.float64, np.longdouble):
            np.finfo(t)
        torch.set_flush_denormal(True)
    if threads is not None:
        torch.set_num_threads(threads)
    return settings()


def settings() -> dict[str, Any]:
    """The settings in force in this process (recorded with every gmdp-bench run): torch's thread count,
    whether denormals are flushed to zero (tested on a float32 denormal), whether freed memory is kept."""
    import torch

    tiny = torch.tensor([1e-39], dtype=torch.float32)  # below float32's normal range
    return {"threads": torch.get_num_threads(), "flush_denormal": bool((tiny * 2.0).item() == 0.0),
            "keep_freed_memory": _state["active"]}
