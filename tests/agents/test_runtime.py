"""The CPU settings of a training process are an explicit opt-in (agents.runtime), never a side effect of
building, running, saving or loading an agent. Each check runs in a fresh interpreter: the settings are
process-wide, and numpy caches what it computes from them (``np.finfo``)."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from agents import runtime

ROOT = Path(__file__).resolve().parents[2]

# What a process's settings look like from outside torch: numpy's denormals, torch's thread count, and
# glibc's two allocator settings: whether a 64 MiB numpy array is served by mmap (the default) or from the
# heap, and whether the heap keeps it once freed (the default trims the heap top back to the kernel).
_PROBE = textwrap.dedent("""
    import ctypes, json, numpy as np, torch

    class MallInfo2(ctypes.Structure):
        _fields_ = [(n, ctypes.c_size_t) for n in ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks",
                                                   "fsmblks", "uordblks", "fordblks", "keepcost")]

    def probe():
        libc = ctypes.CDLL(None)
        libc.mallinfo2.restype = MallInfo2
        before = libc.mallinfo2()
        big = np.ones(8 * 2**20)  # 64 MiB
        n = big.nbytes
        mmapped = libc.mallinfo2().hblkhd - before.hblkhd >= n
        del big
        # The heap still holds the freed block (it grew by n, less the free space its top already had).
        kept = libc.mallinfo2().arena - before.arena >= n // 2
        return {"threads": torch.get_num_threads(), "denormal": float((np.array([1e-310]) * 1)[0]),
                "smallest_subnormal": float(np.finfo(np.float64).smallest_subnormal), "mmapped": bool(mmapped),
                "kept": bool(kept)}
""")


def _run(body: str) -> tuple[dict, str, str]:
    """Run ``_PROBE`` + ``body`` (which prints one JSON line last) in a fresh interpreter."""
    r = subprocess.run([sys.executable, "-c", _PROBE + textwrap.dedent(body)], capture_output=True, text=True,
                       cwd=ROOT, env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"},
                       timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    *out, last = r.stdout.splitlines()
    return json.loads(last), "\n".join(out), r.stderr


def _has_mallinfo2() -> bool:
    import ctypes

    return hasattr(ctypes.CDLL(None), "mallinfo2")


needs_glibc = pytest.mark.skipif(not _has_mallinfo2(), reason="needs glibc >= 2.33 (mallinfo2)")


# What each agent does in a process of its own: build (the acceptance's eq-tdmpc call), run (random steps,
# the seeding update, then planning and updates), act; then save, and load with and without an env.
_AGENT_RUNS = {
    # The icosahedral group by default, with escnn (whose caches print unless the agent routes it to logging).
    "eq-tdmpc": """
        env = gym.make("GMDP/PointMass3D-1ball-v0")
        agent = agents.make("eq-tdmpc", env, preset="cpu", seed_steps=2, seed_updates=1)
        agent.learn(env, 16)
        agent.act(env.reset(seed=0)[0])
    """,
    "sac": """
        env = gym.make("GMDP/PointMass2D-v0")
        agent = agents.make("sac", env, preset="smoke", learning_starts=5)
        agent.learn(env, 20)
        agent.act(env.reset(seed=0)[0])
    """,
}


@needs_glibc
@pytest.mark.parametrize("algo", [pytest.param(a, marks=pytest.mark.slow) if a == "eq-tdmpc" else a
                                  for a in sorted(_AGENT_RUNS)])  # the icosahedral escnn agent: ~40 s loaded
def test_building_running_saving_and_loading_an_agent_changes_no_process_setting(tmp_path: Path, algo) -> None:
    path = str(tmp_path / "a.pt")
    got, out, err = _run(f"""
        torch.set_num_threads(3)  # anything but torch's default and the presets' old 1
        import gymnasium as gym, gmdp_envs, agents
        {textwrap.indent(textwrap.dedent(_AGENT_RUNS[algo]), "        ").strip()}
        agent.save({path!r})
        agents.load({path!r}, env)
        agents.load({path!r})
        print(json.dumps(probe()))
    """)
    assert got["threads"] == 3
    assert got["denormal"] > 0 and got["smallest_subnormal"] > 0  # numpy's float64 denormals untouched
    assert got["mmapped"] and not got["kept"]  # glibc's allocator left alone
    assert out == "" and err == ""  # nothing printed, no warning


@needs_glibc
def test_configure_applies_every_setting_and_reports_it() -> None:
    """The control of the test above: the same probe sees each setting once ``configure`` applies it, and
    tells the allocator's two settings apart (a planted half of them: no mmap, but the heap is trimmed)."""
    got, _, _ = _run("""
        from agents import runtime
        applied = runtime.configure(threads=2)
        print(json.dumps({**probe(), "settings": applied, "now": runtime.settings()}))
    """)
    assert got["threads"] == 2 and got["denormal"] == 0.0 and not got["mmapped"] and got["kept"]
    assert got["settings"] == got["now"] == {"threads": 2, "flush_denormal": True, "keep_freed_memory": True}
    half, _, _ = _run("""
        ctypes.CDLL(None).mallopt(-4, 0)  # M_MMAP_MAX = 0 without raising M_TRIM_THRESHOLD
        print(json.dumps(probe()))
    """)
    assert not half["mmapped"] and not half["kept"]


def test_configure_leaves_numpy_quiet() -> None:
    # NumPy warns ("smallest subnormal ... is zero") when it first measures a float type after denormals
    # are flushed; configure measures them before. Fresh processes, warnings as errors.
    measure = "import numpy as np; [np.finfo(t) for t in (np.float16, np.float32, np.float64)]"
    ours = f"from agents import runtime; runtime.configure(threads=1); {measure}"
    bare = f"import torch; torch.set_flush_denormal(True); {measure}"
    for code, fails in ((ours, False), (bare, True)):  # bare: the control, without measuring first
        r = subprocess.run([sys.executable, "-W", "error::UserWarning", "-c", code], capture_output=True,
                           text=True, cwd=ROOT, env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
        assert (r.returncode != 0) == fails and ("smallest subnormal" in r.stderr) == fails, r.stderr[-2000:]


def test_configure_parts_can_be_left_out() -> None:
    got, _, _ = _run("""
        from agents import runtime
        default = torch.get_num_threads()
        s = runtime.configure(flush_denormal=False, keep_memory=False)
        print(json.dumps({"settings": s, "default": default}))
    """)
    assert got["settings"] == {"threads": got["default"], "flush_denormal": False, "keep_freed_memory": False}


@needs_glibc
def test_keep_freed_memory_can_be_switched_off_by_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    r = subprocess.run([sys.executable, "-c", _PROBE + textwrap.dedent("""
        from agents import runtime
        print(json.dumps({**probe(), "settings": runtime.configure(threads=1)}))
    """)], capture_output=True, text=True, cwd=ROOT, timeout=300,
        env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin", "GMDP_KEEP_FREED_MEMORY": "0"})
    got = json.loads(r.stdout.splitlines()[-1])
    assert got["mmapped"] and not got["kept"] and got["settings"]["keep_freed_memory"] is False


@pytest.mark.parametrize("bad", [0, -1, 1.5, True, "2"])
def test_configure_refuses_bad_thread_counts_before_changing_anything(bad) -> None:
    with pytest.raises(ValueError, match="threads must be a positive int or None"):
        runtime.configure(threads=bad)
