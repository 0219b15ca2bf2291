"""The interface every agent of ``agents.make`` / ``agents.load`` has, as a ``typing.Protocol``.

Code that drives agents (the ``gmdp-bench`` harness, a user's script) types against :class:`Agent`
instead of a class: tdmpc, eq-tdmpc and sac all satisfy it, and so can an agent written elsewhere.
``isinstance(obj, Agent)`` checks that the members exist (``runtime_checkable``), not their signatures.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import gymnasium as gym
import numpy as np

__all__ = ["Agent"]


@runtime_checkable
class Agent(Protocol):
    """A trainable agent: learns in an env in chunks, acts, evaluates, saves its complete training state."""

    #: The resolved config dataclass the agent was built from (preset, seed, device and the algorithm's fields).
    config: Any

    @property
    def env_steps(self) -> int:
        """Environment steps trained so far (counting action repeat)."""

    def learn(self, env: gym.Env, n_env_steps: int, log: Callable[[dict], None] | None = None) -> None:
        """Train ``n_env_steps`` more env steps, continuing exactly where the last call (or the checkpoint)
        stopped; ``log`` receives a dict of metrics at every episode end (and more often if configured)."""

    def act(self, obs: Any, eval_mode: bool = True, first_step: bool = False) -> np.ndarray:
        """The action for ``obs`` (eval mode: the deterministic policy); never changes training."""

    def evaluate(self, env: gym.Env, n_episodes: int, seed: int) -> list[float]:
        """Returns of ``n_episodes`` eval-mode episodes (env reset seeds seed, seed+1, ...); training is not
        affected."""

    def probe_policy(self, seed: int) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
        """The eval-mode policy with its randomness fixed by ``seed``, as ``policy(obs, rho_act)`` for
        ``gmdp_envs.policy_equivariance(noise_frame=True)``."""

    def param_counts(self) -> dict[str, int]:
        """Parameters per network, and their ``total``."""

    def save(self, path: str | Path) -> None:
        """Write the complete training state to ``path`` atomically (``agents.load`` reads it)."""
