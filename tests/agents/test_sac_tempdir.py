"""SB3 SAC behind the agents interface leaves no per-run folder in the temp dir (SB3's default logger makes one)."""

from __future__ import annotations

import tempfile
from pathlib import Path

import gymnasium as gym
import pytest

import agents
import gmdp_envs  # noqa: F401

sb3 = pytest.importorskip("stable_baselines3")


def test_sac_learn_leaves_no_sb3_folder_in_the_temp_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(tmp))  # where SB3's default logger puts SB3-<time>
    env = gym.make("GMDP/PointMass2D-v0")
    agent = agents.make("sac", env, preset="smoke", seed=0, learning_starts=20, batch_size=8)
    rows: list[dict] = []
    agent.learn(env, 60, log=rows.append)
    agent.learn(env, 40)
    assert agent.env_steps == 100 and _sb3_folders(tmp) == []
    # control: SB3's own default logger does create the folder this test looks for
    sb3.SAC("MlpPolicy", env, learning_starts=10, policy_kwargs={"net_arch": [8]}, verbose=0).learn(20)
    assert len(_sb3_folders(tmp)) == 1


def _sb3_folders(tmp: Path) -> list[Path]:
    # Only SB3's per-run folders: torch keeps one shared cache folder there (torchinductor_<user>).
    return sorted(tmp.glob("SB3-*"))
