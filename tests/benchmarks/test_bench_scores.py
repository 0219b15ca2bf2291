"""The score scale of an env: its declared maximum return (GMDP: return / 1000), else raw returns."""

from __future__ import annotations

import gymnasium as gym
import pytest

import gmdp_envs
from benchmarks.scores import RAW, max_return, max_return_of, score_unit


@pytest.mark.parametrize("env_id", gmdp_envs.ENV_IDS)
def test_every_gmdp_task_declares_a_maximum_return_of_1000(env_id: str) -> None:
    assert max_return(gym.make(env_id)) == 1000.0 == max_return_of(env_id)
    assert score_unit(max_return(gym.make(env_id))) == "return / 1000"


def test_the_maximum_follows_the_time_limit_and_other_envs_are_raw() -> None:
    assert max_return(gym.make("GMDP/PointMass2D-v0", max_episode_steps=250)) == 250.0
    # Gymnasium's own envs declare no reward bound: raw returns, labelled so.
    assert max_return(gym.make("MountainCarContinuous-v0")) is None
    assert score_unit(None) == RAW == "raw return"
    assert max_return_of("no_such_module:Gone-v0") is None  # cannot be made here: raw as well
