"""How far a task is from symmetric under each element of a group: :func:`symmetry_gap`.

For an element ``g`` the gap compares two short rollouts from the same varied states ``s``: one from ``s``
with actions ``a_t``, and one from ``rho_obs(g) s`` with ``rho_act(g) a_t``. For a symmetry of the task the
second is the first seen in the transformed frame, so the *dynamics gap*
``max_t |s^g_t - rho_obs(g) s_t|`` and the *reward gap* ``max_t |r^g_t - r_t|`` are 0 up to float rounding;
for a broken element (e.g. a rotation that tilts gravity) they measure how broken it is, in the units of the
observation and of the reward.

``python -m gmdp_envs.gap_table`` prints the gaps of envs as a markdown table; the env docs show its output.
Numpy and the env only, like the rest of :mod:`gmdp_envs`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["SymmetryGap", "symmetry_gap"]


@dataclass(frozen=True)
class SymmetryGap:
    """The gaps of every element of one finite group of an env, in the group's element order.

    Attributes:
        group: the group's name.
        elements: ``(order, dim, dim)`` element matrices, identity first.
        exact: ``(order,)`` whether each element lies in the env's declared exact group.
        dynamics: ``(order,)`` max over states and steps of ``|s^g_t - rho_obs(g) s_t|`` (largest entry).
        reward: ``(order,)`` max over states and steps of ``|r^g_t - r_t|``.
        n_states: number of start states.
        horizon: steps per rollout.
    """

    group: str
    elements: np.ndarray
    exact: np.ndarray
    dynamics: np.ndarray
    reward: np.ndarray
    n_states: int
    horizon: int

    def worst(self, exact: bool) -> tuple[float, float]:
        """``(dynamics, reward)``: the largest gaps over the exact (``True``) or the broken elements; 0 if none."""
        mask = self.exact == exact
        if not mask.any():
            return 0.0, 0.0
        return float(self.dynamics[mask].max()), float(self.reward[mask].max())


def _positive_int(value: Any, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{what} must be a positive integer, got {value!r}")
    return int(value)


def _rollout(base: Any, state: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Observations after each step and the rewards of ``actions`` from ``state``."""
    base.reset(options={"state": state})
    obs, rewards = [], []
    for a in actions:
        o, r, *_ = base.step(a)
        obs.append(o)
        rewards.append(r)
    return np.asarray(obs, np.float64), np.asarray(rewards, np.float64)


def symmetry_gap(env: Any, group: str, n_states: int = 8, horizon: int = 10, seed: int = 0,
                 states: np.ndarray | None = None) -> SymmetryGap:
    """Equivariance error of the dynamics and of the reward of ``env`` under every element of ``group``.

    Start states: the env's initial states ``reset(seed=seed + i)``, each after ``i`` random steps (so
    later ones move), for ``i < n_states``, or the given ``states``; actions uniform in the action space
    (drawn from ``seed``), the same for every element. Each element's rollout starts at ``rho_obs(g) s``
    through ``reset(options={"state": ...})``, which every GMDP env supports. The reward gap is only as
    large as the rewards the rollouts see: far from a point mass's target, where the reward is ~0, it is ~0
    for every element. The env is reset (its episode is
    lost). A 0/1 reward (the reacher's) can flip where a step lands on its boundary to float rounding.

    Args:
        env: a GMDP env (``env.unwrapped.symmetry``); wrappers are bypassed.
        group: a finite group name of the env's symmetry (``symmetry.available_groups()``).
        n_states: number of start states.
        horizon: steps per rollout.
        seed: seeds the start states and the actions.
        states: ``(n, obs_dim)`` start states to use instead of drawing ``n_states`` (e.g. near the target).

    Raises:
        ValueError: an env without a symmetry, an unknown group, or a non-positive count.
    """
    base = env.unwrapped
    sym = getattr(base, "symmetry", None)
    if sym is None:
        raise ValueError("symmetry_gap needs an env with a symmetry (env.unwrapped.symmetry); this env has none")
    n_states = _positive_int(n_states, "n_states")
    horizon = _positive_int(horizon, "horizon")
    elements = sym.group(group).elements
    rng = np.random.default_rng(seed)
    low, high = base.action_space.low, base.action_space.high
    if states is not None:
        states = np.asarray(states, np.float64)
        if states.ndim != 2 or states.shape[1] != sym.obs_dim or len(states) == 0:
            raise ValueError(f"states must have shape (n >= 1, {sym.obs_dim}), got {states.shape}")
        starts = list(states)
    else:
        starts = []
        for i in range(n_states):
            obs, _ = base.reset(seed=seed + i)
            for a in rng.uniform(low, high, (i, len(low))):
                obs = base.step(a)[0]
            starts.append(np.asarray(obs, np.float64))
    plans = [rng.uniform(low, high, (horizon, len(low))) for _ in starts]
    dynamics, reward = np.zeros(len(elements)), np.zeros(len(elements))
    for state, actions in zip(starts, plans):
        ref_obs, ref_rew = _rollout(base, state, actions)
        for k, g in enumerate(elements):
            r_obs, r_act = sym.rho_obs(g), sym.rho_act(g)
            g_obs, g_rew = _rollout(base, r_obs @ state, actions @ r_act.T)
            dynamics[k] = max(dynamics[k], float(np.abs(g_obs - ref_obs @ r_obs.T).max()))
            reward[k] = max(reward[k], float(np.abs(g_rew - ref_rew).max()))
    exact = np.array([sym.is_exact_element(g) for g in elements])
    return SymmetryGap(str(group), elements, exact, dynamics, reward, len(starts), horizon)
