"""Process-wide CPU runtime settings for training: torch threads, denormals and glibc's allocator.

Why the allocator: glibc's malloc serves large blocks with ``mmap`` and returns freed heap memory to the
kernel, so every multi-megabyte activation of a training step is page-faulted in again, 4 KiB at a time.
At TD-MPC's ``paper`` size (batches of 512-3072 rows) that made elementwise ops and small-K GEMMs
several times slower than the memory traffic they need. :func:`keep_freed_memory` makes the process
keep its freed heap (like PyTorch's GPU caching allocator does), at the cost of holding its peak memory.
It is applied by every agent (tdmpc, eq-tdmpc, sac) so that comparisons in one process stay
like-for-like; set ``GMDP_KEEP_FREED_MEMORY=0`` to leave the allocator alone. It is a no-op where glibc
is absent.

Why denormals are flushed: late in an update, gradients of tiny magnitude (< 1.2e-38) reach MKL's GEMMs,
which then run microcode assists and slow down many-fold. Together, the two settings took an
icosahedral eq-tdmpc update at preset ``paper`` from 10.0 s to 3.5 s (``python -m
benchmarks.speed.agent_step``, before and after this module was added). Flushing denormals to zero
changes results only below float32's normal range, as on GPUs.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os

__all__ = ["keep_freed_memory", "configure"]

# mallopt parameters (glibc malloc.h).
_M_TRIM_THRESHOLD = -1
_M_MMAP_MAX = -4

_state = {"done": False, "active": False}


def keep_freed_memory() -> bool:
    """Serve every allocation from the heap and never trim it (glibc ``mallopt``); idempotent.

    Returns whether the setting is active in this process.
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


def configure(num_threads: int) -> None:
    """What every agent applies when it is built: :func:`keep_freed_memory`, denormals flushed to zero,
    and ``torch.set_num_threads(num_threads)`` when positive (0 leaves torch's default alone)."""
    keep_freed_memory()
    import numpy as np
    import torch

    # NumPy measures (and caches) each float type's limits on first use and warns when the smallest
    # subnormal reads as zero, which it does once denormals are flushed: measure them before.
    for t in (np.float16, np.float32, np.float64, np.longdouble):
        np.finfo(t)
    torch.set_flush_denormal(True)
    if num_threads > 0:
        torch.set_num_threads(num_threads)
