"""Parameter counts: the one definition every agent uses (the elements of a module's parameters)."""

from __future__ import annotations

from collections.abc import Mapping

from torch import nn

__all__ = ["count_params", "param_counts"]


def count_params(module: nn.Module) -> int:
    """Number of parameters of ``module`` (the elements of every ``nn.Parameter``, frozen ones too: the
    target networks are counted by leaving them out, not by their ``requires_grad``)."""
    return int(sum(p.numel() for p in module.parameters()))


def param_counts(parts: Mapping[str, nn.Module]) -> dict[str, int]:
    """:func:`count_params` of each named part, and their ``total``."""
    counts = {name: count_params(m) for name, m in parts.items()}
    counts["total"] = sum(counts.values())
    return counts
