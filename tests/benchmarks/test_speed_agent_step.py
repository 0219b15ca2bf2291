"""The agent-step benchmark runs every variant, interleaved, and reports ratios against tdmpc."""

from __future__ import annotations

import re

import pytest
import torch

from benchmarks.speed import agent_step


@pytest.fixture(autouse=True)
def _restore_cpu_settings():
    """The benchmark applies agents.runtime.configure to the whole process: put torch's part back after it
    (the allocator setting cannot be undone; it changes no result)."""
    threads = torch.get_num_threads()
    yield
    torch.set_num_threads(threads)
    torch.set_flush_denormal(False)


def test_agent_step_table_has_every_variant_and_ratio(capsys) -> None:
    code = agent_step.main(["--env", "GMDP/PointMass2D-v0", "--presets", "smoke", "--groups", "D4",
                            "--backends", "escnn,fourier", "--steps", "2", "--warmup", "1", "--threads", "1",
                            "--profile"])
    assert code == 0
    out = capsys.readouterr().out
    # Measured under a gmdp-bench worker's CPU settings, and it says so.
    assert "runtime settings {'threads': 1, 'flush_denormal': True, 'keep_freed_memory': True}" in out
    rows = [line for line in out.splitlines() if line.startswith("| smoke |")]
    assert [r.split("|")[2:5] for r in rows] == [[" tdmpc ", " - ", " - "], [" eq-tdmpc ", " D4 ", " escnn "],
                                                   [" eq-tdmpc ", " D4 ", " fourier "]]
    ratios = [float(re.search(r"\| ([0-9.]+)x \|", r).group(1)) for r in rows]
    assert ratios[0] == 1.0 and all(x > 0 for x in ratios)
    # The per-round range brackets the median ratio; tdmpc against itself is exactly 1 in every round.
    ranges = [tuple(map(float, re.search(r"\| ([0-9.]+)-([0-9.]+)x \|", r).groups())) for r in rows]
    assert ranges[0] == (1.0, 1.0) and all(lo <= x <= hi for (lo, hi), x in zip(ranges, ratios))
    # Parameter counts are reported and the two backends have the same ones.
    params = [int(r.rstrip(" |").rsplit("|", 1)[1]) for r in rows]
    assert params[1] == params[2] and params[0] > 0
    # --profile: one line per variant with the time per kind of operator; every variant runs GEMMs.
    prof = out.split("CPU time of one plan + update by operator:")[1].strip().splitlines()
    assert len(prof) == 3 and all(re.search(r"total \d+ ms: .*matmul \d+", line) for line in prof)


def test_operator_kinds() -> None:
    from benchmarks.speed.op_profile import kind_of

    assert [kind_of(op) for op in ("mm", "addmm_", "elu", "exp_", "view", "cat", "sum", "addcmul")] == [
        "matmul", "matmul", "activation", "activation", "view", "copy", "reduction", "elementwise"]


def test_unavailable_variant_is_reported_not_fatal(capsys) -> None:
    # C4 has complex irreps: the fourier backend refuses it, the other rows still run.
    code = agent_step.main(["--env", "GMDP/PointMass2D-v0", "--presets", "smoke", "--groups", "C4",
                            "--backends", "fourier", "--steps", "1", "--warmup", "0", "--threads", "1"])
    assert code == 0
    out = capsys.readouterr().out
    assert "| smoke | tdmpc | - | - |" in out and "unavailable: ValueError" in out


@pytest.mark.slow
def test_compile_adds_a_timed_compiled_twin_with_its_compile_time(capsys) -> None:
    code = agent_step.main(["--env", "GMDP/PointMass2D-v0", "--presets", "smoke", "--steps", "2", "--warmup", "1",
                            "--threads", "1", "--set", "horizon=2", "--compile", "--profile"])
    assert code == 0
    out = capsys.readouterr().out
    rows = [[c.strip() for c in line.split("|")[1:-1]] for line in out.splitlines() if line.startswith("| smoke |")]
    assert [r[:5] for r in rows] == [["smoke", "tdmpc", "-", "-", "eager"], ["smoke", "tdmpc", "-", "-", "compiled"]]
    eager, compiled = rows
    # Each mode against its own tdmpc (itself here); the compiled twin also against the eager one.
    assert eager[8] == compiled[8] == "1.00x" and eager[10] == "-" and compiled[10].endswith("x")
    assert eager[12] == "-" and float(compiled[12]) > 0  # compile seconds
    graphs = out.split("graphs compiled (wall time):")[1].strip().splitlines()[0]
    assert re.search(r"value 2 graph\(s\) .*targets 1 graph\(s\) .*losses 1 graph\(s\) .*pi_loss 1 graph\(s\)", graphs)
    prof = out.split("CPU time of one plan + update by operator:")[1].strip().splitlines()
    assert "compiled kernels" in prof[1] and "compiled kernels" not in prof[0]
