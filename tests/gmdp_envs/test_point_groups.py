"""Finite groups of gmdp_envs.point_groups: group axioms, orders, conventions and name validation."""

from __future__ import annotations

import numpy as np
import pytest

from gmdp_envs.point_groups import GROUPS_3D, FiniteGroup, finite_group, group_names, parse_axial_name, parse_planar_name

PLANAR = [f"{k}{n}" for k in "CD" for n in (1, 2, 3, 4, 5, 6, 8, 12)]
AXIAL = [f"C{n}{v}" for v in ("", "v") for n in range(1, 9)]
ALL = [(n, 2) for n in PLANAR] + [(n, 3) for n in GROUPS_3D] + [(n, 3) for n in AXIAL]
EXPECTED_ORDER = {"T": 12, "O": 24, "I": 60, "Oh": 48, "Ih": 120}
PHI = (1.0 + np.sqrt(5.0)) / 2.0


def _expected_order(name: str) -> int:
    if name.endswith("v"):
        return 2 * int(name[1:-1])
    parsed = parse_planar_name(name)
    if parsed is None:
        return EXPECTED_ORDER[name]
    return parsed[1] * (2 if parsed[0] == "D" else 1)


@pytest.mark.parametrize("name,dim", ALL)
def test_group_axioms(name: str, dim: int) -> None:
    grp = finite_group(name, dim)
    el = grp.elements
    assert grp.name == name and grp.dim == dim
    assert grp.order == len(grp) == _expected_order(name)
    assert el.dtype == np.float64 and el.shape == (grp.order, dim, dim)
    np.testing.assert_array_equal(el[0], np.eye(dim))  # identity first, exactly
    # orthogonal
    np.testing.assert_allclose(np.einsum("iba,ibc->iac", el, el), np.broadcast_to(np.eye(dim), el.shape), atol=1e-12)
    # no duplicates
    dist = np.abs(el[:, None] - el[None]).max(axis=(2, 3))
    assert np.all(dist[~np.eye(grp.order, dtype=bool)] > 1e-3)
    # closure: every product is an element, and each row of the Cayley table is a permutation (Latin square)
    table = grp.cayley_table()
    assert all(sorted(row) == list(range(grp.order)) for row in table)
    assert all(sorted(col) == list(range(grp.order)) for col in table.T)
    # inverses: the transpose of every element is an element, and g g^T is the identity element (index 0)
    for i, g in enumerate(el):
        j = grp.index(g.T)
        assert table[i, j] == 0


@pytest.mark.parametrize("name,dim", ALL)
def test_determinants(name: str, dim: int) -> None:
    dets = np.linalg.det(finite_group(name, dim).elements)
    np.testing.assert_allclose(np.abs(dets), 1.0, atol=1e-12)
    n_reflections = int(np.sum(dets < 0))
    chiral = (name.startswith("C") and not name.endswith("v")) or name in ("T", "O", "I")
    assert n_reflections == (0 if chiral else finite_group(name, dim).order // 2)


@pytest.mark.parametrize("n", [1, 2, 3, 4, 7, 8])
def test_planar_conventions(n: int) -> None:
    cn, dn = finite_group(f"C{n}", 2), finite_group(f"D{n}", 2)
    t = 2 * np.pi / n
    rot = np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])
    # C_N: rotations by 2 pi k / N in order
    np.testing.assert_allclose(cn.elements[1 % n], rot, atol=1e-12)
    # D_N: the rotations first, then r_k diag(1, -1); the reflection y -> -y is element N
    np.testing.assert_allclose(dn.elements[:n], cn.elements, atol=0)
    np.testing.assert_allclose(dn.elements[n], np.diag([1.0, -1.0]), atol=1e-12)
    assert cn.is_subgroup_of(dn) and not dn.is_subgroup_of(cn)


