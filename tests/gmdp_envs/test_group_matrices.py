"""Stacked group matrices and batched transforms: every row equals its own element's rho times the row."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import gmdp_envs
from gmdp_envs import GroupMatrices

CASES = [("GMDP/PointMass2D-v0", "D4"), ("GMDP/Reacher-easy-v0", "D8"), ("GMDP/PointMass3D-2ball-v0", "Ih")]


def _sym(env_id: str) -> gmdp_envs.GeometricSymmetry:
    env = gym.make(env_id)
    try:
        return env.unwrapped.symmetry
    finally:
        env.close()


@pytest.mark.parametrize("env_id,group", CASES)
def test_stacks_are_the_symmetry_matrices_in_group_order(env_id: str, group: str) -> None:
    sym = _sym(env_id)
    mats = sym.group_matrices(group)
    elements = sym.group(group).elements
    assert mats.name == group and mats.order == len(elements)
    assert (mats.obs_dim, mats.act_dim) == (sym.obs_dim, sym.act_dim)
    assert np.array_equal(mats.elements, elements)
    for k, g in enumerate(elements):
        assert np.array_equal(mats.rho_obs[k], sym.rho_obs(g)) and np.array_equal(mats.rho_act[k], sym.rho_act(g))
    with pytest.raises(ValueError, match="read-only"):
        mats.rho_obs[0, 0, 0] = 2.0


@pytest.mark.parametrize("env_id,group", CASES)
def test_batch_transform_equals_the_rows_transformed_one_by_one(env_id: str, group: str) -> None:
    sym = _sym(env_id)
    mats = sym.group_matrices(group)
    rng = np.random.default_rng(0)
    B, H = 3 * mats.order, 4
    k = rng.permutation(np.arange(B) % mats.order)  # every element, in shuffled rows
    obs = rng.normal(size=(B, sym.obs_dim)).astype(np.float32)
    act = rng.uniform(-1, 1, size=(H, B, sym.act_dim)).astype(np.float32)  # a leading time axis
    nxt = rng.normal(size=(H, B, sym.obs_dim))
    o, a, n = mats.transform(k, obs, act, nxt)
    assert (o.shape, a.shape, n.shape) == (obs.shape, act.shape, nxt.shape)
    assert (o.dtype, a.dtype, n.dtype) == (np.float32, np.float32, np.float64)
    for b in range(B):
        g = sym.group(group).elements[k[b]]
        assert np.allclose(o[b], sym.rho_obs(g) @ obs[b], atol=1e-6)
        for t in range(H):
            assert np.allclose(a[t, b], sym.rho_act(g) @ act[t, b], atol=1e-6)
            assert np.allclose(n[t, b], sym.rho_obs(g) @ nxt[t, b], atol=1e-12)
    assert np.array_equal(mats.transform_obs(k, obs), o) and np.array_equal(mats.transform_actions(k, act), a)
    # Control: shifting every row's element by one changes every row an element moves.
    wrong = mats.transform_obs((k + 1) % mats.order, obs)
    assert not np.allclose(wrong, o)


def test_identity_rows_are_unchanged_exactly() -> None:
    mats = _sym("GMDP/PointMass3D-1ball-v0").group_matrices("I")
    obs = np.random.default_rng(1).normal(size=(5, 6)).astype(np.float32)
    assert np.array_equal(mats.transform_obs(np.zeros(5, dtype=int), obs), obs)


def test_bad_input_is_one_line_errors() -> None:
    mats = _sym("GMDP/PointMass2D-v0").group_matrices("D4")
    obs = np.zeros((3, 4))
    with pytest.raises(ValueError, match=r"element indices must be in \[0, 8\)"):
        mats.transform_obs(np.array([0, 1, 8]), obs)
    with pytest.raises(ValueError, match="1-D array of integer indices"):
        mats.transform_obs(np.array([0.0, 1.0, 2.0]), obs)
    with pytest.raises(ValueError, match=r"obs must have shape \(\.\.\., 3, 4\)"):
        mats.transform_obs(np.arange(3), np.zeros((3, 5)))
    with pytest.raises(ValueError, match=r"actions must have shape \(\.\.\., 2, 2\)"):
        mats.transform_actions(np.arange(2), np.zeros((3, 2)))
    with pytest.raises(ValueError, match="unknown group 'X'"):
        _sym("GMDP/PointMass2D-v0").group_matrices("X")
    with pytest.raises(ValueError, match="shape"):
        GroupMatrices("bad", np.eye(2)[None], np.eye(3)[None], np.eye(2)[None].repeat(2, 0))
