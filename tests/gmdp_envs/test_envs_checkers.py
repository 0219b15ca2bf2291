"""Third-party checkers (Gymnasium, stable-baselines3), headless rendering and vector envs."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env

import gmdp_envs

IDS = gmdp_envs.ENV_IDS


# Velocities are unbounded, so the observation Box is honestly (-inf, inf): Gymnasium's hint is moot.
@pytest.mark.filterwarnings("ignore:.*Box observation space (minimum|maximum) value")
@pytest.mark.parametrize("env_id", IDS)
def test_gymnasium_check_env(env_id: str) -> None:
    # On env.unwrapped with the render check skipped: a spec'd env with "human" would abort headless.
    gym_check_env(gym.make(env_id).unwrapped, skip_render_check=True)


@pytest.mark.parametrize("env_id", ["GMDP/PointMass2D-v0", "GMDP/Reacher-hard-v0", "GMDP/PointMass3D-3ball-v0"])
def test_sb3_check_env(env_id: str) -> None:
    sb3_env_checker = pytest.importorskip("stable_baselines3.common.env_checker")
    import warnings

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sb3_env_checker.check_env(gym.make(env_id), warn=True)
    # SB3 warns about anything it dislikes (spaces, dtypes, bounds); our spaces should pass silently.
    messages = [str(w.message) for w in caught if "stable_baselines3" in (w.filename or "")]
    assert not messages, messages


@pytest.mark.parametrize("env_id", IDS)
def test_rgb_array_frame_is_not_blank(env_id: str) -> None:
    env = gym.make(env_id, render_mode="rgb_array", width=64, height=48)
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (48, 64, 3) and frame.dtype == np.uint8
    assert frame.std() > 5.0, "blank frame"
    env.close()


def test_frames_larger_than_the_default_framebuffer_render() -> None:
    # MuJoCo's default offscreen framebuffer is 640 x 480; the env enlarges it to the requested size.
    env = gym.make("GMDP/PointMass3D-1ball-v0", render_mode="rgb_array", width=960, height=720)
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (720, 960, 3) and frame.std() > 5.0
    assert env.unwrapped.physics.model.vis.global_.offwidth == 960
    env.close()
    # control: the same physics without the env's enlargement refuses that size
    small = gym.make("GMDP/PointMass3D-1ball-v0").unwrapped.physics
    with pytest.raises(ValueError, match="offwidth|framebuffer|width"):
        small.render(height=720, width=960)


def test_render_without_mode_returns_none() -> None:
    env = gym.make("GMDP/PointMass2D-v0").unwrapped
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert env.render() is None


def test_rendered_frame_follows_the_state() -> None:
    env = gym.make("GMDP/PointMass2D-v0", render_mode="rgb_array", width=64, height=64).unwrapped
    env.reset(options={"state": [0.2, 0.2, 0.0, 0.0]})
    a = env.render().astype(int)
    env.reset(options={"state": [-0.2, -0.2, 0.0, 0.0]})
    b = env.render().astype(int)
    assert np.abs(a - b).max() > 50


@pytest.mark.parametrize("mode", ["sync", "async"])
def test_make_vec_exposes_symmetry(mode: str) -> None:
    envs = gym.make_vec("GMDP/Reacher-easy-v0", num_envs=2, vectorization_mode=mode)
    try:
        obs, _ = envs.reset(seed=[0, 1])
        assert obs.shape == (2, 8) and obs.dtype == np.float32
        assert not np.allclose(obs[0], obs[1])
        for _ in range(3):
            obs, rew, term, trunc, _ = envs.step(envs.action_space.sample())
        assert obs.shape == (2, 8) and rew.shape == (2,)
        syms = envs.get_attr("symmetry")
        assert len(syms) == 2
        assert all(s.exact_group == "O(2)" and s.obs_dim == 8 for s in syms)
        assert syms[0] == gym.make("GMDP/Reacher-easy-v0").unwrapped.symmetry
    finally:
        envs.close()
