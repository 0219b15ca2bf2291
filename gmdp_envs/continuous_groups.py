"""The continuous groups O(2), SO(2), O(3), SO(3): Haar-random elements as orthogonal matrices (numpy only).

A :class:`ContinuousGroup` has no element list; it draws elements::

    G = env.unwrapped.symmetry.group("O3")
    g = G.sample(64, np.random.default_rng(0))     # (64, 3, 3), Haar-distributed on O(3)

Names: ``"O3"``, ``"SO3"`` (dim 3) and ``"O2"``, ``"SO2"`` (dim 2). The finite groups of
:mod:`gmdp_envs.point_groups` are subgroups of these (every finite 3D group of O(3), the rotation ones T, O, I
of SO(3); every D_N and C_N of O(2), the C_N of SO(2)).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["ContinuousGroup", "continuous_group", "continuous_group_names", "CONTINUOUS_GROUPS"]

#: name -> (dim, proper): proper groups (SO) contain rotations only.
CONTINUOUS_GROUPS: dict[str, tuple[int, bool]] = {"O3": (3, False), "SO3": (3, True), "O2": (2, False),
                                                  "SO2": (2, True)}
#: The exact-group names of :class:`gmdp_envs.GeometricSymmetry` that each continuous group is.
EXACT_NAMES: dict[str, str] = {"O3": "O(3)", "SO3": "SO(3)", "O2": "O(2)", "SO2": "SO(2)"}


@dataclass(frozen=True)
class ContinuousGroup:
    """O(dim) or SO(dim) (``proper``), as a source of Haar-random orthogonal matrices.

    Attributes:
        name: ``"O3"``, ``"SO3"``, ``"O2"`` or ``"SO2"``.
        dim: 2 or 3.
        proper: True for SO(dim) (determinant +1 only).
    """

    name: str
    dim: int
    proper: bool

    def sample(self, n: int, rng: Any = None) -> np.ndarray:
        """``(n, dim, dim)`` float64 elements drawn independently from the Haar measure.

        ``rng``: a ``numpy.random.Generator``, or anything ``numpy.random.default_rng`` takes (a seed).
        QR of a Gaussian matrix with the signs of R's diagonal moved into Q is Haar on O(dim) (Mezzadri
        2007); for SO(dim) the first column of a reflection is negated, which keeps the measure invariant.
        """
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0:
            raise ValueError(f"n must be a non-negative integer, got {n!r}")
        gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        q, r = np.linalg.qr(gen.standard_normal((int(n), self.dim, self.dim)))
        q = q * np.sign(np.diagonal(r, axis1=1, axis2=2))[:, None, :]
        if self.proper:
            q[:, :, 0] *= np.sign(np.linalg.det(q))[:, None]
        return q

    def contains(self, g: Any, atol: float = 1e-6) -> bool:
        """Whether ``g`` is a ``(dim, dim)`` orthogonal matrix (with determinant +1 for SO) to ``atol``."""
        g = np.asarray(g, dtype=np.float64)
        if g.shape != (self.dim, self.dim) or not np.all(np.isfinite(g)):
            return False
        if np.abs(g.T @ g - np.eye(self.dim)).max() > atol:
            return False
        return not self.proper or bool(np.linalg.det(g) > 0)

    def __repr__(self) -> str:
        return f"ContinuousGroup(name={self.name!r}, dim={self.dim}, proper={self.proper})"


def continuous_group_names(dim: int) -> list[str]:
    """The continuous group names for ``dim``: ``["O2", "SO2"]`` or ``["O3", "SO3"]``."""
    if dim not in (2, 3) or isinstance(dim, bool):
        raise ValueError(f"dim must be 2 or 3, got {dim!r}")
    return [n for n, (d, _) in CONTINUOUS_GROUPS.items() if d == dim]


def continuous_group(name: str, dim: int) -> ContinuousGroup:
    """The continuous group ``name`` acting on ``R^dim``; ValueError for another name or a name of another dim."""
    if name not in continuous_group_names(dim):
        raise ValueError(f"unknown continuous group {name!r} for dim {dim}; allowed: {continuous_group_names(dim)}")
    d, proper = CONTINUOUS_GROUPS[name]
    return ContinuousGroup(name, d, proper)
