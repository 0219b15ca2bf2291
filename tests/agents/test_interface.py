"""The one interface of every agent: the Agent protocol, names, presets, config errors, save/load dispatch."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

import agents
import gmdp_envs  # noqa: F401
from agents.checkpoint import CheckpointError
from agents.interface import Agent

ENV = "GMDP/PointMass2D-v0"
# Every registered algorithm (tdmpc-aug / sac-aug are tdmpc / sac), at its cheapest.
ALGO_OVERRIDES = [("tdmpc", {}), ("sac", {}), ("eq-tdmpc", {"group": "D4", "backend": "fourier"})]


@pytest.mark.parametrize("algo,overrides", ALGO_OVERRIDES)
def test_every_agent_satisfies_the_agent_protocol(algo, overrides) -> None:
    agent = agents.make(algo, gym.make(ENV), preset="smoke", **overrides)
    assert isinstance(agent, Agent)
    # Control: the check fails for an object that lacks one member of the protocol.
    members = [m for m in [*Agent.__annotations__, *dir(Agent)] if not m.startswith("_")]
    assert set(members) == {"config", "env_steps", "learn", "act", "evaluate", "probe_policy", "param_counts",
                            "save"}
    for missing in members:
        stand_in = type("StandIn", (), {m: getattr(type(agent), m, None) for m in members if m != missing})
        assert not isinstance(stand_in(), Agent), missing


def test_names() -> None:
    assert agents.ALGOS == ("tdmpc", "eq-tdmpc", "sac", "tdmpc-aug", "sac-aug")
    assert agents.PRESETS == ("paper", "cpu", "demo", "smoke")
    for algo in agents.ALGOS:  # every agent's config resolves at every preset, from its family's record
        for preset in agents.PRESETS:
            assert agents.make_config(algo, preset).preset == preset, (algo, preset)
    fields = agents.config_fields("tdmpc")
    assert {"preset", "seed", "action_repeat", "horizon", "num_samples", "mlp_dim"} <= set(fields)
    assert "net_arch" in agents.config_fields("sac")
    assert agents.algo_name(agents.agent_class("tdmpc")) == "tdmpc"
    # The augmentation variants are tdmpc and sac with their group field set (saved under those names).
    assert agents.agent_class("tdmpc-aug") is agents.agent_class("tdmpc")
    assert agents.config_fields("sac-aug") == agents.config_fields("sac")
    assert [agents.group_field(a) for a in agents.ALGOS] == [None, "group", None, "augment", "augment"]
    assert [agents.takes_continuous_group(a) for a in agents.ALGOS] == [False, True, False, False, False]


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


@pytest.mark.parametrize("algo,overrides", [("tdmpc", {"seed_steps": 5}), ("sac", {"learning_starts": 5}),
                                            ("eq-tdmpc", {"seed_steps": 5, "group": "D4", "backend": "fourier"})])
def test_load_without_env_acts_and_evaluates_as_the_saved_agent(tmp_path, algo, overrides) -> None:
    env = gym.make(ENV)
    agent = agents.make(algo, env, preset="smoke", seed=3, **overrides)
    agent.learn(env, 40)
    agent.save(tmp_path / "a.pt")
    back = agents.load(tmp_path / "a.pt")  # the env is made from its saved id (gmdp_envs is imported)
    assert type(back) is type(agent) and back.config == agent.config and back.env_steps == agent.env_steps
    obs = env.reset(seed=11)[0]
    assert np.array_equal(back.act(obs), agent.act(obs))
    assert back.evaluate(gym.make(ENV), 1, seed=5) == agent.evaluate(gym.make(ENV), 1, seed=5)
    # ... and it trains on exactly as the agent loaded with an env does.
    with_env = agents.load(tmp_path / "a.pt", gym.make(ENV))
    back.learn(gym.make(ENV), 40)
    with_env.learn(gym.make(ENV), 40)
    assert back.evaluate(gym.make(ENV), 1, seed=6) == with_env.evaluate(gym.make(ENV), 1, seed=6)


def test_load_without_env_makes_the_saved_env_with_its_kwargs(tmp_path) -> None:
    env = gym.make("GMDP/PointMass3D-v0", n_balls=2, max_episode_steps=300)  # a parametric id: 2 balls
    agents.make("tdmpc", env, preset="smoke").save(tmp_path / "a.pt")
    back = agents.load(tmp_path / "a.pt")
    assert back.obs_dim == env.observation_space.shape[0] and back.trainer.max_episode_steps == 300


def test_load_without_env_says_what_to_pass_when_the_env_cannot_be_made(tmp_path) -> None:
    env = gym.make(ENV)
    agents.make("tdmpc", env, preset="smoke").save(tmp_path / "a.pt")
    ckpt = torch.load(tmp_path / "a.pt", weights_only=True)
    cases = {
        "unregistered": ({"env": {**ckpt["env"], "id": "Nowhere/Task-v0"}},
                         "built for env 'Nowhere/Task-v0', which is not registered in this process; import"),
        "no spec": ({"env": {"id": None, "kwargs": None, "max_episode_steps": None}, "env_id": None},
                    "built for an env without a registered id"),
        "kwargs not saved": ({"env": {**ckpt["env"], "kwargs": None}}, "gym.make arguments of its env"),
        "bad kwargs": ({"env": {**ckpt["env"], "kwargs": {"no_such_argument": 1}}}, "cannot make its env"),
    }
    for name, (entries, message) in cases.items():
        path = tmp_path / f"{name.replace(' ', '_')}.pt"
        torch.save({**ckpt, **entries}, path)
        with pytest.raises(CheckpointError, match=message) as err:
            agents.load(path)
        text = str(err.value)
        assert "\n" not in text and text.startswith(f"{path}: ") and text.endswith("agents.load(path, env)"), name
        assert agents.load(path, env).env_steps == 0  # with an env given, the saved one is not needed
    # A checkpoint from before the env entry was added falls back to its env id.
    old = tmp_path / "old.pt"
    torch.save({k: v for k, v in ckpt.items() if k != "env"}, old)
    assert agents.load(old).env_spec_id == ENV


def test_load_onto_another_device_and_refuse_an_unknown_one(tmp_path) -> None:
    env = gym.make(ENV)
    agents.make("tdmpc", env, preset="smoke").save(tmp_path / "a.pt")
    assert agents.load(tmp_path / "a.pt", device="cpu").config.device == "cpu"
    with pytest.raises(CheckpointError, match="device must be 'cpu' or 'cuda"):
        agents.load(tmp_path / "a.pt", env, device="tpu")
    if torch.cuda.is_available():
        agent = agents.load(tmp_path / "a.pt", device="cuda")
        assert agent.config.device == "cuda" and next(agent.model.parameters()).is_cuda
        assert len(agent.evaluate(env, 1, seed=0)) == 1


def test_make_defaults_to_the_documented_preset() -> None:
    assert agents.DEFAULT_PRESET == "cpu" and agents.DEFAULT_PRESET in agents.PRESETS
    assert agents.make("tdmpc", gym.make(ENV)).config.preset == agents.DEFAULT_PRESET


def test_a_checkpoint_whose_config_sets_threads_still_loads(tmp_path) -> None:
    """Configs saved before threads left the agent config (for agents.runtime) hold num_threads: ignored."""
    env = gym.make(ENV)
    agents.make("tdmpc", env, preset="smoke").save(tmp_path / "a.pt")
    ckpt = torch.load(tmp_path / "a.pt", weights_only=True)
    torch.save({**ckpt, "config": {**ckpt["config"], "num_threads": 1}}, tmp_path / "old.pt")
    assert not hasattr(agents.load(tmp_path / "old.pt", env).config, "num_threads")
    with pytest.raises(ValueError, match="unknown override 'num_threads'"):
        agents.make("tdmpc", env, preset="smoke", num_threads=1)  # threads: agents.runtime.configure


@pytest.mark.parametrize("algo,unresolved", [("eq-tdmpc", {"group": "auto", "backend": "auto"}),
                                             ("tdmpc-aug", {"augment": "auto"}), ("sac-aug", {"augment": "auto"})])
def test_building_an_agent_leaves_the_callers_config_unchanged(algo, unresolved) -> None:
    import dataclasses

    config = agents.make_config(algo, "smoke")
    before = dataclasses.asdict(config)
    agent = agents.agent_class(algo)(gym.make(ENV), config)
    assert dataclasses.asdict(config) == before and {k: getattr(config, k) for k in unresolved} == unresolved
    resolved = {k: getattr(agent.config, k) for k in unresolved}
    assert "auto" not in resolved.values() and agent.config is not config  # the agent records its own


def test_load_lets_an_error_that_is_not_about_the_file_through(tmp_path, monkeypatch) -> None:
    path = tmp_path / "a.pt"
    agents.make("tdmpc", gym.make(ENV), preset="smoke").save(path)
    cls = agents.agent_class("tdmpc")

    def broken(ckpt, env):
        raise ImportError("a package the agent needs is missing")

    monkeypatch.setattr(cls, "_from_checkpoint", classmethod(lambda c, ckpt, env: broken(ckpt, env)))
    with pytest.raises(ImportError, match="a package the agent needs is missing"):
        agents.load(path, gym.make(ENV))
    # Control: an error of restoring the entries is reported as the file's, in one line.
    monkeypatch.setattr(cls, "_from_checkpoint", classmethod(lambda c, ckpt, env: {}["model"]))
    with pytest.raises(CheckpointError, match="cannot restore the tdmpc agent from it .KeyError: 'model'."):
        agents.load(path, gym.make(ENV))
