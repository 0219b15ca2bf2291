"""Dynamics are equivariant and rewards invariant under every element of every exact finite group.

For every registered id and every element g of every group in ``sym.exact_groups()``: the rollout
from ``rho_obs(g) s`` with actions ``rho_act(g) a_t`` equals ``rho_obs(g)`` of the rollout from ``s``
with ``a_t``, with the same rewards, to 1e-5, over K >= 20 steps from several varied states
(walls for the point mass, the wrist limit and the target for the reacher, radial clipping and
the target for the 3D balls). The worst errors per id are printed (``pytest -s``) and summarised
at the end of the module.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import gmdp_envs

K_STEPS = 25
TOL = 1e-5
# The reacher's 0/1 reward flips on the target boundary; steps closer than this to it are skipped.
BOUNDARY_MARGIN = 1e-5

_SUMMARY: dict[str, tuple[float, float, int]] = {}


@pytest.fixture(scope="module", autouse=True)
def _print_summary():
    yield
    if _SUMMARY:
        lines = ["", "worst equivariance error per id (obs, reward, #group elements):"]
        for env_id, (e_obs, e_rew, n) in _SUMMARY.items():
            lines.append(f"  {env_id:34s} obs {e_obs:.2e}  reward {e_rew:.2e}  ({n} elements)")
        print("\n".join(lines))


def _unique_elements(sym) -> np.ndarray:
    """All elements of all exact finite groups, duplicates (e.g. C2 inside C4) removed."""
    mats: list[np.ndarray] = []
    for name in sym.exact_groups():
        assert sym.is_exact(name)
        for g in sym.group(name).elements:
            if not any(np.allclose(g, h, atol=1e-9) for h in mats):
                mats.append(g)
    return np.stack(mats)


def _states_and_actions(env_id: str, env, rng: np.random.Generator):
    """Several varied (state, action sequence) pairs that exercise the task's special cases."""
    base = env.unwrapped
    n_act = base.action_space.shape[0]
    cases = []
    for seed in range(2):  # the task's own initial distribution
        obs, _ = base.reset(seed=seed)
        cases.append((obs, rng.uniform(-1, 1, (K_STEPS, n_act))))
    if env_id == "GMDP/PointMass2D-v0":
        # Driven into a wall and into a corner (joint limits at +-0.29 active).
        cases.append((np.array([0.28, -0.1, 0.5, 0.0], np.float32), np.tile([1.0, 0.3], (K_STEPS, 1))))
        cases.append((np.array([-0.27, 0.28, -0.4, 0.6], np.float32), np.tile([-1.0, 1.0], (K_STEPS, 1))))
        # At the target (rewards well above 0).
        cases.append((np.array([0.005, -0.003, 0.02, 0.01], np.float32), rng.uniform(-0.3, 0.3, (K_STEPS, n_act))))
    elif env_id.startswith("GMDP/Reacher"):
        # Wrist at 155 deg moving outward and pushed into its +-160 deg limit.
        w = np.deg2rad(155.0)
        cases.append((np.array([np.cos(1.0), np.sin(1.0), np.cos(w), np.sin(w), 0.1, -0.05, 0.5, 3.0],
                               np.float32), np.tile([0.2, 1.0], (K_STEPS, 1))))
        # Finger well inside the target (reward 1 at first), fast shoulder.
        cases.append((np.array([np.cos(-2.0), np.sin(-2.0), np.cos(0.7), np.sin(0.7), 0.002, -0.003, 4.0, -1.0],
                               np.float32), rng.uniform(-1, 1, (K_STEPS, n_act))))
    else:
        # Near the target (rewards well above 0) with forces of norm up to sqrt(3): the radial clip is active.
        n_balls = base.n_balls
        pos = rng.normal(size=(n_balls, 3)) * 0.01
        vel = rng.normal(size=(n_balls, 3)) * 0.05
        state = np.concatenate([pos, vel], axis=1).reshape(-1).astype(np.float32)
        actions = rng.uniform(-1, 1, (K_STEPS, n_act))
        actions[:5] = np.sign(actions[:5])  # corners of the box: norm sqrt(3)
        cases.append((state, actions))
        far = np.concatenate([rng.normal(size=(n_balls, 3)) * 0.2, rng.normal(size=(n_balls, 3))], axis=1)
        cases.append((far.reshape(-1).astype(np.float32), 3 * rng.uniform(-1, 1, (K_STEPS, n_act))))
    return cases


