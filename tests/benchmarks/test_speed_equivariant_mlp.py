"""The equivariant-MLP benchmark times both backends against the plain MLP and prints the measured ratios."""

from __future__ import annotations

import pytest

from agents import runtime
from benchmarks.speed import equivariant_mlp
# The benchmark applies agents.runtime.configure to the whole process: the agent-step tests' autouse fixture
# puts torch's part back after each test.
from tests.benchmarks.test_speed_agent_step import _restore_cpu_settings  # noqa: F401


def test_table_has_every_group_backend_and_ratio(capsys: pytest.CaptureFixture[str]) -> None:
    rows = equivariant_mlp.main(["--groups", "D4,D2", "--backends", "fourier,escnn", "--batch", "16",
                                 "--rounds", "2", "--width", "32", "--threads", "1"])
    out = capsys.readouterr().out
    # Measured under a gmdp-bench worker's CPU settings, and it says so.
    assert "runtime settings {'threads': 1, 'flush_denormal': True, 'keep_freed_memory': True}" in out
    assert [r["group"] for r in rows] == ["D4", "D2"]
    for r in rows:
        # round(32 / sqrt|G|) regular fields, a latent of round(50 / sqrt|G|) fields; the same count in both backends
        assert (r["order"], r["fields"]) == {"D4": (8, 11), "D2": (4, 16)}[r["group"]]
        assert r["latent"] == round(50 / r["order"] ** 0.5) * r["order"]
        assert r["fourier_params"] == r["escnn_params"] > 0
        assert r["plain_params"] == (53 + 1) * 32 + (32 + 1) * 32 + (32 + 1) * 50
        (line,) = [line for line in out.splitlines() if line.startswith(f"| {r['group']} |")]
        cells = line.strip(" |").split(" | ")
        assert cells[4] == f"{r['fourier_params']} ({r['plain_params']})"
        # the printed ratios are the measured ones (rounded as printed)
        ratios = [float(c.rstrip("x")) for c in cells[5:]]
        assert ratios == pytest.approx([r["fourier_train_x"], r["fourier_fwd_x"], r["escnn_train_x"],
                                        r["escnn_fwd_x"]], abs=0.0051)
        assert all(x > 0 for x in ratios)


def test_bad_input(capsys: pytest.CaptureFixture[str]) -> None:
    assert runtime.settings()["flush_denormal"] is False
    for argv, message in [(["--groups", "C4"], "unknown group(s) ['C4']; allowed: D<N>, O, I, Oh, Ih"),
                          (["--backends", "jax"], "unknown backend(s) ['jax']; allowed: fourier, escnn"),
                          (["--rounds", "0"], "batch, rounds and width must be >= 1, got batch=512, rounds=0"),
                          (["--threads", "0"], "--threads must be >= 1, got 0")]:
        with pytest.raises(SystemExit) as exc:
            equivariant_mlp.main(argv)
        assert exc.value.code == 2
        assert f"error: {message}" in capsys.readouterr().err
    # The arguments are checked before the runtime settings are applied to the process.
    assert runtime.settings()["flush_denormal"] is False
    with pytest.raises(ValueError, match=r"unknown group\(s\) \['T'\]"):
        equivariant_mlp.measure(["T"])
