"""The env-step benchmark times each GMDP env against its bare dm_control reference and reports the ratios."""

from __future__ import annotations

import re

import pytest

from benchmarks.speed import env_step

IDS = ["GMDP/PointMass2D-v0", "GMDP/PointMass3D-1ball-v0"]  # a dm_control suite task and our own 3D task


def test_table_has_every_id_and_its_ratios(capsys: pytest.CaptureFixture[str]) -> None:
    rows = env_step.main(["--ids", *IDS, "--steps", "20", "--repeats", "2"])
    assert list(rows) == IDS
    for r in rows.values():
        assert set(r) == {"dm_control", "gmdp", "gmdp_make"} and all(0 < us < 1e6 for us in r.values())
    out = capsys.readouterr().out
    for env_id in IDS:
        (line,) = [line for line in out.splitlines() if line.startswith(f"| {env_id} |")]
        cells = [float(c) for c in line.strip(" |").split(" | ")[1:]]
        r = rows[env_id]
        # the printed microseconds and ratios are the measured ones (rounded as printed)
        assert cells == pytest.approx([r["dm_control"], r["gmdp"], r["gmdp_make"], r["gmdp"] / r["dm_control"],
                                       r["gmdp_make"] / r["dm_control"]], abs=0.051, rel=0.01)
    worst = max(r["gmdp"] / r["dm_control"] for r in rows.values())
    assert re.search(rf"worst ratio \(unwrapped\) {worst:.2f}; target <= {env_step.TARGET_RATIO}", out)


def test_the_reference_is_the_same_task() -> None:
    """Same pre-drawn actions from the same state: the bare dm_control env and the GMDP env give the same rewards."""
    import gymnasium as gym
    import numpy as np

    for env_id in IDS:
        env = gym.make(env_id).unwrapped
        ref = env_step._dm_reference(env_id)
        obs, _ = env.reset(seed=0)
        ref.reset()
        ref.physics.set_state(env.physics.get_state())  # start both from the GMDP env's state
        ref.physics.forward()
        actions = np.random.default_rng(0).uniform(-1, 1, (10, env.action_space.shape[0]))
        for a in actions:
            _, reward, *_ = env.step(a.astype(np.float32))
            assert ref.step(a.astype(np.float32)).reward == pytest.approx(reward, abs=1e-6)


def test_bad_input(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        env_step.main(["--ids", "GMDP/Nope-v0", "--steps", "1"])
    assert exc.value.code == 2
    assert "error: unknown id(s) ['GMDP/Nope-v0']; allowed: GMDP/PointMass2D-v0" in capsys.readouterr().err
    with pytest.raises(ValueError, match="steps and repeats must be >= 1, got steps=0, repeats=1"):
        env_step.measure(IDS[0], steps=0, repeats=1)