def test_3d_conventions() -> None:
    t, o, i, oh, ih = (finite_group(n, 3) for n in GROUPS_3D)
    # the cube is axis aligned: O holds the 90 degree rotation about z, T the 3-cycle of axes
    assert o.contains(np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]))
    assert t.contains(np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]))
    assert not t.contains(np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]))
    # the icosahedron has vertices at cyclic permutations of (0, +-1, +-phi): each is fixed by a 5-fold rotation
    for axis in ([0.0, 1.0, PHI], [PHI, 0.0, 1.0], [1.0, -PHI, 0.0]):
        a = np.asarray(axis) / np.linalg.norm(axis)
        fixes = [g for g in i.elements if np.allclose(g @ a, a, atol=1e-9) and not np.allclose(g, np.eye(3))]
        assert len(fixes) == 4  # the stabilizer of a vertex is C5
    assert oh.contains(-np.eye(3)) and ih.contains(-np.eye(3)) and not o.contains(-np.eye(3))
    # subgroup lattice
    assert t.is_subgroup_of(o) and t.is_subgroup_of(i) and o.is_subgroup_of(oh) and i.is_subgroup_of(ih)
    assert t.is_subgroup_of(oh) and t.is_subgroup_of(ih)
    assert not o.is_subgroup_of(i) and not i.is_subgroup_of(oh) and not oh.is_subgroup_of(ih)


@pytest.mark.parametrize("n", range(1, 9))
def test_axial_conventions(n: int) -> None:
    """C_N and C_Nv are the planar C_N and D_N on (x, y) with z fixed: every element fixes the z axis, the
    reflection y -> -y is element N of C_Nv, and the cube groups contain exactly the axial groups of the cube."""
    cn, cnv = finite_group(f"C{n}", 3), finite_group(f"C{n}v", 3)
    for axial, planar in ((cn, finite_group(f"C{n}", 2)), (cnv, finite_group(f"D{n}", 2))):
        np.testing.assert_array_equal(axial.elements[:, :2, :2], planar.elements)
        np.testing.assert_array_equal(axial.elements @ [0.0, 0.0, 1.0], np.tile([0.0, 0.0, 1.0], (axial.order, 1)))
    np.testing.assert_array_equal(cnv.elements[n], np.diag([1.0, -1.0, 1.0]))
    assert cn.is_subgroup_of(cnv) and not cnv.is_subgroup_of(cn)
    in_cube = n in (1, 2, 4)
    assert cnv.is_subgroup_of(finite_group("Oh", 3)) == in_cube and cn.is_subgroup_of(finite_group("O", 3)) == in_cube
    # the control: a group with an element that moves z (O's quarter turn about x) is not axial
    assert not finite_group("O", 3).is_subgroup_of(finite_group("C8v", 3))


@pytest.mark.parametrize("m", range(1, 9))
@pytest.mark.parametrize("n", range(1, 9))
def test_planar_subgroups_follow_divisibility(m: int, n: int) -> None:
    divides = n % m == 0
    c = lambda k: finite_group(f"C{k}", 2)  # noqa: E731
    d = lambda k: finite_group(f"D{k}", 2)  # noqa: E731
    assert c(m).is_subgroup_of(c(n)) == divides
    assert c(m).is_subgroup_of(d(n)) == divides
    assert d(m).is_subgroup_of(d(n)) == divides
    assert not d(m).is_subgroup_of(c(n))


def test_cached_and_read_only() -> None:
    g = finite_group("D4", 2)
    assert finite_group("D4", 2) is g
    with pytest.raises(ValueError):
        g.elements[0, 0, 0] = 2.0


def test_index_and_contains() -> None:
    grp = finite_group("C4", 2)
    assert grp.index(np.array([[0.0, -1.0], [1.0, 0.0]])) == 1
    assert not grp.contains(np.diag([1.0, -1.0]))
    assert not grp.contains(np.eye(3))
    with pytest.raises(ValueError, match="not an element of C4"):
        grp.index(np.diag([1.0, -1.0]))
    with pytest.raises(ValueError, match=r"\(2, 2\) matrix"):
        grp.index(np.eye(3))
    assert grp.same_elements(grp.elements[::-1])
    assert not grp.same_elements(finite_group("D2", 2).elements)
    assert not grp.same_elements(np.stack([np.eye(2)] * 4))  # repeated elements are not the set