def _rollout(base, state: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    obs, _ = base.reset(options={"state": state})
    observations, rewards = [obs], []
    for a in actions:
        obs, r, terminated, truncated, _ = base.step(a)
        assert not terminated and not truncated
        observations.append(obs)
        rewards.append(r)
    return np.asarray(observations, np.float64), np.asarray(rewards, np.float64)


def _reward_boundary_ok(env_id: str, base, observations: np.ndarray) -> np.ndarray:
    """Mask of steps whose reward is away from the reacher's 0/1 boundary (all True otherwise)."""
    if not env_id.startswith("GMDP/Reacher"):
        return np.ones(len(observations) - 1, bool)
    radii = base.physics.named.model.geom_size[["target", "finger"], 0].sum()
    dist = np.linalg.norm(observations[1:, 4:6], axis=1)
    return np.abs(dist - radii) > BOUNDARY_MARGIN


@pytest.mark.parametrize("env_id", gmdp_envs.ENV_IDS)
def test_rollouts_equivariant(env_id: str) -> None:
    env = gym.make(env_id)
    base = env.unwrapped
    sym = base.symmetry
    elements = _unique_elements(sym)
    assert np.allclose(elements[0], np.eye(sym.dim))
    rng = np.random.default_rng(0)
    worst_obs = worst_rew = 0.0
    rewards_seen = []
    for state, actions in _states_and_actions(env_id, env, rng):
        ref_obs, ref_rew = _rollout(base, state, actions)
        ok = _reward_boundary_ok(env_id, base, ref_obs)
        assert ok.mean() > 0.9, "too many steps on the reward boundary: choose other states"
        rewards_seen.append(ref_rew)
        for g in elements:
            r_obs, r_act = sym.rho_obs(g), sym.rho_act(g)
            g_obs, g_rew = _rollout(base, r_obs @ state.astype(np.float64), actions @ r_act.T)
            worst_obs = max(worst_obs, float(np.abs(g_obs - ref_obs @ r_obs.T).max()))
            worst_rew = max(worst_rew, float(np.abs(g_rew - ref_rew)[ok].max()))
    _SUMMARY[env_id] = (worst_obs, worst_rew, len(elements))
    print(f"\n{env_id}: worst obs error {worst_obs:.2e}, worst reward error {worst_rew:.2e} "
          f"over {len(elements)} group elements, {K_STEPS} steps")
    # The test must be able to fail: rewards vary and states move.
    assert np.ptp(np.concatenate(rewards_seen)) > 1e-3, "no reward signal in the test rollouts"
    assert worst_obs < TOL, f"{env_id}: dynamics not equivariant (error {worst_obs:.2e})"
    assert worst_rew < TOL, f"{env_id}: reward not invariant (error {worst_rew:.2e})"


def test_check_detects_a_broken_symmetry() -> None:
    """Sanity check of the method: per-coordinate clipping breaks O(3), and the check sees it."""
    env = gym.make("GMDP/PointMass3D-1ball-v0").unwrapped
    sym = env.symmetry
    state = np.array([0.05, -0.02, 0.01, 0.0, 0.0, 0.0])
    actions = np.tile([1.0, 1.0, 1.0], (K_STEPS, 1))
    c, s = np.cos(np.pi / 4), np.sin(np.pi / 4)
    g = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])  # in O(3), not in the cube group
    ref_obs, _ = _rollout(env, state, actions)
    # Clip per coordinate (the wrong thing) before the env's own radial clip.
    clipped = np.clip(actions @ sym.rho_act(g).T, -1, 1)
    g_obs, _ = _rollout(env, sym.rho_obs(g) @ state, clipped)
    assert np.abs(g_obs - ref_obs @ sym.rho_obs(g).T).max() > 1e-3
    # ... while the env's radial clipping alone keeps it exact.
    g_obs, _ = _rollout(env, sym.rho_obs(g) @ state, actions @ sym.rho_act(g).T)
    assert np.abs(g_obs - ref_obs @ sym.rho_obs(g).T).max() < TOL


