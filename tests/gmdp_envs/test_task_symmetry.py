"""gmdp_envs.symmetry_gap: 0 to float rounding on the exact elements, nonzero and growing with g on the broken ones.

Controls both ways: without gravity every element of the same group has gap 0 (so a nonzero gap is gravity's
doing), and with gravity the broken elements of the same call are far from 0 (so a zero gap is not vacuous).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import gmdp_envs
from gmdp_envs import gap_table, symmetry_gap

ROUNDING = 1e-5  # float32 observations, as in tests/gmdp_envs/test_envs_equivariance.py


def _fixes_z(elements: np.ndarray) -> np.ndarray:
    return np.all(np.isclose(elements[:, :, 2], [0.0, 0.0, 1.0]), axis=1) & np.all(
        np.isclose(elements[:, 2], [0.0, 0.0, 1.0]), axis=1)


def _point_mass(gravity: float):
    return gym.make("GMDP/PointMass3D-v0", gravity=gravity, max_force=6.0)


def _near_target(n: int) -> np.ndarray:
    """Start states of one ball within 2 cm of the target, moving slowly: the reward is well above 0 there."""
    rng = np.random.default_rng(1)
    return np.concatenate([rng.normal(size=(n, 3)) * 0.01, rng.normal(size=(n, 3)) * 0.05], axis=1)


def test_gravity_gap_is_rounding_on_exact_elements_and_large_on_broken_ones() -> None:
    env = gym.make("GMDP/PointMass3D-1ball-gravity-v0")
    gap = symmetry_gap(env, "Oh", horizon=10, states=_near_target(4))
    assert gap.group == "Oh" and gap.elements.shape == (48, 3, 3) and (gap.n_states, gap.horizon) == (4, 10)
    exact = _fixes_z(gap.elements)
    np.testing.assert_array_equal(gap.exact, exact)  # the 8 elements of C4v fix z: the rest tilt gravity
    assert exact.sum() == 8 and exact[0]
    assert gap.dynamics[exact].max() < ROUNDING and gap.reward[exact].max() < 1e-9
    assert gap.dynamics[~exact].min() > 0.1 and gap.reward[~exact].min() > 1e-3
    assert gap.worst(True) == (gap.dynamics[exact].max(), gap.reward[exact].max())
    # every element of the axial group that remains is exact, from the task's own initial states too
    c8v = symmetry_gap(env, "C8v", n_states=4, horizon=10)
    assert c8v.exact.all() and c8v.dynamics.max() < ROUNDING and c8v.worst(False) == (0.0, 0.0)
    far = symmetry_gap(env, "Oh", n_states=4, horizon=10)  # the initial states: the broken elements show too
    assert far.dynamics[exact].max() < ROUNDING and far.dynamics[~exact].min() > 0.1


def test_without_gravity_every_element_is_exact() -> None:
    """The control: the same task and group without gravity (O(3)-symmetric) has no gap anywhere."""
    gap = symmetry_gap(_point_mass(0.0), "Oh", horizon=10, states=_near_target(4))
    assert gap.exact.all() and gap.dynamics.max() < ROUNDING and gap.reward.max() < 1e-9


def test_gap_grows_with_gravity() -> None:
    """Gravity enters the point mass's linear dynamics additively, so the dynamics gap of every broken element
    is proportional to g (the radial clip acts on the actions only); the reward gap grows with it too."""
    gaps = {g: symmetry_gap(_point_mass(g), "O", horizon=8, states=_near_target(3)) for g in (0.5, 2.0, 8.0)}
    broken = ~gaps[0.5].exact
    assert broken.sum() == 20  # O has 4 rotations about z; the other 20 elements tilt the z axis
    for g in (2.0, 8.0):
        np.testing.assert_allclose(gaps[g].dynamics[broken], gaps[0.5].dynamics[broken] * g / 0.5, rtol=1e-4)
        assert np.all(gaps[g].dynamics[broken] > 1e-3)
    assert gaps[0.5].reward[broken].max() < gaps[2.0].reward[broken].max() < gaps[8.0].reward[broken].max()


def test_tilted_reacher_keeps_only_the_mirror_of_the_downhill_axis() -> None:
    env = gym.make("GMDP/Reacher-easy-tilted-v0")
    gap = symmetry_gap(env, "D8", n_states=3, horizon=10)
    mirror = np.diag([1.0, -1.0])
    exact = np.array([np.allclose(g, np.eye(2)) or np.allclose(g, mirror) for g in gap.elements])
    np.testing.assert_array_equal(gap.exact, exact)
    assert gap.dynamics[exact].max() < ROUNDING
    assert gap.dynamics[~exact].min() > 1e-2
    level = symmetry_gap(gym.make("GMDP/Reacher-easy-v0"), "D8", n_states=3, horizon=10)  # the control
    assert level.exact.all() and level.dynamics.max() < ROUNDING


def test_bad_input() -> None:
    env = gym.make("GMDP/PointMass3D-1ball-gravity-v0")
    with pytest.raises(ValueError, match=r"unknown group 'D4' for dim 3"):
        symmetry_gap(env, "D4")
    for kwargs, what in (({"n_states": 0}, "n_states"), ({"horizon": 2.5}, "horizon"), ({"horizon": True}, "horizon")):
        with pytest.raises(ValueError, match=f"{what} must be a positive integer"):
            symmetry_gap(env, "C4v", **kwargs)
    with pytest.raises(ValueError, match="needs an env with a symmetry"):
        symmetry_gap(gym.make("CartPole-v1"), "C2")
    for bad in (np.zeros((0, 6)), np.zeros((2, 3)), np.zeros(6)):
        with pytest.raises(ValueError, match=r"states must have shape \(n >= 1, 6\)"):
            symmetry_gap(env, "C2", states=bad)


def test_gap_table_rows_are_the_gaps(capsys: pytest.CaptureFixture[str]) -> None:
    gap_table.main(["GMDP/PointMass3D-v0", "--groups", "Oh,C4v", "--kwargs", '{"max_force": 6}',
                    "--sweep", "gravity=0,9.81", "--n-states", "2", "--horizon", "5"])
    lines = capsys.readouterr().out.strip().splitlines()
    assert "\n".join(lines[:2]) == gap_table.HEADER and len(lines) == 6
    cells = [[c.strip() for c in line.strip("|").split("|")] for line in lines[2:]]
    assert [c[:3] for c in cells] == [
        ["GMDP/PointMass3D-v0 max_force=6 gravity=0.0", "Oh", "48 of 48"],
        ["GMDP/PointMass3D-v0 max_force=6 gravity=0.0", "C4v", "8 of 8"],
        ["GMDP/PointMass3D-v0 max_force=6 gravity=9.81", "Oh", "8 of 48"],
        ["GMDP/PointMass3D-v0 max_force=6 gravity=9.81", "C4v", "8 of 8"]]
    gap = symmetry_gap(gym.make("GMDP/PointMass3D-1ball-gravity-v0"), "Oh", n_states=2, horizon=5)
    assert cells[2][4] == f"{gap.worst(False)[0]:.2g} / {gap.worst(False)[1]:.2g}" and cells[3][4] == "-"
    for argv, message in ((["--sweep", "gravity"], "--sweep must be NAME=V1,V2"),
                          (["--sweep", "gravity=1"], "max_force=0.1 N cannot hold a ball"),
                          (["--groups", "D4"], "unknown group 'D4'")):
        with pytest.raises(SystemExit):
            gap_table.main(["GMDP/PointMass3D-v0", "--groups", "Oh", *argv])
        err = capsys.readouterr().err
        assert message in err and "Traceback" not in err


def test_public_name() -> None:
    assert gmdp_envs.symmetry_gap is symmetry_gap and "symmetry_gap" in gmdp_envs.__all__
