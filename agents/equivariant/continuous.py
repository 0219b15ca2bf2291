"""eq-tdmpc's TOLD components for a continuous group (O(3), SO(3), O(2), SO(2)), on the ``vector`` backend.

The latent is ``n_s`` scalars, ``n_p`` pseudoscalars (O(2) only) and ``n_v`` vectors (coordinate-major),
``n_s + n_p + dim * n_v = latent_dim`` in all. The encoder (obs -> z), latent dynamics ((z, a) -> z') and
policy prior (z -> pre-squash action) are equivariant :class:`~agents.equivariant.vector_mlp.VectorMLP` s;
reward and twin Q ((z, a) -> (B, 1)) are invariant: their first layer turns the vector channels into
invariants (norms, signed areas) and the layers after it are on scalars only, as TD-MPC's MLPs are.

Each hidden layer has a width ``w`` (the search unit): ``w`` scalars, ``w // 2`` vector channels and, under
O(2), ``w // 2`` pseudoscalars; :func:`agents.equivariant.networks.match_hidden_fields` picks the widths
that bring each component's parameter count closest to the plain TD-MPC component's.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import nn

from .vector_mlp import Layout, VectorMLP, VectorPair, Width, vector_mlp_param_count

__all__ = ["ContinuousSpaces", "make_continuous_spaces", "hidden_widths", "start_widths", "continuous_count_fn",
           "build_continuous_component"]


@dataclass(frozen=True)
class ContinuousSpaces:
    """The group and the layouts a continuous-group eq-tdmpc is built on.

    Attributes:
        name: ``"O3"``, ``"SO3"``, ``"O2"`` or ``"SO2"``.
        obs, act, latent: the flat observation, action and latent as :class:`Layout` s.
    """

    name: str
    obs: Layout
    act: Layout
    latent: Layout

    @property
    def dim(self) -> int:
        return self.obs.dim

    @property
    def proper(self) -> bool:
        return self.obs.proper

    @property
    def latent_dim(self) -> int:
        """Size of the latent vector."""
        return self.latent.size

    @property
    def latent_act(self) -> Layout:
        """The layout of ``concat(z, a)``."""
        return self.latent.concat(self.act)

    def describe(self) -> str:
        """``"latent 26 scalars + 8 vectors = 50 dims"``."""
        lat = self.latent
        pseudo = f" + {lat.n_p} pseudoscalars" if lat.n_p else ""
        return f"latent {lat.n_s} scalars{pseudo} + {lat.n_v} vectors = {lat.size} dims"

    def rho_latent(self, g: np.ndarray) -> np.ndarray:
        """(latent_dim, latent_dim) matrix of the orthogonal ``g`` on the latent."""
        return self.latent.rho(torch.as_tensor(np.asarray(g, dtype=np.float64))).numpy()


def make_continuous_spaces(symmetry: Any, name: str, latent_dim: int, latent_vectors: int = 0) -> ContinuousSpaces:
    """The spaces of ``symmetry`` (``env.unwrapped.symmetry``) under its continuous group ``name``.

    ``latent_vectors``: vector channels of the latent (0: ``round(latent_dim / (2 dim))``, at least 1); the
    rest of ``latent_dim`` are scalars (under O(2) half of them pseudoscalars).
    """
    group = symmetry.group(name)
    dim, proper = group.dim, group.proper
    n_v = latent_vectors or max(1, round(latent_dim / (2 * dim)))
    rest = latent_dim - dim * n_v
    if rest < 1:
        raise ValueError(f"latent_dim {latent_dim} leaves no scalar channel next to {n_v} vector channels of "
                         f"dimension {dim}; use fewer latent_fields or a larger latent_dim")
    n_p = rest // 2 if not proper and dim == 2 else 0
    return ContinuousSpaces(name, Layout.of_fields(symmetry.obs_fields, dim, proper),
                            Layout.of_fields(symmetry.act_fields, dim, proper),
                            Layout.latent(dim, proper, rest - n_p, n_p, n_v))


def component_layouts(kind: str, sp: ContinuousSpaces) -> tuple[Layout, Layout]:
    """The (input, output) field layouts of the TOLD component ``kind`` on the spaces ``sp``."""
    if kind == "encoder":
        return sp.obs, sp.latent
    if kind == "dynamics":
        return sp.latent_act, sp.latent
    if kind == "pi":
        return sp.latent, sp.act
    if kind in ("invariant", "q"):
        return sp.latent_act, Layout.latent(sp.dim, sp.proper, 1, 0, 0)
    raise ValueError(f"unknown component kind {kind!r}; allowed: encoder, dynamics, invariant, q, pi")


def hidden_widths(kind: str, sp: ContinuousSpaces, hidden: Sequence[int]) -> list[Width]:
    """The channels of each hidden layer of width ``w``: ``w`` scalars, ``w // 2`` vectors (and
    pseudoscalars under O(2)); an invariant head's layers output scalars only."""
    component_layouts(kind, sp)  # validates kind
    pseudo = (not sp.proper) and sp.dim == 2
    out = []
    for i, w in enumerate(int(h) for h in hidden):
        half = max(1, w // 2)
        if kind in ("invariant", "q"):  # vectors only to make the first layer's invariants
            out.append(Width(w, half if pseudo and i == 0 else 0, half if i == 0 else 0, False, False))
        else:
            out.append(Width(w, half if pseudo else 0, half))
    return out


def start_widths(kind: str, enc_dim: int, mlp_dim: int) -> list[float]:
    """Where the width search starts: about the plain widths' parameter count (a gated layer of width w
    has about 2.25 w^2 weights; an invariant head's scalar layers w^2)."""
    if kind == "encoder":
        return [enc_dim / 1.5]
    if kind in ("invariant", "q"):
        return [mlp_dim, mlp_dim]
    return [mlp_dim / 1.5, mlp_dim / 1.5]


def continuous_count_fn(kind: str, sp: ContinuousSpaces) -> Callable[[Sequence[int]], int]:
    """``hidden widths -> exact parameter count`` of the component of ``kind`` (no network is built)."""
    rin, rout = component_layouts(kind, sp)
    ln = kind == "q"
    return lambda hidden: vector_mlp_param_count(rin, hidden_widths(kind, sp, hidden), rout, ln)


def build_continuous_component(kind: str, sp: ContinuousSpaces, hidden: Sequence[int]) -> nn.Module:
    """The component of ``kind`` (``encoder``, ``dynamics``, ``invariant``, ``q``, ``pi``) with these hidden widths.

    Reward and Q start at exactly 0 (their last layer zeroed, as TD-MPC does).
    """
    rin, rout = component_layouts(kind, sp)
    net = VectorMLP(rin, hidden_widths(kind, sp, hidden), rout, first_layer_norm_tanh=kind == "q")
    if kind in ("invariant", "q"):
        with torch.no_grad():
            for p in net.last.parameters():
                p.zero_()
    return VectorPair(net, sp.latent, sp.act) if kind in ("dynamics", "invariant", "q") else net
