"""Replay augmentation of tdmpc and sac (``augment=<group>``, ``tdmpc-aug`` / ``sac-aug``): the augmented batch
is the batch transformed row by row, priorities stay with the stored starts, the trivial group trains exactly
like no augmentation, and group names resolve and warn like eq-tdmpc's."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch

import agents
import gmdp_envs  # noqa: F401  (registers the envs)
from agents.tdmpc.buffer import EpisodeReplayBuffer

ENV2D, ENV3D = "GMDP/PointMass2D-v0", "GMDP/PointMass3D-1ball-v0"
ENV_GRAVITY = "GMDP/PointMass3D-1ball-gravity-v0"
# Tiny and quick (as in test_tdmpc_agent): planning from agent step 20 on, updates from then on.
FAST = dict(seed_steps=20, seed_updates=5, horizon_schedule_steps=40, std_schedule_steps=40, batch_size=16,
            num_samples=16, num_elites=4, iterations=2, mixture_coef=0.25)


def _sym(env_id: str):
    return gym.make(env_id).unwrapped.symmetry


def _filled(obs_dim: int, act_dim: int, augment=None, n: int = 60) -> EpisodeReplayBuffer:
    buf = EpisodeReplayBuffer(obs_dim, act_dim, horizon=4, capacity=200, augment=augment)
    rng = np.random.default_rng(0)
    for t in range(n):
        buf.add(rng.normal(size=obs_dim), rng.uniform(-1, 1, act_dim), rng.uniform(), rng.normal(size=obs_dim),
                False, first=t % 20 == 0)
    return buf


def _without_timing(rows: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k != "steps_per_s"} for r in rows]


def test_tdmpc_buffer_augments_each_sequence_by_its_own_element() -> None:
    mats = _sym(ENV3D).group_matrices("I")
    plain, aug = _filled(6, 3), _filled(6, 3, mats)
    gen_p, gen_a = torch.Generator().manual_seed(5), torch.Generator().manual_seed(5)
    ref = plain.sample(48, gen_p)
    got = aug.sample(48, gen_a)
    k = torch.randint(mats.order, (48,), generator=gen_p)  # drawn right after the starts
    assert torch.equal(got["elements"], k) and len(set(k.tolist())) > 10
    assert torch.equal(got["idxs"], ref["idxs"]) and torch.equal(got["weights"], ref["weights"])
    assert torch.equal(got["reward"], ref["reward"]) and torch.equal(got["terminated"], ref["terminated"])
    for b in range(48):
        S, A = (torch.tensor(m[k[b]].copy(), dtype=torch.float32) for m in (mats.rho_obs, mats.rho_act))
        assert torch.allclose(got["obs"][b], S @ ref["obs"][b], atol=1e-6)
        for t in range(aug.horizon):  # one element for the whole sequence
            assert torch.allclose(got["action"][t, b], A @ ref["action"][t, b], atol=1e-6)
            assert torch.allclose(got["next_obs"][t, b], S @ ref["next_obs"][t, b], atol=1e-6)
    assert not torch.allclose(got["obs"], ref["obs"])  # control: the batch did change
    # Priorities stay keyed to the stored starts: the stored data are untouched.
    aug.update_priorities(got["idxs"], torch.full((48,), 7.0))
    assert torch.all(aug._priority[got["idxs"]] == 7.0 + aug.eps)
    assert torch.equal(aug._obs, plain._obs) and torch.equal(aug._action, plain._action)


def test_tdmpc_buffer_trivial_group_samples_exactly_like_none() -> None:
    plain, aug = _filled(4, 2), _filled(4, 2, _sym(ENV2D).group_matrices("C1"))
    gen_p, gen_a = torch.Generator().manual_seed(1), torch.Generator().manual_seed(1)
    for _ in range(3):
        ref, got = plain.sample(16, gen_p), aug.sample(16, gen_a)
        assert torch.equal(got.pop("elements"), torch.zeros(16, dtype=torch.long))
        assert ref.keys() == got.keys() and all(torch.equal(ref[k], got[k]) for k in ref)
    assert torch.equal(gen_p.get_state(), gen_a.get_state())  # no extra draw


def _train_tdmpc(env_id: str, **kw) -> tuple[np.ndarray, list[dict]]:
    env = gym.make(env_id)
    agent = agents.make("tdmpc", env, preset="smoke", seed=3, **{**FAST, **kw})
    rows: list[dict] = []
    actions = []
    agent.config.log_every = 10
    agent.learn(env, 400, log=rows.append)
    for _ in range(5):
        actions.append(agent.act(np.full(agent.obs_dim, 0.1, np.float32)))
    return np.stack(actions), _without_timing(rows)


def test_tdmpc_trivial_group_trains_bit_identically_to_no_augmentation() -> None:
    acts, rows = _train_tdmpc(ENV2D)
    acts_c1, rows_c1 = _train_tdmpc(ENV2D, augment="C1")
    assert len(rows) > 5 and rows == rows_c1 and any("consistency_loss" in r for r in rows)
    assert np.array_equal(acts, acts_c1)
    # Control: a group that moves the data changes training.
    acts_d4, rows_d4 = _train_tdmpc(ENV2D, augment="D4")
    assert [r.get("consistency_loss") for r in rows_d4] != [r.get("consistency_loss") for r in rows]


def test_tdmpc_aug_resolves_records_and_resumes_exactly(tmp_path) -> None:
    env = gym.make(ENV3D)
    agent = agents.make("tdmpc-aug", env, preset="smoke", seed=0, **FAST)
    assert agent.config.augment == "I" and agent.buffer.augment.order == 60  # "auto" in 3D
    assert type(agent) is agents.agent_class("tdmpc")
    assert agents.make("tdmpc-aug", env, preset="smoke", augment="O").config.augment == "O"
    assert agents.make("tdmpc", env, preset="smoke").buffer.augment is None  # off by default
    agent.learn(env, 200)
    agent.save(tmp_path / "a.pt")
    loaded = agents.load(tmp_path / "a.pt", gym.make(ENV3D))
    assert loaded.config.augment == "I" and loaded.buffer.augment.order == 60
    agent.learn(gym.make(ENV3D), 100)
    loaded.learn(gym.make(ENV3D), 100)
    assert agent._last_metrics == loaded._last_metrics and agent.n_updates > 10


def test_group_errors_and_inexact_warning_point_at_the_caller() -> None:
    env2 = gym.make(ENV2D)
    for algo in ("tdmpc", "sac"):
        with pytest.raises(ValueError, match=r"unknown group 'X7'.*available: .*D4"):
            agents.make(algo, env2, preset="smoke", augment="X7")
        with pytest.warns(UserWarning, match="only approximately transitions of the task") as rec:
            agents.make(algo, env2, preset="smoke", augment="D8")  # PointMass2D is only D4-symmetric
        assert [w.filename for w in rec] == [__file__], algo  # once, at this line's file
    with pytest.raises(ValueError, match="tdmpc-aug needs a group"):
        agents.make("tdmpc-aug", env2, preset="smoke", augment="")
    with pytest.raises(ValueError, match="needs an env with a symmetry"):
        agents.make("tdmpc", gym.make("MountainCarContinuous-v0"), preset="smoke", augment="D4")
    with pytest.warns(UserWarning, match="approximately") as rec:
        agents.make("eq-tdmpc", env2, preset="smoke", group="D8", enc_dim=8, mlp_dim=8, latent_dim=8)
    assert rec[0].filename == __file__  # eq-tdmpc's warning, from the same shared helper
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # exact groups do not warn
        agents.make("sac", env2, preset="smoke", augment="D4")


def test_tdmpc_aug_with_the_axial_group_on_the_gravity_env() -> None:
    """tdmpc-aug on PointMass3D with gravity: "auto" is C8v (what gravity leaves, exact: no warning), the broken
    O warns, and a smoke run trains on batches augmented by C8v's 16 elements."""
    env = gym.make(ENV_GRAVITY)
    with pytest.warns(UserWarning, match=r"group O is not a symmetry of this env \(its exact group is Cinfv\)"):
        agents.make("tdmpc-aug", env, preset="smoke", augment="O")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        agent = agents.make("tdmpc-aug", env, preset="smoke", seed=0, **FAST)
        assert agents.make("tdmpc-aug", env, preset="smoke", augment="C8v").config.augment == "C8v"
    assert agent.config.augment == "C8v" and agent.buffer.augment.order == 16
    rows: list[dict] = []
    agent.learn(env, 200, log=rows.append)
    assert agent.n_updates > 10 and all(np.isfinite(r["total_loss"]) for r in rows if "total_loss" in r)
    batch = agent.buffer.sample(32, torch.Generator().manual_seed(0))
    assert len(set(batch["elements"].tolist())) > 4  # sequences seen under many elements of C8v


