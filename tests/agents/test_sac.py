"""SB3 SAC behind the agents interface: smoke training, chunked learning, save/load with its buffer (as
tensors: an old-format checkpoint with SB3 pickles in it is refused unread), exact resume."""

from __future__ import annotations

import dataclasses
import io
import pickle

import gymnasium as gym
import numpy as np
import pytest
import torch

import agents
import gmdp_envs  # noqa: F401
from agents.checkpoint import CheckpointError, check_plain
from agents.sac import _buffer_state, _load_buffer_state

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


def test_resumed_run_equals_uninterrupted_run(tmp_path) -> None:
    """The checkpoint carries the env's exact float64 snapshot, so a loaded agent in a fresh env trains
    bit-identically to the agent that kept its own env (the replay buffers record every step of both)."""
    env = gym.make(ENV)
    agent = agents.make("sac", env, preset="smoke", seed=3, learning_starts=100, batch_size=16)
    agent.learn(env, 300)  # mid-episode, updating
    agent.save(tmp_path / "ckpt.pt")
    agent.learn(env, 300)
    fresh = gym.make(ENV)
    resumed = agents.load(tmp_path / "ckpt.pt", fresh)
    resumed.learn(fresh, 300)
    a, b = agent.model.replay_buffer, resumed.model.replay_buffer
    assert a.size() == b.size() == 600
    for name in ("observations", "next_observations", "actions", "rewards"):
        assert np.array_equal(getattr(a, name)[:600], getattr(b, name)[:600]), name
    for (k, x), y in zip(agent.model.policy.state_dict().items(), resumed.model.policy.state_dict().values()):
        assert torch.equal(x, y), k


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


def test_old_format_checkpoints_are_refused_without_reading_their_pickles(tmp_path, payload) -> None:
    """Format 1 embedded SB3's model zip and replay-buffer pickle: such a file is refused before either
    is read, so a payload in place of the buffer (the attack that motivated format 2) never runs."""
    env = gym.make(ENV)
    agent = agents.make("sac", env, preset="smoke", seed=0)
    model_zip = io.BytesIO()
    agent.model.save(model_zip)
    as_tensor = (lambda b: torch.frombuffer(bytearray(b), dtype=torch.uint8))
    path = tmp_path / "old.pt"
    torch.save({"algo": "sac", "format": 1, "config": dataclasses.asdict(agent.config),
                "sb3_model": as_tensor(model_zip.getvalue()), "sb3_replay_buffer": as_tensor(pickle.dumps(payload)),
                "episode": agent._episode, "rng": agent._rng,
                "action_space_rng": agent.model.action_space.np_random.bit_generator.state}, path)
    with pytest.raises(CheckpointError) as err:
        agents.load(path, env)
    assert str(err.value) == (f"{path}: saved by an older gmdp (sac checkpoint format 1, this version reads "
                              f"format 2); retrain, or resume it with the gmdp version that wrote it")
    assert not payload.path.exists()
    # Control: format 1's reader (SB3's load_replay_buffer, i.e. pickle) does run the payload.
    with pytest.raises(Exception):
        agent.model.load_replay_buffer(io.BytesIO(pickle.dumps(payload)))
    assert payload.path.exists()


def test_replay_buffer_state_is_generic_over_replay_buffer_subclasses() -> None:
    """Saved and restored through SB3's ReplayBuffer arrays and pos/full only, so a subclass works too."""
    from stable_baselines3.common.buffers import ReplayBuffer

    class Tagged(ReplayBuffer):
        tag = "subclass"

    env = gym.make(ENV)
    bufs = [Tagged(5, env.observation_space, env.action_space) for _ in range(2)]
    rng = np.random.default_rng(0)
    for i in range(7):  # wraps around: full, pos 2
        bufs[0].add(rng.normal(size=(1, 4)), rng.normal(size=(1, 4)), rng.uniform(-1, 1, (1, 2)),
                    np.array([float(i)]), np.array([i == 3]), [{"TimeLimit.truncated": i == 3}])
    state = _buffer_state(bufs[0])
    check_plain(state, "buffer")
    _load_buffer_state(bufs[1], state)
    assert (bufs[1].pos, bufs[1].full) == (2, True)
    for name in ("observations", "next_observations", "actions", "rewards", "dones", "timeouts"):
        assert np.array_equal(getattr(bufs[0], name), getattr(bufs[1], name)), name
    assert bufs[1].timeouts.sum() == 1  # the entries are really filled (not all zeros on both sides)
    bad = {**state, "observations": state["observations"][:, :, :3]}
    with pytest.raises(ValueError, match=r"entry 'replay_buffer.observations' is torch.float32 \(5, 1, 3\), "
                                         r"expected float32 \(5, 1, 4\)"):
        _load_buffer_state(bufs[1], bad)
    with pytest.raises(ValueError, match="pos=9, full=True do not fit a buffer of 5 rows"):
        _load_buffer_state(bufs[1], {**state, "pos": 9})
