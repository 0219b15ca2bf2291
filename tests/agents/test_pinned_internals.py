"""The third-party internals the agents rely on, each by name: a test here fails naming the one that changed.

stable-baselines3 and Gymnasium offer no public way to continue a saved episode exactly (SB3's last
observation and counters, the time limit's step count), and SB3's buffers are extended through their
protected sampling hook; torch's few private entry points are used for speed and for telling eager calls
from transformed ones. pyproject pins SB3 and Gymnasium to the tested range (torch: the Makefile's
TORCH_SPEC). Each test checks what the agent relies on (the name exists and does what it is used for), so
an upgrade that renames or repurposes one fails here by name, not somewhere deep in a resume test.
"""

from __future__ import annotations

import inspect

import gymnasium as gym
import numpy as np
import pytest
import torch

import gmdp_envs  # noqa: F401
from agents import augmented_replay, sac

ENV = "GMDP/PointMass2D-v0"


def _model(max_episode_steps: int = 1000):
    from stable_baselines3 import SAC

    env = gym.make(ENV, max_episode_steps=max_episode_steps)
    return SAC("MlpPolicy", env, learning_starts=5, batch_size=8, buffer_size=500,
               policy_kwargs={"net_arch": [8]}, seed=0, verbose=0)


def test_the_adapters_declare_what_this_file_checks() -> None:
    assert sac.SB3_INTERNALS == ("_last_obs", "_n_updates", "_episode_num")
    assert sac.GYMNASIUM_INTERNALS == ("TimeLimit._elapsed_steps",)
    assert augmented_replay.SB3_INTERNALS == ("ReplayBuffer._get_samples", "BaseBuffer._normalize_obs",
                                              "BaseBuffer._normalize_reward")


def test_sb3_last_obs_is_where_learn_continues_from() -> None:
    """``_last_obs``: the observation SB3's next ``learn(reset_num_timesteps=False)`` acts from."""
    model = _model()
    model.learn(3)
    start = np.full((1, 4), 0.125, dtype=np.float32)
    model._last_obs = start
    model.learn(1, reset_num_timesteps=False)
    stored = model.replay_buffer.observations[model.replay_buffer.pos - 1]
    assert np.array_equal(stored, start), "SB3 no longer continues from model._last_obs"


def test_sb3_counters_are_the_logged_ones() -> None:
    """``_n_updates`` (logged as train/n_updates) and ``_episode_num`` (episodes finished) are SB3's counters."""
    model = _model(max_episode_steps=10)
    assert (model._n_updates, model._episode_num) == (0, 0)
    model.learn(25)
    assert model._episode_num == 2, "SB3's _episode_num no longer counts finished episodes"
    assert model._n_updates == 25 - 5 and model.logger.name_to_value["train/n_updates"] == model._n_updates, (
        "SB3's _n_updates is no longer the update count it logs")


def test_sb3_replay_buffer_hooks() -> None:
    """``ReplayBuffer.sample`` goes through ``_get_samples``, which normalizes with the two ``_normalize_*``."""
    from stable_baselines3.common.buffers import BaseBuffer, ReplayBuffer

    for name in augmented_replay.SB3_INTERNALS:
        cls_name, attr = name.split(".")
        assert callable(getattr({"ReplayBuffer": ReplayBuffer, "BaseBuffer": BaseBuffer}[cls_name], attr, None)), name
    assert "self._get_samples(" in inspect.getsource(ReplayBuffer.sample), "ReplayBuffer.sample: _get_samples"
    source = inspect.getsource(ReplayBuffer._get_samples)
    assert "self._normalize_obs(" in source and "self._normalize_reward(" in source, "ReplayBuffer._get_samples"


def test_gymnasium_time_limit_counts_in_elapsed_steps() -> None:
    """``TimeLimit._elapsed_steps``: setting it moves the truncation, as restoring an episode needs."""
    env = gym.make(ENV, max_episode_steps=10)
    env.reset(seed=0)
    limit = env
    while not isinstance(limit, gym.wrappers.TimeLimit):
        limit = limit.env
    assert limit._elapsed_steps == 0, "gymnasium's TimeLimit no longer counts in _elapsed_steps"
    limit._elapsed_steps = 9
    assert env.step(env.action_space.sample())[3] is True, "TimeLimit._elapsed_steps no longer decides truncation"


def test_torch_private_entry_points() -> None:
    """``torch._foreach_lerp_`` (the EMA of the target), ``torch._C._functorch.is_functorch_wrapped_tensor``
    (the fourier kernels run only on plain tensors), ``torch._functorch.config`` (compiled backward)."""
    a, b = [torch.zeros(2)], [torch.ones(2)]
    torch._foreach_lerp_(a, b, 0.25)
    assert torch.equal(a[0], torch.full((2,), 0.25)), "torch._foreach_lerp_"
    wrapped = torch._C._functorch.is_functorch_wrapped_tensor
    seen = []
    torch.func.vmap(lambda t: seen.append(wrapped(t)) or t)(torch.zeros(3, 2))
    assert wrapped(torch.zeros(1)) is False and seen == [True], "torch._C._functorch.is_functorch_wrapped_tensor"
    assert callable(getattr(torch._functorch.config, "patch", None)), "torch._functorch.config.patch"


def test_the_checks_can_fail() -> None:
    """The controls: without setting ``_last_obs`` SB3 continues from its own observation, and an unchanged
    ``_elapsed_steps`` does not truncate."""
    model = _model()
    model.learn(3)
    model.learn(1, reset_num_timesteps=False)
    assert not np.array_equal(model.replay_buffer.observations[model.replay_buffer.pos - 1],
                              np.full((1, 4), 0.125, dtype=np.float32))
    env = gym.make(ENV, max_episode_steps=10)
    env.reset(seed=0)
    assert env.step(env.action_space.sample())[3] is False
