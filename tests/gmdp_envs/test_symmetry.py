"""GeometricSymmetry: fields, representations, exactness, printing and validation (escnn: test_escnn_bridge.py)."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from gmdp_envs import reacher
from gmdp_envs.point_groups import finite_group
from gmdp_envs.symmetry import KINDS, Field, GeometricSymmetry, make_fields


AXIAL = [f"C{n}{v}" for v in ("", "v") for n in range(1, 9)]


def reacher_like(exact: str = "O(2)") -> GeometricSymmetry:
    """The reacher's layout: (cos, sin) shoulder, cos/sin wrist, to_target, two joint velocities; two torques."""
    return GeometricSymmetry(2, exact, make_fields(reacher.OBS_SPEC, 2), make_fields(reacher.ACT_SPEC, 2))


def point_mass_2d(exact: str = "D4") -> GeometricSymmetry:
    obs = make_fields([("pos", "vector"), ("vel", "vector")], 2)
    return GeometricSymmetry(2, exact, obs, make_fields([("force", "vector")], 2))


def spatial(exact: str = "O(3)") -> GeometricSymmetry:
    """3D fields of every kind: two balls' position/velocity, an angular velocity, a scalar and a pseudoscalar."""
    obs = make_fields(
        [("pos0", "vector"), ("vel0", "vector"), ("omega", "pseudovector"), ("pos1", "vector"), ("mass", "scalar"), ("helicity", "pseudoscalar")],
        3,
    )
    return GeometricSymmetry(3, exact, obs, make_fields([("force0", "vector"), ("torque", "pseudovector")], 3))


def random_orthogonal(dim: int, rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(dim, dim)))
    q = q * np.sign(np.diag(r))
    if rng.random() < 0.5:
        q[:, 0] *= -1  # half of them reflections
    return q


# ---------------------------------------------------------------------- fields
def test_make_fields_layout() -> None:
    fields = make_fields([("a", "vector"), ("b", "scalar"), ("c", "pseudovector"), ("d", "pseudoscalar")], 3)
    assert [(f.name, f.kind, f.start, f.stop, f.size) for f in fields] == [
        ("a", "vector", 0, 3, 3),
        ("b", "scalar", 3, 4, 1),
        ("c", "pseudovector", 4, 7, 3),
        ("d", "pseudoscalar", 7, 8, 1),
    ]
    assert fields[2].slice == slice(4, 7)
    assert KINDS == ("scalar", "pseudoscalar", "vector", "pseudovector")


