"""Equivariant TD-MPC components built from an environment's :class:`~gmdp_envs.symmetry.GeometricSymmetry`.

Layout: the latent is ``latent_fields`` regular-representation fields of the chosen finite
group G (size ``latent_fields * |G|``); the encoder (obs -> z) and latent dynamics ((z, a) -> z') are
G-equivariant, reward and twin Q ((z, a) -> (B, 1)) are G-invariant, and the policy prior (z -> pre-squash
mean) is G-equivariant into the action representation. All modules take and return plain tensors:
observations and actions in the env's flat layout (the field representations, escnn's from
``symmetry.to_escnn`` or numpy's from ``irreps.from_symmetry``, agree with ``rho_obs``/``rho_act`` by the
symmetry contract), latents in the group-element basis of the regular fields, where every group element
acts by a permutation within each field.

Hidden widths are numbers of regular fields; :func:`match_hidden_fields` picks them so that each
component's parameter count is as close as possible to a given (plain TD-MPC) count.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from .irreps import IrrepGroup
from .mlp import build_equivariant_mlp, equivariant_mlp_param_count, n_trivial, repr_size

__all__ = [
    "EqSpaces",
    "make_spaces",
    "default_latent_fields",
    "EqEncoder",
    "EqDynamics",
    "EqInvariantHead",
    "EqPolicy",
    "component_param_count",
    "component_count_fn",
    "build_component",
    "match_hidden_fields",
    "COMPONENT_KINDS",
]

# Which kind of equivariant network each TD-MPC component is.
COMPONENT_KINDS = {
    "encoder": "encoder",
    "dynamics": "dynamics",
    "reward": "invariant",
    "q1": "q",
    "q2": "q",
    "pi": "pi",
}


@dataclass(frozen=True)
class EqSpaces:
    """The group and representations an equivariant TD-MPC is built on (escnn's or numpy's, one per backend).

    Attributes:
        group: finite group: escnn's (backend ``"escnn"``) or an ``irreps.IrrepGroup`` (``"fourier"``).
        obs_repr, act_repr: the flat observation / action vectors as lists of field Representations
            (escnn builds one small basis per field type; a single direct sum would be far slower).
        latent_fields: number of regular fields in the latent.
    """

    group: object
    obs_repr: object
    act_repr: object
    latent_fields: int

    @property
    def order(self) -> int:
        """|G|."""
        return int(self.group.order())

    @property
    def backend(self) -> str:
        """The backend these spaces are for: ``"fourier"`` for an ``IrrepGroup``, else ``"escnn"``."""
        return "fourier" if isinstance(self.group, IrrepGroup) else "escnn"

    @property
    def latent_dim(self) -> int:
        """Size of the latent vector."""
        return self.latent_fields * self.order

    @property
    def regular(self):
        """The regular representation of G."""
        return self.group.regular_representation

    def latent_repr(self) -> list:
        """Fields of the latent: ``latent_fields`` copies of the regular representation."""
        return [self.regular] * self.latent_fields

    def latent_act_repr(self) -> list:
        """Fields of ``concat(z, a)``."""
        return self.latent_repr() + list(self.act_repr)

    def rho_latent(self, element) -> np.ndarray:
        """Matrix of ``element`` on the latent (block-diagonal permutation matrices)."""
        block = np.asarray(self.regular(element))
        # The regular representation is a permutation (up to ~1e-16 rounding in escnn): return it exactly.
        exact = np.rint(block)
        if not np.allclose(block, exact, atol=1e-6):
            raise ValueError(f"regular representation of {self.group.name} is not a permutation in its basis")
        return np.kron(np.eye(self.latent_fields), exact)


def default_latent_fields(latent_dim: int, order: int) -> int:
    """Regular fields for a plain latent of size ``latent_dim``: ``round(latent_dim / sqrt(|G|))``, at least 1."""
    return max(1, int(round(latent_dim / math.sqrt(order))))


def make_spaces(group, obs_type, act_type, latent_fields: int) -> EqSpaces:
    """Assemble :class:`EqSpaces` from the output of ``symmetry.to_escnn(name)`` (field types) or of
    ``irreps.from_symmetry(symmetry, name)`` (lists of field representations)."""
    if latent_fields < 1:
        raise ValueError(f"latent_fields must be >= 1, got {latent_fields}")
    fields = [list(getattr(t, "representations", t)) for t in (obs_type, act_type)]
    return EqSpaces(group, fields[0], fields[1], int(latent_fields))


class EqEncoder(nn.Module):
    """Equivariant encoder obs -> latent: ``obs_repr -> [regular]*h -> latent``; forward(obs) -> z."""

    def __init__(self, spaces: EqSpaces, hidden_fields: Sequence[int], backend: str | None = None) -> None:
        super().__init__()
        self.net = build_equivariant_mlp(backend or spaces.backend, spaces.group, spaces.obs_repr, hidden_fields,
                                         spaces.latent_repr())

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """(B, obs_dim) -> (B, latent_dim)."""
        return self.net(obs)


class EqDynamics(nn.Module):
    """Equivariant latent dynamics; forward(z, a) -> z'."""

    def __init__(self, spaces: EqSpaces, hidden_fields: Sequence[int], backend: str | None = None) -> None:
        super().__init__()
        self.net = build_equivariant_mlp(backend or spaces.backend, spaces.group, spaces.latent_act_repr(),
                                         hidden_fields, spaces.latent_repr())

    def forward(self, z: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """(B, latent_dim), (B, act_dim) -> (B, latent_dim)."""
        return self.net(torch.cat([z, a], dim=-1))


class EqInvariantHead(nn.Module):
    """Invariant scalar head on (z, a) (reward or Q); forward(z, a) -> (B, 1).

    An equivariant MLP ``(z, a) -> [regular]*h_1 -> ... -> [regular]*h_k -> trivial`` with ELU after every
    hidden layer. Every invariant linear functional on a regular field is a multiple of the sum of its
    entries, so the last layer is "mean over each field, then a plain ``nn.Linear(h_k, 1)``"; it is built
    as the backend's own linear map to the trivial representation, which lets the fourier backend pool
    in its internal layout. TD-MPC's zero initialization of the last layer zeroes that map.

    With ``layer_norm_tanh`` (the Q head) the first hidden layer uses an equivariant LayerNorm + Tanh.
    """

    def __init__(self, spaces: EqSpaces, hidden_fields: Sequence[int], backend: str | None = None,
                 layer_norm_tanh: bool = False, zero_init: bool = True) -> None:
        super().__init__()
        hidden_fields = [int(h) for h in hidden_fields]
        if len(hidden_fields) < 1:
            raise ValueError("EqInvariantHead needs at least one hidden layer")
        self.net = build_equivariant_mlp(backend or spaces.backend, spaces.group, spaces.latent_act_repr(),
                                         hidden_fields, spaces.group.trivial_representation,
                                         first_layer_norm_tanh=layer_norm_tanh)
        if zero_init:
            with torch.no_grad():
                for p in self.net.layers[-1].parameters():
                    p.zero_()

    def forward(self, z: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """(B, latent_dim), (B, act_dim) -> (B, 1), invariant under G."""
        return self.net(torch.cat([z, a], dim=-1))


class EqPolicy(nn.Module):
    """Equivariant policy prior mean: latent -> [regular]*h... -> act_repr; forward(z) -> pre-squash mean."""

    def __init__(self, spaces: EqSpaces, hidden_fields: Sequence[int], backend: str | None = None) -> None:
        super().__init__()
        self.net = build_equivariant_mlp(backend or spaces.backend, spaces.group, spaces.latent_repr(), hidden_fields,
                                         spaces.act_repr)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        """(B, latent_dim) -> (B, act_dim)."""
        return self.net(z)


def component_count_fn(kind: str, spaces: EqSpaces) -> Callable[[Sequence[int]], int]:
    """A fast ``hidden_fields -> exact parameter count`` function for an equivariant component of ``kind``.

    The representations are built once, so the function can be called many times by a width search.
    """
    if kind not in ("encoder", "dynamics", "invariant", "q", "pi"):
        raise ValueError(f"unknown component kind {kind!r}; allowed: encoder, dynamics, invariant, q, pi")
    g = spaces.group
    if kind == "encoder":
        rin, rout = spaces.obs_repr, spaces.latent_repr()
    elif kind == "dynamics":
        rin, rout = spaces.latent_act_repr(), spaces.latent_repr()
    elif kind == "pi":
        rin, rout = spaces.latent_repr(), spaces.act_repr
    else:
        # The mean-pool + Linear(h_k, 1) head has exactly the parameters of an escnn Linear to the trivial rep.
        rin, rout = spaces.latent_act_repr(), g.trivial_representation
    ln = kind == "q"
    # Only the first/last layer depend on the representations; precompute their per-field costs.
    in_size, out_size, out_bias = repr_size(rin), repr_size(rout), n_trivial(g, rout)
    order = spaces.order

    def count(hidden_fields: Sequence[int]) -> int:
        hs = [int(h) for h in hidden_fields]
        if not hs:
            return equivariant_mlp_param_count(g, rin, hs, rout, ln)
        total = in_size * hs[0] + hs[0] + hs[-1] * out_size + out_bias + (2 * hs[0] if ln else 0)
        for a, b in zip(hs[:-1], hs[1:]):
            total += a * b * order + b
        return total

    return count


def component_param_count(kind: str, spaces: EqSpaces, hidden_fields: Sequence[int]) -> int:
    """Exact parameter count of an equivariant component of ``kind`` (see ``COMPONENT_KINDS``) without building it."""
    return component_count_fn(kind, spaces)(hidden_fields)


def build_component(kind: str, spaces: EqSpaces, hidden_fields: Sequence[int],
                    backend: str | None = None) -> nn.Module:
    """Build the equivariant component of ``kind`` (see ``COMPONENT_KINDS``); ``backend`` defaults to the spaces'."""
    if kind == "encoder":
        return EqEncoder(spaces, hidden_fields, backend)
    if kind == "dynamics":
        return EqDynamics(spaces, hidden_fields, backend)
    if kind == "invariant":
        return EqInvariantHead(spaces, hidden_fields, backend, layer_norm_tanh=False)
    if kind == "q":
        return EqInvariantHead(spaces, hidden_fields, backend, layer_norm_tanh=True)
    if kind == "pi":
        return EqPolicy(spaces, hidden_fields, backend)
    raise ValueError(f"unknown component kind {kind!r}; allowed: encoder, dynamics, invariant, q, pi")


def match_hidden_fields(
    count_fn: Callable[[Sequence[int]], int],
    target: int,
    start: Sequence[int],
    tolerance: float = 0.05,
) -> tuple[int, ...]:
    """Integer regular-field counts per hidden layer whose parameter count is closest to ``target``.

    ``count_fn`` must increase with every layer's count. Starting from ``start`` (the plain widths divided
    by sqrt(|G|)), every layer but the last ranges over ``[start/2, 2*start + 2]`` and the last layer's count
    is found by bisection. Among candidates within ``max(tolerance, best achievable relative error)`` the most
    uniform widths win (smallest max - min), then the smallest error, so that layers of equal plain width
    stay (nearly) equal.
    """
    if target <= 0:
        raise ValueError(f"target parameter count must be positive, got {target}")
    start = [max(1, int(round(s))) for s in start]
    if not start:
        return ()
    ranges = [range(max(1, s // 2), 2 * s + 3) for s in start[:-1]]
    last_hi = 4 * start[-1] + 8
    cands = []
    for head in itertools.product(*ranges):
        lo, hi = 1, last_hi
        while lo < hi:  # smallest last count with count >= target
            mid = (lo + hi) // 2
            if count_fn((*head, mid)) >= target:
                hi = mid
            else:
                lo = mid + 1
        for last in {max(1, lo - 1), lo}:
            hs = (*head, last)
            err = abs(count_fn(hs) - target) / target
            cands.append((err, max(hs) - min(hs), sum(abs(h - s) for h, s in zip(hs, start)), hs))
    best = min(c[0] for c in cands)
    allowed = max(best, tolerance)
    ok = sorted((c for c in cands if c[0] <= allowed), key=lambda c: c[1:3] + (c[0],))
    return tuple(int(h) for h in ok[0][3])
