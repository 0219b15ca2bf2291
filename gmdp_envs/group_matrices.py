"""A finite group's representation matrices, stacked, and transforms of batches by one element per row.

What a replay buffer needs to augment with an env's symmetry: every sampled transition
``(s, a, r, s')`` becomes ``(rho_S(g) s, rho_A(g) a, r, rho_S(g) s')`` for its own element ``g`` (rewards
are invariant, so they stay as they are)::

    mats = env.unwrapped.symmetry.group_matrices("O")     # mats.rho_obs (24, n, n), mats.rho_act (24, m, m)
    k = np.random.default_rng(0).integers(mats.order, size=len(obs))     # one element per row
    obs, actions, next_obs = mats.transform(k, obs, actions, next_obs)

numpy only, like the rest of :mod:`gmdp_envs`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["GroupMatrices"]


def _readonly(a: Any) -> np.ndarray:
    a = np.array(a, dtype=np.float64)
    a.setflags(write=False)  # handed to buffers and probes: nobody may change the group under them
    return a


@dataclass(frozen=True, eq=False)
class GroupMatrices:
    """Every element of a finite group as matrices on observations and actions, in the group's order.

    Build it with :meth:`gmdp_envs.GeometricSymmetry.group_matrices` (or :meth:`of`).

    Attributes:
        name: the group's name, e.g. ``"O"``.
        elements: ``(order, dim, dim)`` orthogonal matrices, identity first (``symmetry.group(name).elements``).
        rho_obs: ``(order, obs_dim, obs_dim)``: ``rho_obs[k] = symmetry.rho_obs(elements[k])``.
        rho_act: ``(order, act_dim, act_dim)``: ``rho_act[k] = symmetry.rho_act(elements[k])``.
    """

    name: str
    elements: np.ndarray
    rho_obs: np.ndarray
    rho_act: np.ndarray

    def __post_init__(self) -> None:
        for key in ("elements", "rho_obs", "rho_act"):
            a = _readonly(getattr(self, key))
            if a.ndim != 3 or a.shape[1] != a.shape[2] or a.shape[0] != len(self.elements):
                raise ValueError(f"GroupMatrices {self.name!r}: {key} must have shape (order, n, n) with "
                                 f"order {len(self.elements)}, got {a.shape}")
            object.__setattr__(self, key, a)

    @classmethod
    def of(cls, symmetry: Any, name: str) -> GroupMatrices:
        """The matrices of group ``name`` of ``symmetry`` (a :class:`~gmdp_envs.GeometricSymmetry`)."""
        rho_obs = symmetry.rho_obs_group(name)  # first: its one-line error for a continuous group
        return cls(name, symmetry.group(name).elements, rho_obs, symmetry.rho_act_group(name))

    @classmethod
    def sample(cls, symmetry: Any, name: str, n: int, rng: Any = None) -> GroupMatrices:
        """The matrices of ``n`` Haar-random elements of the continuous group ``name`` (``symmetry.group(name)
        .sample(n, rng)``), with the identity put first; ``order`` is then ``n + 1``."""
        group = symmetry.group(name)
        if not hasattr(group, "sample"):
            raise ValueError(f"{name} is a finite group: use GroupMatrices.of (every element)")
        g = np.concatenate([np.eye(symmetry.dim)[None], group.sample(n, rng)])
        return cls(name, g, np.stack([symmetry.rho_obs(x) for x in g]), np.stack([symmetry.rho_act(x) for x in g]))

    @property
    def order(self) -> int:
        """Number of elements."""
        return int(self.elements.shape[0])

    @property
    def obs_dim(self) -> int:
        """Size of an observation vector."""
        return int(self.rho_obs.shape[1])

    @property
    def act_dim(self) -> int:
        """Size of an action vector."""
        return int(self.rho_act.shape[1])

    def transform_obs(self, elements: Any, obs: Any) -> np.ndarray:
        """``obs[..., b, :] -> rho_obs[elements[b]] @ obs[..., b, :]``; see :meth:`transform`."""
        return _apply(self.rho_obs, self._indices(elements), obs, "obs")

    def transform_actions(self, elements: Any, actions: Any) -> np.ndarray:
        """``actions[..., b, :] -> rho_act[elements[b]] @ actions[..., b, :]``; see :meth:`transform`."""
        return _apply(self.rho_act, self._indices(elements), actions, "actions")

    def transform(self, elements: Any, obs: Any, actions: Any, next_obs: Any) -> tuple[np.ndarray, ...]:
        """A batch of transitions, row ``b`` transformed by the element with index ``elements[b]``.

        Args:
            elements: ``(B,)`` integer indices into this group's elements.
            obs: ``(..., B, obs_dim)``. Leading axes (e.g. the time axis of a replay sequence
                ``(H, B, obs_dim)``) share the row's element, here and in the other two.
            actions: ``(..., B, act_dim)``.
            next_obs: ``(..., B, obs_dim)``.

        Returns:
            ``(obs, actions, next_obs)`` transformed, each with its input's shape and floating dtype
            (computed in float64, rounded once). Rewards are invariant: transform nothing else.
        """
        k = self._indices(elements)
        return (_apply(self.rho_obs, k, obs, "obs"), _apply(self.rho_act, k, actions, "actions"),
                _apply(self.rho_obs, k, next_obs, "next_obs"))

    def _indices(self, elements: Any) -> np.ndarray:
        k = np.asarray(elements)
        if k.ndim != 1 or not np.issubdtype(k.dtype, np.integer):
            raise ValueError(f"elements must be a 1-D array of integer indices, got dtype {k.dtype} and "
                             f"shape {k.shape}")
        if len(k) and (k.min() < 0 or k.max() >= self.order):
            raise ValueError(f"element indices must be in [0, {self.order}) for {self.name}, got "
                             f"[{k.min()}, {k.max()}]")
        return k

    def __repr__(self) -> str:
        return (f"GroupMatrices(name={self.name!r}, order={self.order}, obs_dim={self.obs_dim}, "
                f"act_dim={self.act_dim})")


def _apply(rho: np.ndarray, k: np.ndarray, x: Any, what: str) -> np.ndarray:
    x = np.asarray(x)
    n = rho.shape[1]
    if x.ndim < 2 or x.shape[-1] != n or x.shape[-2] != len(k):
        raise ValueError(f"{what} must have shape (..., {len(k)}, {n}) (one row per element index), "
                         f"got {x.shape}")
    out = (rho[k] @ x[..., None].astype(np.float64))[..., 0]
    return out.astype(x.dtype if np.issubdtype(x.dtype, np.floating) else np.float64, copy=False)
