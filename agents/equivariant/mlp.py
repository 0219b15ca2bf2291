"""Backend dispatcher for G-equivariant MLPs, plus exact parameter counting.

Two backends build the same function class (regular-representation hidden fields, pointwise ELU,
escnn-style equivariant linear layers):

* ``"escnn"``: :class:`agents.equivariant.escnn_mlp.EscnnMLP` (dense expanded matrices) on escnn groups
  (``symmetry.to_escnn``; needs the ``gmdp[escnn]`` extra);
* ``"fourier"``: :class:`agents.equivariant.fourier_mlp.FourierMLP` (irrep-basis computation) on
  :mod:`agents.equivariant.irreps` groups (``irreps.from_symmetry``; numpy only).

Both backends are imported lazily, when one is built (escnn is heavy and optional); neither imports this
module (what they share is in the leaf :mod:`agents.equivariant.mlp_base`).

The counting helpers read only what both kinds of group offer (irrep ids, sizes, ``irrep(*id)``).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence

from torch import nn

__all__ = ["BACKENDS", "build_equivariant_mlp", "hom_dim", "n_trivial", "equivariant_mlp_param_count", "as_repr",
           "repr_size"]

BACKENDS = ("escnn", "fourier")


def build_equivariant_mlp(
    backend: str,
    group,
    in_repr,
    hidden_fields: Sequence[int],
    out_repr,
    first_layer_norm_tanh: bool = False,
) -> nn.Module:
    """Build an equivariant MLP ``in_repr -> regular fields ... -> out_repr`` with the chosen backend.

    Args:
        backend: ``"escnn"`` or ``"fourier"``.
        group: the backend's finite group (escnn's for ``"escnn"``, an ``IrrepGroup`` for ``"fourier"``).
        in_repr, out_repr: Representations of ``group`` (inputs/outputs in their bases), or sequences
            of Representations (fields of a concatenated vector; the escnn backend builds its bases per
            field, which is much cheaper than for one large direct sum; other backends get the direct sum).
        hidden_fields: number of regular fields per hidden layer.
        first_layer_norm_tanh: equivariant LayerNorm + Tanh after the first linear (TD-MPC's Q trunk).

    Returns:
        A ``torch.nn.Module`` mapping ``(B, in_repr.size)`` tensors to ``(B, out_repr.size)``.
    """
    if backend == "escnn":
        from .escnn_mlp import EscnnMLP

        return EscnnMLP(group, in_repr, hidden_fields, out_repr, first_layer_norm_tanh=first_layer_norm_tanh)
    if backend == "fourier":
        from .fourier_mlp import FourierMLP

        return FourierMLP(group, as_repr(in_repr), hidden_fields, as_repr(out_repr),
                          first_layer_norm_tanh=first_layer_norm_tanh)
    raise ValueError(f"unknown equivariant backend {backend!r}; allowed: {', '.join(BACKENDS)}")


def as_repr(repr_or_fields):
    """One Representation: a sequence of field representations becomes their direct sum."""
    if isinstance(repr_or_fields, (list, tuple)):
        if len(repr_or_fields) == 1:
            return repr_or_fields[0]
        from .irreps import Representation, directsum

        if isinstance(repr_or_fields[0], Representation):
            return directsum(list(repr_or_fields))
        from escnn import group as egroup

        return egroup.directsum(list(repr_or_fields))
    return repr_or_fields


def repr_size(repr_or_fields) -> int:
    """Dimension of a Representation or of a sequence of field representations."""
    if isinstance(repr_or_fields, (list, tuple)):
        return int(sum(r.size for r in repr_or_fields))
    return int(repr_or_fields.size)


def _irrep_counts(repr_or_fields) -> Counter:
    reps = repr_or_fields if isinstance(repr_or_fields, (list, tuple)) else [repr_or_fields]
    return Counter(tuple(i) for r in reps for i in r.irreps)


def hom_dim(group, rep_in, rep_out) -> int:
    """Dimension of the space of G-equivariant linear maps ``rep_in -> rep_out`` (Representations or field lists).

    Schur: sum over irreps of ``m_in * m_out * dim End(irrep)``, where ``dim End`` is 1, 2 or 4 for
    irreps of real, complex or quaternionic type (escnn's ``sum_of_squares_constituents``).
    """
    c_in, c_out = _irrep_counts(rep_in), _irrep_counts(rep_out)
    return int(sum(m * c_out[i] * group.irrep(*i).sum_of_squares_constituents for i, m in c_in.items()))


def n_trivial(group, rep) -> int:
    """Number of trivial irreps in ``rep`` (the size of an equivariant bias on it)."""
    return int(sum(m for i, m in _irrep_counts(rep).items() if group.irrep(*i).is_trivial()))


def equivariant_mlp_param_count(
    group, in_repr, hidden_fields: Sequence[int], out_repr, first_layer_norm_tanh: bool = False
) -> int:
    """Exact number of learnable parameters of :func:`build_equivariant_mlp` without building it.

    With regular hidden fields: ``Hom(V, R) = dim V``, ``Hom(R^a, R^b) = a b |G|``, and each regular
    field carries one bias; the optional LayerNorm has a weight and a bias per field.
    """
    order = group.order()
    sizes = [int(h) for h in hidden_fields]
    total = 0
    if not sizes:
        return hom_dim(group, in_repr, out_repr) + n_trivial(group, out_repr)
    total += repr_size(in_repr) * sizes[0] + sizes[0]
    for a, b in zip(sizes[:-1], sizes[1:]):
        total += a * b * order + b
    total += sizes[-1] * repr_size(out_repr) + n_trivial(group, out_repr)
    if first_layer_norm_tanh:
        total += 2 * sizes[0]
    return int(total)
