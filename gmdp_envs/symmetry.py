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
(:meth:`~GeometricSymmetry.group`) and converts all of it to escnn (:meth:`~GeometricSymmetry.to_escnn`).

This module imports numpy only; escnn is imported inside the escnn helpers, so third-party agents can use the
symmetry without torch or escnn installed.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from gmdp_envs.group_matrices import GroupMatrices
from gmdp_envs.groups import GROUPS_3D, FiniteGroup, finite_group, group_names, parse_planar_name

__all__ = ["KINDS", "Field", "make_fields", "GeometricSymmetry", "escnn_group", "escnn_standard_matrix"]

#: The field kinds, in the order of the table above.
KINDS: tuple[str, ...] = ("scalar", "pseudoscalar", "vector", "pseudovector")
_VECTOR_KINDS = ("vector", "pseudovector")
#: Tolerance for accepting a matrix as orthogonal.
ORTHO_ATOL = 1e-6
_CONTINUOUS = {2: "O(2)", 3: "O(3)"}
_SO = {2: "SO(2)", 3: "SO(3)"}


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
            ``"D{N}"``, ``"C{N}"`` for ``dim=2``; ``"O(3)"``/``"SO(3)"`` or one of ``"T", "O", "I", "Oh",
            "Ih"`` for ``dim=3``.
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
        if self.dim == 3 and name in GROUPS_3D:
            return name
        finite = "'C{N}', 'D{N}'" if self.dim == 2 else ", ".join(repr(n) for n in GROUPS_3D)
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
        return np.stack([self.rho_obs(g) for g in self.group(name).elements])

    def rho_act_group(self, name: str) -> np.ndarray:
        """``(order, act_dim, act_dim)``: :meth:`rho_act` of every element of ``group(name)``, in its order."""
        return np.stack([self.rho_act(g) for g in self.group(name).elements])

    def group_matrices(self, name: str) -> GroupMatrices:
        """Both stacks of group ``name`` and batched transforms by one element per row (replay augmentation)."""
        return GroupMatrices.of(self, name)

    # ------------------------------------------------------------------ finite groups
    def available_groups(self) -> list[str]:
        """Finite group names that make sense for this ``dim`` (2D: ``C1..C8, D1..D8``; 3D: ``T, O, I, Oh, Ih``).

        In 2D any ``C{N}``/``D{N}`` with ``N >= 1`` is accepted by :meth:`group`; this list is the usual range.
        """
        return group_names(self.dim)

    def group(self, name: str) -> FiniteGroup:
        """The finite group ``name`` as element matrices (identity first). ValueError for an unknown name."""
        try:
            return finite_group(name, self.dim)
        except (ValueError, TypeError):
            raise ValueError(
                f"unknown group {name!r} for dim {self.dim}; available: {self.available_groups()}"
                + (" (or any C{N}/D{N}, N >= 1)" if self.dim == 2 else "")
            ) from None

    def is_exact(self, name: str) -> bool:
        """Whether the finite group ``name`` is a subgroup of :attr:`exact_group` (so the MDP is symmetric under it).

        O(2)/O(3) contain every 2D/3D group, SO(2) every C_N, SO(3) T, O and I; in 2D, D_N contains D_M and C_M
        iff M divides N, C_N contains C_M iff M divides N; a finite 3D exact group is checked numerically.
        """
        grp = self.group(name)  # validates the name
        ex = self.exact_group
        if ex == _CONTINUOUS[self.dim]:
            return True
        if ex == _SO[self.dim]:
            return bool(np.all(np.linalg.det(grp.elements) > 0))
        if self.dim == 2:
            kind_ex, n_ex = parse_planar_name(ex)
            kind, n = parse_planar_name(name)
            return n_ex % n == 0 and (kind == "C" or kind_ex == "D")
        return grp.is_subgroup_of(finite_group(ex, 3))

    def exact_groups(self) -> list[str]:
        """The finite group names worth testing that are exact.

        O(2): ``C1..C8, D1..D8``; O(3): ``T, O, I, Oh, Ih``; a finite ``D{N}``/``C{N}``: its ``D{M}``/``C{M}``
        subgroups for every M dividing N (e.g. D4: ``C1, C2, C4, D1, D2, D4``).
        """
        names = list(self.available_groups())
        parsed = parse_planar_name(self.exact_group) if self.dim == 2 else None
        if parsed is not None:
            kinds = ("C", "D") if parsed[0] == "D" else ("C",)
            divisors = [m for m in range(1, parsed[1] + 1) if parsed[1] % m == 0]
            return [f"{k}{m}" for k in kinds for m in divisors]
        return [n for n in names if self.is_exact(n)]

    # ------------------------------------------------------------------ escnn
    def to_escnn(self, name: str) -> tuple[Any, Any, Any]:
        """``(G, obs_type, act_type)``: escnn group and field types on ``escnn.gspaces.no_base_space(G)``.

        For every element ``e`` of ``G``, with ``g = escnn_standard_matrix(G, e)``,
        ``obs_type.representation(e) == rho_obs(g)`` and ``act_type.representation(e) == rho_act(g)``.
        ``G`` is the escnn singleton of the group: ``C{N}`` -> ``cyclic_group(N)``, ``D{N}`` ->
        ``dihedral_group(N)`` (flip ``y -> -y``), ``O`` -> ``octa_group()``, ``Oh`` -> ``full_octa_group()``,
        ``I`` -> ``ico_group()``, ``Ih`` -> ``full_ico_group()``; escnn has no ``T`` (ValueError). Each field
        gets one representation, in field order: O(d)'s trivial, determinant, standard and determinant-twisted
        standard representations restricted to ``G``. Imports escnn (the ``gmdp[escnn]`` extra; ImportError
        naming it if missing); the first build of a group may take seconds (escnn caches its bases on disk).
        """
        self.group(name)  # validate the name before importing escnn
        _subgroup_id(self.dim, name)  # and refuse T, which escnn lacks, whether or not escnn is installed
        _require_escnn("GeometricSymmetry.to_escnn")
        from escnn import nn  # noqa: PLC0415 - lazy on purpose, see module docstring

        G, reps = _escnn_build(self.dim, name)
        gspace = _escnn_gspace(self.dim, name)
        obs_type = nn.FieldType(gspace, [reps[f.kind] for f in self.obs_fields])
        act_type = nn.FieldType(gspace, [reps[f.kind] for f in self.act_fields])
        return G, obs_type, act_type

    def escnn_standard_matrix(self, group: Any, element: Any) -> np.ndarray:
        """``(dim, dim)`` orthogonal matrix of an element of a group returned by :meth:`to_escnn`."""
        return escnn_standard_matrix(group, element)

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


