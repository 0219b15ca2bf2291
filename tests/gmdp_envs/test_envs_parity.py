"""The 2D tasks ARE dm_control's: same initial states, observations (after encoding) and rewards.

Side by side with ``dm_control.suite.load`` (and, for the 3D task, with its own dm_control
``control.Environment``), for the same seeds, states and actions over full episodes.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from dm_control import suite
from gymnasium.utils import seeding

import gmdp_envs
from gmdp_envs import point_mass_3d
from gmdp_envs.reacher import encode_observation as encode_reacher

N_STEPS = 1000

SUITE_TASKS = gmdp_envs.DM_CONTROL_SUITE_TASKS


def _encode(domain: str, dm_obs) -> np.ndarray:
    if domain == "reacher":
        return encode_reacher(dm_obs)
    return np.concatenate([dm_obs["position"], dm_obs["velocity"]]).astype(np.float32)


def _dm_seed(seed: int) -> int:
    """The seed the env gives the dm_control task's RandomState on its first reset(seed=seed)."""
    rng, _ = seeding.np_random(seed)
    return int(rng.integers(0, 2**32))


def _actions(n_act: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    a = rng.uniform(-1, 1, (N_STEPS, n_act))
    a[::7] *= 1.5  # now and then outside the box, to compare dm_control's own clamping too
    return a


@pytest.mark.parametrize("env_id", sorted(SUITE_TASKS))
@pytest.mark.parametrize("seed", [0, 7])
def test_same_episode_as_dm_control_suite(env_id: str, seed: int) -> None:
    domain, task = SUITE_TASKS[env_id]
    env = gym.make(env_id).unwrapped
    dm_env = suite.load(domain, task, task_kwargs={"random": _dm_seed(seed)})
    obs, _ = env.reset(seed=seed)
    ts = dm_env.reset()
    np.testing.assert_array_equal(obs, _encode(domain, ts.observation))
    for a in _actions(env.action_space.shape[0], seed):
        obs, r, *_ = env.step(a)
        ts = dm_env.step(a)
        np.testing.assert_array_equal(obs, _encode(domain, ts.observation))
        assert r == ts.reward
    assert ts.last(), "dm_control's episode is 1000 steps, like the GMDP TimeLimit"
    # The states really moved (the comparison was not between two frozen envs).
    assert np.abs(obs - _encode(domain, dm_env.reset().observation)).max() > 1e-3


@pytest.mark.parametrize("env_id", sorted(SUITE_TASKS))
def test_state_reset_matches_dm_control_from_the_same_state(env_id: str) -> None:
    """reset(options={"state": encoded dm obs}) puts our physics where dm_control's is."""
    domain, task = SUITE_TASKS[env_id]
    env = gym.make(env_id).unwrapped
    dm_env = suite.load(domain, task, task_kwargs={"random": 3})
    dm_env.reset()
    for a in _actions(env.action_space.shape[0], 3)[:50]:
        ts = dm_env.step(a)
    state = _encode(domain, ts.observation)
    obs, _ = env.reset(options={"state": state})
    np.testing.assert_allclose(obs, state, atol=1e-7)
    # Continue both from the same float64 state: identical from then on.
    dm_env.physics.set_state(env.physics.get_state())
    dm_env.physics.model.geom_pos[:] = env.physics.model.geom_pos
    dm_env.physics.forward()
    for a in _actions(env.action_space.shape[0], 4)[:200]:
        obs, r, *_ = env.step(a)
        ts = dm_env.step(a)
        np.testing.assert_array_equal(obs, _encode(domain, ts.observation))
        assert r == ts.reward


@pytest.mark.parametrize("n_balls,target_size", [(1, 0.03), (3, 0.02)])
def test_3d_env_matches_its_dm_control_environment(n_balls: int, target_size: float) -> None:
    env = gym.make("GMDP/PointMass3D-v0", n_balls=n_balls, target_size=target_size).unwrapped
    dm_env = point_mass_3d.balls(n_balls, target_size, random=_dm_seed(1))
    obs, _ = env.reset(seed=1)
    ts = dm_env.reset()
    flat = lambda o: np.concatenate(list(o.values())).astype(np.float32)  # noqa: E731
    np.testing.assert_array_equal(obs, flat(ts.observation))
    for a in _actions(3 * n_balls, 1):
        obs, r, *_ = env.step(a)
        ts = dm_env.step(a)
        np.testing.assert_array_equal(obs, flat(ts.observation))
        assert r == ts.reward
    assert ts.last()
    assert env.physics.model.geom_size[env.physics.model.name2id("target", "geom"), 0] == target_size