@pytest.mark.parametrize(
    "spec,dim,match",
    [
        ([("a", "spinor")], 2, r"unknown kind 'spinor'; allowed: \['scalar', 'pseudoscalar', 'vector', 'pseudovector'\]"),
        ([("a",)], 2, r"\(name, kind\) pair"),
        ([("a", "vector")], 4, "dim must be 2 or 3"),
    ],
)
def test_make_fields_errors(spec: list, dim: int, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        make_fields(spec, dim)


def test_field_errors() -> None:
    with pytest.raises(ValueError, match="unknown kind 'tensor'"):
        Field("x", "tensor", 0, 1)
    with pytest.raises(ValueError, match=r"0 <= start < stop"):
        Field("x", "scalar", 2, 2)


@pytest.mark.parametrize(
    "obs,match",
    [
        ((Field("p", "vector", 0, 2), Field("v", "vector", 3, 5)), r"'v' starts at 3 and leaves a gap at \[2, 3\)"),
        ((Field("p", "vector", 0, 2), Field("v", "vector", 1, 3)), "'v' starts at 1 and overlaps"),
        ((Field("p", "vector", 1, 3),), r"leaves a gap at \[0, 1\)"),
        ((Field("p", "vector", 0, 3),), "'p' of kind 'vector' has size 3, expected 2"),
        ((Field("s", "scalar", 0, 2),), "'s' of kind 'scalar' has size 2, expected 1"),
        ((), "obs_fields must not be empty"),
        (("pos",), "must contain Field objects"),
    ],
)
def test_field_layout_errors(obs: tuple, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        GeometricSymmetry(2, "O(2)", obs, make_fields([("f", "vector")], 2))


@pytest.mark.parametrize(
    "dim,exact,match",
    [
        (2, "O(3)", r"unknown exact_group 'O\(3\)' for dim 2; allowed: \['O\(2\)', 'SO\(2\)'\]"),
        (3, "D4", "unknown exact_group 'D4' for dim 3"),
        (2, "E(2)", "unknown exact_group"),
        (1, "O(2)", "dim must be 2 or 3"),
    ],
)
def test_exact_group_errors(dim: int, exact: str, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        GeometricSymmetry(dim, exact, make_fields([("s", "scalar")], 2), make_fields([("s", "scalar")], 2))


@pytest.mark.parametrize(
    "g,match",
    [
        (np.eye(3), r"\(2, 2\) orthogonal matrix, got shape \(3, 3\)"),
        (np.array([[1.0, 0.1], [0.0, 1.0]]), "must be orthogonal"),
        (2 * np.eye(2), "must be orthogonal"),
        (np.array([[np.nan, 0.0], [0.0, 1.0]]), "must be finite"),
    ],
)
def test_rho_rejects_bad_g(g: np.ndarray, match: str) -> None:
    sym = point_mass_2d()
    with pytest.raises(ValueError, match=match):
        sym.rho_obs(g)
    with pytest.raises(ValueError, match=match):
        sym.rho_act(g)


def test_rho_accepts_float32_rounding() -> None:
    t = 0.3
    g = np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]], dtype=np.float32)
    assert reacher_like().rho_obs(g).shape == (8, 8)


# ---------------------------------------------------------------------- representations
SYMS = {"reacher": reacher_like, "point_mass_2d": point_mass_2d, "spatial": spatial}
HOMOMORPHISM_CASES = [("reacher", "D8"), ("reacher", "C5"), ("point_mass_2d", "D4"), ("point_mass_2d", "D1"), ("spatial", "Oh"), ("spatial", "Ih")]


@pytest.mark.parametrize("sym_name,group_name", HOMOMORPHISM_CASES)
def test_rho_orthogonal_homomorphism_on_every_pair(sym_name: str, group_name: str) -> None:
    sym = SYMS[sym_name]()
    grp = sym.group(group_name)
    table = grp.cayley_table()  # table[i, j] = index of g_i g_j
    for rho in (sym.rho_obs_group(group_name), sym.rho_act_group(group_name)):
        n = rho.shape[1]
        np.testing.assert_allclose(rho[0], np.eye(n), atol=1e-12)
        np.testing.assert_allclose(np.einsum("iba,ibc->iac", rho, rho), np.broadcast_to(np.eye(n), rho.shape), atol=1e-12)
        products = np.einsum("iab,jbc->ijac", rho, rho)
        np.testing.assert_allclose(products, rho[table], atol=1e-12)


@pytest.mark.parametrize("sym_name", list(SYMS))
def test_rho_homomorphism_on_random_orthogonal(sym_name: str) -> None:
    sym = SYMS[sym_name]()
    rng = np.random.default_rng(0)
    for _ in range(20):
        g, h = random_orthogonal(sym.dim, rng), random_orthogonal(sym.dim, rng)
        np.testing.assert_allclose(sym.rho_obs(g @ h), sym.rho_obs(g) @ sym.rho_obs(h), atol=1e-12)
        np.testing.assert_allclose(sym.rho_act(g @ h), sym.rho_act(g) @ sym.rho_act(h), atol=1e-12)
        np.testing.assert_allclose(sym.rho_obs(g.T), sym.rho_obs(g).T, atol=1e-12)


