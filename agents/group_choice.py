"""Choosing a finite group of an env's symmetry for an agent: checks, ``"auto"``, and the inexact-group warning.

Shared by every agent that uses a group (eq-tdmpc's equivariance, tdmpc's and sac's replay augmentation,
the SB3 replay buffer); it reads ``env.unwrapped.symmetry`` without importing :mod:`gmdp_envs`.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Sequence
from typing import Any

from agents.caller import stacklevel_outside

__all__ = ["resolve_group", "default_group", "require_symmetry", "AUGMENT_CONSEQUENCE"]

#: How the inexact-group warning of replay augmentation ends (tdmpc's and the SB3 buffer's).
AUGMENT_CONSEQUENCE = "augmented transitions under {name} are only approximately transitions of the task"

# Groups tried, in order, by "auto": the paper's choices (D8 in 2D when exact, else the largest exact
# dihedral group; the icosahedral group in 3D), then in 3D the largest exact axial group with the vertical
# mirrors (what gravity along z leaves; all its irreps are real, so the fourier backend takes it).
_AUTO_2D = ("D8", "D4", "D2", "D1")
_AUTO_3D = ("I", "O", "C8v", "C6v", "C4v", "C3v", "C2v", "C1v")
_PACKAGE_DIR = os.path.dirname(os.path.abspath(__file__)) + os.sep


def resolve_group(symmetry: Any, name: str,
                  consequence: str = "the {name}-equivariant agent is only approximately matched to the task",
                  skip_dirs: Sequence[str] = ()) -> str:
    """Validate ``name`` for ``symmetry`` (``"auto"`` picks the default); warn when it is only approximate.

    The warning ends with ``consequence`` (``{name}`` is filled in) and points at the first caller outside
    this package and ``skip_dirs`` (folders whose code calls on the user's behalf, e.g. stable-baselines3).

    Raises ValueError listing ``symmetry.available_groups()`` for an unknown name.
    """
    if name == "auto":
        candidates = _AUTO_2D if symmetry.dim == 2 else _AUTO_3D
        # The first exact candidate; where none is exact, D4 or O, with the inexact-group warning below.
        name = next((c for c in candidates if symmetry.is_exact(c)), "D4" if symmetry.dim == 2 else "O")
    try:
        symmetry.group(name)
    except ValueError:
        raise ValueError(f"unknown group {name!r} for this env; available: {', '.join(symmetry.available_groups())}"
                         " (or 'auto')") from None
    if not symmetry.is_exact(name):
        warnings.warn(
            f"group {name} is not a symmetry of this env (its exact group is {symmetry.exact_group}): "
            + consequence.format(name=name),
            stacklevel=stacklevel_outside(_PACKAGE_DIR, *skip_dirs),
        )
    return name


def default_group(symmetry: Any) -> str:
    """The group ``"auto"`` stands for (2D: D8 if exact, else the largest exact D_N; 3D: I if exact, else O,
    else the largest exact C_Nv)."""
    return resolve_group(symmetry, "auto")


def require_symmetry(symmetry: Any, obs_dim: int, act_dim: int, who: str) -> Any:
    """``symmetry`` if it exists and describes observations of ``obs_dim`` and actions of ``act_dim``.

    ``who`` names what needs it in the one-line ValueError otherwise (``"eq-tdmpc"``, ``"augment='O'"``).
    """
    if symmetry is None:
        raise ValueError(f"{who} needs an env with a symmetry (env.unwrapped.symmetry); this env has none")
    if (symmetry.obs_dim, symmetry.act_dim) != (obs_dim, act_dim):
        raise ValueError(f"env symmetry is for obs/act dims {(symmetry.obs_dim, symmetry.act_dim)}, "
                         f"env spaces are {(obs_dim, act_dim)}")
    return symmetry
