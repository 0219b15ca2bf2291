"""Process-wide CPU settings every agent applies (agents.runtime)."""

from __future__ import annotations

import subprocess
import sys

import pytest
import torch

from agents import runtime


def test_configure_flushes_denormals_and_sets_threads() -> None:
    old = torch.get_num_threads()
    try:
        runtime.configure(1)
        assert torch.get_num_threads() == 1
        if not torch.set_flush_denormal(True):
            pytest.skip("this CPU cannot flush denormals")
        tiny = torch.tensor([1e-39], dtype=torch.float32)  # below float32's normal range
        assert (tiny * 2.0).item() == 0.0
        runtime.configure(0)  # 0 leaves the thread count alone
        assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(old)


def test_keep_freed_memory_is_idempotent_and_can_be_switched_off(monkeypatch) -> None:
    first = runtime.keep_freed_memory()
    assert runtime.keep_freed_memory() is first  # applied once per process
    monkeypatch.setattr(runtime, "_state", {"done": False, "active": False})
    monkeypatch.setenv("GMDP_KEEP_FREED_MEMORY", "0")
    assert runtime.keep_freed_memory() is False


def test_configure_leaves_numpy_quiet() -> None:
    # NumPy warns ("smallest subnormal ... is zero") when it first measures a float type after denormals
    # are flushed; configure measures them before. Fresh processes, warnings as errors.
    measure = "import numpy as np; [np.finfo(t) for t in (np.float16, np.float32, np.float64)]"
    ours = f"from agents import runtime; runtime.configure(1); {measure}"
    bare = f"import torch; torch.set_flush_denormal(True); {measure}"
    r = subprocess.run([sys.executable, "-W", "error::UserWarning", "-c", ours], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    r = subprocess.run([sys.executable, "-W", "error::UserWarning", "-c", bare], capture_output=True, text=True)
    if r.returncode == 0:
        pytest.skip("this CPU cannot flush denormals (nothing for configure to get ahead of)")
    assert "smallest subnormal" in r.stderr  # control: without configure's measuring first, NumPy warns
