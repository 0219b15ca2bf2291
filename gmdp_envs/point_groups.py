"""Finite subgroups of O(2) and O(3) as explicit orthogonal matrices (numpy only).

A :class:`FiniteGroup` is a set of ``(dim, dim)`` orthogonal matrices, identity first. The groups follow
escnn's conventions so that the element sets agree with escnn's groups (see
:meth:`gmdp_envs.symmetry.GeometricSymmetry.to_escnn`):

* 2D: ``"C{N}"`` -- rotations by ``2 pi k / N``; ``"D{N}"`` -- those rotations plus the reflections
  ``R_k diag(1, -1)`` (so the reflection ``y -> -y`` is included), order ``2N``, like escnn's
  ``dihedral_group(N)``.
* 3D: ``"T"``, ``"O"``, ``"I"`` -- the chiral tetrahedral, octahedral and icosahedral rotation groups
  (orders 12, 24, 60), in the orientation escnn uses (cube axis aligned with the coordinate axes;
  icosahedron with vertices at the cyclic permutations of ``(0, +-1, +-phi)``); ``"Oh"`` and ``"Ih"``
  add the inversion ``-I`` (orders 48, 120).
* 3D axial (Schoenflies): ``"C{N}"`` -- rotations by ``2 pi k / N`` about the z axis; ``"C{N}v"`` -- those
  rotations plus the reflections in the vertical planes, ``R_k diag(1, -1, 1)`` (so ``y -> -y`` is
  included), order ``2N``: the 2D ``C{N}``/``D{N}`` acting on (x, y), with z fixed. These are the finite
  subgroups of the symmetry that gravity along z leaves (C_inf_v).
"""

from __future__ import annotations

import functools
import re
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

__all__ = ["FiniteGroup", "finite_group", "group_names", "parse_planar_name", "parse_axial_name", "GROUPS_3D",
           "AXIAL_MAX_N"]

#: Names of the supported finite subgroups of O(3).
GROUPS_3D: tuple[str, ...] = ("T", "O", "I", "Oh", "Ih")
_ORDERS_3D = {"T": 12, "O": 24, "I": 60, "Oh": 48, "Ih": 120}
#: Tolerance for deciding two group elements are the same matrix.
_DEDUPE_ATOL = 1e-8
_PLANAR_RE = re.compile(r"^([CD])([1-9][0-9]*)$")
_AXIAL_RE = re.compile(r"^C([1-9][0-9]*)(v?)$")
#: Largest N of the axial 3D groups ``C{N}``/``C{N}v`` that are listed and accepted.
AXIAL_MAX_N = 8


