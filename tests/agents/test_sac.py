"""SB3 SAC behind the agents interface: smoke training, chunked learning, save/load with its buffer."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import agents
import gmdp_envs  # noqa: F401

ENV = "GMDP/PointMass2D-v0"


def test_sac_learns_in_chunks_saves_and_resumes_exactly(tmp_path) -> None:
    env = gym.make(ENV)
    agent = agents.make("sac", env, preset="smoke", seed=0, learning_starts=150, batch_size=16)
    rows: list[dict] = []
    agent.learn(env, 120, log=rows.append)
    agent.learn(env, 80, log=rows.append)
    assert agent.env_steps == 200 and agent.model.replay_buffer.size() == 200
    assert agent.config.preset == "smoke" and agent.param_counts()["total"] > 0

    path = tmp_path / "sac.pt"
    agent.save(path)
    loaded = agents.load(path, gym.make(ENV))
    assert loaded.env_steps == 200 and loaded.model.replay_buffer.size() == 200
    obs = np.zeros(4, np.float32)
    assert np.array_equal(agent.act(obs), loaded.act(obs))

    # Both continue into fresh envs restored to the saved mid-episode state: identical training.
    agent.learn(gym.make(ENV), 100)
    loaded.config.log_every = 50
    more: list[dict] = []
    loaded.learn(gym.make(ENV), 100, log=more.append)
    assert np.array_equal(agent.act(obs), loaded.act(obs))
    assert [r["env_step"] for r in more] == [250, 300]
    assert all(np.isfinite(r["actor_loss"]) and np.isfinite(r["critic_loss"]) for r in more)

    returns = agent.evaluate(gym.make(ENV), 1, seed=5)
    assert len(returns) == 1 and 0 <= returns[0] <= 1000
    assert returns == loaded.evaluate(gym.make(ENV), 1, seed=5)


def test_sac_logs_episodes() -> None:
    env = gym.make(ENV)
    agent = agents.make("sac", env, preset="smoke", seed=1, learning_starts=10**6)  # random actions: quick
    rows: list[dict] = []
    agent.learn(env, 1500, log=rows.append)
    eps = [r for r in rows if "episode_return" in r]
    assert [(r["env_step"], r["episode_length"]) for r in eps] == [(1000, 1000)]
    assert agent.env_steps == 1500 and agent._episode["obs"] is not None and len(agent._episode["rewards"]) == 500


def test_sac_config_errors() -> None:
    env = gym.make(ENV)
    with pytest.raises(ValueError, match="action_repeat must be 1"):
        agents.make("sac", env, preset="smoke", action_repeat=4)
    with pytest.raises(ValueError, match="net_arch"):
        agents.make("sac", env, preset="smoke", net_arch="big")
    with pytest.raises(ValueError, match="unknown override 'gama'"):
        agents.make("sac", env, preset="smoke", gama=0.9)
