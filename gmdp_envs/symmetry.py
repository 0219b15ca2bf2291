"""The symmetry of a Geometric MDP: how observations and actions transform under O(2) / O(3).

An observation (or action) vector is a concatenation of *fields*; each field has a *kind* that fixes how it
transforms under an orthogonal matrix ``g`` of the task's Euclidean space:

=================  ====================
kind               representation
=================  ====================
``scalar``         ``1``
``pseudoscalar``   ``det(g)``
``vector``         ``g``
``pseudovector``   ``det(g) g``
=================  ====================

:class:`GeometricSymmetry` bundles the fields with the largest group the MDP is exactly symmetric under
(``exact_group``), builds the block-diagonal representation matrices :meth:`~GeometricSymmetry.rho_obs` /
:meth:`~GeometricSymmetry.rho_act`, hands out finite groups as element matrices
(:meth:`~GeometricSymmetry.group`) and converts all of it to escnn (:meth:`~GeometricSymmetry.to_escnn`, through
:mod:`gmdp_envs.escnn_bridge`).

This module imports numpy only; escnn is imported only when :meth:`~GeometricSymmetry.to_escnn` is called, so
third-party agents can use the symmetry without torch or escnn installed.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from gmdp_envs import escnn_bridge
from gmdp_envs.continuous_groups import EXACT_NAMES, ContinuousGroup, continuous_group, continuous_group_names
from gmdp_envs.group_matrices import GroupMatrices
from gmdp_envs.point_groups import GROUPS_3D, FiniteGroup, finite_group, group_names, parse_axial_name, parse_planar_name

__all__ = ["KINDS", "Field", "make_fields", "GeometricSymmetry"]

#: The field kinds, in the order of the table above.
KINDS: tuple[str, ...] = ("scalar", "pseudoscalar", "vector", "pseudovector")
_VECTOR_KINDS = ("vector", "pseudovector")
#: Tolerance for accepting a matrix as orthogonal.
ORTHO_ATOL = 1e-6
_CONTINUOUS = {2: "O(2)", 3: "O(3)"}
_SO = {2: "SO(2)", 3: "SO(3)"}
#: The continuous axial 3D groups (Schoenflies): every rotation about z (``Cinf``), and those with the
#: reflections in the vertical planes (``Cinfv``): what gravity along -z leaves of O(3).
AXIAL_CONTINUOUS = ("Cinfv", "Cinf")
_Z = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class Field:
    """A named slice ``[start, stop)`` of an observation or action vector with a transformation ``kind``."""

    name: str
    kind: str
    start: int
    stop: int

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"field {self.name!r}: unknown kind {self.kind!r}; allowed: {list(KINDS)}")
        if not (isinstance(self.start, (int, np.integer)) and isinstance(self.stop, (int, np.integer))):
            raise ValueError(f"field {self.name!r}: start and stop must be integers")
        if not 0 <= self.start < self.stop:
            raise ValueError(f"field {self.name!r}: need 0 <= start < stop, got [{self.start}, {self.stop})")

    @property
    def size(self) -> int:
        """Number of entries of the field."""
        return self.stop - self.start

    @property
    def slice(self) -> slice:
        """``slice(start, stop)``, for indexing the flat vector."""
        return slice(self.start, self.stop)


def make_fields(spec: Sequence[tuple[str, str]], dim: int) -> tuple[Field, ...]:
    """Lay out fields consecutively from ``(name, kind)`` pairs.

    A ``vector`` or ``pseudovector`` takes ``dim`` entries, a ``scalar`` or ``pseudoscalar`` one.

    >>> make_fields([("pos", "vector"), ("angle_sin", "pseudoscalar")], dim=2)[1]
    Field(name='angle_sin', kind='pseudoscalar', start=2, stop=3)
    """
    _check_dim(dim)
    fields, start = [], 0
    for item in spec:
        if not (isinstance(item, (tuple, list)) and len(item) == 2):
            raise ValueError(f"each field spec must be a (name, kind) pair, got {item!r}")
        name, kind = item
        if kind not in KINDS:
            raise ValueError(f"field {name!r}: unknown kind {kind!r}; allowed: {list(KINDS)}")
        size = dim if kind in _VECTOR_KINDS else 1
        fields.append(Field(str(name), kind, start, start + size))
        start += size
    return tuple(fields)


def _check_dim(dim: Any) -> None:
    if dim not in (2, 3) or isinstance(dim, bool):
        raise ValueError(f"dim must be 2 or 3, got {dim!r}")


def _validate_fields(fields: Sequence[Field], dim: int, which: str) -> tuple[Field, ...]:
    fields = tuple(fields)
    if not fields:
        raise ValueError(f"{which}_fields must not be empty")
    pos = 0
    for f in fields:
        if not isinstance(f, Field):
            raise ValueError(f"{which}_fields must contain Field objects, got {type(f).__name__}")
        if f.start != pos:
            problem = "overlaps the previous field" if f.start < pos else f"leaves a gap at [{pos}, {f.start})"
            raise ValueError(
                f"{which} field {f.name!r} starts at {f.start} and {problem}; fields must be contiguous "
                f"and cover [0, n) in order"
            )
        expected = dim if f.kind in _VECTOR_KINDS else 1
        if f.size != expected:
            raise ValueError(f"{which} field {f.name!r} of kind {f.kind!r} has size {f.size}, expected {expected}")
        pos = f.stop
    return fields


def _check_orthogonal(g: Any, dim: int) -> np.ndarray:
    g = np.asarray(g, dtype=np.float64)
    if g.shape != (dim, dim):
        raise ValueError(f"g must be a ({dim}, {dim}) orthogonal matrix, got shape {g.shape}")
    if not np.all(np.isfinite(g)):
        raise ValueError("g must be finite")
    err = np.abs(g.T @ g - np.eye(dim)).max()
    if err > ORTHO_ATOL:
        raise ValueError(f"g must be orthogonal (g^T g = I to {ORTHO_ATOL}); deviation is {err:.2e}")
    return g


def _field_block(kind: str, g: np.ndarray, det: float) -> np.ndarray:
    if kind == "scalar":
        return np.ones((1, 1))
    if kind == "pseudoscalar":
        return np.full((1, 1), det)
    if kind == "vector":
        return g
    return det * g  # pseudovector


class GeometricSymmetry:
    """How a Geometric MDP's observations and actions transform under orthogonal maps of R^dim.

    Args:
        dim: 2 or 3, the Euclidean space of the task.
        exact_group: the largest group the MDP is exactly symmetric under: ``"O(2)"``/``"SO(2)"``,
            ``"D{N}"``, ``"C{N}"`` for ``dim=2``; ``"O(3)"``/``"SO(3)"``, the axial ``"Cinfv"``/``"Cinf"``
            (rotations about z, with or without the reflections in vertical planes), or a finite group of
            :meth:`available_groups` for ``dim=3``.
        obs_fields: fields covering the flat observation vector exactly, in order.
        act_fields: fields covering the flat action vector exactly, in order.

    Example:
        >>> sym = GeometricSymmetry(2, "D4", make_fields([("pos", "vector"), ("vel", "vector")], 2),
        ...                         make_fields([("force", "vector")], 2))
        >>> g = sym.group("D4").elements[1]          # rotation by 90 degrees
        >>> sym.rho_obs(g).shape, sym.is_exact("D8")
        ((4, 4), False)
    """

    def __init__(self, dim: int, exact_group: str, obs_fields: Sequence[Field], act_fields: Sequence[Field]) -> None:
        _check_dim(dim)
        self.dim: int = int(dim)
        self.exact_group: str = self._validate_exact_group(exact_group)
        self.obs_fields: tuple[Field, ...] = _validate_fields(obs_fields, self.dim, "obs")
        self.act_fields: tuple[Field, ...] = _validate_fields(act_fields, self.dim, "act")
        self.obs_dim: int = self.obs_fields[-1].stop
        self.act_dim: int = self.act_fields[-1].stop

    @classmethod
    def from_spec(
        cls,
        dim: int,
        exact_group: str,
        obs_spec: Sequence[tuple[str, str]],
        act_spec: Sequence[tuple[str, str]],
    ) -> "GeometricSymmetry":
        """Build from ``(name, kind)`` lists laid out consecutively (see `make_fields`)."""
        return cls(dim, exact_group, make_fields(obs_spec, dim), make_fields(act_spec, dim))

    # ------------------------------------------------------------------ validation
    def _validate_exact_group(self, name: Any) -> str:
        allowed_cont = [_CONTINUOUS[self.dim], _SO[self.dim]]
        if name in allowed_cont:
            return name
        if self.dim == 2 and parse_planar_name(name) is not None:
            return name
        if self.dim == 3 and (name in GROUPS_3D or name in AXIAL_CONTINUOUS or parse_axial_name(name) is not None):
            return name
        if self.dim == 3:
            allowed_cont += list(AXIAL_CONTINUOUS)
        finite = "'C{N}', 'D{N}'" if self.dim == 2 else ", ".join(repr(n) for n in GROUPS_3D) + ", 'C{N}', 'C{N}v'"
        raise ValueError(f"unknown exact_group {name!r} for dim {self.dim}; allowed: {allowed_cont} or {finite}")

    # ------------------------------------------------------------------ representations
    def rho_obs(self, g: np.ndarray) -> np.ndarray:
        """``(obs_dim, obs_dim)`` representation of the orthogonal matrix ``g``: block diagonal by field."""
        return self._rho(self.obs_fields, self.obs_dim, g)

    def rho_act(self, g: np.ndarray) -> np.ndarray:
        """``(act_dim, act_dim)`` representation of the orthogonal matrix ``g``: block diagonal by field."""
        return self._rho(self.act_fields, self.act_dim, g)

    def _rho(self, fields: tuple[Field, ...], n: int, g: np.ndarray) -> np.ndarray:
        g = _check_orthogonal(g, self.dim)
        det = float(np.sign(np.linalg.det(g)))  # exactly +-1 for an orthogonal matrix
        out = np.zeros((n, n))
        for f in fields:
            out[f.slice, f.slice] = _field_block(f.kind, g, det)
        return out

    def rho_obs_group(self, name: str) -> np.ndarray:
        """``(order, obs_dim, obs_dim)``: :meth:`rho_obs` of every element of ``group(name)``, in its order."""
        return np.stack([self.rho_obs(g) for g in self._finite(name).elements])

    def rho_act_group(self, name: str) -> np.ndarray:
        """``(order, act_dim, act_dim)``: :meth:`rho_act` of every element of ``group(name)``, in its order."""
        return np.stack([self.rho_act(g) for g in self._finite(name).elements])

    def group_matrices(self, name: str) -> GroupMatrices:
        """Both stacks of group ``name`` and batched transforms by one element per row (replay augmentation)."""
        return GroupMatrices.of(self, name)

    # ------------------------------------------------------------------ finite groups
    def available_groups(self) -> list[str]:
        """Finite group names that make sense for this ``dim`` (2D: ``C1..C8, D1..D8``; 3D: ``T, O, I, Oh, Ih``
        and the axial ``C1..C8, C1v..C8v``).

        In 2D any ``C{N}``/``D{N}`` with ``N >= 1`` is accepted by :meth:`group`; this list is the usual range.
        """
        return group_names(self.dim)

    def group(self, name: str) -> FiniteGroup | ContinuousGroup:
        """The finite group ``name`` as element matrices (identity first). ValueError for an unknown name.

        A continuous group name (:meth:`continuous_groups`) gives a :class:`~gmdp_envs.continuous_groups.ContinuousGroup`,
        which draws Haar-random elements (``sample(n, rng)``).
        """
        if name in continuous_group_names(self.dim):
            return continuous_group(name, self.dim)
        try:
            return finite_group(name, self.dim)
        except (ValueError, TypeError):
            raise ValueError(
                f"unknown group {name!r} for dim {self.dim}; available: {self.available_groups()}"
                + (" (or any C{N}/D{N}, N >= 1)" if self.dim == 2 else "")
            ) from None

    def is_exact(self, name: str) -> bool:
        """Whether the finite group ``name`` is a subgroup of :attr:`exact_group` (so the MDP is symmetric under it).

        O(2)/O(3) contain every 2D/3D group, SO(2) every C_N, SO(3) T, O and I; Cinfv the axial groups that
        fix z (C_N and C_Nv), Cinf the C_N; in 2D, D_N contains D_M and C_M iff M divides N, C_N contains C_M
        iff M divides N; a finite 3D exact group is checked numerically.
        A continuous group (``O3``, ``SO3``, ``O2``, ``SO2``) is exact where the exact group is it or O(dim).
        """
        grp = self.group(name)  # validates the name
        ex = self.exact_group
        if isinstance(grp, ContinuousGroup):  # O(d) contains SO(d); a finite exact group contains neither
            return ex == EXACT_NAMES[name] or ex == _CONTINUOUS[self.dim]
        if ex == _CONTINUOUS[self.dim]:
            return True
        if ex == _SO[self.dim] or ex in AXIAL_CONTINUOUS:
            return all(self.is_exact_element(g) for g in grp.elements)
        if self.dim == 2:
            kind_ex, n_ex = parse_planar_name(ex)
            kind, n = parse_planar_name(name)
            return n_ex % n == 0 and (kind == "C" or kind_ex == "D")
        return grp.is_subgroup_of(finite_group(ex, 3))

    def is_exact_element(self, g: np.ndarray) -> bool:
        """Whether the orthogonal matrix ``g`` lies in :attr:`exact_group` (to 1e-6): a symmetry of the MDP."""
        g = _check_orthogonal(g, self.dim)
        ex = self.exact_group
        if ex == _CONTINUOUS[self.dim]:
            return True
        rotation = bool(np.linalg.det(g) > 0)
        if ex == _SO[self.dim]:
            return rotation
        if ex in AXIAL_CONTINUOUS:  # g fixes the z axis pointwise (a rotation about z, or a vertical mirror)
            return bool(np.abs(g @ _Z - _Z).max() <= ORTHO_ATOL) and (rotation or ex == "Cinfv")
        return finite_group(ex, self.dim).contains(g)

    def exact_groups(self) -> list[str]:
        """The finite group names worth testing that are exact.

        O(2): ``C1..C8, D1..D8``; O(3): all of :meth:`available_groups`; Cinfv: ``C1..C8, C1v..C8v``; a finite
        ``D{N}``/``C{N}`` in 2D: its ``D{M}``/``C{M}`` subgroups for every M dividing N (e.g. D4: ``C1, C2, C4,
        D1, D2, D4``).
        """
        names = list(self.available_groups())
        parsed = parse_planar_name(self.exact_group) if self.dim == 2 else None
        if parsed is not None:
            kinds = ("C", "D") if parsed[0] == "D" else ("C",)
            divisors = [m for m in range(1, parsed[1] + 1) if parsed[1] % m == 0]
            return [f"{k}{m}" for k in kinds for m in divisors]
        return [n for n in names if self.is_exact(n)]

    # ------------------------------------------------------------------ continuous groups
    def continuous_groups(self) -> list[str]:
        """The continuous group names :meth:`group` takes for this ``dim``: 2D ``O2, SO2``; 3D ``O3, SO3``."""
        return continuous_group_names(self.dim)

    def _finite(self, name: str) -> FiniteGroup:
        grp = self.group(name)
        if isinstance(grp, ContinuousGroup):
            raise ValueError(f"{name} is a continuous group: stacking every element needs a finite group "
                             f"({', '.join(self.available_groups())}); draw elements with "
                             f"symmetry.group({name!r}).sample(n, rng)")
        return grp

    # ------------------------------------------------------------------ escnn
    def to_escnn(self, name: str) -> tuple[Any, Any, Any]:
        """``(G, obs_type, act_type)``: the escnn group ``name`` and the field types of observation and action.

        For every element ``e`` of ``G``, with ``g = escnn_standard_matrix(G, e)``,
        ``obs_type.representation(e) == rho_obs(g)`` and ``act_type.representation(e) == rho_act(g)``. Needs
        the ``gmdp[escnn]`` extra (ImportError naming it); escnn has no ``T``. See
        :func:`gmdp_envs.escnn_bridge.field_types`.
        """
        self.group(name)  # validate the name (this symmetry's message) before anything escnn
        kinds = ([f.kind for f in self.obs_fields], [f.kind for f in self.act_fields])
        return escnn_bridge.field_types(self.dim, name, *kinds)

    def escnn_standard_matrix(self, group: Any, element: Any) -> np.ndarray:
        """``(dim, dim)`` orthogonal matrix of an element of a group returned by :meth:`to_escnn`."""
        return escnn_bridge.escnn_standard_matrix(group, element)

    # ------------------------------------------------------------------ printing
    def __repr__(self) -> str:
        return (
            f"GeometricSymmetry(dim={self.dim}, exact_group={self.exact_group!r}, "
            f"obs_dim={self.obs_dim}, act_dim={self.act_dim})"
        )

    def __str__(self) -> str:
        def rows(fields: tuple[Field, ...]) -> list[str]:
            w = max(len(f.name) for f in fields)
            slices = [f"[{f.start}:{f.stop}]" for f in fields]
            ws = max(len(sl) for sl in slices)
            return [f"    {f.name:<{w}}  {sl:<{ws}}  {f.kind}" for f, sl in zip(fields, slices)]

        lines = [
            f"GeometricSymmetry: dim {self.dim}, exact group {self.exact_group}",
            f"  observation ({self.obs_dim}):",
            *rows(self.obs_fields),
            f"  action ({self.act_dim}):",
            *rows(self.act_fields),
            f"  exact finite groups: {', '.join(self.exact_groups())}",
            f"  available finite groups: {', '.join(self.available_groups())}",
        ]
        return "\n".join(lines)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, GeometricSymmetry):
            return NotImplemented
        return (self.dim, self.exact_group, self.obs_fields, self.act_fields) == (
            other.dim,
            other.exact_group,
            other.obs_fields,
            other.act_fields,
        )

    def __hash__(self) -> int:
        return hash((self.dim, self.exact_group, self.obs_fields, self.act_fields))