@dataclass(frozen=True, eq=False)
class FiniteGroup:
    """A finite group of orthogonal ``(dim, dim)`` matrices.

    Attributes:
        name: The group's name, e.g. ``"D4"`` or ``"Ih"``.
        elements: Array of shape ``(order, dim, dim)`` (float64, read-only); ``elements[0]`` is the identity.
    """

    name: str
    elements: np.ndarray = field(repr=False)

    def __post_init__(self) -> None:
        el = np.array(self.elements, dtype=np.float64)
        if el.ndim != 3 or el.shape[1] != el.shape[2] or el.shape[0] < 1:
            raise ValueError(f"FiniteGroup {self.name!r}: elements must have shape (order, dim, dim), got {el.shape}")
        if not np.allclose(el[0], np.eye(el.shape[1]), atol=1e-9):
            raise ValueError(f"FiniteGroup {self.name!r}: elements[0] must be the identity")
        el.setflags(write=False)  # shared through a cache: nobody may mutate it
        object.__setattr__(self, "elements", el)

    @property
    def order(self) -> int:
        """Number of elements."""
        return int(self.elements.shape[0])

    @property
    def dim(self) -> int:
        """Dimension of the Euclidean space the matrices act on."""
        return int(self.elements.shape[1])

    def __len__(self) -> int:
        return self.order

    def __iter__(self) -> Iterator[np.ndarray]:
        return iter(self.elements)

    def __repr__(self) -> str:
        return f"FiniteGroup(name={self.name!r}, order={self.order}, dim={self.dim})"

    def index(self, g: np.ndarray, atol: float = 1e-6) -> int:
        """Index of the element equal to matrix ``g`` (to ``atol``); ValueError if ``g`` is not in the group."""
        g = np.asarray(g, dtype=np.float64)
        if g.shape != (self.dim, self.dim):
            raise ValueError(f"expected a ({self.dim}, {self.dim}) matrix, got shape {g.shape}")
        err = np.abs(self.elements - g).max(axis=(1, 2))
        i = int(np.argmin(err))
        if err[i] > atol:
            raise ValueError(f"matrix is not an element of {self.name} (closest differs by {err[i]:.2e})")
        return i

    def contains(self, g: np.ndarray, atol: float = 1e-6) -> bool:
        """Whether matrix ``g`` equals an element of the group to ``atol``."""
        g = np.asarray(g, dtype=np.float64)
        if g.shape != (self.dim, self.dim):
            return False
        return bool(np.abs(self.elements - g).max(axis=(1, 2)).min() <= atol)

    def is_subgroup_of(self, other: FiniteGroup, atol: float = 1e-6) -> bool:
        """Numeric check that every element of this group is an element of ``other``."""
        if self.dim != other.dim or other.order % self.order != 0:  # Lagrange
            return False
        return all(other.contains(g, atol) for g in self.elements)

    def same_elements(self, mats: np.ndarray, atol: float = 1e-6) -> bool:
        """Whether the matrices ``mats`` (n, dim, dim) are exactly this group's element set (any order)."""
        mats = np.asarray(mats, dtype=np.float64)
        if mats.shape != self.elements.shape:
            return False
        idx = [self.index(m, atol) if self.contains(m, atol) else -1 for m in mats]
        return -1 not in idx and len(set(idx)) == self.order

    def cayley_table(self) -> np.ndarray:
        """``(order, order)`` int table with ``T[i, j] = index(elements[i] @ elements[j])``."""
        prods = np.einsum("iab,jbc->ijac", self.elements, self.elements)
        flat = prods.reshape(-1, 1, self.dim * self.dim)
        diff = np.abs(flat - self.elements.reshape(1, self.order, -1)).max(axis=2)
        table = diff.argmin(axis=1)
        if diff[np.arange(len(table)), table].max() > 1e-6:
            raise ValueError(f"{self.name} is not closed under multiplication")
        return table.reshape(self.order, self.order)


def _rot2(theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])


