"""TD-MPC's planner: MPPI-weighted CEM over latent rollouts of the TOLD model, with policy-prior samples.

The planner is a pure function of its inputs: all randomness comes in through ``noise`` (a ``PlanNoise``),
so that it is deterministic given the noise and can be tested, e.g. for equivariance: transforming the
observation by rho_S(g) and every action-shaped noise tensor by rho_A(g) must transform the plan by rho_A(g)
when the model is equivariant and the action geometry commutes with rho_A (``FieldGeometry``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor

from agents.tdmpc.action_space import ActionGeometry
from agents.tdmpc.networks import TOLD


def linear_schedule(init: float, final: float, duration: int, step: int) -> float:
    """TD-MPC's ``linear(init, final, duration)`` schedule at ``step``."""
    if duration <= 0:
        return final
    mix = min(max(step / duration, 0.0), 1.0)
    return (1.0 - mix) * init + mix * final


def num_pi_trajs(mixture_coef: float, num_samples: int) -> int:
    """How many of the candidates are policy-prior trajectories (TD-MPC: int(0.05 * 512) = 25)."""
    return int(mixture_coef * num_samples)


@dataclass
class PlanNoise:
    """All randomness of one call to ``plan``; every entry is standard normal unless stated.

    With H the horizon of this call, N = num_samples, P = num_pi_trajs and A = act_dim:

    - ``pi_traj``  (H, P, A):        noise of the policy prior while rolling out its P trajectories;
    - ``samples``  (I, H, N, A):     Gaussian action noise of each of the I CEM iterations;
    - ``value_pi`` (I, N+P, A):      noise of the policy prior's action at the end of each candidate's
      rollout (the terminal Q(z_H, pi(z_H)) of the value estimate), per iteration; with ``act_transforms``
      a transformed candidate uses its original's noise, transformed alike (keeps g_augment equivariant
      for non-abelian groups);
    - ``elite_u``  ():               uniform in [0, 1): picks the executed elite by its score;
    - ``explore``  (A,):             exploration noise added to the first action when not in eval mode.

    Every entry except ``elite_u`` is action-shaped on its last axis, so it transforms with rho_A.
    """

    pi_traj: Tensor
    samples: Tensor
    value_pi: Tensor
    elite_u: Tensor
    explore: Tensor

    @staticmethod
    def draw(iterations: int, horizon: int, num_samples: int, num_pi: int, act_dim: int,
             generator: torch.Generator) -> PlanNoise:
        """Draw fresh noise from ``generator`` (fixed order, so the stream is reproducible)."""
        g = generator
        return PlanNoise(
            pi_traj=torch.randn(horizon, num_pi, act_dim, generator=g),
            samples=torch.randn(iterations, horizon, num_samples, act_dim, generator=g),
            value_pi=torch.randn(iterations, num_samples + num_pi, act_dim, generator=g),
            elite_u=torch.rand((), generator=g),
            explore=torch.randn(act_dim, generator=g),
        )

    def map_actions(self, rho: Tensor) -> PlanNoise:
        """The noise with every action-shaped entry multiplied by ``rho`` (A, A): x -> rho x."""
        return PlanNoise(self.pi_traj @ rho.T, self.samples @ rho.T, self.value_pi @ rho.T,
                         self.elite_u.clone(), self.explore @ rho.T)


@dataclass
class PlanResult:
    """The executed action (A,), the new mean (H, A) (warm start of the next step) and the final std (H, A)."""

    action: Tensor
    mean: Tensor
    std: Tensor


def mppi_score(elite_value: Tensor, temperature: float) -> Tensor:
    """The MPPI weights of the elites' values (E, 1): exp(temperature * (value - max)), summing to 1."""
    score = torch.exp(temperature * (elite_value - elite_value.max(0).values))
    return score / score.sum(0)


def pick_elite(score: Tensor, u: float | Tensor) -> int:
    """The elite (index into ``score``, (E,), in the elites' order) that the uniform draw ``u`` picks with
    probability equal to its score."""
    cdf = torch.cumsum(score, 0)
    return int(torch.searchsorted(cdf, u * cdf[-1], right=True).clamp(max=score.shape[0] - 1))


