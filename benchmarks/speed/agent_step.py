"""Agent-step cost (plan + one update) of tdmpc and eq-tdmpc, as ratios to tdmpc, with parameter counts.

    python -m benchmarks.speed.agent_step --env GMDP/PointMass2D-v0 --presets cpu,paper --groups D4,D8
    python -m benchmarks.speed.agent_step --env GMDP/PointMass3D-1ball-v0 --groups O,I --backends escnn,fourier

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
"""

from __future__ import annotations

import argparse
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
    plan_ms: float = float("nan")
    update_ms: float = float("nan")
    params: int = 0
    components: str = ""
    error: str = ""
    profile: str = ""
    ratios: list[float] = field(default_factory=list)  # per round: step / tdmpc's step in that round

    @property
    def step_ms(self) -> float:
        return self.plan_ms + self.update_ms


_CLOCKS = {"wall": time.perf_counter, "cpu": time.process_time}
_clock = time.perf_counter


class _Timed:
    """One built agent ready to be timed: its planner call and its update."""

    def __init__(self, env_id: str, algo: str, preset: str, overrides: dict[str, Any]) -> None:
        import agents
        import gmdp_envs  # noqa: F401  (registers the envs)
        from agents.config import resolve_config

        cls = agents.agent_class(algo)
        batch = resolve_config(cls.config_class, cls.PRESETS, preset, overrides).batch_size
        # Seed the buffer with random actions only (no pretraining burst), and plan at the full horizon.
        fill = max(batch // 4, 64)
        settings = {"seed_steps": fill, "seed_updates": 1, "horizon_schedule_steps": 0, "std_schedule_steps": 0,
                    **overrides}
        self.env = gym.make(env_id)
        self.agent = agents.make(algo, self.env, preset=preset, **settings)
        self.agent.learn(self.env, fill * self.agent.config.action_repeat)
        self.obs, _ = self.env.reset(seed=1)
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
        extra: dict[str, str], profile: bool = False) -> list[Row]:
    """Measure tdmpc, then eq-tdmpc for every group and backend, at every preset (in this process's CPU
    settings: :func:`main` applies ``agents.runtime.configure``).

    Per preset all variants are built first and then timed in interleaved rounds (one plan and one
    update of each variant per round), so that a slow drift of the machine's speed (other tenants of a
    shared CPU) affects every variant alike; the reported times are medians over the rounds after
    ``warmup``. With ``profile``, one more plan + update per variant is timed operator by operator.
    """
    rows: list[Row] = []
    variants = [("tdmpc", "-", "-", {})] + [
        ("eq-tdmpc", g, b, {"group": g, "backend": b}) for g in groups for b in backends
    ]
    for preset in presets:
        built: list[tuple[Row, _Timed]] = []
        for algo, group, backend, ov in variants:
            row = Row(preset, algo, group, backend)
            rows.append(row)
            try:
                timed = _Timed(env_id, algo, preset, {**extra, **ov})
                counts = timed.agent.param_counts()
                row.params = counts["total"]
                row.components = " ".join(f"{k}={v}" for k, v in counts.items() if k != "total")
                built.append((row, timed))
            except Exception as e:  # report and go on: one missing variant must not hide the others
                row.error = _error_text(e)
                print(_format_row(row), file=sys.stderr, flush=True)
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
                from benchmarks.speed.op_profile import OpTimes

                with OpTimes() as ops:
                    timed.time_once(record=False)
                row.profile = ops.summary()
            if not row.error:
                row.plan_ms = 1e3 * statistics.median(timed.plan_s)
                row.update_ms = 1e3 * statistics.median(timed.update_s)
            timed.env.close()
        base = built[0][1] if built and built[0][0].algo == "tdmpc" and not built[0][0].error else None
        if base is not None:
            base_steps = [p + u for p, u in zip(base.plan_s, base.update_s)]
            for row, timed in built:
                if not row.error:
                    row.ratios = [(p + u) / b for p, u, b in zip(timed.plan_s, timed.update_s, base_steps)]
        built.clear()
    return rows


def _error_text(e: Exception) -> str:
    """The one-line reason a variant is reported unavailable."""
    return f"{type(e).__name__}: {e}".splitlines()[0][:160]


def _format_row(r: Row) -> str:
    if r.error:
        return f"| {r.preset} | {r.algo} | {r.group} | {r.backend} | unavailable: {r.error} ||||||"
    if r.ratios:
        ratio, spread = f"{statistics.median(r.ratios):.2f}x", f"{min(r.ratios):.2f}-{max(r.ratios):.2f}x"
    else:  # tdmpc itself was unavailable
        ratio = spread = "-"
    return (f"| {r.preset} | {r.algo} | {r.group} | {r.backend} | {r.plan_ms:.1f} | {r.update_ms:.1f} | "
            f"{r.step_ms:.1f} | {ratio} | {spread} | {r.params} |")


def table(rows: list[Row]) -> str:
    """Markdown table; the ratio is the median per-round step time over tdmpc's at the same preset."""
    out = ["| preset | algo | group | backend | plan ms | update ms | step ms | / tdmpc | per-round range | params |",
           "|---|---|---|---|---|---|---|---|---|---|"]
    out += [_format_row(r) for r in rows]
    return "\n".join(out)


def _csv(s: str) -> list[str]:
    return [x.strip() for x in s.split(",") if x.strip()]


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point."""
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

    global _clock
    _clock = _CLOCKS[args.clock]
    settings = runtime.configure(threads=args.threads or None)  # a gmdp-bench worker's settings
    rows = run(args.env, presets, _csv(args.groups), _csv(args.backends), args.steps, args.warmup, extra,
               args.profile)
    print(f"env {args.env}; torch {torch.__version__}; runtime settings {settings} "
          f"(agents.runtime.configure, as in gmdp-bench workers); {args.clock} clock; "
          f"medians of {args.steps} interleaved rounds after {args.warmup} warm-up rounds")
    print(table(rows))
    print("\nparameters per component:")
    for r in rows:
        if not r.error:
            print(f"  {r.preset:6s} {r.algo:9s} {r.group:4s} {r.backend:8s} {r.components}")
    if args.profile:
        print("\nCPU time of one plan + update by operator:")
        for r in rows:
            if r.profile:
                print(f"  {r.preset:6s} {r.algo:9s} {r.group:4s} {r.backend:8s} {r.profile}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
