"""A third-party agent (stable-baselines3 SAC) trains on a GMDP env; the example script runs."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import gmdp_envs  # noqa: F401  (registers the ids)

sb3 = pytest.importorskip("stable_baselines3")

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "sb3_sac_symmetry.py"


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
    before = [p.detach().clone() for p in model.actor.parameters()]
    model.learn(total_timesteps=300)
    assert model.num_timesteps == 300
    assert model.replay_buffer.size() == 300
    # It trained: gradient steps after learning_starts changed the actor.
    assert any((p.detach() != b).any() for p, b in zip(model.actor.parameters(), before))
    action, _ = model.predict(env.reset(seed=0)[0], deterministic=True)
    assert action.shape == (3,) and np.all(np.abs(action) <= 1.0)


def test_example_script_runs(capsys: pytest.CaptureFixture[str]) -> None:
    spec = importlib.util.spec_from_file_location("sb3_sac_symmetry", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    err = module.main(["--steps", "120", "--env", "GMDP/PointMass3D-1ball-v0"])
    out = capsys.readouterr().out
    assert "exact group O(3)" in out and "ball0_force" in out
    assert "SAC after 120 steps" in out
    assert err < 1e-5
    with pytest.raises(SystemExit):
        module.parse_args(["--env", "CartPole-v1"])
