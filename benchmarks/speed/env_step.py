"""Step time of each GMDP env against the bare dm_control step of the same task, in one process.

    python -m benchmarks.speed.env_step                 # all ids, table on stdout
    python -m benchmarks.speed.env_step --ids GMDP/PointMass2D-v0 --steps 5000

For the 2D ids the reference is ``dm_control.suite.load(domain, task).step``; for the 3D ids it is
the dm_control ``control.Environment`` of our own task (`gmdp_envs.point_mass_3d.balls`). Both get
the same pre-drawn actions; each repeat times one env and then the other, and the table keeps
the fastest repeat of each (the least disturbed by other processes). Target: ratio <= 1.5.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable, Sequence

import gymnasium as gym
import numpy as np

import gmdp_envs

TARGET_RATIO = 1.5
SUITE_TASKS = gmdp_envs.DM_CONTROL_SUITE_TASKS


def _dm_reference(env_id: str):
    """The bare dm_control environment of the same task as ``env_id``."""
    if env_id in SUITE_TASKS:
        from dm_control import suite

        domain, task = SUITE_TASKS[env_id]
        return suite.load(domain, task, task_kwargs={"random": 0})
    from gmdp_envs import point_mass_3d

    base = gym.make(env_id).unwrapped
    return point_mass_3d.balls(base.n_balls, base.target_size, random=0)


def _time_steps(step: Callable[[np.ndarray], object], reset: Callable[[], object],
                actions: np.ndarray, episode: int = 1000) -> float:
    """Seconds per step over ``actions`` (resets every ``episode`` steps, not timed)."""
    reset()
    total = 0.0
    for start in range(0, len(actions), episode):
        chunk = actions[start:start + episode]
        t0 = time.perf_counter()
        for a in chunk:
            step(a)
        total += time.perf_counter() - t0
        reset()
    return total / len(actions)


def measure(env_id: str, steps: int = 3000, repeats: int = 5, seed: int = 0) -> dict[str, float]:
    """Best-of-``repeats`` microseconds per step: dm_control, GMDP unwrapped, GMDP via gym.make."""
    if steps < 1 or repeats < 1:
        raise ValueError(f"steps and repeats must be >= 1, got steps={steps}, repeats={repeats}")
    made = gym.make(env_id)
    base = made.unwrapped
    dm_env = _dm_reference(env_id)
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1, 1, (steps, base.action_space.shape[0]))
    actions32 = actions.astype(np.float32)
    best = {"dm_control": np.inf, "gmdp": np.inf, "gmdp_make": np.inf}
    for _ in range(repeats):
        best["dm_control"] = min(best["dm_control"], _time_steps(dm_env.step, dm_env.reset, actions))
        best["gmdp"] = min(best["gmdp"], _time_steps(base.step, lambda: base.reset(seed=seed), actions32))
        best["gmdp_make"] = min(
            best["gmdp_make"], _time_steps(made.step, lambda: made.reset(seed=seed), actions32)
        )
    return {k: v * 1e6 for k, v in best.items()}


def format_table(rows: dict[str, dict[str, float]]) -> str:
    """Markdown table of the measurements and ratios."""
    lines = [
        "| id | dm_control (us/step) | GMDP unwrapped (us/step) | GMDP gym.make (us/step) | ratio | ratio gym.make |",
        "|---|---|---|---|---|---|",
    ]
    for env_id, r in rows.items():
        lines.append(
            f"| {env_id} | {r['dm_control']:.1f} | {r['gmdp']:.1f} | {r['gmdp_make']:.1f} | "
            f"{r['gmdp'] / r['dm_control']:.2f} | {r['gmdp_make'] / r['dm_control']:.2f} |"
        )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> dict[str, dict[str, float]]:
    """Measure the requested ids and print the table; returns the measurements."""
    p = argparse.ArgumentParser(description="GMDP env step time vs the bare dm_control step")
    p.add_argument("--ids", nargs="+", default=list(gmdp_envs.ENV_IDS), help="env ids (default: all)")
    p.add_argument("--steps", type=int, default=3000, help="timed steps per repeat (default 3000)")
    p.add_argument("--repeats", type=int, default=5, help="repeats, best kept (default 5)")
    args = p.parse_args(argv)
    unknown = [i for i in args.ids if i not in gmdp_envs.ENV_IDS]
    if unknown:
        p.error(f"unknown id(s) {unknown}; allowed: {', '.join(gmdp_envs.ENV_IDS)}")
    rows = {env_id: measure(env_id, args.steps, args.repeats) for env_id in args.ids}
    print(format_table(rows))
    worst = max(r["gmdp"] / r["dm_control"] for r in rows.values())
    print(f"\nworst ratio (unwrapped) {worst:.2f}; target <= {TARGET_RATIO}")
    return rows


if __name__ == "__main__":
    main()
