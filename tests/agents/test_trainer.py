"""agents.trainer: the one evaluation loop (shared by tdmpc, eq-tdmpc and sac) and the env bookkeeping."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import agents
import gmdp_envs  # noqa: F401
from agents import trainer

ENV = "GMDP/PointMass2D-v0"


class Counter(gym.Env):
    """Reward 1 per step; records every action; ends after ``end`` steps (terminated) if given."""

    observation_space = gym.spaces.Box(-np.inf, np.inf, (1,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def __init__(self, end: int | None = None) -> None:
        self.end, self.t, self.actions, self.seeds = end, 0, [], []

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        self.seeds.append(seed)
        return np.zeros(1, np.float32), {}

    def step(self, action):
        self.t += 1
        self.actions.append(float(action[0]))
        return np.full(1, self.t, np.float32), 1.0, self.end is not None and self.t >= self.end, False, {}


def test_evaluate_holds_actions_counts_steps_and_seeds_each_episode() -> None:
    env, calls = Counter(), []

    def policy(obs, first):
        calls.append(first)
        return np.array([len(calls)], np.float32)

    returns = trainer.evaluate(env, policy, 2, seed=7, max_steps=10, action_repeat=4)
    assert returns == [10.0, 10.0]  # cut at max_steps, inside the third held action
    assert env.seeds == [7, 8]
    assert calls == [True, False, False] * 2  # the policy learns where each episode starts
    assert env.actions[:10] == [1.0] * 4 + [2.0] * 4 + [3.0] * 2
    # An env that terminates earlier ends the episode there, also inside a held action.
    assert trainer.evaluate(Counter(end=5), policy, 1, seed=0, max_steps=10, action_repeat=4) == [5.0]
    with pytest.raises(ValueError, match="n_episodes must be >= 1, got 0"):
        trainer.evaluate(env, policy, 0, seed=0, max_steps=10)


def test_evaluate_marks_the_training_env_stale_and_no_other() -> None:
    link, train_env, other = trainer.EnvLink(), Counter(), Counter()
    link.bind(train_env)
    trainer.evaluate(other, lambda obs, first: np.zeros(1, np.float32), 1, seed=0, max_steps=3, link=link)
    assert link.is_current(train_env) and not link.is_current(other)
    trainer.evaluate(train_env, lambda obs, first: np.zeros(1, np.float32), 1, seed=0, max_steps=3, link=link)
    assert not link.is_current(train_env)
    link.bind(train_env)
    assert link.is_current(train_env)


@pytest.mark.parametrize("algo,overrides", [("tdmpc", {}), ("sac", {}),
                                            ("eq-tdmpc", {"group": "D4", "backend": "fourier"})])
def test_every_agent_evaluates_through_the_one_evaluate(algo, overrides, monkeypatch) -> None:
    agent = agents.make(algo, gym.make(ENV, max_episode_steps=20), preset="smoke", **overrides)
    expected = agent.evaluate(gym.make(ENV, max_episode_steps=20), 2, seed=3)
    seen = []
    shared = trainer.evaluate

    def spy(env, policy, n_episodes, seed, **kwargs):
        seen.append((n_episodes, seed, kwargs["max_steps"], kwargs.get("action_repeat", 1)))
        return shared(env, policy, n_episodes, seed, **kwargs)

    monkeypatch.setattr(trainer, "evaluate", spy)
    assert agent.evaluate(gym.make(ENV, max_episode_steps=20), 2, seed=3) == expected
    assert seen == [(2, 3, 20, getattr(agent.config, "action_repeat", 1))]