@pytest.mark.parametrize("sym_name", list(SYMS))
def test_rho_blocks_follow_field_kinds(sym_name: str) -> None:
    sym = SYMS[sym_name]()
    rng = np.random.default_rng(1)
    for _ in range(10):
        g = random_orthogonal(sym.dim, rng)
        det = np.linalg.det(g)
        expected = {"scalar": np.ones((1, 1)), "pseudoscalar": np.full((1, 1), det), "vector": g, "pseudovector": det * g}
        for fields, rho in ((sym.obs_fields, sym.rho_obs(g)), (sym.act_fields, sym.rho_act(g))):
            mask = np.zeros(rho.shape, dtype=bool)
            for f in fields:
                np.testing.assert_allclose(rho[f.slice, f.slice], expected[f.kind], atol=1e-12)
                mask[f.slice, f.slice] = True
            assert np.all(rho[~mask] == 0.0)  # block diagonal: nothing couples two fields


def test_reflection_acts_as_documented_on_reacher() -> None:
    sym = reacher_like()
    flip = np.diag([1.0, -1.0])  # y -> -y: angles change sign, so sines and angular velocities flip
    obs = np.arange(1.0, 9.0)
    np.testing.assert_allclose(sym.rho_obs(flip) @ obs, [1, -2, 3, -4, 5, -6, -7, -8])
    np.testing.assert_allclose(sym.rho_act(flip) @ np.array([0.5, -0.25]), [-0.5, 0.25])


# ---------------------------------------------------------------------- groups and exactness
def test_group_lookup_and_errors() -> None:
    sym2, sym3 = point_mass_2d(), spatial()
    assert sym2.group("D4") is finite_group("D4", 2)
    assert sym2.group("D12").order == 24  # any N is allowed in 2D
    assert sym3.group("Ih").order == 120
    with pytest.raises(ValueError, match=r"unknown group 'Oh' for dim 2; available: \['C1', .*'D8'\]"):
        sym2.group("Oh")
    with pytest.raises(ValueError, match=r"unknown group 'D4' for dim 3; available: \['T', 'O', 'I', 'Oh', 'Ih', 'C1', "):
        sym3.group("D4")
    with pytest.raises(ValueError, match="unknown group"):
        sym3.is_exact("C9v")
    with pytest.raises(ValueError, match="unknown group"):
        sym2.rho_obs_group("bogus")
    assert sym2.available_groups() == [f"C{n}" for n in range(1, 9)] + [f"D{n}" for n in range(1, 9)]
    assert sym3.available_groups() == ["T", "O", "I", "Oh", "Ih", *AXIAL]


def test_exact_groups_lists() -> None:
    assert point_mass_2d("D4").exact_groups() == ["C1", "C2", "C4", "D1", "D2", "D4"]
    assert point_mass_2d("C6").exact_groups() == ["C1", "C2", "C3", "C6"]
    assert point_mass_2d("D12").exact_groups() == [f"{k}{m}" for k in "CD" for m in (1, 2, 3, 4, 6, 12)]
    assert reacher_like("O(2)").exact_groups() == [f"C{n}" for n in range(1, 9)] + [f"D{n}" for n in range(1, 9)]
    assert reacher_like("SO(2)").exact_groups() == [f"C{n}" for n in range(1, 9)]
    assert spatial("O(3)").exact_groups() == ["T", "O", "I", "Oh", "Ih", *AXIAL]
    assert spatial("SO(3)").exact_groups() == ["T", "O", "I", *AXIAL[:8]]
    assert spatial("Oh").exact_groups() == ["T", "O", "Oh", "C1", "C2", "C4", "C1v", "C2v", "C4v"]
    # gravity along z: only the groups that fix the z axis
    assert spatial("Cinfv").exact_groups() == AXIAL
    assert spatial("Cinf").exact_groups() == AXIAL[:8]
    assert spatial("C4v").exact_groups() == ["C1", "C2", "C4", "C1v", "C2v", "C4v"]


@pytest.mark.parametrize("exact", [f"{k}{n}" for k in "CD" for n in range(1, 9)] + ["O(2)", "SO(2)"])
def test_is_exact_matches_numeric_subgroup_check_2d(exact: str) -> None:
    sym = point_mass_2d(exact)
    for name in sym.available_groups():
        if exact in ("O(2)", "SO(2)"):
            expected = exact == "O(2)" or name.startswith("C")
        else:
            expected = sym.group(name).is_subgroup_of(sym.group(exact))
        assert sym.is_exact(name) == expected, (exact, name)
        assert (name in sym.exact_groups()) == expected