@pytest.mark.parametrize(
    "name,dim,match",
    [
        ("D0", 2, "unknown 2D group 'D0'"),
        ("Z4", 2, "unknown 2D group"),
        ("O", 2, "unknown 2D group"),
        ("D4", 3, r"unknown 3D group 'D4'; allowed: \['T', 'O', 'I', 'Oh', 'Ih'\] or 'C\{N\}', 'C\{N\}v' with 1 <= N <= 8"),
        ("O(3)", 3, "unknown 3D group"),
        ("C9v", 3, "unknown 3D group 'C9v'"),
        ("C0", 3, "unknown 3D group 'C0'"),
        ("C4v", 2, "unknown 2D group 'C4v'"),
        ("C4", 4, "dim must be 2 or 3"),
    ],
)
def test_bad_names(name: str, dim: int, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        finite_group(name, dim)


def test_group_names_and_parsing() -> None:
    assert group_names(2)[:3] == ["C1", "C2", "C3"] and group_names(2)[-1] == "D8" and len(group_names(2)) == 16
    assert group_names(3) == ["T", "O", "I", "Oh", "Ih", *AXIAL]
    assert parse_axial_name("C8v") == (8, True) and parse_axial_name("C3") == (3, False)
    assert parse_axial_name("C9") is None and parse_axial_name("D4") is None and parse_axial_name(None) is None
    assert parse_planar_name("D12") == ("D", 12)
    assert parse_planar_name("D01") is None and parse_planar_name("Oh") is None and parse_planar_name(4) is None
    with pytest.raises(ValueError, match="dim must be 2 or 3"):
        group_names(1)


def test_finite_group_validation() -> None:
    with pytest.raises(ValueError, match="must be the identity"):
        FiniteGroup("bad", np.stack([np.diag([1.0, -1.0]), np.eye(2)]))
    with pytest.raises(ValueError, match=r"shape \(order, dim, dim\)"):
        FiniteGroup("bad", np.eye(2))
    with pytest.raises(ValueError, match="not closed"):
        FiniteGroup("bad", np.stack([np.eye(2), np.diag([1.0, -1.0]), np.diag([-1.0, 1.0])])).cayley_table()


def _is_signed_permutation(m: np.ndarray) -> bool:
    """Exactly one nonzero in every row and every column, and it is +1 or -1: abs(m) is a permutation matrix."""
    a = np.abs(m)
    return bool(np.all((a == 0) | (a == 1)) and np.all(a.sum(0) == 1) and np.all(a.sum(1) == 1))


def test_signed_permutation_elements_are_exact() -> None:
    """Quarter turns and the cube group are exact signed permutations (no 6e-17 residue to pollute exactness
    tests); the control: matrices that are not signed permutations fail the same check."""
    for name, dim in [("D4", 2), ("C4", 2), ("D2", 2), ("O", 3), ("Oh", 3), ("T", 3), ("C4v", 3), ("C2", 3)]:
        el = finite_group(name, dim).elements
        assert all(_is_signed_permutation(g) for g in el), name
    assert not any(_is_signed_permutation(np.array(m)) for m in (
        [[1.0, 1.0], [0.0, -1.0]],  # integer and invertible, two nonzeros in a row
        [[1.0, -1.0], [0.0, 0.0]],  # one +-1 in each column (column sums pass), an empty row
        [[0.0, 1.0], [1.0, 6e-17]],  # a rounding residue
        [[np.sqrt(0.5), -np.sqrt(0.5)], [np.sqrt(0.5), np.sqrt(0.5)]]))  # an eighth turn
    np.testing.assert_array_equal(finite_group("C4", 2).elements[1], [[0.0, -1.0], [1.0, 0.0]])
    assert not np.any(np.signbit(finite_group("D4", 2).elements) & (finite_group("D4", 2).elements == 0))


def test_doctests() -> None:
    import doctest

    import gmdp_envs.point_groups
    import gmdp_envs.symmetry

    for mod in (gmdp_envs.point_groups, gmdp_envs.symmetry):
        result = doctest.testmod(mod)
        assert result.failed == 0 and (mod is gmdp_envs.point_groups or result.attempted > 0)
