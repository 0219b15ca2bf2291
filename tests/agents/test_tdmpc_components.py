"""TD-MPC building blocks: config helpers, action geometry, schedules, prioritized episode replay."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
import torch

from agents import presets
from agents.config import coerce, config_from_dict, resolve_config
from agents.tdmpc.action_space import BoxGeometry, FieldGeometry
from agents.tdmpc.buffer import EpisodeReplayBuffer
from agents.tdmpc.config import TDMPCConfig
from agents.tdmpc.planner import linear_schedule


@dataclass(frozen=True)
class F:
    name: str
    kind: str
    start: int
    stop: int


def random_rotation(n: int, seed: int) -> torch.Tensor:
    q, _ = np.linalg.qr(np.random.default_rng(seed).normal(size=(n, n)))
    return torch.tensor(q, dtype=torch.float32)


# ---------------------------------------------------------------- config
def test_coerce_strings_from_cli() -> None:
    assert coerce("1e3", int) == 1000 and coerce("0.5", float) == 0.5
    assert coerce("true", bool) is True and coerce("0", bool) is False
    assert coerce("none", int | None) is None and coerce("7", int | None) == 7
    with pytest.raises(ValueError, match="expected an int"):
        coerce("abc", int)
    with pytest.raises(ValueError, match="expected a bool"):
        coerce("maybe", bool)


def test_resolve_config_applies_preset_then_overrides() -> None:
    cfg = resolve_config(TDMPCConfig, "cpu", {"batch_size": "64", "lr": "3e-4"})
    assert cfg.preset == "cpu" and cfg.batch_size == 64 and cfg.lr == pytest.approx(3e-4)
    assert cfg.mlp_dim == presets.get("cpu").overrides("tdmpc")["mlp_dim"]  # from the preset
    assert resolve_config(TDMPCConfig, "paper", {}).mlp_dim == 512  # published default


def test_resolve_config_errors_name_the_problem() -> None:
    with pytest.raises(ValueError, match="unknown override 'batchsize'.*valid names: .*batch_size"):
        resolve_config(TDMPCConfig, "cpu", {"batchsize": 3})
    with pytest.raises(ValueError, match="unknown preset 'fast'; allowed: paper, cpu, demo, smoke"):
        resolve_config(TDMPCConfig, "fast", {})
    with pytest.raises(ValueError, match="horizon must be >= 1"):
        resolve_config(TDMPCConfig, "cpu", {"horizon": 0}).validate()


def test_config_round_trip_through_dict() -> None:
    import dataclasses

    cfg = resolve_config(TDMPCConfig, "smoke", {"tau": 0.02})
    assert config_from_dict(TDMPCConfig, dataclasses.asdict(cfg)) == cfg


# ---------------------------------------------------------------- action geometry
def test_box_geometry_is_tdmpc_per_coordinate() -> None:
    g = BoxGeometry(3)
    x = torch.tensor([[-3.0, 0.2, 5.0]])
    assert torch.equal(g.squash(x), torch.tanh(x))
    assert torch.equal(g.clamp(x), torch.tensor([[-1.0, 0.2, 1.0]]))
    assert torch.allclose(g.reduce_std(torch.tensor([4.0, 1.0, 0.25])), torch.tensor([2.0, 1.0, 0.5]))


def test_field_geometry_commutes_with_rotations() -> None:
    # A 3-vector force followed by a pseudoscalar.
    geo = FieldGeometry([F("f", "vector", 0, 3), F("s", "pseudoscalar", 3, 4)])
    R = torch.block_diag(random_rotation(3, 0), torch.tensor([[-1.0]]))
    x = 3 * torch.randn(64, 4, generator=torch.Generator().manual_seed(0))
    for op in (geo.squash, geo.clamp, lambda v: geo.clip(v, 0.3)):
        assert torch.allclose(op(x @ R.T), op(x) @ R.T, atol=1e-6)
    var = x.abs()
    assert torch.allclose(geo.reduce_std(var @ (R * R).T)[:, :3], geo.reduce_std(var)[:, :3], atol=1e-5)
    # Radial clamp keeps the norm <= 1, leaves inner points alone; 1-entry fields behave as Box.
    c = geo.clamp(x)
    assert (c[:, :3].norm(dim=1) <= 1 + 1e-6).all()
    small = torch.tensor([[0.1, 0.2, -0.1, 0.5]])
    assert torch.allclose(geo.clamp(small), small)
    assert torch.allclose(geo.squash(x)[:, 3], torch.tanh(x[:, 3]))
    std = geo.reduce_std(var)
    assert torch.allclose(std[:, 0], std[:, 1]) and torch.allclose(std[:, 0], std[:, 2])


def test_field_geometry_rejects_bad_fields() -> None:
    with pytest.raises(ValueError, match="unknown kind"):
        FieldGeometry([F("f", "tensor", 0, 2)])
    with pytest.raises(ValueError, match="consecutively"):
        FieldGeometry([F("f", "vector", 1, 3)])


def test_linear_schedule() -> None:
    assert linear_schedule(0.5, 0.05, 100, 0) == 0.5
    assert linear_schedule(0.5, 0.05, 100, 50) == pytest.approx(0.275)
    assert linear_schedule(0.5, 0.05, 100, 10**6) == pytest.approx(0.05)
    assert linear_schedule(1, 5, 0, 0) == 5


# ---------------------------------------------------------------- replay buffer
def fill(buf: EpisodeReplayBuffer, episode_lengths: list[int]) -> None:
    for ep, n in enumerate(episode_lengths):
        for t in range(n):
            # obs encodes (episode, step) so sampled sequences can be checked.
            o = np.array([ep, t], dtype=np.float32)
            buf.add(o, np.array([t], np.float32), float(t), np.array([ep, t + 1], np.float32), False, first=(t == 0))


def test_buffer_sequences_never_cross_episodes() -> None:
    H = 3
    buf = EpisodeReplayBuffer(obs_dim=2, act_dim=1, horizon=H, capacity=1000)
    fill(buf, [7, 4, 2, 6])
    assert len(buf) == 19
    assert buf.num_valid_starts == (7 - H + 1) + (4 - H + 1) + 0 + (6 - H + 1)
    s = buf.sample(256, torch.Generator().manual_seed(0))
    assert s["action"].shape == (H, 256, 1) and s["next_obs"].shape == (H, 256, 2)
    ep, t0 = s["obs"][:, 0], s["obs"][:, 1]
    for t in range(H):
        assert torch.equal(s["next_obs"][t, :, 0], ep)  # same episode at every step of the sequence
        assert torch.equal(s["next_obs"][t, :, 1], t0 + t + 1)
        assert torch.equal(s["reward"][t, :, 0], t0 + t)
    assert (s["weights"] > 0).all() and s["weights"].max() == 1


def test_buffer_ring_wraps_and_priorities_shape_sampling() -> None:
    H = 2
    buf = EpisodeReplayBuffer(obs_dim=2, act_dim=1, horizon=H, capacity=10)
    fill(buf, [6, 9])  # 15 steps into 10 slots: the oldest 5 are overwritten
    assert len(buf) == 10
    s = buf.sample(500, torch.Generator().manual_seed(1))
    assert torch.equal(s["next_obs"][1, :, 0], s["obs"][:, 0])
    assert torch.equal(s["next_obs"][1, :, 1], s["obs"][:, 1] + 2)
    # Prioritization: give one start a huge priority; it dominates the samples.
    buf.update_priorities(s["idxs"][:1], torch.tensor([1e6]))
    s2 = buf.sample(200, torch.Generator().manual_seed(2))
    assert (s2["idxs"] == s["idxs"][0]).float().mean() > 0.9


def test_buffer_state_dict_round_trip() -> None:
    buf = EpisodeReplayBuffer(obs_dim=2, act_dim=1, horizon=3, capacity=4096)
    fill(buf, [1500])  # grows past its first allocation
    other = EpisodeReplayBuffer(obs_dim=2, act_dim=1, horizon=3, capacity=4096)
    other.load_state_dict(buf.state_dict())
    a = buf.sample(64, torch.Generator().manual_seed(3))
    b = other.sample(64, torch.Generator().manual_seed(3))
    assert all(torch.equal(a[k], b[k]) for k in a)
    fill(other, [3])
    assert len(other) == 1503
    with pytest.raises(ValueError, match="capacity must be >= 2\\*horizon"):
        EpisodeReplayBuffer(2, 1, horizon=5, capacity=4)
