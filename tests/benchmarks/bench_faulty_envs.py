"""Test-only envs that break on purpose (imported by id ``bench_faulty_envs:GMDPTest/...``).

They wrap the real 3D point-mass task, so agents train on them normally until the fault.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
from gymnasium.envs.registration import register, registry

import gmdp_envs  # noqa: F401  (registers the wrapped task)

FAIL_AT_STEP = 450  # after the smoke preset's 400 random-action seed steps: the agent is planning


class _Faulty(gym.Wrapper):
    """Counts env steps since construction; from FAIL_AT_STEP on it misbehaves (``mode``)."""

    def __init__(self, mode: str) -> None:
        super().__init__(gym.make("GMDP/PointMass3D-1ball-v0").unwrapped)
        self.mode = mode
        self.n = 0

    def step(self, action: Any):
        self.n += 1
        obs, r, term, trunc, info = self.env.step(action)
        if self.n >= FAIL_AT_STEP:
            if self.mode == "raise":
                raise RuntimeError(f"simulated env crash at step {self.n}")
            r = float("nan")
        return obs, r, term, trunc, info


def make_raising() -> gym.Env:
    return _Faulty("raise")


def make_nan() -> gym.Env:
    return _Faulty("nan")


for _id, _fn in (("GMDPTest/Raising-v0", make_raising), ("GMDPTest/NaNReward-v0", make_nan)):
    if _id not in registry:
        register(id=_id, entry_point=f"{__name__}:{_fn.__name__}", max_episode_steps=1000)
