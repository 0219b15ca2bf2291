"""Action-space geometry: every operation the planner and the policy do on actions goes through one of these.

TD-MPC squashes the policy mean with tanh, clamps samples to [-1, 1] per coordinate, clips the policy's
exploration noise per coordinate and keeps one std per action coordinate. Those operations commute with
signed permutations of the coordinates only. ``FieldGeometry`` does them per field of the action
(a vector field is treated as one object), so that they commute with the field's representation of any
orthogonal g: radial squash and clamp, and one isotropic std per vector field.

All methods act on the last axis (size ``act_dim``) and broadcast over leading axes.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol

import torch
from torch import Tensor

_VECTOR_KINDS = ("vector", "pseudovector")
_SCALAR_KINDS = ("scalar", "pseudoscalar")


class ActionGeometry(Protocol):
    """What the planner needs to know about the action space (all actions lie in [-1, 1]^act_dim)."""

    act_dim: int

    def squash(self, x: Tensor) -> Tensor:
        """Map an unbounded pre-activation onto the action set (TD-MPC: tanh)."""
        ...

    def clip(self, x: Tensor, bound: float) -> Tensor:
        """Clip ``x`` to magnitude ``bound`` (per coordinate, or per field's norm)."""
        ...

    def clamp(self, a: Tensor) -> Tensor:
        """Project an action onto the action set: ``clip(a, 1.0)``."""
        ...

    def reduce_std(self, var: Tensor) -> Tensor:
        """Standard deviation per coordinate from per-coordinate variances (same shape)."""
        ...


class BoxGeometry:
    """TD-MPC's own choice: per-coordinate tanh, clamp and std."""

    def __init__(self, act_dim: int) -> None:
        if act_dim < 1:
            raise ValueError(f"act_dim must be >= 1, got {act_dim}")
        self.act_dim = int(act_dim)

    def squash(self, x: Tensor) -> Tensor:
        return torch.tanh(x)

    def clip(self, x: Tensor, bound: float) -> Tensor:
        return x.clamp(-bound, bound)

    def clamp(self, a: Tensor) -> Tensor:
        return a.clamp(-1.0, 1.0)

    def reduce_std(self, var: Tensor) -> Tensor:
        return var.sqrt()

    def __repr__(self) -> str:
        return f"BoxGeometry(act_dim={self.act_dim})"


class FieldGeometry:
    """Per-field geometry for actions made of (pseudo)scalar and (pseudo)vector fields.

    Squash ``x * tanh(|x|) / |x|`` and clamp ``a / max(1, |a|)`` with ``|.|`` the norm of each vector field
    (for a 1-entry field this is tanh and [-1, 1] clamping), and one isotropic std per vector field (the
    root of its mean variance): all three commute with any orthogonal transformation of the field. Meant
    for groups whose rho_A is not a signed permutation (where it is, ``BoxGeometry`` already commutes).
    """

    def __init__(self, act_fields: Sequence[Any]) -> None:
        fields = sorted(act_fields, key=lambda f: f.start)
        if not fields:
            raise ValueError("act_fields must not be empty")
        pos = 0
        for f in fields:
            if f.kind not in _VECTOR_KINDS + _SCALAR_KINDS:
                raise ValueError(f"field {f.name!r}: unknown kind {f.kind!r}; allowed: {_VECTOR_KINDS + _SCALAR_KINDS}")
            if f.start != pos or f.stop <= f.start:
                raise ValueError(f"act_fields must cover 0..act_dim consecutively; field {f.name!r} is at {f.start}:{f.stop}")
            pos = f.stop
        self.act_dim = pos
        self.fields = tuple(fields)
        # (act_dim, act_dim) block matrices: `ones` sums within each field, `mean` averages within it.
        ones = torch.zeros(pos, pos)
        for f in fields:
            ones[f.start : f.stop, f.start : f.stop] = 1.0
        self._ones = ones
        self._mean = ones / ones.sum(0, keepdim=True)

    def _field_norm(self, x: Tensor) -> Tensor:
        # Each coordinate gets the norm of its own field; the tiny epsilon keeps the gradient finite at 0.
        return ((x * x) @ self._ones.to(x)).add(1e-12).sqrt()

    def squash(self, x: Tensor) -> Tensor:
        n = self._field_norm(x)
        return x * (torch.tanh(n) / n)

    def clip(self, x: Tensor, bound: float) -> Tensor:
        n = self._field_norm(x)
        return x * torch.clamp(bound / n, max=1.0)

    def clamp(self, a: Tensor) -> Tensor:
        return self.clip(a, 1.0)

    def reduce_std(self, var: Tensor) -> Tensor:
        return (var @ self._mean.to(var)).clamp_min(0.0).sqrt()

    def __repr__(self) -> str:
        kinds = ",".join(f"{f.name}:{f.kind}" for f in self.fields)
        return f"FieldGeometry([{kinds}])"
