"""G-equivariant MLP on regular-representation hidden fields, parametrized with escnn.

The linear layers are escnn's ``nn.Linear`` on ``gspaces.no_base_space(group)``: their learnable
parameters are the coefficients of an equivariant basis and are expanded into a dense matrix. The
forward pass itself runs on plain tensors (``torch.nn.functional.linear`` with the expanded matrix), so
callers never see ``GeometricTensor`` objects.

Expanded matrices are cached in eval mode (and under ``torch.no_grad()``), but unlike escnn's own cache (a persistent buffer that is
only rebuilt by ``.eval()``) this cache is never part of the ``state_dict`` and is rebuilt automatically
whenever a parameter was modified in place (an EMA update, ``load_state_dict``), detected through the
tensors' version counters. Calling ``.train(); .eval()`` after an update (the project's convention for
escnn modules) is therefore correct but not required.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from agents.equivariant.mlp_base import LAYER_NORM_EPS, EquivariantMLP, plain_layer_norm, tdmpc_init_scale

__all__ = ["EscnnMLP", "RegularLayerNorm", "as_fields", "ESCNN_MISSING"]

#: The one-line error when escnn is not installed.
ESCNN_MISSING = ("backend='escnn' needs escnn, which is not installed: pip install 'gmdp[escnn]' "
                 "(or use backend='fourier' / 'auto', which need no escnn, for D_N, O, I, Oh and Ih)")


def as_fields(repr_or_fields) -> list:
    """A Representation, or a sequence of them, as a list of field representations."""
    if isinstance(repr_or_fields, (list, tuple)):
        if not repr_or_fields:
            raise ValueError("a sequence of field representations must not be empty")
        return list(repr_or_fields)
    return [repr_or_fields]


class RegularLayerNorm(nn.Module):
    """LayerNorm over all features of ``n_fields`` regular fields, with per-field affine parameters.

    Mean and variance are taken over all ``n_fields * order`` entries, which are invariant under any
    permutation of the entries (the regular representation permutes entries within each field). The
    affine weight and bias are one scalar per field, shared over its ``order`` entries, so the map
    commutes with the regular representation.
    """

    def __init__(self, n_fields: int, order: int, eps: float = LAYER_NORM_EPS) -> None:
        super().__init__()
        if n_fields < 1 or order < 1:
            raise ValueError(f"RegularLayerNorm needs n_fields >= 1 and order >= 1, got {n_fields}, {order}")
        self.n_fields = int(n_fields)
        self.order = int(order)
        self.eps = float(eps)
        self.weight = nn.Parameter(torch.ones(self.n_fields))
        self.bias = nn.Parameter(torch.zeros(self.n_fields))

    @property
    def size(self) -> int:
        """Number of features normalized (``n_fields * order``)."""
        return self.n_fields * self.order

    def expanded_affine(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Per-feature (weight, bias) of length ``size``; fields are contiguous blocks of ``order`` entries."""
        return (self.weight.repeat_interleave(self.order), self.bias.repeat_interleave(self.order))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Normalize the last dimension of ``x`` (size ``n_fields * order``)."""
        w, b = self.expanded_affine()
        return F.layer_norm(x, (self.size,), w, b, self.eps)

    def export(self) -> nn.LayerNorm:
        """A plain ``torch.nn.LayerNorm`` with identical outputs, in eval mode."""
        return plain_layer_norm(*self.expanded_affine(), self.eps)


@torch.no_grad()
def _init_linear(lin) -> None:
    """Random equivariant weights scaled like TD-MPC's orthogonal init (entry variance 1/max(fan_in, fan_out)).

    Coefficients are standard normal, then rescaled so that the expanded matrix has that entry variance;
    the bias starts at zero (TD-MPC zeroes its biases).
    """
    lin.weights.normal_()
    lin.weights.mul_(tdmpc_init_scale(lin.expand_parameters()[0]))
    if lin.bias is not None:
        lin.bias.zero_()


class EscnnMLP(EquivariantMLP):
    """Equivariant MLP ``in_repr -> [regular]*h_1 -> ... -> [regular]*h_k -> out_repr``.

    Args:
        group: an escnn finite group.
        in_repr: escnn Representation of the input (inputs are in its basis), or a sequence of
            Representations, the fields of a concatenated input. Prefer the sequence for inputs made of
            many fields (e.g. a latent of regular fields): escnn then computes one small equivariant basis
            per pair of field types instead of one basis for a huge direct sum.
        hidden_fields: number of regular fields per hidden layer (may be empty: one linear layer).
        out_repr: escnn Representation of the output, or a sequence of them (as ``in_repr``).
        first_layer_norm_tanh: TD-MPC's Q-head trunk: after the first linear layer an equivariant
            LayerNorm (:class:`RegularLayerNorm`) and Tanh instead of ELU.

    Hidden activations are pointwise ELU, which commutes with the regular representation because it
    acts by permutation matrices in escnn's basis. Biases exist only on trivial components (escnn).
    Inputs may have any leading dimensions ``(..., in_size)``.
    """

    def __init__(self, group, in_repr, hidden_fields: Sequence[int], out_repr,
                 first_layer_norm_tanh: bool = False) -> None:
        # escnn is heavy; import it only when an equivariant network is actually built.
        try:
            from escnn import gspaces
            from escnn import nn as enn
        except ImportError:
            raise ImportError(ESCNN_MISSING) from None

        in_fields, out_fields = as_fields(in_repr), as_fields(out_repr)
        super().__init__(group, in_fields, hidden_fields, out_fields, first_layer_norm_tanh)
        self.in_fields = in_fields
        self.out_fields = out_fields

        gspace = gspaces.no_base_space(group)
        regular = group.regular_representation
        types = [enn.FieldType(gspace, in_fields)]
        types += [enn.FieldType(gspace, [regular] * h) for h in self.hidden_fields]
        types += [enn.FieldType(gspace, out_fields)]
        self.field_types = tuple(types)
        layers = []
        for t_in, t_out in zip(types[:-1], types[1:]):
            # escnn's generalized He init loops over every basis element in Python (seconds per wide
            # layer); `_init_linear` gives the same kind of scale from one expansion.
            lin = enn.Linear(t_in, t_out, bias=True, initialize=False)
            _init_linear(lin)
            # escnn registers a persistent zero "matrix" buffer at construction and deletes it in train
            # mode; dropping it now keeps the state_dict keys independent of the module's history.
            lin.train(True)
            layers.append(lin)
        self.layers = nn.ModuleList(layers)
        self.norm = RegularLayerNorm(self.hidden_fields[0], self.order) if self.first_layer_norm_tanh else None
        self._cache: list[tuple[torch.Tensor, torch.Tensor | None]] | None = None
        self._cache_key: tuple | None = None

    def train(self, mode: bool = True) -> "EscnnMLP":
        """Set the mode of this module; the escnn linears stay in train mode (we cache their matrices)."""
        self.training = mode
        if self.norm is not None:
            self.norm.train(mode)
        # Entering eval mode rebuilds the cache, so `.train(); .eval()` always refreshes it.
        self._cache = None
        self._cache_key = None
        return self

    def _version_key(self) -> tuple:
        return tuple((id(p), p._version) for p in self.parameters())

    def expanded(self) -> list[tuple[torch.Tensor, torch.Tensor | None]]:
        """Dense (matrix, bias) of every linear layer: fresh with gradients when training with autograd on,
        else cached (eval mode, or ``torch.no_grad()`` in train mode such as TD-MPC's TD targets)."""
        if self.training and torch.is_grad_enabled():
            return [lin.expand_parameters() for lin in self.layers]
        key = self._version_key()
        if self._cache is None or self._cache_key != key:
            with torch.no_grad():
                self._cache = [tuple(t.detach() if t is not None else None for t in lin.expand_parameters())
                               for lin in self.layers]
            self._cache_key = key
        return self._cache

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Map ``(B, in_size)`` to ``(B, out_size)`` (plain tensors, escnn's bases)."""
        if x.shape[-1] != self.in_size:
            raise ValueError(f"EscnnMLP expected inputs with last dimension {self.in_size}, got {tuple(x.shape)}")
        mats = self.expanded()
        n = len(mats)
        for i, (w, b) in enumerate(mats):
            x = F.linear(x, w, b)
            if i == n - 1:
                break
            if i == 0 and self.norm is not None:
                x = torch.tanh(self.norm(x))
            else:
                x = F.elu(x)
        return x

    def norm_affine(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Per-feature (weight, bias) of the first LayerNorm (see :meth:`RegularLayerNorm.expanded_affine`)."""
        return self.norm.expanded_affine()
