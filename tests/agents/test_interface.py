"""The one interface of every agent: names, presets, config errors, save/load dispatch."""

from __future__ import annotations

import gymnasium as gym
import pytest
import torch

import agents
import gmdp_envs  # noqa: F401

ENV = "GMDP/PointMass2D-v0"


def test_names() -> None:
    assert agents.ALGOS == ("tdmpc", "eq-tdmpc", "sac", "tdmpc-aug", "sac-aug")
    assert agents.PRESETS == ("paper", "cpu", "demo", "smoke")
    for algo in agents.ALGOS:  # presets are shared by name: every agent defines every one
        assert tuple(agents.agent_class(algo).PRESETS) == agents.PRESETS, algo
    fields = agents.config_fields("tdmpc")
    assert {"preset", "seed", "action_repeat", "horizon", "num_samples", "mlp_dim"} <= set(fields)
    assert "net_arch" in agents.config_fields("sac")
    assert agents.algo_name(agents.agent_class("tdmpc")) == "tdmpc"
    # The augmentation variants are tdmpc and sac with their group field set (saved under those names).
    assert agents.agent_class("tdmpc-aug") is agents.agent_class("tdmpc")
    assert agents.config_fields("sac-aug") == agents.config_fields("sac")
    assert [agents.group_field(a) for a in agents.ALGOS] == [None, "group", None, "augment", "augment"]


@pytest.mark.parametrize("algo", ["tdmpc", "sac"])
def test_make_records_preset_seed_and_coerced_overrides(algo: str) -> None:
    agent = agents.make(algo, gym.make(ENV), preset="smoke", seed=7, batch_size="24")
    assert agent.config.preset == "smoke" and agent.config.seed == 7 and agent.config.batch_size == 24
    assert agent.env_steps == 0


def test_make_errors_list_the_allowed_values() -> None:
    env = gym.make(ENV)
    with pytest.raises(ValueError, match="unknown algo 'ppo'; allowed: tdmpc, eq-tdmpc, sac"):
        agents.make("ppo", env)
    with pytest.raises(ValueError, match="unknown preset 'huge'; allowed: paper, cpu, demo, smoke"):
        agents.make("tdmpc", env, preset="huge")
    with pytest.raises(ValueError, match="unknown override 'horizn'.*valid names:.*horizon"):
        agents.make("tdmpc", env, preset="smoke", horizn=3)
    with pytest.raises(ValueError, match="batch_size: expected an int"):
        agents.make("tdmpc", env, preset="smoke", batch_size="many")
    with pytest.raises(ValueError, match="unknown algo"):
        agents.config_fields("ppo")


def test_same_seed_same_agent_different_seed_different_agent() -> None:
    env = gym.make(ENV)
    a = agents.make("tdmpc", env, preset="smoke", seed=0)
    b = agents.make("tdmpc", env, preset="smoke", seed=0)
    c = agents.make("tdmpc", env, preset="smoke", seed=1)
    w = "components.encoder.0.weight"
    assert torch.equal(a.model.state_dict()[w], b.model.state_dict()[w])
    assert not torch.equal(a.model.state_dict()[w], c.model.state_dict()[w])


def test_load_dispatches_on_the_saved_algo(tmp_path) -> None:
    env = gym.make(ENV)
    agent = agents.make("tdmpc", env, preset="smoke", seed=0, seed_steps=10**6)
    agent.learn(env, 40)
    agent.save(tmp_path / "a.pt")
    back = agents.load(tmp_path / "a.pt", env)
    assert type(back) is type(agent) and back.env_steps == 40 and back.config == agent.config
    torch.save({"weights": torch.zeros(1)}, tmp_path / "b.pt")
    with pytest.raises(ValueError, match="not an agent checkpoint"):
        agents.load(tmp_path / "b.pt", env)
