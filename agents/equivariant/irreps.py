"""Finite groups of orthogonal matrices and their real irreducible representations, computed with numpy.

The fourier backend (:mod:`agents.equivariant.fourier_mlp`) needs, for the finite group G an agent is built
on: G's real irreps (one orthogonal matrix per element), the change of basis that splits the regular
representation into them, and the irreps of the env's observation and action fields.
:func:`from_symmetry` computes all of it from ``env.unwrapped.symmetry`` (G's element matrices and the
fields' kinds) with numpy alone, so the backend needs no escnn:

* Irreps. The isotypic components of the regular representation are the eigenspaces of a random
  symmetric element of the centre of the group algebra (a combination of class sums, which acts on the
  component of an irrep as a scalar). Inside a component, the eigenspaces of a random symmetric element
  of the commutant (right multiplications, acting on the ``d`` copies as a symmetric ``d x d`` matrix)
  are single copies; the irrep is G acting on the first one, in the basis that Gram-Schmidt gives from
  the projections of the group elements in their order. Where one of the field representations
  (``1``, ``det(g)``, ``g``, ``det(g) g``) is irreducible it is that irrep's basis instead, so a vector
  field is an irrep with the identity change of basis. The random numbers come from a fixed seed:
  the result is deterministic.
* The regular representation's change of basis is the Peter-Weyl basis
  ``Q[g, (rho, k, i)] = sqrt(d_rho / |G|) rho(g)[i, k]`` (copy ``k`` of ``rho``, coordinate ``i``).
* A field's change of basis is made of orthonormal intertwiners from the irreps (group averages).

Only groups whose irreps are all of real type are handled (D_N, O, I, Oh, Ih, C1, C2, and in 3D the axial
C_Nv, which are D_N acting on (x, y) with z fixed: the groups gravity along z leaves); the others (C_N for
N >= 3, T) raise a ``ValueError`` that points to the escnn backend.

:class:`IrrepGroup`, :class:`Irrep` and :class:`Representation` offer the part of escnn's group and
representation interface that the fourier backend and the parameter counting read (``order()``,
``irreps()``, ``irrep(*id)``, ``regular_representation``, ``trivial_representation``; a representation's
``size``, ``irreps``, ``change_of_basis``, ``change_of_basis_inv``), so that code serves both.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

__all__ = ["IrrepGroup", "Irrep", "Representation", "irrep_group", "directsum", "change_basis", "from_symmetry",
           "FIELD_KINDS", "BASIS_VERSION"]

#: Version of the bases built here. A fourier layer's weights are coefficients in these bases, so a change
#: of any basis changes what saved weights mean: bump it then (eq-tdmpc checkpoints record it). Version 1:
#: the first numpy construction (earlier fourier checkpoints used escnn's bases).
BASIS_VERSION = 1
#: Field kinds of :class:`gmdp_envs.symmetry.GeometricSymmetry`, in the order their irreps are preferred.
FIELD_KINDS: tuple[str, ...] = ("scalar", "pseudoscalar", "vector", "pseudovector")
# Seeds tried, in order, for the random algebra elements (the first one works for every group we use;
# later ones only guard against an accidental eigenvalue coincidence).
_SEEDS = range(8)
_TOL = 1e-8


class Representation:
    """A representation of an :class:`IrrepGroup` as a change of basis of a direct sum of its irreps.

    ``rep(g) = change_of_basis @ block_diag(irrep(g) for irrep in irreps) @ change_of_basis_inv``; calling
    ``rep(g)`` returns that matrix computed exactly from the group (the regular representation's
    permutations, a field's ``1``, ``det(g)``, ``g`` or ``det(g) g``).
    """

    def __init__(self, group: "IrrepGroup", name: str, irreps: Sequence[tuple], change_of_basis: np.ndarray,
                 matrix: Callable[[int], np.ndarray]) -> None:
        self.group = group
        self.name = str(name)
        self.irreps = [tuple(i) for i in irreps]
        self.change_of_basis = _read_only(change_of_basis)
        # Orthogonal by construction (every basis built here is orthonormal).
        self.change_of_basis_inv = self.change_of_basis.T
        self._matrix = matrix
        size = sum(group.irrep(*i).size for i in self.irreps)
        if self.change_of_basis.shape != (size, size):
            raise ValueError(f"representation {name!r}: change of basis {self.change_of_basis.shape} does not fit "
                             f"irreps of total size {size}")

    @property
    def size(self) -> int:
        """Dimension of the representation."""
        return int(self.change_of_basis.shape[0])

    def __call__(self, element: int) -> np.ndarray:
        """The ``(size, size)`` matrix of element ``element``."""
        return self._matrix(int(element))

    def __repr__(self) -> str:
        return f"Representation({self.group.name}, {self.name!r}, size={self.size})"


class Irrep(Representation):
    """A real irreducible representation of an :class:`IrrepGroup`: one orthogonal matrix per element.

    A :class:`Representation` too (its own irrep, identity change of basis), as in escnn. Attributes
    (escnn's names): ``id`` (``(index,)``), ``name``, ``size``, ``type`` (``"R"``: real type,
    ``End = R``), ``sum_of_squares_constituents`` (1). ``matrices`` is ``(order, size, size)``.
    """

    type = "R"
    sum_of_squares_constituents = 1

    def __init__(self, group: "IrrepGroup", index: int, matrices: np.ndarray) -> None:
        self.group = group
        self.index = int(index)
        self.matrices = _read_only(matrices)
        self.name = f"irrep_{self.index}"
        self.irreps = [self.id]
        self.change_of_basis = self.change_of_basis_inv = _read_only(np.eye(self.matrices.shape[1]))
        self._matrix = lambda e: self.matrices[e].copy()

    @property
    def id(self) -> tuple[int]:
        """``(index,)``, the key of this irrep in ``group.irrep(*id)``."""
        return (self.index,)

    @property
    def character(self) -> np.ndarray:
        """``(order,)``: the trace of every element's matrix."""
        return np.trace(self.matrices, axis1=1, axis2=2)

    def is_trivial(self) -> bool:
        """Whether this is the trivial irrep (always index 0)."""
        return self.index == 0

    def __repr__(self) -> str:
        return f"Irrep({self.group.name}, {self.name}, size={self.size})"


class IrrepGroup:
    """A finite group of orthogonal matrices with its real irreps, regular and field representations.

    Args:
        finite_group: an object with ``name``, ``elements`` (``(order, dim, dim)`` orthogonal matrices,
            the identity first) and ``cayley_table()`` (``T[i, j] = index(elements[i] @ elements[j])``),
            e.g. ``env.unwrapped.symmetry.group("O")``.

    Elements are the indices ``0 .. order - 1`` of ``finite_group.elements`` (0 is the identity). Irrep 0
    is the trivial one. Raises ``ValueError`` if some irrep of the group is not of real type.
    Build it with :func:`irrep_group` (cached per group) rather than directly.
    """

    continuous = False

    def __init__(self, finite_group: Any) -> None:
        self.name = str(finite_group.name)
        mats = np.array(finite_group.elements, dtype=np.float64)
        if mats.ndim != 3 or mats.shape[1] != mats.shape[2] or not np.allclose(mats[0], np.eye(mats.shape[1])):
            raise ValueError(f"group {self.name}: elements must be (order, dim, dim) matrices, the identity first")
        self.matrices = _read_only(mats)
        self.table = _read_only(np.asarray(finite_group.cayley_table(), dtype=np.int64))
        n = len(mats)
        self.inverse = _read_only(np.argmax(self.table == 0, axis=1))
        self.identity = 0
        self.elements = range(n)
        det = np.sign(np.linalg.det(mats))
        self._kind_matrices = {"scalar": np.ones((n, 1, 1)), "pseudoscalar": det[:, None, None],
                               "vector": mats, "pseudovector": det[:, None, None] * mats}
        self._irreps = [Irrep(self, k, m) for k, m in enumerate(self._compute_irreps())]
        self.trivial_representation = self._irreps[0]
        self.regular_representation = self._regular()
        self._fields: dict[str, Representation] = {}

    # ------------------------------------------------------------------ escnn-style accessors
    def order(self) -> int:
        """|G|."""
        return int(self.matrices.shape[0])

    def irreps(self) -> list[Irrep]:
        """All irreps, the trivial one first."""
        return list(self._irreps)

    def irrep(self, index: int) -> Irrep:
        """The irrep with id ``(index,)``."""
        return self._irreps[index]

    def standard_matrix(self, element: int) -> np.ndarray:
        """The ``(dim, dim)`` orthogonal matrix of ``element``."""
        return self.matrices[element]

    def field_representation(self, kind: str) -> Representation:
        """The representation of a field of ``kind`` (``1``, ``det(g)``, ``g`` or ``det(g) g``) in the field's
        own basis, i.e. acting as ``GeometricSymmetry.rho_obs`` does on that field."""
        if kind not in self._kind_matrices:
            raise ValueError(f"unknown field kind {kind!r}; allowed: {', '.join(FIELD_KINDS)}")
        if kind not in self._fields:
            mats = self._kind_matrices[kind]
            self._fields[kind] = Representation(self, kind, *self._decompose(mats), lambda e, m=mats: m[e].copy())
        return self._fields[kind]

    def __repr__(self) -> str:
        return f"IrrepGroup({self.name}, order={self.order()}, irreps={[i.size for i in self._irreps]})"

    # ------------------------------------------------------------------ construction
    def _left(self, basis: np.ndarray, element: int) -> np.ndarray:
        """``L(g) @ basis`` for the left regular representation ``L(g) e_h = e_{g h}``."""
        return basis[self.table[self.inverse[element]]]

    def _character(self, projector: np.ndarray) -> np.ndarray:
        """``tr(P L(g))`` for every g, P a projector onto an L-invariant subspace of the regular representation."""
        # tr(P L(g)) = sum_h P[h, g h]
        rows = np.arange(self.order())
        return np.array([projector[rows, self.table[g]].sum() for g in range(self.order())])

    def _compute_irreps(self) -> list[np.ndarray]:
        n = self.order()
        for seed in _SEEDS:
            rng = np.random.default_rng(seed)
            found = self._split_regular(rng)
            if found is not None:
                break
        else:
            raise ValueError(
                f"the fourier backend supports only groups whose irreps are all of real type; {self.name} has "
                f"complex or quaternionic irreps: use backend=\"escnn\" for this group"
            )
        # Prefer the field representations' own bases where they are irreducible.
        natural: dict[int, np.ndarray] = {}
        for kind in FIELD_KINDS:
            mats = self._kind_matrices[kind]
            chi = np.trace(mats, axis1=1, axis2=2)
            if abs(chi @ chi / n - 1.0) < 1e-6:
                k = next(i for i, (c, _) in enumerate(found) if np.allclose(c, chi, atol=1e-6))
                natural.setdefault(k, mats)
        # Order: trivial, then the field irreps in kind order, then the rest by dimension and character.
        rest = sorted((i for i in range(len(found)) if i not in natural),
                      key=lambda i: (len(found[i][1][0]), tuple(-np.round(found[i][0], 6))))
        return [np.array(natural[i], dtype=np.float64) for i in natural] + [found[i][1] for i in rest]

    def _split_regular(self, rng: np.random.Generator) -> list[tuple[np.ndarray, np.ndarray]] | None:
        """[(character, matrices)] of one copy of every irrep, or None if a check fails (complex type, or an
        accidental eigenvalue coincidence for these random numbers)."""
        n = self.order()
        classes = self._class_labels()
        # A central element: coefficient w[class of x h^-1] at (x, h); symmetrized (also for classes that are
        # not closed under inversion, which only groups with complex-type irreps have).
        w = rng.standard_normal(classes.max() + 1)[classes]
        central = w[self.table[:, self.inverse]]
        central = central + central.T
        # A commutant element: right multiplications, coefficient a[g^-1 x] at (x, g).
        a = rng.standard_normal(n)
        commutant = a[self.table[self.inverse]].T  # [x, g] = a[index(g^-1 x)]
        commutant = commutant + commutant.T
        found = []
        for comp in _eigenspaces(central):
            size = comp.shape[1]
            d = int(round(np.sqrt(size)))
            if d * d != size:
                return None
            chi_iso = self._character(comp @ comp.T)
            if abs(chi_iso @ chi_iso / n - size) > 1e-6 * size:  # not d copies of one real-type irrep
                return None
            vals, vecs = np.linalg.eigh(comp.T @ commutant @ comp)
            copies = _clusters(vals)
            if any(len(c) != d for c in copies):
                return None
            copy = comp @ vecs[:, copies[0]]
            basis = _gram_schmidt((copy @ copy.T).T, d)
            mats = np.stack([basis.T @ self._left(basis, g) for g in range(n)])
            # Entries that are 0 come out as ~1e-15 noise that differs between LAPACK builds and survives a
            # cast to float32: exact zeros make the float32 layers the same everywhere.
            mats[np.abs(mats) < 1e-10] = 0.0
            chi = np.trace(mats, axis1=1, axis2=2)
            if abs(chi @ chi / n - 1.0) > 1e-6 or not np.allclose(chi_iso, d * chi, atol=1e-6):
                return None
            found.append((chi, mats))
        return found

    def _class_labels(self) -> np.ndarray:
        """Conjugacy class index of every element."""
        n = self.order()
        labels = np.full(n, -1)
        for g in range(n):
            if labels[g] < 0:
                labels[self.table[self.table[:, g], self.inverse]] = labels.max() + 1  # h g h^-1 for all h
        return labels

    def _regular(self) -> Representation:
        n = self.order()
        cols, ids = [], []
        for irr in self._irreps:
            d = irr.size
            for k in range(d):  # copy k: the k-th column of irr(g), scaled to unit norm (Schur orthogonality)
                cols.append(np.sqrt(d / n) * irr.matrices[:, :, k])
                ids.append(irr.id)
        cob = np.concatenate(cols, axis=1)
        err = np.abs(cob.T @ cob - np.eye(n)).max()
        if err > 1e-9:  # pragma: no cover - a construction bug, not user input
            raise RuntimeError(f"regular change of basis of {self.name} is not orthogonal (error {err:.1e})")
        eye = np.eye(n)
        return Representation(self, "regular", ids, cob, lambda e: self._left(eye, e))

    def _decompose(self, mats: np.ndarray) -> tuple[list[tuple], np.ndarray]:
        """(irrep ids, orthogonal change of basis) of the representation given by ``mats`` ``(order, k, k)``."""
        n, size = self.order(), mats.shape[1]
        chi = np.trace(mats, axis1=1, axis2=2)
        ids, cols = [], []
        for irr in self._irreps:
            mult = int(round(chi @ irr.character / n))
            basis: list[np.ndarray] = []
            for a, b in itertools.product(range(size), range(irr.size)):
                if len(basis) == mult:
                    break
                # Group average of the unit matrix E_ab: an intertwiner irr -> mats (Gram-Schmidt in the
                # trace inner product; by Schur x^T y is a multiple of I for intertwiners x, y).
                x = np.einsum("gi,gj->ij", mats[:, :, a], irr.matrices[:, :, b]) / n
                for y in basis:
                    x = x - np.sum(x * y) / irr.size * y
                norm2 = np.sum(x * x) / irr.size
                if norm2 > _TOL:
                    basis.append(x / np.sqrt(norm2))  # x^T x = I
            ids += [irr.id] * mult
            cols += basis
        cob = _snap(np.concatenate(cols, axis=1))
        if cob.shape != (size, size) or np.abs(cob.T @ cob - np.eye(size)).max() > 1e-9:  # pragma: no cover
            raise RuntimeError(f"could not decompose a {size}-dim representation of {self.name}")
        return ids, cob


def _read_only(a: np.ndarray) -> np.ndarray:
    a = np.array(a)
    a.setflags(write=False)  # shared through caches: nobody may mutate it
    return a


def _snap(a: np.ndarray) -> np.ndarray:
    """Entries within 1e-12 of an integer made exact (e.g. an identity change of basis)."""
    r = np.round(a)
    return np.where(np.abs(a - r) < 1e-12, r, a) + 0.0


def _clusters(vals: np.ndarray) -> list[np.ndarray]:
    """Index groups of (ascending) eigenvalues that are equal up to rounding."""
    tol = 1e-7 * max(1.0, float(np.abs(vals).max()))
    cuts = np.flatnonzero(np.diff(vals) > tol) + 1
    return np.split(np.arange(len(vals)), cuts)


def _eigenspaces(sym: np.ndarray) -> list[np.ndarray]:
    """Orthonormal bases of the eigenspaces of a symmetric matrix, by ascending eigenvalue."""
    vals, vecs = np.linalg.eigh(sym)
    return [vecs[:, c] for c in _clusters(vals)]


def _gram_schmidt(candidates: np.ndarray, d: int) -> np.ndarray:
    """The first ``d`` orthonormal vectors that Gram-Schmidt gives from the columns of ``candidates``, in order.

    Applied to a projector's columns it gives a basis of its image that depends only on the subspace.
    """
    basis: list[np.ndarray] = []
    scale = float(np.linalg.norm(candidates, axis=0).max())
    for v in candidates.T:
        for b in basis:
            v = v - (b @ v) * b
        norm = float(np.linalg.norm(v))
        # Residuals are ~1e-15 (dependent) or of the order of the columns: a wide margin keeps the choice
        # stable under rounding, and the basis well conditioned.
        if norm > 1e-4 * scale:
            basis.append(v / norm)
            if len(basis) == d:
                return np.stack(basis, axis=1)
    raise RuntimeError("subspace has a smaller dimension than expected")  # pragma: no cover


def directsum(reps: Sequence[Representation], name: str | None = None) -> Representation:
    """The direct sum of representations of one group (block-diagonal change of basis and matrices)."""
    reps = list(reps)
    if not reps:
        raise ValueError("directsum needs at least one representation")
    group = reps[0].group
    if any(r.group is not group for r in reps):
        raise ValueError("directsum: all representations must belong to the same group")
    if len(reps) == 1 and name is None:
        return reps[0]
    sizes = [r.size for r in reps]

    def block_diag(blocks: list[np.ndarray]) -> np.ndarray:
        out = np.zeros((sum(sizes), sum(sizes)))
        pos = 0
        for b, s in zip(blocks, sizes):
            out[pos:pos + s, pos:pos + s] = b
            pos += s
        return out

    return Representation(group, name or "+".join(r.name for r in reps), [i for r in reps for i in r.irreps],
                          block_diag([r.change_of_basis for r in reps]),
                          lambda e: block_diag([r(e) for r in reps]))


def change_basis(rep: Representation, q: np.ndarray, name: str) -> Representation:
    """``rep`` in another basis: ``q rep(g) q^T`` for an orthogonal ``(size, size)`` matrix ``q``."""
    q = np.asarray(q, dtype=np.float64)
    if q.shape != (rep.size, rep.size) or np.abs(q.T @ q - np.eye(rep.size)).max() > 1e-9:
        raise ValueError(f"change_basis needs an orthogonal ({rep.size}, {rep.size}) matrix")
    return Representation(rep.group, name, rep.irreps, q @ rep.change_of_basis, lambda e: q @ rep(e) @ q.T)


# One IrrepGroup per element set (groups are small, and an agent's components all share one).
_GROUPS: dict[tuple, IrrepGroup] = {}


def irrep_group(finite_group: Any) -> IrrepGroup:
    """The :class:`IrrepGroup` of ``finite_group`` (e.g. ``symmetry.group("O")``), built once per element set."""
    el = np.ascontiguousarray(finite_group.elements, dtype=np.float64)
    key = (str(finite_group.name), el.shape, el.tobytes())
    if key not in _GROUPS:
        _GROUPS[key] = IrrepGroup(finite_group)
    return _GROUPS[key]


def from_symmetry(symmetry: Any, name: str) -> tuple[IrrepGroup, list[Representation], list[Representation]]:
    """``(G, obs_fields, act_fields)`` for the finite group ``name`` of ``symmetry`` (an env's
    :class:`~gmdp_envs.symmetry.GeometricSymmetry`), the numpy counterpart of ``symmetry.to_escnn(name)``.

    ``obs_fields`` / ``act_fields`` hold one representation per field, in field order; their direct sum
    acts as ``symmetry.rho_obs(g)`` / ``rho_act(g)`` with ``g = G.standard_matrix(element)``.
    """
    group = irrep_group(symmetry.group(name))
    obs = [group.field_representation(f.kind) for f in symmetry.obs_fields]
    act = [group.field_representation(f.kind) for f in symmetry.act_fields]
    return group, obs, act