@pytest.mark.parametrize("exact", ["O(3)", "SO(3)", "T", "O", "I", "Oh", "Ih", "Cinfv", "Cinf", "C8v", "C4"])
def test_is_exact_matches_numeric_subgroup_check_3d(exact: str) -> None:
    sym = spatial(exact)
    for name in sym.available_groups():
        elements = sym.group(name).elements
        if exact == "O(3)":
            expected = True
        elif exact == "SO(3)":
            expected = bool(np.all(np.linalg.det(elements) > 0))
        elif exact.startswith("Cinf"):  # every element fixes z (and is a rotation, for Cinf)
            expected = bool(np.allclose(elements[:, :, 2], [0.0, 0.0, 1.0]) and np.allclose(elements[:, 2], [0, 0, 1])
                            and (exact == "Cinfv" or np.all(np.linalg.det(elements) > 0)))
        else:
            expected = sym.group(name).is_subgroup_of(sym.group(exact))
        assert sym.is_exact(name) == expected, (exact, name)


# ---------------------------------------------------------------------- printing, equality
def test_str_and_repr() -> None:
    sym = reacher_like()
    text = str(sym)
    assert text.splitlines()[0] == "GeometricSymmetry: dim 2, exact group O(2)"
    assert "observation (8):" in text and "action (2):" in text
    assert any(line.split() == ["wrist_sin", "[3:4]", "pseudoscalar"] for line in text.splitlines())
    assert any(line.split() == ["to_target", "[4:6]", "vector"] for line in text.splitlines())
    assert "available finite groups: C1, C2, C3, C4, C5, C6, C7, C8, D1" in text
    assert repr(sym) == "GeometricSymmetry(dim=2, exact_group='O(2)', obs_dim=8, act_dim=2)"
    assert "exact finite groups: C1, C2, C4, D1, D2, D4" in str(point_mass_2d())
    assert any(line.split() == ["omega", "[6:9]", "pseudovector"] for line in str(spatial()).splitlines())


def test_equality_and_hash() -> None:
    assert reacher_like() == reacher_like() and hash(reacher_like()) == hash(reacher_like())
    assert reacher_like("O(2)") != reacher_like("SO(2)")
    assert point_mass_2d() != reacher_like()


def test_import_is_numpy_only() -> None:
    code = (
        "import sys, gmdp_envs, gmdp_envs.symmetry, gmdp_envs.point_groups, gmdp_envs.escnn_bridge\n"
        "bad = [m for m in ('torch', 'escnn') if m in sys.modules]\n"
        "assert not bad, bad\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


def test_is_exact_element() -> None:
    """Element by element: gravity along z keeps rotations about z and vertical mirrors, nothing else."""
    c, s = np.cos(0.3), np.sin(0.3)
    about_z = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])  # not in any finite group listed
    about_x = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
    mirror_xz, mirror_xy = np.diag([1.0, -1.0, 1.0]), np.diag([1.0, 1.0, -1.0])
    cases = {"Cinfv": (True, False, True, False), "Cinf": (True, False, False, False),
             "O(3)": (True, True, True, True), "SO(3)": (True, True, False, False),
             "C4v": (False, False, True, False), "Oh": (False, False, True, True)}
    for exact, want in cases.items():
        sym = spatial(exact)
        got = tuple(sym.is_exact_element(g) for g in (about_z, about_x, mirror_xz, mirror_xy))
        assert got == want, exact
    assert point_mass_2d("D1").is_exact_element(np.diag([1.0, -1.0]))
    assert not point_mass_2d("D1").is_exact_element(np.diag([-1.0, 1.0]))
    with pytest.raises(ValueError, match="orthogonal"):
        spatial("Cinfv").is_exact_element(2 * np.eye(3))