def test_point_mass_2d_is_not_more_than_d4_symmetric() -> None:
    """The square walls break rotations outside D4: the declared group is not overclaimed."""
    env = gym.make("GMDP/PointMass2D-v0").unwrapped
    sym = env.symmetry
    assert not sym.is_exact("C8") and not sym.is_exact("D8")
    state = np.array([0.25, 0.0, 0.8, 0.0])  # runs into the x wall within a few steps
    actions = np.tile([0.5, 0.0], (K_STEPS, 1))
    ref_obs, _ = _rollout(env, state, actions)
    g = sym.group("C8").elements[1]  # rotation by 45 degrees
    g_obs, _ = _rollout(env, sym.rho_obs(g) @ state, actions @ sym.rho_act(g).T)
    assert np.abs(g_obs - ref_obs @ sym.rho_obs(g).T).max() > 1e-2


N_HAAR = 64


def _full_orthogonal_ids() -> list[str]:
    """The ids whose exact group is all of O(2) / O(3) (not the box-bounded PointMass2D, nor the tasks whose
    gravity or tilt leaves a subgroup)."""
    out = []
    for e in gmdp_envs.ENV_IDS:
        sym = gym.make(e).unwrapped.symmetry
        if sym.is_exact("O3" if sym.dim == 3 else "O2"):
            out.append(e)
    return out


def test_the_haar_check_covers_the_o2_and_o3_tasks() -> None:
    ids = _full_orthogonal_ids()
    assert "GMDP/PointMass3D-5ball-v0" in ids and "GMDP/Reacher-hard-v0" in ids
    assert "GMDP/PointMass2D-v0" not in ids and "GMDP/PointMass3D-1ball-gravity-v0" not in ids


@pytest.mark.parametrize("env_id", _full_orthogonal_ids())
def test_rollouts_equivariant_under_haar_random_elements(env_id: str) -> None:
    """The continuous exact group (O(2) / O(3)): the same check at 64 Haar-random elements of it."""
    env = gym.make(env_id)
    base = env.unwrapped
    sym = base.symmetry
    name = "O3" if sym.dim == 3 else "O2"
    assert sym.is_exact(name)
    elements = sym.group(name).sample(N_HAAR, np.random.default_rng(1))
    rng = np.random.default_rng(0)
    worst_obs = worst_rew = 0.0
    for state, actions in _states_and_actions(env_id, env, rng):
        ref_obs, ref_rew = _rollout(base, state, actions)
        ok = _reward_boundary_ok(env_id, base, ref_obs)
        for g in elements:
            r_obs, r_act = sym.rho_obs(g), sym.rho_act(g)
            g_obs, g_rew = _rollout(base, r_obs @ state.astype(np.float64), actions @ r_act.T)
            worst_obs = max(worst_obs, float(np.abs(g_obs - ref_obs @ r_obs.T).max()))
            worst_rew = max(worst_rew, float(np.abs(g_rew - ref_rew)[ok].max()))
    print(f"\n{env_id}: {name}, {N_HAAR} Haar-random elements: worst obs error {worst_obs:.2e}, reward {worst_rew:.2e}")
    assert worst_obs < TOL and worst_rew < TOL
