"""Agent-step cost (plan + one update) of tdmpc and eq-tdmpc, as ratios to tdmpc, with parameter counts.

    python -m benchmarks.speed.agent_step --env GMDP/PointMass2D-v0 --presets cpu,paper --groups D4,D8
    python -m benchmarks.speed.agent_step --env GMDP/PointMass3D-1ball-v0 --groups O,I --backends escnn,fourier
    python -m benchmarks.speed.agent_step --env GMDP/PointMass3D-1ball-v0 --groups O --backends fourier --compile
    python -m benchmarks.speed.agent_step --env GMDP/PointMass3D-1ball-v0 --groups O,I,O3,SO3 --backends auto

Everything runs in one process so that the ratios compare like with like. Each agent first collects
random transitions (enough for a batch), then the planner runs at its full horizon (the horizon schedule
is switched off). All variants of a preset are timed in interleaved rounds (one plan and one update
each per round), and the timings are medians over ``--steps`` rounds after ``--warmup`` rounds. The
ratio to tdmpc is the median of the per-round ratios (each variant's step over tdmpc's step in the same
round), printed with their range over the rounds: how far the load of a shared machine moves it.
It measures under the CPU settings of a ``gmdp-bench`` worker, applied once for the whole process
(``agents.runtime.configure(threads=--threads)``: denormals flushed to zero, freed memory kept), and
prints them above the table.
A variant that cannot be built (e.g. eq-tdmpc not installed yet, or a backend missing) is reported as
unavailable with the reason, and the other rows still run.

``--compile`` adds a ``compile=True`` twin of every variant, timed in the same rounds. Its compile time is
reported apart: the extra setup time of the twin over its eager variant (setup = build, collect the batch
with one update, one plan at every horizon of the schedule), i.e. compiling every graph a run uses. With
``--clock cpu`` the setup clock counts the CPU time of the C++ compiler too (inductor then compiles in this
process, ``compile_threads=1``). Compiled rows are also given as ratios to their eager twin, and their
``/ tdmpc`` is against the compiled tdmpc. A compile is cold only with an empty inductor cache
(``TORCHINDUCTOR_CACHE_DIR=$(mktemp -d)``).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import statistics
import sys
import time
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym


@dataclass
class Row:
    """One measured variant."""

    preset: str
    algo: str
    group: str
    backend: str
    compiled: bool = False
    plan_ms: float = float("nan")
    update_ms: float = float("nan")
    params: int = 0
    components: str = ""
    error: str = ""
    profile: str = ""
    ratios: list[float] = field(default_factory=list)  # per round: step / tdmpc's step in that round
    setup_s: float = float("nan")  # build + batch + one plan per horizon (setup clock)
    compile_s: float = float("nan")  # compiled rows: setup_s over the eager twin's
    eager_ratios: list[float] = field(default_factory=list)  # compiled rows, per round: step / eager twin's
    graphs: str = ""  # compiled rows: graphs and compile wall time per hot path

    @property
    def step_ms(self) -> float:
        return self.plan_ms + self.update_ms


_CLOCKS = {"wall": time.perf_counter, "cpu": time.process_time}
# Setup (compilation included): the CPU clock also counts finished child processes (the C++ compiler).
_SETUP_CLOCKS = {"wall": time.perf_counter, "cpu": lambda: sum(os.times()[:4])}
_clock = time.perf_counter
_setup_clock = time.perf_counter


class _Timed:
    """One built agent ready to be timed: its planner call and its update."""

    def __init__(self, env_id: str, algo: str, preset: str, overrides: dict[str, Any]) -> None:
        import agents
        import gmdp_envs  # noqa: F401  (registers the envs)

        t_setup = _setup_clock()
        config = agents.make_config(algo, preset, **overrides)
        batch = config.batch_size
        # Seed the buffer with random actions only (no pretraining burst), and plan at the full horizon.
        fill = max(batch // 4, 64)
        settings = {"seed_steps": fill, "seed_updates": 1, "horizon_schedule_steps": 0, "std_schedule_steps": 0,
                    **overrides}
        self.env = gym.make(env_id)
        self.agent = agents.make(algo, self.env, preset=preset, **settings)
        self.agent.learn(self.env, fill * self.agent.config.action_repeat)
        self.obs, _ = self.env.reset(seed=1)
        # One plan at every horizon the schedule reaches (with compile: every value graph a run compiles).
        for h in range(min(config.horizon_schedule_init, config.horizon), config.horizon + 1):
            self.agent._plan(self.obs, False, None, self.agent._gen, horizon=h)
        self.setup_s = _setup_clock() - t_setup
        self._prev = None
        self.plan_s: list[float] = []
        self.update_s: list[float] = []

    def time_once(self, record: bool) -> None:
        t = _clock()
        _, self._prev = self.agent._plan(self.obs, False, self._prev, self.agent._gen)
        t_plan = _clock() - t
        t = _clock()
        self.agent.update()
        t_update = _clock() - t
        if record:
            self.plan_s.append(t_plan)
            self.update_s.append(t_update)


def run(env_id: str, presets: list[str], groups: list[str], backends: list[str], steps: int, warmup: int,
        extra: dict[str, str], profile: bool = False, compile: bool = False) -> list[Row]:
    """Measure tdmpc, then eq-tdmpc for every group and backend, at every preset (with ``compile``, each
    also with ``compile=True``), in this process's CPU settings (:func:`main` applies
    ``agents.runtime.configure``).

    Per preset all variants are built first and then timed in interleaved rounds (one plan and one
    update of each variant per round), so that a slow drift of the machine's speed (other tenants of a
    shared CPU) affects every variant alike; the reported times are medians over the rounds after
    ``warmup``. With ``profile``, one more plan + update per variant is timed operator by operator.
    """
    rows: list[Row] = []
    variants = [("tdmpc", "-", "-", {})] + [
        ("eq-tdmpc", g, b, {"group": g, "backend": b}) for g in groups for b in backends
    ]
    modes = (False, True) if compile else (False,)
    for preset in presets:
        built: list[tuple[Row, _Timed]] = []
        for algo, group, backend, ov in variants:
            for compiled in modes:
                row = Row(preset, algo, group, backend, compiled)
                rows.append(row)
                try:
                    timed = _Timed(env_id, algo, preset, {**extra, **ov, **({"compile": True} if compiled else {})})
                    if compiled and not timed.agent.compiled:
                        raise ValueError("this agent does not compile (see the log); it runs eager")
                    row.backend = getattr(timed.agent.config, "backend", row.backend)  # "auto" resolved
                    counts = timed.agent.param_counts()
                    row.params = counts["total"]
                    row.components = " ".join(f"{k}={v}" for k, v in counts.items() if k != "total")
                    row.setup_s = timed.setup_s
                    row.graphs = _graphs_text(timed.agent.compile_stats())
                    built.append((row, timed))
                except Exception as e:  # report and go on: one missing variant must not hide the others
                    row.error = _error_text(e)
                    print(_format_row(row, compile), file=sys.stderr, flush=True)
        for rnd in range(warmup + steps):
            for row, timed in built:
                if row.error:  # failed in an earlier round: not timed again
                    continue
                try:
                    timed.time_once(record=rnd >= warmup)
                except Exception as e:
                    row.error = _error_text(e)
            print(f"{preset}: round {rnd + 1}/{warmup + steps} done", file=sys.stderr, flush=True)
        for row, timed in built:
            if profile and not row.error:
                from benchmarks.speed.op_profile import CompiledOpTimes, OpTimes

                with CompiledOpTimes() if row.compiled else OpTimes() as ops:
                    timed.time_once(record=False)
                row.profile = ops.summary()
            if not row.error:
                row.plan_ms = 1e3 * statistics.median(timed.plan_s)
                row.update_ms = 1e3 * statistics.median(timed.update_s)
            timed.env.close()
        ok = {(r.algo, r.group, r.backend, r.compiled): t for r, t in built if not r.error}
        for row, timed in built:
            if row.error:
                continue
            base = ok.get(("tdmpc", "-", "-", row.compiled))  # compiled rows: against the compiled tdmpc
            if base is not None:
                row.ratios = _round_ratios(timed, base)
            eager = ok.get((row.algo, row.group, row.backend, False))
            if row.compiled and eager is not None:
                row.eager_ratios = _round_ratios(timed, eager)
                row.compile_s = timed.setup_s - eager.setup_s
        built.clear()
    return rows


def _graphs_text(stats: dict[str, dict[str, float]]) -> str:
    return ", ".join(f"{k} {v['graphs']:.0f} graph(s) {v['seconds']:.0f} s" for k, v in stats.items())


def _round_ratios(timed: _Timed, base: _Timed) -> list[float]:
    """Per round: the step time of ``timed`` over that of ``base``."""
    return [(p + u) / (bp + bu) for p, u, bp, bu in zip(timed.plan_s, timed.update_s, base.plan_s, base.update_s)]


def _error_text(e: Exception) -> str:
    """The one-line reason a variant is reported unavailable."""
    return f"{type(e).__name__}: {e}".splitlines()[0][:160]


def _ratio_cells(ratios: list[float]) -> list[str]:
    """The median of per-round ratios and their range, or dashes without a baseline."""
    if not ratios:
        return ["-", "-"]
    return [f"{statistics.median(ratios):.2f}x", f"{min(ratios):.2f}-{max(ratios):.2f}x"]


def _format_row(r: Row, compile: bool = False) -> str:
    lead = f"| {r.preset} | {r.algo} | {r.group} | {r.backend} |"
    if compile:
        lead += f" {'compiled' if r.compiled else 'eager'} |"
    if r.error:
        return f"{lead} unavailable: {r.error} ||||||" + ("|||" if compile else "")
    cells = [f"{r.plan_ms:.1f}", f"{r.update_ms:.1f}", f"{r.step_ms:.1f}", *_ratio_cells(r.ratios)]
    if compile:
        cells += [*_ratio_cells(r.eager_ratios), f"{r.compile_s:.0f}" if r.compiled else "-"]
    return f"{lead} {' | '.join(cells)} | {r.params} |"


def table(rows: list[Row], compile: bool = False) -> str:
    """Markdown table; the ratio is the median per-round step time over tdmpc's at the same preset.

    With ``compile``: a mode column, and for compiled rows the ratio to the eager twin and the compile time.
    """
    head = ["preset", "algo", "group", "backend", *(["mode"] if compile else []), "plan ms", "update ms", "step ms",
            "/ tdmpc", "per-round range", *(["/ eager", "per-round range", "compile s"] if compile else []), "params"]
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    out += [_format_row(r, compile) for r in rows]
    return "\n".join(out)


def _csv(s: str) -> list[str]:
    return [x.strip() for x in s.split(",") if x.strip()]


def build_parser() -> argparse.ArgumentParser:
    """The command-line parser (exposed for tests of the documented commands)."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="GMDP/PointMass2D-v0")
    p.add_argument("--presets", default="cpu,paper", help="comma-separated presets")
    p.add_argument("--groups", default="", help="comma-separated groups for eq-tdmpc (none: tdmpc only)")
    p.add_argument("--backends", default="escnn", help="comma-separated eq-tdmpc backends")
    p.add_argument("--steps", type=int, default=20, help="timed calls per measurement")
    p.add_argument("--warmup", type=int, default=3)
    p.add_argument("--threads", type=int, default=1,
                   help="torch threads of the process, as gmdp-bench's --threads (default 1; 0: torch's default)")
    p.add_argument("--clock", choices=sorted(_CLOCKS), default="wall",
                   help="wall: elapsed time; cpu: this process's CPU time (all threads summed; with "
                        "--threads 1 it approximates an idle machine's single-core time on a busy one)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config override for every agent")
    p.add_argument("--profile", action="store_true",
                   help="also time one plan + update per variant operator by operator (CPU ms per kind of op)")
    p.add_argument("--compile", action="store_true",
                   help="also time every variant with compile=True (torch.compile), compile time reported apart")
    return p


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point."""
    p = build_parser()
    args = p.parse_args(argv)
    import agents
    import gmdp_envs

    if args.env not in gmdp_envs.ENV_IDS:
        p.error(f"unknown env {args.env!r}; allowed: {', '.join(gmdp_envs.ENV_IDS)}")
    presets = _csv(args.presets)
    bad = [x for x in presets if x not in agents.PRESETS]
    if bad:
        p.error(f"unknown preset(s) {bad}; allowed: {', '.join(agents.PRESETS)}")
    if args.steps < 1 or args.warmup < 0 or args.threads < 0:
        p.error("--steps must be >= 1, --warmup >= 0 and --threads >= 0")
    extra = {}
    for kv in args.set:
        if "=" not in kv:
            p.error(f"--set expects KEY=VALUE, got {kv!r}")
        k, v = kv.split("=", 1)
        extra[k.strip()] = v
    import torch

    from agents import runtime

    global _clock, _setup_clock
    _clock, _setup_clock = _CLOCKS[args.clock], _SETUP_CLOCKS[args.clock]
    settings = runtime.configure(threads=args.threads or None)  # a gmdp-bench worker's settings
    in_process = args.compile and args.clock == "cpu"  # compile workers' CPU time would not be counted
    with torch._inductor.config.patch(compile_threads=1) if in_process else contextlib.nullcontext():
        rows = run(args.env, presets, _csv(args.groups), _csv(args.backends), args.steps, args.warmup,
                   extra, args.profile, args.compile)
    print(f"env {args.env}; torch {torch.__version__}; runtime settings {settings} "
          f"(agents.runtime.configure, as in gmdp-bench workers); {args.clock} clock; "
          f"medians of {args.steps} interleaved rounds after {args.warmup} warm-up rounds")
    print(table(rows, args.compile))
    if args.compile:
        print(f"\ncompile s: setup time of the compiled variant over its eager twin ({args.clock} clock"
              f"{', the C++ compiler included' if in_process else ''}); graphs compiled (wall time):")
        for r in rows:
            if r.graphs:
                print(f"  {r.preset:6s} {r.algo:9s} {r.group:4s} {r.backend:8s} {r.graphs}")
    print("\nparameters per component:")
    for r in rows:
        if not r.error and not r.compiled:
            print(f"  {r.preset:6s} {r.algo:9s} {r.group:4s} {r.backend:8s} {r.components}")
    if args.profile:
        print("\nCPU time of one plan + update by operator:")
        for r in rows:
            if r.profile:
                mode = ("compiled " if r.compiled else "eager    ") if args.compile else ""
                print(f"  {r.preset:6s} {r.algo:9s} {r.group:4s} {r.backend:8s} {mode}{r.profile}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