def _train_sac(**kw) -> tuple[np.ndarray, list[dict]]:
    env = gym.make(ENV2D)
    agent = agents.make("sac", env, preset="smoke", seed=2, learning_starts=60, batch_size=16, log_every=20, **kw)
    rows: list[dict] = []
    agent.learn(env, 200, log=rows.append)
    return agent.act(np.full(4, 0.1, np.float32)), _without_timing(rows)


def test_sac_trivial_group_trains_bit_identically_to_no_augmentation() -> None:
    act, rows = _train_sac()
    act_c1, rows_c1 = _train_sac(augment="C1")
    assert len(rows) >= 7 and rows == rows_c1 and np.array_equal(act, act_c1)
    act_d4, rows_d4 = _train_sac(augment="D4")
    assert [r.get("critic_loss") for r in rows_d4] != [r.get("critic_loss") for r in rows]
    assert all(np.isfinite(r["critic_loss"]) for r in rows_d4 if "critic_loss" in r)


def test_sac_aug_records_the_group_and_resumes_exactly(tmp_path) -> None:
    from agents.augmented_replay import AugmentedReplayBuffer

    env = gym.make(ENV3D)
    agent = agents.make("sac-aug", env, preset="smoke", seed=0, learning_starts=50, batch_size=16)
    assert agent.config.augment == "I" and isinstance(agent.model.replay_buffer, AugmentedReplayBuffer)
    agent.learn(env, 100)
    agent.save(tmp_path / "s.pt")
    loaded = agents.load(tmp_path / "s.pt", gym.make(ENV3D))
    assert loaded.config.augment == "I" and isinstance(loaded.model.replay_buffer, AugmentedReplayBuffer)
    agent.learn(gym.make(ENV3D), 60)
    loaded.learn(gym.make(ENV3D), 60)
    obs = np.full(6, 0.1, np.float32)
    assert np.array_equal(agent.act(obs), loaded.act(obs))
