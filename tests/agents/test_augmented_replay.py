"""The public SB3 replay buffer that augments every sampled batch: row-by-row equality with the transformed
batch, the trivial group sampling exactly like SB3's own buffer, VecNormalize after the transform, SAC and
TD3 training on a GMDP task, and its input checks."""

from __future__ import annotations

import importlib.util
import tempfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3 import SAC, TD3
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.logger import Logger

import gmdp_envs  # noqa: F401  (registers the envs)
from agents.augmented_replay import AugmentedReplayBuffer

ENV2D, ENV3D = "GMDP/PointMass2D-v0", "GMDP/PointMass3D-1ball-v0"


def _fill(buf: ReplayBuffer, n: int = 40) -> ReplayBuffer:
    rng = np.random.default_rng(0)
    obs_dim, act_dim = buf.obs_shape[0], buf.action_dim
    for _ in range(n):
        buf.add(rng.normal(size=(1, obs_dim)), rng.normal(size=(1, obs_dim)), rng.uniform(-1, 1, (1, act_dim)),
                rng.uniform(size=1), np.array([rng.uniform() < 0.1]), [{}])
    return buf


def _pair(env_id: str, group: str, **kw) -> tuple[ReplayBuffer, AugmentedReplayBuffer, object]:
    env = gym.make(env_id)
    sym = env.unwrapped.symmetry
    spaces = (env.observation_space, env.action_space)
    return (_fill(ReplayBuffer(100, *spaces, device="cpu", **kw)),
            _fill(AugmentedReplayBuffer(100, *spaces, device="cpu", symmetry=sym, group=group, **kw)), sym)


@pytest.mark.parametrize("kw", [{}, {"optimize_memory_usage": True, "handle_timeout_termination": False}])
def test_sampled_batch_is_the_stored_batch_transformed_row_by_row(kw: dict) -> None:
    plain, aug, sym = _pair(ENV3D, "I", **kw)
    assert aug.group == "I" and aug.matrices.order == 60
    np.random.seed(3)
    ref = plain.sample(64)
    k = aug.sample_elements(64)  # the buffer draws its elements right after SB3's draws
    np.random.seed(3)
    got = aug.sample(64)
    assert len(set(k.tolist())) > 20
    elements = sym.group("I").elements
    for b in range(64):
        S, A = sym.rho_obs(elements[k[b]]), sym.rho_act(elements[k[b]])
        assert np.allclose(got.observations[b].numpy(), S @ ref.observations[b].numpy(), atol=1e-6)
        assert np.allclose(got.actions[b].numpy(), A @ ref.actions[b].numpy(), atol=1e-6)
        assert np.allclose(got.next_observations[b].numpy(), S @ ref.next_observations[b].numpy(), atol=1e-6)
    assert np.array_equal(got.rewards.numpy(), ref.rewards.numpy())
    assert np.array_equal(got.dones.numpy(), ref.dones.numpy())
    assert not np.allclose(got.observations.numpy(), ref.observations.numpy())  # control: it did change
    assert got.observations.dtype == ref.observations.dtype


def test_trivial_group_samples_exactly_like_sb3s_buffer() -> None:
    plain, aug, _ = _pair(ENV2D, "C1")
    np.random.seed(1)
    ref = plain.sample(32)
    state = np.random.get_state()[1].copy()
    np.random.seed(1)
    got = aug.sample(32)
    assert all(np.array_equal(a.numpy(), b.numpy()) for a, b in zip(ref[:5], got[:5]))
    assert np.array_equal(np.random.get_state()[1], state)  # drew nothing more


class _Scale:
    """Stands in for VecNormalize: what the buffer calls to normalize."""

    def normalize_obs(self, obs: np.ndarray) -> np.ndarray:
        return obs * 2.0 + 1.0

    def normalize_reward(self, reward: np.ndarray) -> np.ndarray:
        return reward * 3.0


def test_normalization_applies_after_the_transform() -> None:
    _, aug, _ = _pair(ENV3D, "O")
    np.random.seed(0)
    raw = aug.sample(16)
    np.random.seed(0)
    normed = aug.sample(16, env=_Scale())
    assert np.allclose(normed.observations.numpy(), raw.observations.numpy() * 2.0 + 1.0, atol=1e-6)
    assert np.allclose(normed.next_observations.numpy(), raw.next_observations.numpy() * 2.0 + 1.0, atol=1e-6)
    assert np.allclose(normed.rewards.numpy(), raw.rewards.numpy() * 3.0)
    assert np.array_equal(normed.actions.numpy(), raw.actions.numpy())


