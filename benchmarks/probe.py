"""The equivariance columns of an evaluation: how far the trained policy is from equivariant.

After each evaluation the runner measures ``gmdp_envs.policy_equivariance`` of the agent's
``probe_policy`` (its deterministic eval-mode action; a planner with one fixed draw of noise, mapped with
the state) at a few states the evaluation visited, under the agent's own group (eq-tdmpc's ``group``, the
``augment`` group of tdmpc-aug / sac-aug) or, for an agent without one, the env's default group. The probe
draws from none of the agent's RNG streams, so the recorded returns are the same with and without it.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from agents.interface import Agent
from benchmarks.store import PROBE_COLUMNS

__all__ = ["VisitedStates", "pick_states", "probe"]


class VisitedStates(gym.Wrapper):
    """Keeps every observation ``reset`` and ``step`` return, until :meth:`clear`."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.states: list[np.ndarray] = []

    def clear(self) -> None:
        """Forget the states seen so far."""
        self.states = []

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        self.states.append(np.array(obs, copy=True))
        return obs, info

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        out = self.env.step(action)
        self.states.append(np.array(out[0], copy=True))
        return out


def pick_states(states: list[np.ndarray], n: int) -> np.ndarray:
    """``n`` of ``states`` evenly spaced in the order they were visited (all of them if there are fewer)."""
    if n <= 0 or not states:
        return np.empty((0, 0), dtype=np.float32)
    idx = np.unique(np.linspace(0, len(states) - 1, min(n, len(states))).round().astype(int))
    return np.stack([states[i] for i in idx])


def probe(agent: Agent, algo: str, env: gym.Env, states: np.ndarray, seed: int) -> dict[str, Any] | None:
    """The probe columns for ``agent`` (of algorithm ``algo``) at ``states``; None where it does not apply.

    It does not apply without states, or to an env without a symmetry.
    """
    import agents
    from agents.group_choice import default_group
    from gmdp_envs import policy_equivariance

    sym = getattr(env.unwrapped, "symmetry", None)
    if not len(states) or sym is None:
        return None
    field = agents.group_field(algo)
    group = (getattr(agent.config, field) if field else "") or default_group(sym)
    gap = policy_equivariance(agent.probe_policy(seed), sym, group, states, noise_frame=True)
    return dict(zip(PROBE_COLUMNS, (gap.mean, gap.max, gap.group)))
