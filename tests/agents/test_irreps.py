"""agents.equivariant.irreps: real irreps, regular and field representations of finite groups, numpy only.

What is tested, for every element of C1, C2, D1..D8, O, I, Oh, Ih and the axial 3D C2, C1v..C8v: each irrep is an orthogonal
homomorphism, the characters are orthonormal and complete (one irrep per conjugacy class, sum of d^2 =
|G|), the regular representation is the left multiplication and its change of basis block-diagonalizes
it into the listed irreps, every field kind decomposes exactly; the construction is deterministic (also
across processes), groups with complex-type irreps are refused, and a wrong irrep fails the checks.
(Agreement with escnn: tests/agents/test_irreps_vs_escnn.py.)
"""

from __future__ import annotations

import hashlib
import subprocess
import sys

import numpy as np
import pytest

from agents.equivariant import irreps
from gmdp_envs.point_groups import finite_group
from gmdp_envs.symmetry import KINDS, GeometricSymmetry

GROUPS = [("C1", 2), ("C2", 2), ("D1", 2), ("D2", 2), ("D3", 2), ("D4", 2), ("D6", 2), ("D8", 2),
          ("O", 3), ("I", 3), ("Oh", 3), ("Ih", 3),
          ("C2", 3), ("C1v", 3), ("C2v", 3), ("C3v", 3), ("C4v", 3), ("C8v", 3)]  # axial: what gravity leaves
IDS = [g for g, _ in GROUPS]


def block_diag(blocks: list[np.ndarray]) -> np.ndarray:
    n = sum(b.shape[0] for b in blocks)
    out, pos = np.zeros((n, n)), 0
    for b in blocks:
        out[pos:pos + len(b), pos:pos + len(b)] = b
        pos += len(b)
    return out


def homomorphism_error(mats: np.ndarray, table: np.ndarray) -> float:
    """max |rho(g) rho(h) - rho(gh)| over all pairs, and orthogonality of every rho(g)."""
    prod = np.einsum("gij,hjk->ghik", mats, mats)
    ortho = np.einsum("gji,gjk->gik", mats, mats) - np.eye(mats.shape[1])
    return float(max(np.abs(prod - mats[table]).max(), np.abs(ortho).max()))


def n_classes(table: np.ndarray) -> int:
    inv = np.argmax(table == 0, axis=1)
    return len({frozenset(table[table[:, g], inv].tolist()) for g in range(len(table))})


@pytest.fixture(scope="module", params=GROUPS, ids=IDS)
def group(request) -> irreps.IrrepGroup:
    return irreps.irrep_group(finite_group(*request.param))


def test_irreps_are_orthogonal_homomorphisms_with_orthonormal_complete_characters(group):
    n, table = group.order(), group.table
    chars = np.stack([irr.character for irr in group.irreps()])
    for irr in group.irreps():
        assert irr.type == "R" and irr.id == (irr.index,) and group.irrep(*irr.id) is irr
        assert homomorphism_error(irr.matrices, table) < 1e-12, irr
        np.testing.assert_allclose(irr.matrices[0], np.eye(irr.size), atol=1e-12)
    np.testing.assert_allclose(chars @ chars.T / n, np.eye(len(chars)), atol=1e-10)  # Schur orthogonality
    assert sum(irr.size ** 2 for irr in group.irreps()) == n
    assert len(group.irreps()) == n_classes(table)  # all irreps found, all of real type
    assert group.irrep(0).is_trivial() and np.all(group.irrep(0).matrices == 1.0)
    assert group.trivial_representation is group.irrep(0)


def test_regular_representation_is_left_multiplication_and_splits_into_irreps(group):
    n, table = group.order(), group.table
    reg = group.regular_representation
    q = reg.change_of_basis
    assert reg.size == n and [i for i in reg.irreps] == [r.id for r in group.irreps() for _ in range(r.size)]
    np.testing.assert_allclose(q.T @ q, np.eye(n), atol=1e-12)
    for g in range(n):
        lg = reg(g)
        assert np.array_equal(lg[table[g], np.arange(n)], np.ones(n)) and lg.sum() == n  # e_h -> e_{gh}
        blocks = block_diag([group.irrep(*i)(g) for i in reg.irreps])
        np.testing.assert_allclose(q @ blocks @ q.T, lg, atol=1e-12)