@pytest.mark.parametrize("algo", [SAC, TD3])
def test_works_with_sb3_off_policy_algorithms_on_a_gmdp_task(algo: type) -> None:
    env = gym.make(ENV3D)
    model = algo("MlpPolicy", env, learning_starts=64, batch_size=32, policy_kwargs={"net_arch": [32, 32]},
                 seed=0, device="cpu", replay_buffer_class=AugmentedReplayBuffer,
                 replay_buffer_kwargs={"symmetry": env.unwrapped.symmetry, "group": "O"})
    assert isinstance(model.replay_buffer, AugmentedReplayBuffer) and model.replay_buffer.group == "O"
    model.set_logger(Logger(folder=None, output_formats=[]))  # SB3's default one leaves a tempdir/SB3-<time> folder
    model.learn(200)
    losses = {k: v for k, v in model.logger.name_to_value.items() if k.endswith("_loss")}
    assert {"train/actor_loss", "train/critic_loss"} <= set(losses)
    assert all(np.isfinite(v) for v in losses.values()), losses
    assert model.replay_buffer.size() == 200


def test_bad_input_is_one_line_errors() -> None:
    env = gym.make(ENV3D)
    sym, obs_space = env.unwrapped.symmetry, env.observation_space
    box = gym.spaces.Box(-1.0, 1.0, (3,))
    with pytest.raises(ValueError, match="action box centred on 0 with equal bounds"):
        AugmentedReplayBuffer(10, obs_space, gym.spaces.Box(0.0, 1.0, (3,)), symmetry=sym)
    with pytest.raises(ValueError, match="flat Box action space"):
        AugmentedReplayBuffer(10, obs_space, gym.spaces.Discrete(3), symmetry=sym)
    with pytest.raises(ValueError, match="flat Box observation space"):
        AugmentedReplayBuffer(10, gym.spaces.Box(-1.0, 1.0, (2, 3)), box, symmetry=sym)
    with pytest.raises(ValueError, match="needs an env with a symmetry"):
        AugmentedReplayBuffer(10, obs_space, box, symmetry=None)
    with pytest.raises(ValueError, match=r"symmetry is for obs/act dims \(6, 3\)"):
        AugmentedReplayBuffer(10, gym.spaces.Box(-1.0, 1.0, (5,)), box, symmetry=sym)
    with pytest.raises(ValueError, match="unknown group 'D4'.*available: T, O, I, Oh, Ih"):
        AugmentedReplayBuffer(10, obs_space, box, symmetry=sym, group="D4")


def test_inexact_group_warns_at_the_user_line_past_sb3() -> None:
    env = gym.make(ENV2D)  # D4-symmetric: D8 is only approximate
    with pytest.warns(UserWarning, match="only approximately transitions of the task") as rec:
        SAC("MlpPolicy", env, device="cpu", replay_buffer_class=AugmentedReplayBuffer,
            replay_buffer_kwargs={"symmetry": env.unwrapped.symmetry, "group": "D8"})
    assert [w.filename for w in rec] == [__file__]


def test_example_script_runs(capsys: pytest.CaptureFixture[str], tmp_path: Path,
                             monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))  # the example's SB3 loggers make SB3-<time> folders there
    path = Path(__file__).resolve().parents[2] / "examples" / "sb3_augmented_replay.py"
    spec = importlib.util.spec_from_file_location("sb3_augmented_replay", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    gaps = module.main(["--steps", "150", "--algo", "td3", "--probe-states", "3"])
    out = capsys.readouterr().out
    assert "td3 + AugmentedReplayBuffer" in out and "under I" in out
    assert set(gaps) == {"ReplayBuffer", "AugmentedReplayBuffer"}
    assert all(g.group == "I" and g.n_states == 3 and np.isfinite(g.mean) for g in gaps.values())
    with pytest.raises(SystemExit):
        module.parse_args(["--env", "CartPole-v1"])