# ---------------------------------------------------------------------- escnn helpers (lazy escnn import)
# Every escnn group handed out is a subgroup of escnn's O(2)/O(3), kept with its inclusion map, so an element's
# standard matrix is O(d)'s standard representation of its image. Keyed by id(): escnn groups are singletons
# (the groups built here are the very objects escnn's factories return, e.g. escnn.group.dihedral_group(4)).
_ESCNN_PARENTS: dict[int, tuple[Any, Any, Any]] = {}
_ESCNN_3D_NAMES = {"Octahedral": "O", "FullOctahedral": "Oh", "Icosahedral": "I", "FullIcosahedral": "Ih"}


def escnn_standard_matrix(group: Any, element: Any) -> np.ndarray:
    """``(dim, dim)`` orthogonal matrix of ``element`` of an escnn group.

    ``group`` is a group returned by ``GeometricSymmetry.to_escnn`` / :func:`escnn_group`, or the same object
    from escnn's factories: ``cyclic_group(N)`` (rotations by ``2 pi k / N``), ``dihedral_group(N)`` (flip
    ``y -> -y``), ``octa_group()``, ``full_octa_group()``, ``ico_group()``, ``full_ico_group()``.
    """
    entry = _ESCNN_PARENTS.get(id(group))
    if entry is None or entry[0] is not group:
        name = getattr(group, "name", None)
        dim, our_name = (2, name) if parse_planar_name(name) else (3, _ESCNN_3D_NAMES.get(name))
        if our_name is not None and _escnn_build(dim, our_name)[0] is group:
            entry = _ESCNN_PARENTS[id(group)]
        else:
            raise ValueError(
                f"unknown escnn group {name!r}: allowed are escnn's cyclic_group(N), dihedral_group(N), "
                f"octa_group(), full_octa_group(), ico_group(), full_ico_group() (see GeometricSymmetry.to_escnn)"
            )
    _, parent_std, inclusion = entry
    return np.asarray(parent_std(inclusion(element)), dtype=np.float64)


def escnn_group(name: str, dim: int) -> Any:
    """The escnn group for the finite group ``name`` in ``dim`` (2D ``"C{N}"``, ``"D{N}"``; 3D ``"O"``, ``"Oh"``,
    ``"I"``, ``"Ih"``). Imports escnn (the ``gmdp[escnn]`` extra)."""
    finite_group(name, dim)  # validate
    _require_escnn("escnn_group")
    return _escnn_build(dim, name)[0]


def _require_escnn(what: str) -> None:
    """ImportError in one line, naming the extra to install, when escnn is missing."""
    try:
        import escnn  # noqa: F401, PLC0415
    except ImportError:
        raise ImportError(f"{what} needs escnn, which is not installed: pip install 'gmdp[escnn]'") from None


