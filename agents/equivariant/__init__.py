"""Equivariant TD-MPC (``agents.make("eq-tdmpc", env, group=...)``) and its G-equivariant building blocks.

- :mod:`agents.equivariant.mlp`: ``build_equivariant_mlp(backend, group, in_repr, hidden_fields, out_repr)``
  and the exact parameter counts;
- :mod:`agents.equivariant.mlp_base`: what both backends share (argument checks, init scale, export);
- :mod:`agents.equivariant.escnn_mlp`: the escnn backend (``EscnnMLP``; needs the ``gmdp[escnn]`` extra);
- :mod:`agents.equivariant.fourier_mlp`: the fourier backend (``FourierLinear``, ``FourierMLP``), on the
  groups, real irreps and field representations that :mod:`agents.equivariant.irreps` computes with numpy;
  its block layout in :mod:`agents.equivariant.fourier_layout`, its hand-written kernels in
  :mod:`agents.equivariant.fourier_kernels`;
- :mod:`agents.equivariant.networks`: encoder, dynamics, invariant reward/Q, policy on regular latent fields;
- :mod:`agents.equivariant.agent`: ``EqTDMPC`` and ``EqTDMPCConfig``.

Submodules are imported lazily: ``import agents.equivariant`` does not import escnn or torch.
"""

from __future__ import annotations

import importlib
from typing import Any

_LAZY = {
    "EqTDMPC": "agents.equivariant.agent",
    "EqTDMPCConfig": "agents.equivariant.agent",
    "build_equivariant_mlp": "agents.equivariant.mlp",
    "EscnnMLP": "agents.equivariant.escnn_mlp",
}

__all__ = list(_LAZY)


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'agents.equivariant' has no attribute {name!r}")
