"""A short smoke-preset training curve of tdmpc and eq-tdmpc (fourier, O), recorded as a regression fixture.

``python tests/agents/smoke_curve.py OUT.json`` records it in a fresh process under the CPU runtime
settings training runs with (``agents.runtime.configure(1)``: one torch thread, denormals flushed, freed
memory kept); ``test_smoke_curve.py`` reruns it and compares every number exactly, so a change that moves
any random stream or any floating-point result of training is caught.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

ENV = "GMDP/PointMass3D-1ball-v0"
# name -> (algo, overrides): the smoke preset, with a log row every 25 agent steps.
VARIANTS: dict[str, tuple[str, dict[str, Any]]] = {
    "tdmpc": ("tdmpc", {}),
    "eq-tdmpc-fourier-O": ("eq-tdmpc", {"group": "O", "backend": "fourier"}),
}
CHUNKS = (600, 600)  # env steps learned before each evaluation (400 of random actions come first)
LOGGED = ("env_step", "agent_step", "n_updates", "consistency_loss", "reward_loss", "value_loss", "pi_loss",
          "total_loss", "weighted_loss", "grad_norm", "horizon", "std_floor", "episode_return")


def curve(name: str) -> dict[str, Any]:
    """Train variant ``name`` for ``CHUNKS``; its log rows (timings left out) and its eval returns."""
    import gymnasium as gym
    import gmdp_envs  # noqa: F401  (registers the envs)

    import agents

    algo, overrides = VARIANTS[name]
    env, eval_env = gym.make(ENV), gym.make(ENV)
    env.reset(seed=0)
    agent = agents.make(algo, env, preset="smoke", seed=0, log_every=25, **overrides)
    rows: list[dict[str, Any]] = []
    evals: list[list[Any]] = []
    for n in CHUNKS:
        agent.learn(env, n, log=lambda d: rows.append({k: d[k] for k in LOGGED if k in d}))
        evals.append([agent.env_steps, agent.evaluate(eval_env, 1, seed=agent.env_steps)])
    return {"train": rows, "eval": evals}


def record() -> dict[str, Any]:
    """Every variant's curve, under the runtime settings of a training run (changes this process)."""
    from agents import runtime

    runtime.configure(1)
    return {name: curve(name) for name in VARIANTS}


def record_in_subprocess(root: Path) -> dict[str, Any]:
    """:func:`record` in a fresh interpreter importing the code under ``root``."""
    code = "import json, sys; sys.path[:0] = [sys.argv[1], sys.argv[2]]; import smoke_curve; " \
           "print(json.dumps(smoke_curve.record()))"
    out = subprocess.run([sys.executable, "-c", code, str(root), str(Path(__file__).parent)], check=True,
                         capture_output=True, text=True, env={**os.environ},
                         timeout=900)
    return json.loads(out.stdout.strip().splitlines()[-1])


if __name__ == "__main__":
    root = Path(__file__).resolve().parents[2]
    commit = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True,
                            text=True).stdout.strip()
    data = {"recorded_from_commit": commit,
            "how": "python tests/agents/smoke_curve.py OUT.json (fresh process, agents.runtime.configure(1))",
            "env": ENV, "chunks": list(CHUNKS), "curves": record_in_subprocess(root)}
    Path(sys.argv[1]).write_text(json.dumps(data, indent=1) + "\n")
