"""benchmarks.probe_diagnosis: where two plans part, and a replay of a run's probe from its checkpoint."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pandas as pd
import pytest
import torch

import gmdp_envs  # noqa: F401
from benchmarks import probe_diagnosis
from benchmarks.probe import VisitedStates, pick_states, probe
from benchmarks.runner import eval_seed

E_, TEMP = 3, 0.5


def values(*rows: list[float]) -> list[torch.Tensor]:
    return [torch.tensor(r) for r in rows]


def test_parting_finds_nothing_in_equal_plans() -> None:
    v = values([5.0, 4.0, 3.0, 2.0, 1.0], [1.0, 2.0, 3.0, 4.0, 5.0])
    out = probe_diagnosis.parting(v, [t.clone() for t in v], E_, TEMP, 0.5)
    assert out["parted_at"] is None and out["value_diff"] == 0.0
    assert out["boundary_gap"] == pytest.approx(1.0) and out["elite_spread"] == pytest.approx(2.0)  # last iteration


@pytest.mark.parametrize("moved, where", [
    ([[5.0, 4.0, 3.0, 3.5, 1.0], [1.0, 2.0, 3.0, 4.0, 5.0]], "elites 0"),  # a swap across the elite boundary
    ([[5.0, 4.0, 3.0, 2.0, 1.0], [1.0, 3.5, 3.0, 4.0, 5.0]], "elites 1"),
    ([[5.0, 3.0, 4.0, 2.0, 1.0], [1.0, 2.0, 3.0, 4.0, 5.0]], None),        # another order, then the same plan
    ([[5.0, 4.0, 3.0, 2.0, 1.0], [1.0, 2.0, 5.0, 4.0, 3.0]], "draw"),      # the same elites, drawn in another order
])
def test_parting_names_the_first_selection_that_differs(moved: list[list[float]], where: str | None) -> None:
    base = values([5.0, 4.0, 3.0, 2.0, 1.0], [1.0, 2.0, 3.0, 4.0, 5.0])
    assert probe_diagnosis.parting(base, values(*moved), E_, TEMP, 0.5)["parted_at"] == where


def test_parting_sees_a_draw_that_picks_another_candidate() -> None:
    # Same elites in the same order, but the scores differ enough that u = 0.8 falls on another elite.
    base, moved = values([3.0, 2.9, 2.8, 0.0]), values([3.0, 0.5, 0.4, 0.0])
    assert probe_diagnosis.parting(base, moved, E_, 10.0, 0.8)["parted_at"] == "draw"
    with pytest.raises(ValueError, match="same number of iterations"):
        probe_diagnosis.parting(base, base + base, E_, TEMP, 0.5)


@pytest.mark.slow
@pytest.mark.parametrize("env_id, group, backend, pairs", [
    ("GMDP/PointMass3D-1ball-v0", "O", "fourier", 2 * 24),  # every element
    ("GMDP/Reacher-easy-v0", "O2", "auto", 2 * 25),         # the identity and the probe's 24 Haar-random draws
])
def test_the_cli_replays_the_probe_of_a_checkpoint(tmp_path, caplog, env_id, group, backend, pairs) -> None:
    import agents

    env = gym.make(env_id)
    env.reset(seed=0)
    agent = agents.make("eq-tdmpc", env, preset="smoke", seed=0, group=group, backend=backend)
    agent.learn(env, 600)
    ckpt = tmp_path / "checkpoint.pt"
    agent.save(ckpt)
    # The runner's probe of this evaluation, as the run would record it.
    visited = VisitedStates(gym.make(env_id))
    agent.evaluate(visited, 1, seed=eval_seed(3, agent.env_steps))
    expected = probe(agent, "eq-tdmpc", visited, pick_states(visited.states, 2), seed=eval_seed(3, agent.env_steps))

    out = tmp_path / "pairs.csv"
    caplog.set_level("INFO", logger="benchmarks.probe_diagnosis")
    assert probe_diagnosis.main([str(ckpt), "--seed", "3", "--episodes", "1", "--probe-states", "2",
                                 "--csv", str(out)]) == 0
    d = pd.read_csv(out)
    assert len(d) == pairs and set(d.group) == {group} and (d.env_step == 600).all()
    assert d.gap.mean() == pytest.approx(expected["equivariance_mean"], rel=1e-6, abs=1e-12)
    assert d.gap.max() == pytest.approx(expected["equivariance_max"], rel=1e-6, abs=1e-12)
    assert "probe gap: mean" in caplog.text and "parted at" in caplog.text
    assert np.isfinite(d.value_diff).all()


def test_the_cli_reports_a_bad_checkpoint_in_one_line(tmp_path, capsys) -> None:
    bad = tmp_path / "checkpoint.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(SystemExit) as e:
        probe_diagnosis.main([str(bad), "--seed", "0"])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert str(bad) in err[-1] and "Traceback" not in "".join(err)