@torch.no_grad()
def estimate_value(model: TOLD, z: Tensor, actions: Tensor, discount: float, min_std: float,
                   pi_noise: Tensor, noise_clip: float) -> Tensor:
    """G = sum_t gamma^t R(z_t, a_t) + gamma^H min(Q1, Q2)(z_H, pi(z_H)) for each candidate: (M, 1).

    The loop over the horizon is plain Python on a shape, so ``torch.compile`` unrolls it into one graph
    per horizon (``estimate_value.__wrapped__`` is the function without the no_grad wrapper to compile).
    """
    G, gamma_t = 0.0, 1.0
    for t in range(actions.shape[0]):
        z, r = model.next(z, actions[t])
        G = G + gamma_t * r
        gamma_t *= discount
    a_H = model.pi(z, min_std, pi_noise, noise_clip)
    q1, q2 = model.Q(z, a_H)
    return G + gamma_t * torch.min(q1, q2)


@torch.no_grad()
def plan(
    model: TOLD,
    obs: Tensor,
    noise: PlanNoise,
    *,
    horizon: int,
    std_floor: float,
    iterations: int,
    num_samples: int,
    num_elites: int,
    num_pi: int,
    temperature: float,
    momentum: float,
    min_std: float,
    max_std: float,
    discount: float,
    noise_clip: float = 0.3,
    prev_mean: Tensor | None = None,
    eval_mode: bool = False,
    act_transforms: Tensor | None = None,
    value_fn: Callable[..., Tensor] = estimate_value,
) -> PlanResult:
    """Plan one action from observation ``obs`` (obs_dim,) with TD-MPC's MPPI-weighted CEM.

    ``horizon`` and ``std_floor`` are the current values of TD-MPC's schedules; ``prev_mean`` (the previous
    step's mean, or None at the first step of an episode) warm-starts the mean shifted by one step.
    ``act_transforms`` (K, A, A), optional: every candidate sequence is also evaluated transformed by each
    matrix (candidate k*(N+P) + j is a_j mapped by matrix k); the first should be the identity.
    All action operations (clamp, squash, noise clip, std reduction) go through ``model.geometry``.
    Elite selection and the MPPI weights depend on the estimated returns only. ``value_fn`` computes them,
    with :func:`estimate_value`'s signature (the agent passes a compiled one with ``compile=True``).
    """
    geometry: ActionGeometry = model.geometry
    A = geometry.act_dim
    z0 = model.h(obs.reshape(1, -1))

    # Policy-prior trajectories (sampled once, reused in every iteration).
    pi_actions = obs.new_empty(horizon, num_pi, A)
    if num_pi > 0:
        z = z0.expand(num_pi, -1)
        for t in range(horizon):
            pi_actions[t] = model.pi(z, min_std, noise.pi_traj[t], noise_clip)
            z, _ = model.next(z, pi_actions[t])

    # Sampling distribution, warm-started from the previous step's mean shifted by one step.
    mean = obs.new_zeros(horizon, A)
    std = obs.new_full((horizon, A), max_std)
    if prev_mean is not None:
        k = min(horizon, prev_mean.shape[0]) - 1
        if k > 0:
            mean[:k] = prev_mean[1 : k + 1]

    K = 1 if act_transforms is None else act_transforms.shape[0]
    z = z0.expand(K * (num_samples + num_pi), -1)
    for i in range(iterations):
        a = geometry.clamp(mean.unsqueeze(1) + std.unsqueeze(1) * noise.samples[i])  # (H, N, A)
        a = torch.cat([a, pi_actions], dim=1)  # (H, N+P, A)
        value_noise = noise.value_pi[i]
        if act_transforms is not None:
            a = torch.einsum("kab,hnb->hkna", act_transforms, a).reshape(horizon, -1, A)
            value_noise = torch.einsum("kab,nb->kna", act_transforms, value_noise).reshape(-1, A)
        value = value_fn(model, z, a, discount, min_std, value_noise, noise_clip).nan_to_num_(0.0)
        elite_idxs = torch.topk(value.squeeze(1), num_elites, dim=0).indices
        elite_value, elite_actions = value[elite_idxs], a[:, elite_idxs]  # (E, 1), (H, E, A)

        # MPPI weights of the elites, then moment matching with momentum on the mean.
        score = mppi_score(elite_value, temperature)
        new_mean = (score.unsqueeze(0) * elite_actions).sum(1) / (score.sum(0) + 1e-9)
        var = (score.unsqueeze(0) * (elite_actions - new_mean.unsqueeze(1)) ** 2).sum(1) / (score.sum(0) + 1e-9)
        new_std = geometry.reduce_std(var).clamp(std_floor, max_std)
        mean, std = momentum * mean + (1.0 - momentum) * new_mean, new_std

    # Execute the first action of one elite, chosen with probability equal to its score.
    action = elite_actions[0, pick_elite(score.squeeze(1), noise.elite_u)]
    if not eval_mode:
        action = action + std[0] * noise.explore
    return PlanResult(action=geometry.clamp(action), mean=mean, std=std)
