"""Short smoke-preset training curves of every agent variant (algorithm, group, backend, augmentation) that
``results/reference`` runs or is to run, each on an env of its panel, recorded as a regression fixture: runs
made in different sessions, from different commits, are runs of the same code. (``sac`` is left out: its
training loop is stable-baselines3's, pinned by version in ``run.json``.)

``python tests/agents/smoke_curve.py OUT.json [ROOT]`` records it, from the code of the checkout ROOT (by
default this one; e.g. a ``git worktree`` of an older commit); ``--add NAME ...`` records only those
variants into an existing OUT and keeps its other curves, each curve naming the commit it was recorded
from. It runs in a fresh process under the CPU runtime settings training runs with
(``agents.runtime.configure(1)``: one torch thread, denormals flushed, freed memory kept);
``test_smoke_curve.py`` reruns it and compares it (:func:`curve_mismatches`), so a change that moves any
random stream or any floating-point result of the first updates is caught.

What is compared, and why not bit for bit: on the CPU that recorded it the curve repeats bit for bit, but
other CPUs round float32 differently (torch's and numpy's kernels are picked per CPU), and training then
amplifies the difference, as it would a change of seed. Measured against the fixture (2026-12-20): an AMD
EPYC (AVX-512) agreed to 2e-8 relative everywhere; an Intel Xeon (AVX-512) to 3e-6 in the log rows of the
first 45 updates (up to env step 500) and 2e-5 at 70, after which its tdmpc, eq-tdmpc I and 2-ball curves
reach O(1) differences, and eq-tdmpc I's first evaluation (250 plans an episode) 2e-3. So the floats of
the rows up to env step :data:`COMPARED_UNTIL` are held to :data:`REL_TOL`; every row's bookkeeping and
schedules (steps, update counts, horizon, std floor) exactly; the later losses and the evaluation returns
only for being there and finite. A change of the code moves the first rows far more than the rounding:
the learning rate 0.1% higher moves them by 7e-4 to 0.7 (the control test), 0.01% higher by 7e-5 to 0.5.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

ENV = "GMDP/PointMass3D-1ball-v0"
# name -> (algo, env, overrides): the smoke preset, with a log row every 25 agent steps.
VARIANTS: dict[str, tuple[str, str, dict[str, Any]]] = {
    "tdmpc": ("tdmpc", ENV, {}),
    "eq-tdmpc-fourier-O": ("eq-tdmpc", ENV, {"group": "O", "backend": "fourier"}),
    "eq-tdmpc-fourier-I": ("eq-tdmpc", ENV, {"group": "I", "backend": "fourier"}),
    "eq-tdmpc-escnn-O": ("eq-tdmpc", ENV, {"group": "O", "backend": "escnn"}),
    "tdmpc-aug-O": ("tdmpc-aug", ENV, {"augment": "O"}),
    "tdmpc-PointMass2D": ("tdmpc", "GMDP/PointMass2D-v0", {}),
    "eq-tdmpc-fourier-D4-PointMass2D": ("eq-tdmpc", "GMDP/PointMass2D-v0", {"group": "D4", "backend": "fourier"}),
    "tdmpc-Reacher-easy": ("tdmpc", "GMDP/Reacher-easy-v0", {}),
    "eq-tdmpc-fourier-D8-Reacher-easy": ("eq-tdmpc", "GMDP/Reacher-easy-v0", {"group": "D8", "backend": "fourier"}),
    "tdmpc-PointMass3D-2ball": ("tdmpc", "GMDP/PointMass3D-2ball-v0", {}),
    "eq-tdmpc-vector-O3-1ball-small": ("eq-tdmpc", "GMDP/PointMass3D-1ball-small-v0",
                                       {"group": "O3", "backend": "vector"}),
    "eq-tdmpc-vector-O2-Reacher-hard": ("eq-tdmpc", "GMDP/Reacher-hard-v0", {"group": "O2", "backend": "vector"}),
    "tdmpc-aug-D8-Reacher-hard": ("tdmpc-aug", "GMDP/Reacher-hard-v0", {"augment": "D8"}),
    "eq-tdmpc-fourier-C8v-1ball-gravity": ("eq-tdmpc", "GMDP/PointMass3D-1ball-gravity-v0",
                                           {"group": "C8v", "backend": "fourier"}),
    "tdmpc-aug-C8v-1ball-gravity": ("tdmpc-aug", "GMDP/PointMass3D-1ball-gravity-v0", {"augment": "C8v"}),
}
CHUNKS = (600, 600)  # env steps learned before each evaluation (400 of random actions come first)
LOGGED = ("env_step", "agent_step", "n_updates", "consistency_loss", "reward_loss", "value_loss", "pi_loss",
          "total_loss", "weighted_loss", "grad_norm", "horizon", "std_floor", "episode_return")


REL_TOL = 1e-4  # float rounding across CPUs in the first rows: 3e-6 at most (above)
COMPARED_UNTIL = 500  # env steps: the log rows of the first 45 updates, before rounding has grown
EXACT = ("env_step", "agent_step", "n_updates", "horizon", "std_floor")  # bookkeeping and schedules


def curve(name: str, extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """Train variant ``name`` (its overrides updated with ``extra``) for ``CHUNKS``; its log rows (timings
    left out) and its eval returns."""
    import gymnasium as gym
    import gmdp_envs  # noqa: F401  (registers the envs)

    import agents

    algo, env_id, overrides = VARIANTS[name]
    overrides = {**overrides, **(extra or {})}
    env, eval_env = gym.make(env_id), gym.make(env_id)
    env.reset(seed=0)
    agent = agents.make(algo, env, preset="smoke", seed=0, log_every=25, **overrides)
    rows: list[dict[str, Any]] = []
    evals: list[list[Any]] = []
    for n in CHUNKS:
        agent.learn(env, n, log=lambda d: rows.append({k: d[k] for k in LOGGED if k in d}))
        evals.append([agent.env_steps, agent.evaluate(eval_env, 1, seed=agent.env_steps)])
    return {"train": rows, "eval": evals}


def record(names: list[str] | None = None, extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """The curves of ``names`` (default: every variant), under the runtime settings of a training run
    (changes this process)."""
    from agents import runtime

    runtime.configure(1)
    return {name: curve(name, extra) for name in (names or VARIANTS)}


def record_in_subprocess(root: Path, names: list[str] | None = None,
                         extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """:func:`record` in fresh interpreters importing the code under ``root``: the variants are split over
    up to two processes run side by side (one torch thread each; the curves do not depend on the split)."""
    names = list(names or VARIANTS)
    n_proc = max(1, min(2, os.cpu_count() or 1, len(names)))
    with ThreadPoolExecutor(n_proc) as pool:
        parts = list(pool.map(lambda part: _record_one_process(root, part, extra),
                              [names[i::n_proc] for i in range(n_proc)]))
    return {name: curve for part in parts for name, curve in part.items()}


def _record_one_process(root: Path, names: list[str], extra: dict[str, Any] | None) -> dict[str, Any]:
    code = "import json, sys; sys.path[:0] = [sys.argv[1], sys.argv[2]]; import smoke_curve, agents; " \
           "args = json.loads(sys.argv[3]); " \
           "print(json.dumps({'agents': agents.__file__, 'curves': smoke_curve.record(*args)}))"
    args = json.dumps([names, extra])
    out = subprocess.run([sys.executable, "-c", code, str(root), str(Path(__file__).parent), args], check=True,
                         capture_output=True, text=True, env={**os.environ},
                         timeout=1800)  # up to 5 variants, escnn's included, on a loaded 2-core machine
    got = json.loads(out.stdout.strip().splitlines()[-1])
    if not Path(got["agents"]).resolve().is_relative_to(Path(root).resolve()):
        raise RuntimeError(f"recorded {got['agents']}, not the agents package under {root}")
    return got["curves"]


def mismatches(now: Any, recorded: Any, path: str = "", rel_tol: float = REL_TOL) -> list[str]:
    """Where two values differ: ints, strings and structure exactly, floats beyond ``rel_tol``."""
    if isinstance(recorded, dict) and isinstance(now, dict):
        if now.keys() != recorded.keys():
            return [f"{path}: keys {sorted(now)} != {sorted(recorded)}"]
        return [m for k in recorded for m in mismatches(now[k], recorded[k], f"{path}.{k}", rel_tol)]
    if isinstance(recorded, list) and isinstance(now, list):
        if len(now) != len(recorded):
            return [f"{path}: length {len(now)} != {len(recorded)}"]
        return [m for i, (a, b) in enumerate(zip(now, recorded)) for m in mismatches(a, b, f"{path}[{i}]", rel_tol)]
    if isinstance(recorded, float) and isinstance(now, float):
        close = math.isclose(now, recorded, rel_tol=rel_tol, abs_tol=0.0)
        return [] if close else [f"{path}: {now!r} != {recorded!r}"]
    return [] if type(now) is type(recorded) and now == recorded else [f"{path}: {now!r} != {recorded!r}"]


def curve_mismatches(now: dict[str, Any], recorded: dict[str, Any], name: str = "") -> list[str]:
    """Where a curve differs from the recorded one, as the module docstring says: every float of the rows up
    to :data:`COMPARED_UNTIL` to :data:`REL_TOL`, the :data:`EXACT` fields of every row to 1e-12, the other
    floats (later losses, evaluation returns) for being finite, and the structure exactly."""
    out = mismatches(len(now["train"]), len(recorded["train"]), f"{name}.train rows")
    for i, (a, b) in enumerate(zip(now["train"], recorded["train"])):
        path = f"{name}.train[{i}]"
        if b["env_step"] <= COMPARED_UNTIL:
            out += mismatches(a, b, path)
        elif a.keys() != b.keys():
            out.append(f"{path}: keys {sorted(a)} != {sorted(b)}")
        else:
            out += mismatches({k: a[k] for k in EXACT if k in b}, {k: b[k] for k in EXACT if k in b}, path, 1e-12)
            out += [f"{path}.{k}: {v!r}" for k, v in a.items() if isinstance(v, float) and not math.isfinite(v)]
    steps = lambda c: [(step, len(returns)) for step, returns in c["eval"]]  # noqa: E731
    out += mismatches(steps(now), steps(recorded), f"{name}.eval steps")
    out += [f"{name}.eval: {r!r}" for _, returns in now["eval"] for r in returns if not math.isfinite(r)]
    return out


def variants_table() -> dict[str, list[Any]]:
    """:data:`VARIANTS` as the fixture stores it (JSON lists)."""
    return {name: [algo, env, overrides] for name, (algo, env, overrides) in VARIANTS.items()}


def main(argv: list[str] | None = None) -> None:
    """Record the fixture (every variant), or with ``--add`` only the named variants into an existing one."""
    import argparse

    parser = argparse.ArgumentParser(description="Record the smoke-curve regression fixture.")
    parser.add_argument("out", type=Path, help="the fixture file to write")
    parser.add_argument("root", type=Path, nargs="?", default=Path(__file__).resolve().parents[2],
                        help="the checkout whose code is recorded (default: this one)")
    parser.add_argument("--add", nargs="+", metavar="NAME", choices=list(VARIANTS),
                        help="record only these variants into OUT, keeping its other curves")
    args = parser.parse_args(argv)
    root = args.root.resolve()
    commit = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True,
                            text=True, check=True).stdout.strip()
    names = args.add or list(VARIANTS)
    data = json.loads(args.out.read_text()) if args.add else {"curves": {}, "recorded_from_commit": {}}
    curves = {**data["curves"], **record_in_subprocess(root, names)}
    data.update({"how": "python tests/agents/smoke_curve.py OUT.json [ROOT] [--add NAME ...] (fresh process, "
                        "agents.runtime.configure(1))",
                 "variants": variants_table(), "chunks": list(CHUNKS),
                 "curves": {name: curves[name] for name in VARIANTS if name in curves},  # in VARIANTS' order
                 "recorded_from_commit": {**data["recorded_from_commit"], **{name: commit for name in names}}})
    from agents.atomic import atomic_write

    atomic_write(args.out, lambda f: f.write((json.dumps(data, indent=1) + "\n").encode()))


if __name__ == "__main__":
    main()
