"""Process-wide CPU settings every agent applies (agents.runtime)."""

from __future__ import annotations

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
