"""The TD-MPC agent end to end on GMDP envs (tiny sizes): learning, EMA, exact resume, chunking."""

from __future__ import annotations

import copy

import gymnasium as gym
import numpy as np
import pytest
import torch

import agents
import gmdp_envs  # noqa: F401  (registers the envs)

ENV2D, ENV3D = "GMDP/PointMass2D-v0", "GMDP/PointMass3D-1ball-v0"
# Tiny and quick: planning from agent step 20 on, full horizon soon, updates from then on.
FAST = dict(seed_steps=20, seed_updates=5, horizon_schedule_steps=40, std_schedule_steps=40, batch_size=16,
            num_samples=16, num_elites=4, iterations=2, mixture_coef=0.25)


class Recorder(gym.Wrapper):
    """Records every action passed to step."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.actions: list[np.ndarray] = []

    def step(self, action):
        self.actions.append(np.array(action, copy=True))
        return self.env.step(action)


def continue_training(agent, env_id: str, n_env_steps: int) -> tuple[np.ndarray, list[dict]]:
    """``agent`` learns ``n_env_steps`` more in a fresh ``env_id``: the actions it took and its log rows."""
    env, rows = Recorder(gym.make(env_id)), []
    agent.learn(env, n_env_steps, log=rows.append)
    return np.stack(env.actions), rows


def make_agent(env_id: str = ENV2D, seed: int = 0, **kw):
    env = Recorder(gym.make(env_id))
    return agents.make("tdmpc", env, preset="smoke", seed=seed, **{**FAST, **kw}), env


def fill_near_target(agent, env: gym.Env, episodes: int = 4, steps: int = 60) -> None:
    """Random-action episodes started near the target, so that the rewards are not all ~0."""
    rng = np.random.default_rng(0)
    for _ in range(episodes):
        obs, _ = env.reset(seed=int(rng.integers(1 << 30)))
        start = np.zeros_like(obs)
        start[:2] = rng.uniform(-0.03, 0.03, size=2)  # position near the target at the origin; zero velocity
        obs, _ = env.reset(options={"state": start})
        for t in range(steps):
            a = rng.uniform(-1, 1, size=agent.act_dim).astype(np.float32)
            r = 0.0
            for _ in range(agent.config.action_repeat):
                nxt, rew, *_ = env.step(a)
                r += float(rew)
            agent.buffer.add(obs, a, r, nxt, False, first=(t == 0))
            obs = nxt


def test_losses_go_down_on_a_fixed_buffer() -> None:
    agent, env = make_agent()
    fill_near_target(agent, env)
    assert agent.buffer.num_valid_starts == 4 * (60 - agent.config.horizon + 1)
    assert agent.buffer._reward[: len(agent.buffer)].std() > 0.1
    hist = [agent.update() for _ in range(200)]
    first = {k: np.mean([h[k] for h in hist[:20]]) for k in hist[0]}
    last = {k: np.mean([h[k] for h in hist[-20:]]) for k in hist[0]}
    assert last["total_loss"] < 0.5 * first["total_loss"]
    assert last["consistency_loss"] < first["consistency_loss"]
    assert last["reward_loss"] < 0.5 * first["reward_loss"]
    assert np.isfinite([h["value_loss"] + h["pi_loss"] for h in hist]).all()


def test_ema_changes_the_target_by_tau() -> None:
    agent, env = make_agent(seed_steps=30, seed_updates=1)
    agent.learn(env, 120)
    online = copy.deepcopy(agent.model.state_dict())
    before = copy.deepcopy(agent.model_target.state_dict())
    agent._ema_update()
    after = agent.model_target.state_dict()
    tau = agent.config.tau
    changed = 0
    for k in before:
        assert torch.allclose(after[k], (1 - tau) * before[k] + tau * online[k], atol=1e-7)
        changed += int(not torch.equal(after[k], before[k]))
    assert changed > 0
    # The target's outputs move too (escnn-style caches are refreshed after the update).
    obs = torch.randn(3, agent.obs_dim)
    agent.model_target.load_state_dict(before)
    z_before = agent.model_target.h(obs)
    agent._ema_update()
    assert not torch.equal(agent.model_target.h(obs), z_before)
    # update() does an EMA exactly when its update count is a multiple of update_freq.
    for _ in range(4):
        snap = copy.deepcopy(agent.model_target.state_dict())
        agent.update()
        moved = not all(torch.equal(snap[k], v) for k, v in agent.model_target.state_dict().items())
        assert moved == (agent.n_updates % agent.config.update_freq == 0)


def test_learn_counts_env_steps_with_action_repeat_and_logs_episodes() -> None:
    agent, env = make_agent(seed_steps=10**6, log_every=50)
    rows: list[dict] = []
    agent.learn(env, 2002, log=rows.append)
    assert agent.env_steps == 2004 and agent.agent_steps == 501  # whole agent steps of 4 env steps
    eps = [r for r in rows if "episode_return" in r]
    assert [r["env_step"] for r in eps] == [1000, 2000] and all(r["episode_length"] == 1000 for r in eps)
    assert any("episode_return" not in r for r in rows)  # the log_every rows
    assert len(agent.buffer) == 501  # one transition per agent step, no reset steps
    assert agent.buffer.num_valid_starts == 2 * (250 - agent.config.horizon + 1)


def test_two_chunks_equal_one_chunk() -> None:
    a, env_a = make_agent(seed=3, action_repeat=8)  # fewer agent steps; episodes still end mid-chunk
    b, env_b = make_agent(seed=3, action_repeat=8)
    logs_a: list[dict] = []
    logs_b: list[dict] = []
    a.learn(env_a, 400, log=logs_a.append)  # chunks of whole agent steps (multiples of action_repeat)
    a.learn(env_a, 800, log=logs_a.append)
    b.learn(env_b, 1200, log=logs_b.append)
    assert a.env_steps == b.env_steps == 1200 and a.n_updates == b.n_updates > 100
    assert np.array_equal(np.stack(env_a.actions), np.stack(env_b.actions))
    assert [r["episode_return"] for r in logs_a if "episode_return" in r] == \
           [r["episode_return"] for r in logs_b if "episode_return" in r]
    assert a._last_metrics == b._last_metrics


def test_save_load_continue_is_exact(tmp_path) -> None:
    agent, env = make_agent(seed=1, log_every=1)
    agent.learn(env, 300)  # mid-episode, past seeding: planning and updating
    assert agent.trainer.obs is not None and agent.n_updates > 0
    path = tmp_path / "ckpt.pt"
    agent.save(path)
    assert path.exists() and not list(tmp_path.glob(".*tmp*"))

    # The original continues into a fresh env (restored from the saved episode state) ...
    acts_a, rows_a = continue_training(agent, ENV2D, 200)
    # ... and so does the loaded copy: the same actions and the same losses, exactly.
    loaded = agents.load(path, Recorder(gym.make(ENV2D)))
    assert loaded.config == agent.config and loaded.env_steps == 300
    acts_b, rows_b = continue_training(loaded, ENV2D, 200)
    assert np.array_equal(acts_a, acts_b)
    keys = ["consistency_loss", "reward_loss", "value_loss", "pi_loss", "env_step"]
    assert [[r.get(k) for k in keys] for r in rows_a] == [[r.get(k) for k in keys] for r in rows_b]
    assert len(rows_a) == 50


def test_evaluate_and_act_do_not_change_training() -> None:
    a, env_a = make_agent(seed=2, action_repeat=8)  # fewer plans per evaluation episode
    b, env_b = make_agent(seed=2, action_repeat=8)
    a.learn(env_a, 200)
    b.learn(env_b, 200)
    returns = a.evaluate(gym.make(ENV2D), 1, seed=123)
    assert len(returns) == 1 and 0 <= returns[0] <= 1000
    assert returns == b.evaluate(gym.make(ENV2D), 1, seed=123)  # reproducible from its seed
    a.act(np.zeros(a.obs_dim, np.float32), eval_mode=False)
    a.learn(env_a, 200)
    b.learn(env_b, 200)
    assert a._last_metrics == b._last_metrics
    assert np.array_equal(np.stack(env_a.actions), np.stack(env_b.actions))
    # Evaluating on the training env itself makes the next learn() restore the training episode first.
    a.evaluate(env_a, 1, seed=0)
    assert a.trainer.link.stale
    steps = a.trainer.ep_step
    a.learn(env_a, 8)
    assert a.trainer.ep_step == steps + 8 and not a.trainer.link.stale


def test_3d_env_and_param_counts() -> None:
    agent, env = make_agent(ENV3D, seed=0)
    agent.learn(env, 200)
    obs, _ = gym.make(ENV3D).reset(seed=0)
    a = agent.act(obs)
    assert a.shape == (3,) and np.all(np.abs(a) <= 1)
    assert agent.buffer.num_valid_starts > 0 and agent.n_updates > 0
    counts = agent.param_counts()
    assert set(counts) == {"encoder", "dynamics", "reward", "q1", "q2", "pi", "total"}
    assert counts["total"] == sum(p.numel() for p in agent.model.parameters())


def test_bad_env_spaces_are_rejected() -> None:
    with pytest.raises(ValueError, match="Box\\(-1, 1\\)"):
        agents.make("tdmpc", gym.make("Pendulum-v1"), preset="smoke")


@pytest.mark.parametrize("env_id", [ENV2D, "GMDP/Reacher-easy-v0"])
def test_resumed_run_equals_uninterrupted_run(tmp_path, env_id) -> None:
    """A checkpoint carries the env's exact float64 snapshot, so a fresh process resumes bit-identically."""
    agent, env = make_agent(env_id, seed=4)
    agent.learn(env, 300)  # mid-episode
    agent.save(tmp_path / "ckpt.pt")
    n = len(env.actions)
    agent.learn(env, 300)  # the uninterrupted run keeps its own env
    uninterrupted = np.stack(env.actions[n:])
    fresh = Recorder(gym.make(env_id))
    resumed = agents.load(tmp_path / "ckpt.pt", fresh)
    resumed.learn(fresh, 300)
    assert np.array_equal(np.stack(fresh.actions), uninterrupted)
    assert resumed._last_metrics == agent._last_metrics