def _quiet_escnn_cache() -> None:
    """Silence escnn's on-disk irrep cache, which prints ``[Memory]... Loading ...`` to stdout on every hit.

    escnn 1.0.11 builds it with joblib ``Memory(verbose=2)`` for the octahedral and icosahedral irreps; a
    verbosity of 0 keeps the cache and drops only those prints.
    """
    from escnn.group.groups import ico, octa  # noqa: PLC0415

    for cached in (octa._build_octa_irrep_picklable, ico._build_ico_irrep_picklable):
        if hasattr(cached, "_verbose"):  # a joblib MemorizedFunc (not a plain function if caching is off)
            cached._verbose = 0


@functools.lru_cache(maxsize=None)
def _escnn_parent(dim: int) -> tuple[Any, dict[str, Any]]:
    """escnn's O(dim) and its representations of each field kind, in the standard basis of R^dim."""
    from escnn import group as eg  # noqa: PLC0415

    _quiet_escnn_cache()

    # maximum_frequency 1 suffices: only the trivial, determinant and standard irreps are restricted.
    parent = eg.o2_group(1) if dim == 2 else eg.o3_group(1)
    std = parent.standard_representation()
    if dim == 2:
        # det(g) g = Q g Q^T with Q the rotation by 90 degrees (it commutes with rotations, negates reflections).
        q = np.array([[0.0, -1.0], [1.0, 0.0]])
        pseudo = eg.change_basis(std, q, name="gmdp_pseudovector")
    else:
        # O(3) irrep (0, 1): SO(3)'s l=1 irrep with trivial inversion; same basis change as the standard rep.
        pseudo = eg.change_basis(parent.irrep(0, 1), std.change_of_basis, name="gmdp_pseudovector")
    reps = {
        "scalar": parent.trivial_representation,
        "pseudoscalar": parent.irrep(1, 0),  # the O(d) irrep that is -1 on reflections: the determinant
        "vector": std,
        "pseudovector": pseudo,
    }
    return parent, reps


@functools.lru_cache(maxsize=None)
def _escnn_gspace(dim: int, name: str) -> Any:
    from escnn import gspaces  # noqa: PLC0415

    return gspaces.no_base_space(_escnn_build(dim, name)[0])


def _subgroup_id(dim: int, name: str) -> tuple:
    if dim == 2:
        kind, n = parse_planar_name(name)
        # O(2) ids: (None, N) = C_N; (axis, N) = D_N whose reflection axis is at angle axis/2 (0: y -> -y).
        return (None, n) if kind == "C" else (0.0, n)
    if name == "T":
        raise ValueError(
            "escnn 1.0.11 provides no tetrahedral group T (neither O(3) nor its ico/octa subgroups build it); "
            f"use one of {[n for n in GROUPS_3D if n != 'T']} (T is still available as a numpy FiniteGroup)"
        )
    return (name.endswith("h"), "octa" if name.startswith("O") else "ico")


@functools.lru_cache(maxsize=None)
def _escnn_build(dim: int, name: str) -> tuple[Any, dict[str, Any]]:
    """(G, {kind: escnn Representation of G}) with the representations restricted from O(dim)."""
    from escnn.group import dihedral_group, directsum  # noqa: PLC0415

    parent, parent_reps = _escnn_parent(dim)
    std = parent_reps["vector"]
    if dim == 2 and name == "D1":
        # O(2)'s (0., 1) subgroup is escnn's cyclic_group(2) object, the same one as C2 (a rotation by pi):
        # one escnn group cannot carry two meanings, so D1 uses dihedral_group(1) with its own inclusion.
        G = dihedral_group(1)
        triv, sign = G.irrep(0, 0), G.irrep(1, 0)
        reps = {
            "scalar": triv,
            "pseudoscalar": sign,
            "vector": directsum([triv, sign], name="gmdp_vector"),  # the flip is diag(1, -1)
            "pseudovector": directsum([sign, triv], name="gmdp_pseudovector"),  # det(F) F = diag(-1, 1)
        }
        _ESCNN_PARENTS[id(G)] = (G, std, lambda e: parent.element((int(e.value[0]), 0.0)))
        return G, reps
    sub_id = _subgroup_id(dim, name)
    G, inclusion, _ = parent.subgroup(sub_id)
    reps = {kind: parent.restrict_representation(sub_id, rep) for kind, rep in parent_reps.items()}
    reps["scalar"] = G.trivial_representation  # the same map, without a needless change of basis
    _ESCNN_PARENTS[id(G)] = (G, std, inclusion)
    return G, reps