def _axis_rotation(axis: np.ndarray, theta: float) -> np.ndarray:
    """Rodrigues' formula: rotation by ``theta`` about the unit vector along ``axis``."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    k = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    return np.eye(3) + np.sin(theta) * k + (1.0 - np.cos(theta)) * (k @ k)


def _closure(generators: list[np.ndarray], max_order: int = 1000) -> np.ndarray:
    """All products of ``generators`` (breadth-first, deduplicated to 1e-8), identity first."""
    elems = np.eye(generators[0].shape[0])[None]
    frontier = elems
    while len(frontier):
        new = []
        for p in np.einsum("iab,jbc->ijac", frontier, np.stack(generators)).reshape(-1, *elems.shape[1:]):
            pool = np.concatenate([elems, np.stack(new)]) if new else elems
            if np.abs(pool - p).max(axis=(1, 2)).min() > _DEDUPE_ATOL:
                new.append(p)
        if len(elems) + len(new) > max_order:
            raise RuntimeError("group closure did not terminate: generators do not generate a finite group")
        frontier = np.stack(new) if new else np.empty((0, *elems.shape[1:]))
        elems = np.concatenate([elems, frontier])
    return elems


def parse_planar_name(name: str) -> tuple[str, int] | None:
    """``"D4" -> ("D", 4)``, ``"C8" -> ("C", 8)``; ``None`` if ``name`` is not a planar group name."""
    m = _PLANAR_RE.match(name) if isinstance(name, str) else None
    return (m.group(1), int(m.group(2))) if m else None


def parse_axial_name(name: str) -> tuple[int, bool] | None:
    """``"C8v" -> (8, True)``, ``"C4" -> (4, False)``; ``None`` unless ``name`` is an axial 3D group name
    with ``1 <= N <= AXIAL_MAX_N``."""
    m = _AXIAL_RE.match(name) if isinstance(name, str) else None
    if m is None or int(m.group(1)) > AXIAL_MAX_N:
        return None
    return int(m.group(1)), m.group(2) == "v"


def group_names(dim: int, max_n: int = 8) -> list[str]:
    """The finite group names worth listing for ``dim``: 2D ``C1..C{max_n}, D1..D{max_n}``; 3D ``GROUPS_3D``,
    then the axial ``C1..C8, C1v..C8v``."""
    if dim == 2:
        return [f"C{n}" for n in range(1, max_n + 1)] + [f"D{n}" for n in range(1, max_n + 1)]
    if dim == 3:
        axial = range(1, AXIAL_MAX_N + 1)
        return [*GROUPS_3D, *(f"C{n}" for n in axial), *(f"C{n}v" for n in axial)]
    raise ValueError(f"dim must be 2 or 3, got {dim!r}")


def _snap(elems: np.ndarray) -> np.ndarray:
    """Make entries within 1e-12 of an integer exact (and -0.0 into 0.0), so that e.g. a quarter turn is an
    exact signed permutation and transforming a state by it adds no rounding error."""
    snapped = np.round(elems)
    return np.where(np.abs(elems - snapped) < 1e-12, snapped, elems) + 0.0


def _planar(kind: str, n: int) -> np.ndarray:
    rots = [_rot2(2.0 * np.pi * k / n) for k in range(n)]
    if kind == "C":
        return _snap(np.stack(rots))
    flip = np.diag([1.0, -1.0])
    return _snap(np.stack(rots + [r @ flip for r in rots]))


def _axial(n: int, vertical: bool) -> np.ndarray:
    """The planar C_N (or D_N for the C_Nv) on (x, y), z fixed."""
    planar = _planar("D" if vertical else "C", n)
    out = np.zeros((len(planar), 3, 3))
    out[:, :2, :2] = planar
    out[:, 2, 2] = 1.0
    return out


def _spatial(name: str) -> np.ndarray:
    # T: 2-fold about z and the 3-fold cyclic permutation x -> y -> z about (1, 1, 1).
    perm = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    gens = [np.diag([-1.0, -1.0, 1.0]), perm]
    base = name.rstrip("h")
    if base == "O":
        gens.append(_axis_rotation([0.0, 0.0, 1.0], np.pi / 2))
    elif base == "I":
        phi = (1.0 + np.sqrt(5.0)) / 2.0
        # 5-fold axis through the vertex (0, 1, phi): this orientation contains T and matches escnn's ico.
        gens.append(_axis_rotation([0.0, 1.0, phi], 2.0 * np.pi / 5.0))
    if name.endswith("h"):
        gens.append(-np.eye(3))
    elems = _snap(_closure(gens))
    if elems.shape[0] != _ORDERS_3D[name]:  # pragma: no cover - a construction bug, not user input
        raise RuntimeError(f"built {elems.shape[0]} elements for {name}, expected {_ORDERS_3D[name]}")
    return elems


@functools.lru_cache(maxsize=None)
def finite_group(name: str, dim: int) -> FiniteGroup:
    """The finite group ``name`` acting on ``R^dim`` (cached; elements are read-only).

    Args:
        name: 2D: ``"C{N}"`` or ``"D{N}"`` with ``N >= 1``; 3D: one of ``"T", "O", "I", "Oh", "Ih"``, or an
            axial ``"C{N}"``/``"C{N}v"`` with ``1 <= N <= 8``.
        dim: 2 or 3.

    Raises:
        ValueError: for an unknown name or a name that does not fit ``dim``.
    """
    if dim not in (2, 3):
        raise ValueError(f"dim must be 2 or 3, got {dim!r}")
    if dim == 2:
        parsed = parse_planar_name(name)
        if parsed is None:
            raise ValueError(
                f"unknown 2D group {name!r}; allowed: 'C{{N}}' or 'D{{N}}' with N >= 1, e.g. {group_names(2)}"
            )
        return FiniteGroup(name, _planar(*parsed))
    axial = parse_axial_name(name)
    if axial is not None:
        return FiniteGroup(name, _axial(*axial))
    if name not in GROUPS_3D:
        raise ValueError(f"unknown 3D group {name!r}; allowed: {list(GROUPS_3D)} or 'C{{N}}', 'C{{N}}v' with "
                         f"1 <= N <= {AXIAL_MAX_N}")
    return FiniteGroup(name, _spatial(name))
