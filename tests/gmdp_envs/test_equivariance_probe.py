"""The policy-equivariance probe: about 0 for exactly equivariant policies, clearly more for others."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import gmdp_envs
from gmdp_envs import policy_equivariance

ENV3D, ENV2D = "GMDP/PointMass3D-1ball-v0", "GMDP/PointMass2D-v0"


def _sym_and_states(env_id: str, n: int = 6) -> tuple[gmdp_envs.GeometricSymmetry, np.ndarray]:
    env = gym.make(env_id)
    states = np.stack([env.reset(seed=i)[0] for i in range(n)])
    states += (0.2 * np.random.default_rng(0).normal(size=states.shape)).astype(states.dtype)  # moving, too
    sym = env.unwrapped.symmetry
    env.close()
    return sym, states


def _radial_pd(s: np.ndarray) -> np.ndarray:
    """PD control toward the origin, clipped radially: commutes with every orthogonal matrix."""
    u = -3.0 * s[:3] - 0.5 * s[3:6]
    return u / max(1.0, float(np.linalg.norm(u)))


def _box_pd(s: np.ndarray) -> np.ndarray:
    """The same control clipped per coordinate: commutes with signed permutations only."""
    return np.clip(-3.0 * s[:3] - 0.5 * s[3:6], -1.0, 1.0)


@pytest.mark.parametrize("group", ["T", "O", "I", "Oh", "Ih"])
def test_exactly_equivariant_toy_policy_is_about_zero_for_every_element(group: str) -> None:
    sym, states = _sym_and_states(ENV3D)
    gap = policy_equivariance(_radial_pd, sym, group, states)
    assert gap.group == group and gap.n_states == len(states) and gap.per_element.shape == (sym.group(group).order,)
    assert gap.max < 1e-4 and gap.mean <= gap.max
    assert gap.per_element[0] == 0.0  # the identity: a deterministic policy


def test_a_policy_that_is_not_equivariant_is_clearly_not() -> None:
    sym, states = _sym_and_states(ENV3D)
    assert policy_equivariance(_box_pd, sym, "O", states).max < 1e-4  # O: signed permutations
    gap = policy_equivariance(_box_pd, sym, "I", states)  # I rotates the box's corners off the box
    assert gap.mean > 1e-2 and gap.max > gap.mean
    biased = policy_equivariance(lambda s: _radial_pd(s) * 0.5 + np.array([0.3, 0.0, 0.0]), sym, "O", states)
    assert biased.mean > 1e-2
    assert np.count_nonzero(biased.per_element > 1e-2) == 24 - 4  # all but the 4 turns about the x axis


def test_noise_frame_makes_a_stochastic_equivariant_policy_zero() -> None:
    """A policy with fixed noise is equivariant only when the noise is transformed with the state."""
    sym, states = _sym_and_states(ENV3D)
    eps = np.random.default_rng(3).normal(size=3) * 0.3

    def noisy(s: np.ndarray, rho_act: np.ndarray) -> np.ndarray:
        return _radial_pd(s) + rho_act @ eps

    assert policy_equivariance(noisy, sym, "I", states, noise_frame=True).max < 1e-4
    frozen = policy_equivariance(lambda s: noisy(s, np.eye(3)), sym, "I", states)
    assert frozen.mean > 1e-2


def test_planar_groups() -> None:
    sym, states = _sym_and_states(ENV2D)

    def pd2(s: np.ndarray) -> np.ndarray:
        return np.clip(-3.0 * s[:2] - 0.5 * s[2:4], -1.0, 1.0)

    assert policy_equivariance(pd2, sym, "D4", states).max < 1e-4
    assert policy_equivariance(pd2, sym, "D8", states).mean > 1e-2


def test_float32_states_are_passed_as_float32() -> None:
    sym, states = _sym_and_states(ENV3D)
    seen: list[np.dtype] = []
    policy_equivariance(lambda s: seen.append(s.dtype) or _radial_pd(s), sym, "O", states[:1].astype(np.float32))
    assert set(seen) == {np.dtype(np.float32)} and len(seen) == 25  # identity + 24 elements, per state


def test_bad_input_is_one_line_errors() -> None:
    sym, states = _sym_and_states(ENV3D, 2)
    with pytest.raises(ValueError, match=r"states must have shape \(N >= 1, 6\)"):
        policy_equivariance(_radial_pd, sym, "O", states[:, :4])
    with pytest.raises(ValueError, match="states must be finite"):
        policy_equivariance(_radial_pd, sym, "O", np.full((1, 6), np.nan))
    with pytest.raises(ValueError, match=r"policy must return a finite action of shape \(3,\), got shape \(2,\)"):
        policy_equivariance(lambda s: np.zeros(2), sym, "O", states)
    with pytest.raises(ValueError, match="non-finite"):
        policy_equivariance(lambda s: np.full(3, np.inf), sym, "O", states)
    with pytest.raises(ValueError, match="unknown group 'D4' for dim 3"):
        policy_equivariance(_radial_pd, sym, "D4", states)
