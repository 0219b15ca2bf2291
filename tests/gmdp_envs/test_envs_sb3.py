"""A third-party agent (stable-baselines3 SAC) trains on a GMDP env; the example script runs."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import gmdp_envs  # noqa: F401  (registers the ids)

sb3 = pytest.importorskip("stable_baselines3")
from stable_baselines3.common.logger import Logger  # noqa: E402  (after the importorskip)

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "sb3_sac_symmetry.py"


@pytest.fixture(autouse=True)
def one_torch_thread():
    """One torch thread, as the agents and the example use (torch's default, every core, ran these tiny
    networks ~20x slower on a busy 2-core machine)."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def test_sac_smoke_on_point_mass_3d() -> None:
    env = gym.make("GMDP/PointMass3D-1ball-v0")
    model = sb3.SAC(
        "MlpPolicy",
        env,
        learning_starts=100,
        batch_size=32,
        buffer_size=1000,
        policy_kwargs={"net_arch": [16, 16]},
        seed=0,
        verbose=0,
    )
    model.set_logger(Logger(folder=None, output_formats=[]))  # SB3's default one leaves a tempdir/SB3-<time> folder
    before = [p.detach().clone() for p in model.actor.parameters()]
    model.learn(total_timesteps=300)
    assert model.num_timesteps == 300
    assert model.replay_buffer.size() == 300
    # It trained: gradient steps after learning_starts changed the actor.
    assert any((p.detach() != b).any() for p, b in zip(model.actor.parameters(), before))
    action, _ = model.predict(env.reset(seed=0)[0], deterministic=True)
    assert action.shape == (3,) and np.all(np.abs(action) <= 1.0)


def test_example_script_runs_as_documented(capsys: pytest.CaptureFixture[str], tmp_path: Path,
                                           monkeypatch: pytest.MonkeyPatch) -> None:
    import tempfile

    import torch

    spec = importlib.util.spec_from_file_location("sb3_sac_symmetry", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))  # where SB3 would put an SB3-<time> folder
    torch.set_num_threads(2)  # (the fixture restores the count)
    err = module.main([])  # the defaults, as `python examples/sb3_sac_symmetry.py` runs it
    assert torch.get_num_threads() == 1  # like the agents' cpu presets: one torch thread
    out = capsys.readouterr().out
    assert "exact group O(3)" in out and "ball0_force" in out
    assert "SAC after 500 steps" in out
    assert err < 1e-5
    assert not list(tmp_path.glob("SB3-*"))
    with pytest.raises(SystemExit):
        module.parse_args(["--env", "CartPole-v1"])
    with pytest.raises(SystemExit):
        module.parse_args(["--threads", "0"])
