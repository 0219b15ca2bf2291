"""How equivariant is a policy? ``|pi(rho_S(g) s) - rho_A(g) pi(s)|`` over a group's elements and some states.

For any callable policy, observation -> action (numpy only, no torch)::

    gap = policy_equivariance(lambda s: model.predict(s, deterministic=True)[0], sym, "O", visited_states)
    gap.mean, gap.max                    # 0 for an exactly equivariant policy

A continuous group (``"O3"``, ``"SO2"``, ...) is probed at the identity and ``n_elements`` Haar-random elements.

A policy with internal randomness (a sampling-based planner with fixed noise, say) is equivariant when
transforming its state and its noise together transforms its action. With ``noise_frame=True`` the policy
is called as ``policy(obs, rho_act)``, with the ``(act_dim, act_dim)`` matrix of the element whose
transformed state it is given (the identity for the untransformed one); it should map its action-shaped
noise by that matrix (``noise -> rho_act @ noise``). An equivariant policy with noise whose distribution
is invariant (an isotropic Gaussian, say) then gives 0 for every draw of the noise.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from gmdp_envs.group_matrices import GroupMatrices

__all__ = ["EquivarianceGap", "policy_equivariance", "probed_elements"]


@dataclass(frozen=True, eq=False)  # an array field: no elementwise-ambiguous ==
class EquivarianceGap:
    """Result of :func:`policy_equivariance`.

    Attributes:
        group: the group's name.
        mean, max: mean and max over every (element, state) pair of the Euclidean norm
            ``|pi(rho_S(g) s) - rho_A(g) pi(s)|`` (actions in the env's units).
        n_states: how many states were probed.
        per_element: ``(order,)`` the mean over the states of each element's gap, in the group's order
            (a continuous group: the identity, then the sampled elements).
    """

    group: str
    mean: float
    max: float
    n_states: int
    per_element: np.ndarray = field(repr=False)


def probed_elements(symmetry: Any, group: str, *, n_elements: int = 24, rng: Any = 0) -> GroupMatrices:
    """The elements :func:`policy_equivariance` probes: every element of a finite ``group``, or the identity and
    ``n_elements`` Haar-random elements (drawn with ``rng``) of a continuous one."""
    if group in getattr(symmetry, "continuous_groups", list)():
        return GroupMatrices.sample(symmetry, group, n_elements, rng)
    return symmetry.group_matrices(group)


def policy_equivariance(policy: Callable[..., Any], symmetry: Any, group: str, states: Any, *,
                        noise_frame: bool = False, n_elements: int = 24, rng: Any = 0) -> EquivarianceGap:
    """Mean and max of ``|pi(rho_S(g) s) - rho_A(g) pi(s)|`` over every element ``g`` of ``group`` and ``states``.

    Args:
        policy: ``obs (obs_dim,) -> action (act_dim,)``; with ``noise_frame``, ``(obs, rho_act) -> action``
            (see the module docstring). It is called ``(order + 1) * len(states)`` times, the identity
            element included (a policy that is not deterministic shows up there).
        symmetry: the env's :class:`~gmdp_envs.GeometricSymmetry` (``env.unwrapped.symmetry``).
        group: a finite group name of ``symmetry`` (``symmetry.available_groups()``), or a continuous one
            (``symmetry.continuous_groups()``): then the identity and ``n_elements`` Haar-random elements
            drawn with ``rng`` (a seed or ``numpy.random.Generator``; ignored for a finite group) are probed.
        states: ``(N, obs_dim)`` observations, e.g. ones the policy visited. Each transformed state is
            given to the policy in the dtype of ``states`` (float32 for an env's observations).

    Raises:
        ValueError: for an unknown group, states of the wrong shape or non-finite, or a policy whose
            action is not a finite ``(act_dim,)`` vector.
    """
    mats = probed_elements(symmetry, group, n_elements=n_elements, rng=rng)
    s = np.asarray(states)
    if s.ndim != 2 or s.shape[0] < 1 or s.shape[1] != mats.obs_dim:
        raise ValueError(f"states must have shape (N >= 1, {mats.obs_dim}), got {s.shape}")
    if not np.issubdtype(s.dtype, np.floating):
        s = s.astype(np.float64)
    if not np.all(np.isfinite(s)):
        raise ValueError("states must be finite")
    identity = np.eye(mats.act_dim)

    def act(obs: np.ndarray, rho_act: np.ndarray) -> np.ndarray:
        a = np.asarray(policy(obs, rho_act) if noise_frame else policy(obs), dtype=np.float64)
        if a.shape != (mats.act_dim,) or not np.all(np.isfinite(a)):
            raise ValueError(f"policy must return a finite action of shape ({mats.act_dim},), got shape "
                             f"{a.shape}" + ("" if a.shape != (mats.act_dim,) else " with non-finite entries"))
        return a

    gaps = np.empty((mats.order, len(s)))
    for j, obs in enumerate(s):
        base = act(obs, identity)
        for k in range(mats.order):
            moved = (mats.rho_obs[k] @ obs.astype(np.float64)).astype(s.dtype)
            # A writable copy: torch warns on read-only arrays.
            gaps[k, j] = np.linalg.norm(act(moved, mats.rho_act[k].copy()) - mats.rho_act[k] @ base)
    per_element = gaps.mean(axis=1)
    per_element.setflags(write=False)
    return EquivarianceGap(group=mats.name, mean=float(gaps.mean()), max=float(gaps.max()),
                           n_states=len(s), per_element=per_element)
