"""A stable-baselines3 replay buffer that augments every sampled batch with an env's symmetry.

Works with any SB3 off-policy algorithm (SAC, TD3, DDPG, ...) on a flat Box observation space::

    from stable_baselines3 import SAC
    from agents.augmented_replay import AugmentedReplayBuffer

    model = SAC("MlpPolicy", env, replay_buffer_class=AugmentedReplayBuffer,
                replay_buffer_kwargs={"symmetry": env.unwrapped.symmetry, "group": "O"})

Every sampled transition ``(s, a, r, s', done)`` is replaced by ``(rho_S(g) s, rho_A(g) a, r, rho_S(g) s',
done)`` with ``g`` drawn uniformly and independently per transition. The stored data stay as collected.
For an exact group (``symmetry.is_exact(group)``) the transformed transitions are transitions of the same
MDP; an inexact one warns. A rotated action may leave the action box (e.g. a diagonal corner under the
icosahedral group): it is kept as it is, since the env's dynamics commute with the group for any action.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np
import stable_baselines3
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from stable_baselines3.common.vec_env import VecNormalize

from agents.group_choice import AUGMENT_CONSEQUENCE, require_symmetry, resolve_group

__all__ = ["AugmentedReplayBuffer"]

#: SB3's protected hooks this buffer overrides or calls: the sampling hook its subclasses override (as SB3's
#: own HerReplayBuffer does) and the normalization it applies. pyproject pins SB3 to the tested range;
#: tests/agents/test_pinned_internals.py fails naming any of them that changes.
SB3_INTERNALS = ("ReplayBuffer._get_samples", "BaseBuffer._normalize_obs", "BaseBuffer._normalize_reward")
# SB3 builds the buffer on the user's behalf: the inexact-group warning points past its frames.
_SB3_DIR = os.path.dirname(os.path.abspath(stable_baselines3.__file__)) + os.sep


class AugmentedReplayBuffer(ReplayBuffer):
    """SB3's :class:`~stable_baselines3.common.buffers.ReplayBuffer`, each sampled batch transformed by group elements.

    SB3 passes ``buffer_size``, ``observation_space``, ``action_space``, ``device``, ``n_envs``,
    ``optimize_memory_usage`` and ``handle_timeout_termination``, as to its own ``ReplayBuffer``.

    Args:
        symmetry: the env's :class:`gmdp_envs.GeometricSymmetry` (``env.unwrapped.symmetry``).
        group: a finite group name of ``symmetry`` or ``"auto"`` (the default group: D8 or the largest exact
            D_N in 2D, I in 3D); the resolved name is kept in :attr:`group`.

    The elements are drawn from numpy's global RNG, as SB3 draws the batch indices, so seeding the
    algorithm (``seed=``) makes the augmentation reproducible too. A group of one element draws nothing:
    the buffer then samples exactly what SB3's own buffer samples. Observations are transformed before any
    ``VecNormalize`` scaling (its statistics are per coordinate); SB3 stores actions rescaled to [-1, 1], so
    the action space must be a box centred on 0 with one bound for every coordinate.
    """

    def __init__(self, buffer_size: int, observation_space: spaces.Space, action_space: spaces.Space,
                 device: th.device | str = "auto", n_envs: int = 1, optimize_memory_usage: bool = False,
                 handle_timeout_termination: bool = True, *, symmetry: Any, group: str = "auto") -> None:
        if not (isinstance(observation_space, spaces.Box) and len(observation_space.shape) == 1):
            raise ValueError(f"AugmentedReplayBuffer needs a flat Box observation space, got {observation_space}")
        if not (isinstance(action_space, spaces.Box) and len(action_space.shape) == 1):
            raise ValueError(f"AugmentedReplayBuffer needs a flat Box action space, got {action_space}")
        high = np.asarray(action_space.high, dtype=np.float64)
        if not (np.array_equal(action_space.low, -high) and np.all(high == high.flat[0])):
            raise ValueError("AugmentedReplayBuffer needs an action box centred on 0 with equal bounds "
                             f"(SB3 stores rescaled actions), got {action_space}")
        require_symmetry(symmetry, observation_space.shape[0], action_space.shape[0], "AugmentedReplayBuffer")
        super().__init__(buffer_size, observation_space, action_space, device=device, n_envs=n_envs,
                         optimize_memory_usage=optimize_memory_usage,
                         handle_timeout_termination=handle_timeout_termination)
        #: The resolved group name.
        self.group: str = resolve_group(symmetry, group, consequence=AUGMENT_CONSEQUENCE, skip_dirs=(_SB3_DIR,))
        #: Its stacked matrices (:class:`gmdp_envs.GroupMatrices`).
        self.matrices = symmetry.group_matrices(self.group)

    def sample_elements(self, n: int) -> np.ndarray:
        """``n`` element indices, uniform (numpy's global RNG); all 0 without a draw for a one-element group."""
        order = self.matrices.order
        return np.random.randint(order, size=n) if order > 1 else np.zeros(n, dtype=np.int64)

    def _get_samples(self, batch_inds: np.ndarray, env: VecNormalize | None = None) -> ReplayBufferSamples:
        raw = super()._get_samples(batch_inds, env=None)  # as stored: transform first, normalize after
        obs, actions, next_obs = self.matrices.transform(
            self.sample_elements(len(batch_inds)), raw.observations.cpu().numpy(), raw.actions.cpu().numpy(),
            raw.next_observations.cpu().numpy())
        rewards = raw.rewards if env is None else self.to_torch(self._normalize_reward(raw.rewards.cpu().numpy(), env))
        return raw._replace(observations=self.to_torch(self._normalize_obs(obs, env)),
                            actions=self.to_torch(actions),
                            next_observations=self.to_torch(self._normalize_obs(next_obs, env)),
                            rewards=rewards)
