"""What both equivariant MLP backends share: argument checks, TD-MPC's init scale, export, repr.

A leaf module (torch only, no other module of this package), so that the backends
(:mod:`agents.equivariant.escnn_mlp`, :mod:`agents.equivariant.fourier_mlp`) and the dispatcher
(:mod:`agents.equivariant.mlp`) all import it and none of them imports another.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn

__all__ = ["EquivariantMLP", "tdmpc_init_scale", "plain_layer_norm", "LAYER_NORM_EPS"]

#: The eps of the equivariant LayerNorm of TD-MPC's Q trunk (torch's LayerNorm default), in both backends.
LAYER_NORM_EPS = 1e-5


def tdmpc_init_scale(matrix: torch.Tensor) -> float:
    """Factor that gives a random equivariant layer's dense ``(out, in)`` matrix TD-MPC's init scale.

    TD-MPC's orthogonal init has entry variance 1/max(fan_in, fan_out); both backends draw random
    coefficients and rescale by this factor, so that they start alike.
    """
    n_out, n_in = matrix.shape
    rms = float(matrix.pow(2).mean().sqrt().clamp_min(1e-12))
    return 1.0 / (math.sqrt(max(n_in, n_out)) * rms)


@torch.no_grad()
def plain_layer_norm(weight: torch.Tensor, bias: torch.Tensor, eps: float = LAYER_NORM_EPS) -> nn.LayerNorm:
    """A ``torch.nn.LayerNorm`` over ``weight.numel()`` features with this per-feature affine, in eval mode."""
    ln = nn.LayerNorm(weight.numel(), eps=eps, dtype=weight.dtype, device=weight.device)
    ln.weight.copy_(weight)
    ln.bias.copy_(bias)
    return ln.eval()


class EquivariantMLP(nn.Module):
    """Base of the equivariant MLPs ``in -> [regular]*h_1 -> ... -> [regular]*h_k -> out`` of both backends.

    It checks the arguments the backends share and keeps them as attributes (``group``, ``hidden_fields``,
    ``first_layer_norm_tanh``, ``order`` = |G|, ``in_size``, ``out_size``: plain ints, so that a forward pass
    under ``torch.compile`` reads no numpy array). It registers no parameter: a subclass builds its layers
    (and so draws its random init) exactly as it would without it. A subclass provides :meth:`expanded`
    and :meth:`norm_affine`; :meth:`export` and the repr follow from them.

    Args:
        group: the backend's finite group (it must have ``order()`` and ``name``).
        in_fields, out_fields: the field representations of the input and of the output (each must be a
            representation of ``group``).
        hidden_fields: number of regular fields per hidden layer (may be empty: one linear layer).
        first_layer_norm_tanh: after the first linear an equivariant LayerNorm and Tanh instead of ELU.
    """

    def __init__(self, group, in_fields: Sequence, hidden_fields: Sequence[int], out_fields: Sequence,
                 first_layer_norm_tanh: bool = False) -> None:
        super().__init__()
        try:
            hidden = [int(h) for h in hidden_fields]
        except (TypeError, ValueError):
            raise ValueError(f"hidden_fields must be a sequence of positive integers, got {hidden_fields!r}") from None
        if any(h < 1 for h in hidden):
            raise ValueError(f"hidden_fields must be positive integers, got {hidden}")
        if first_layer_norm_tanh and not hidden:
            raise ValueError("first_layer_norm_tanh=True needs at least one hidden layer (hidden_fields is empty)")
        for what, fields in (("in_repr", in_fields), ("out_repr", out_fields)):
            for rep in fields:
                if rep.group != group:
                    raise ValueError(f"{what} must be a representation of {group.name}, got one of {rep.group.name}")
        self.group = group
        self.hidden_fields = tuple(hidden)
        self.first_layer_norm_tanh = bool(first_layer_norm_tanh)
        self.order = int(group.order())
        self.in_size = int(sum(r.size for r in in_fields))
        self.out_size = int(sum(r.size for r in out_fields))

    def expanded(self) -> list[tuple[torch.Tensor, torch.Tensor | None]]:
        """Dense ``(matrix (out, in), bias (out,) or None)`` of every linear layer, in the representations'
        own bases (escnn's conventions: regular fields field-major)."""
        raise NotImplementedError

    def norm_affine(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Per-feature ``(weight, bias)`` of the first LayerNorm (only with ``first_layer_norm_tanh``):
        one scalar per regular field, repeated over its |G| entries."""
        raise NotImplementedError

    @torch.no_grad()
    def export(self) -> nn.Sequential:
        """A plain torch module (Linear/ELU/LayerNorm/Tanh) with identical outputs, in eval mode.

        It is a snapshot: later updates of this module's parameters do not reach it.
        """
        mods: list[nn.Module] = []
        mats = self.expanded()
        for i, (w, b) in enumerate(mats):
            lin = nn.Linear(w.shape[1], w.shape[0], bias=b is not None, dtype=w.dtype, device=w.device)
            lin.weight.copy_(w)
            if b is not None:
                lin.bias.copy_(b)
            mods.append(lin)
            if i == len(mats) - 1:
                break
            if i == 0 and self.first_layer_norm_tanh:
                mods += [plain_layer_norm(*self.norm_affine()), nn.Tanh()]
            else:
                mods.append(nn.ELU())
        return nn.Sequential(*mods).eval()

    def extra_repr(self) -> str:
        return (f"group={self.group.name}, in={self.in_size}, hidden_fields={list(self.hidden_fields)}, "
                f"out={self.out_size}, first_layer_norm_tanh={self.first_layer_norm_tanh}")