def test_every_field_kind_decomposes_exactly(group):
    mats = group.matrices
    det = np.sign(np.linalg.det(mats))
    expected = {"scalar": np.ones((len(mats), 1, 1)), "pseudoscalar": det[:, None, None], "vector": mats,
                "pseudovector": det[:, None, None] * mats}
    assert tuple(expected) == KINDS == irreps.FIELD_KINDS
    for kind, want in expected.items():
        rep = group.field_representation(kind)
        q = rep.change_of_basis
        np.testing.assert_allclose(q.T @ q, np.eye(rep.size), atol=1e-12)
        for g in group.elements:
            assert np.array_equal(rep(g), want[g])
            np.testing.assert_allclose(q @ block_diag([group.irrep(*i)(g) for i in rep.irreps]) @ q.T, want[g],
                                       atol=1e-12)
    # Where the vector representation is irreducible it is an irrep in its own basis (identity change).
    chi = np.trace(mats, axis1=1, axis2=2)
    if abs(chi @ chi / len(mats) - 1) < 1e-9:
        vec = group.field_representation("vector")
        assert len(vec.irreps) == 1 and np.array_equal(vec.change_of_basis, np.eye(mats.shape[1]))


def test_checks_have_teeth():
    """A corrupted irrep fails the homomorphism check; the other 3D irrep of O fails the vector decomposition."""
    G = irreps.irrep_group(finite_group("O", 3))
    vec = G.field_representation("vector")
    other = next(irr for irr in G.irreps() if irr.size == 3 and irr.id != vec.irreps[0])
    wrong = other.matrices.copy()
    wrong[[1, 2]] = wrong[[2, 1]]  # two elements' matrices swapped
    assert homomorphism_error(wrong, G.table) > 0.1
    q = vec.change_of_basis
    assert max(np.abs(q @ other(g) @ q.T - G.matrices[g]).max() for g in G.elements) > 0.1


def test_deterministic_within_and_across_processes():
    fg = finite_group("O", 3)
    a, b = irreps.IrrepGroup(fg), irreps.IrrepGroup(fg)  # two builds, bypassing the cache
    for x, y in zip(a.irreps(), b.irreps()):
        assert np.array_equal(x.matrices, y.matrices)
    assert np.array_equal(a.regular_representation.change_of_basis, b.regular_representation.change_of_basis)
    code = ("import hashlib; from agents.equivariant.irreps import irrep_group; "
            "from gmdp_envs.point_groups import finite_group; g = irrep_group(finite_group('O', 3)); "
            "print(hashlib.sha256(g.regular_representation.change_of_basis.tobytes()).hexdigest())")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == hashlib.sha256(a.regular_representation.change_of_basis.tobytes()).hexdigest()
    assert irreps.irrep_group(fg) is irreps.irrep_group(finite_group("O", 3))  # cached per element set


@pytest.mark.parametrize("name,dim", [("C3", 2), ("C4", 2), ("C8", 2), ("T", 3), ("C4", 3), ("C8", 3)])
def test_groups_with_complex_type_irreps_are_refused(name, dim):
    with pytest.raises(ValueError, match=f'{name} has complex or quaternionic irreps: use backend="escnn"'):
        irreps.IrrepGroup(finite_group(name, dim))


def test_from_symmetry_acts_like_rho_obs_and_rho_act():
    spec = [("p", "vector"), ("s", "scalar"), ("w", "pseudovector"), ("q", "pseudoscalar")]
    sym = GeometricSymmetry.from_spec(3, "O(3)", spec, [("f", "vector"), ("t", "pseudovector")])
    G, obs, act = irreps.from_symmetry(sym, "Ih")
    assert [r.name for r in obs] == ["vector", "scalar", "pseudovector", "pseudoscalar"]
    obs_rep, act_rep = irreps.directsum(obs), irreps.directsum(act)
    for g in G.elements:
        m = G.standard_matrix(g)
        assert np.array_equal(obs_rep(g), sym.rho_obs(m)) and np.array_equal(act_rep(g), sym.rho_act(m))
        q = obs_rep.change_of_basis
        np.testing.assert_allclose(q @ block_diag([G.irrep(*i)(g) for i in obs_rep.irreps]) @ q.T, sym.rho_obs(m),
                                   atol=1e-12)
    assert sym.group("Ih").same_elements(G.matrices)


def test_bad_input():
    G = irreps.irrep_group(finite_group("D4", 2))
    H = irreps.irrep_group(finite_group("D8", 2))
    with pytest.raises(ValueError, match="same group"):
        irreps.directsum([G.trivial_representation, H.trivial_representation])
    with pytest.raises(ValueError, match="at least one"):
        irreps.directsum([])
    with pytest.raises(ValueError, match="orthogonal"):
        irreps.change_basis(G.regular_representation, np.ones((8, 8)), "bad")
    with pytest.raises(ValueError, match="unknown field kind 'spinor'"):
        G.field_representation("spinor")
    rot = irreps.change_basis(G.field_representation("vector"), np.array([[0.0, 1.0], [-1.0, 0.0]]), "rot")
    assert np.array_equal(rot(1), np.array([[0.0, 1.0], [-1.0, 0.0]]) @ G.matrices[1] @ np.array([[0.0, -1.0],
                                                                                                   [1.0, 0.0]]))
