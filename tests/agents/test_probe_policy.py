"""Each agent's ``probe_policy`` with ``gmdp_envs.policy_equivariance``: about 0 for eq-tdmpc's planner with
fixed noise, clearly more for tdmpc (untrained, or with random weights), and probing draws from none of
the agent's RNG streams."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch

import agents
import gmdp_envs  # noqa: F401  (registers the envs)
from gmdp_envs import policy_equivariance

pytest.importorskip("escnn")

ENV3D = "GMDP/PointMass3D-1ball-v0"
TINY = dict(enc_dim=16, mlp_dim=24, latent_dim=8, num_samples=24, num_elites=6, iterations=2, horizon=3,
            mixture_coef=0.25, seed_steps=10, horizon_schedule_steps=0, std_schedule_steps=0)


def _states(n: int = 3) -> tuple[object, np.ndarray]:
    env = gym.make(ENV3D)
    states = np.stack([env.reset(seed=i)[0] for i in range(n)])
    states += (0.3 * np.random.default_rng(0).normal(size=states.shape)).astype(np.float32)
    return env, states


def _perturb(agent) -> None:
    """Random weights everywhere: TD-MPC zero-inits reward and Q, and with all returns tied the plan would
    not depend on the state at all (trivially equivariant under signed permutations)."""
    gen = torch.Generator().manual_seed(1)
    with torch.no_grad():
        for p in agent.model.parameters():
            p.add_(0.3 * torch.randn(p.shape, generator=gen))
    agent.model.eval()


def _gap(agent, sym, group: str, states: np.ndarray, seed: int = 0):
    return policy_equivariance(agent.probe_policy(seed), sym, group, states, noise_frame=True)


@pytest.mark.parametrize("group", ["O", "I"])
def test_eq_tdmpc_planner_with_fixed_noise_is_equivariant_and_tdmpc_is_not(group: str) -> None:
    env, states = _states()
    sym = env.unwrapped.symmetry
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        eq = agents.make("eq-tdmpc", env, preset="smoke", seed=0, group=group, backend="fourier", **TINY)
    plain = agents.make("tdmpc", env, preset="smoke", seed=0, **TINY)
    _perturb(eq)
    _perturb(plain)
    gap = _gap(eq, sym, group, states)
    print(f"eq-tdmpc {group}: probe mean {gap.mean:.2e} max {gap.max:.2e}")
    assert gap.max < 1e-4 and gap.n_states == len(states)
    assert _gap(plain, sym, group, states).mean > 1e-2
    # Control: the same eq planner with its noise left untransformed is not equivariant.
    frozen = agents.make("eq-tdmpc", env, preset="smoke", seed=0, group=group, backend="fourier", **TINY)
    _perturb(frozen)
    fixed = frozen.probe_policy(0)
    assert policy_equivariance(lambda s: fixed(s, np.eye(3)), sym, group, states).mean > 1e-2


def test_untrained_tdmpc_is_clearly_not_equivariant() -> None:
    env, states = _states()
    agent = agents.make("tdmpc", env, preset="smoke", seed=0)
    gap = _gap(agent, env.unwrapped.symmetry, "I", states)  # the default group in 3D
    print(f"untrained tdmpc, I: probe mean {gap.mean:.2e} max {gap.max:.2e}")
    assert gap.mean > 1e-2


def test_probing_draws_from_no_agent_rng_and_changes_no_return() -> None:
    env, states = _states(2)
    sym = env.unwrapped.symmetry
    a = agents.make("tdmpc", env, preset="smoke", seed=0, **TINY)
    b = agents.make("tdmpc", gym.make(ENV3D), preset="smoke", seed=0, **TINY)
    a.learn(env, 80)
    b.learn(b_env := gym.make(ENV3D), 80)
    gens = (a._gen.get_state(), a._act_gen.get_state())
    first, again = _gap(a, sym, "I", states, seed=4), _gap(a, sym, "I", states, seed=4)
    assert first.mean > 1e-3 and np.array_equal(first.per_element, again.per_element)  # fixed by its seed
    assert not np.array_equal(_gap(a, sym, "I", states, seed=5).per_element, first.per_element)
    assert torch.equal(a._gen.get_state(), gens[0]) and torch.equal(a._act_gen.get_state(), gens[1])
    assert a.evaluate(gym.make(ENV3D), 1, seed=9) == b.evaluate(gym.make(ENV3D), 1, seed=9)
    a.learn(env, 40)
    b.learn(b_env, 40)
    assert a._last_metrics == b._last_metrics

    sac = agents.make("sac", gym.make(ENV3D), preset="smoke", seed=0)
    rng = np.random.get_state()[1].copy(), torch.get_rng_state()
    sac_gap = _gap(sac, sym, "I", states)
    assert np.array_equal(np.random.get_state()[1], rng[0]) and torch.equal(torch.get_rng_state(), rng[1])
    assert sac_gap.mean > 1e-3  # a random MLP is not equivariant
