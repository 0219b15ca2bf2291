"""The escnn bridge: escnn's field types agree with rho_obs/rho_act on every element of every group escnn has."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from gmdp_envs import escnn_bridge
from gmdp_envs.escnn_bridge import escnn_standard_matrix
from gmdp_envs.point_groups import finite_group
from gmdp_envs.symmetry import GeometricSymmetry

GROUPS_2D = [f"{k}{n}" for k in "CD" for n in range(1, 9)]
GROUPS_3D = ["O", "Oh", "I", "Ih"]
EVERY_KIND = [("s", "scalar"), ("p", "pseudoscalar"), ("v", "vector"), ("a", "pseudovector")]


def every_kind(dim: int, obs: list[tuple[str, str]] = EVERY_KIND) -> GeometricSymmetry:
    """A symmetry with a field of every kind in the observation (and in reverse order in the action)."""
    return GeometricSymmetry.from_spec(dim, "O(2)" if dim == 2 else "O(3)", obs, EVERY_KIND[::-1])


@pytest.fixture
def eg():
    """escnn.group, or skip where the ``gmdp[escnn]`` extra is not installed."""
    return pytest.importorskip("escnn.group")


def test_without_escnn_the_error_names_the_extra(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "escnn", None)  # as if not installed: importing it fails
    message = r"needs escnn, which is not installed: pip install 'gmdp\[escnn\]'$"
    for call in (lambda: every_kind(2).to_escnn("D4"), lambda: escnn_bridge.field_types(3, "O", ["vector"], [])):
        with pytest.raises(ImportError, match=message):
            call()
    with pytest.raises(ValueError, match="no tetrahedral group T"):  # what escnn lacks is said first
        every_kind(3).to_escnn("T")
    for axial in ("C4", "C8v"):  # so are the axial 3D groups, which the bridge does not provide
        with pytest.raises(ValueError, match=rf"no axial 3D groups \({axial}\).*use backend='fourier'"):
            every_kind(3).to_escnn(axial)


def _worst_disagreement(sym: GeometricSymmetry, declared: GeometricSymmetry, name: str) -> float:
    """Max over the elements e of escnn's group of |representation(e) - rho(g_e)|, types built from ``declared``."""
    G, obs_type, act_type = declared.to_escnn(name)
    worst = 0.0
    for e in G.elements:
        g = sym.escnn_standard_matrix(G, e)
        worst = max(worst, np.abs(obs_type.representation(e) - sym.rho_obs(g)).max(),
                    np.abs(act_type.representation(e) - sym.rho_act(g)).max())
    return float(worst)


@pytest.mark.parametrize("dim,name", [(2, n) for n in GROUPS_2D] + [(3, n) for n in GROUPS_3D])
def test_field_types_agree_with_rho_on_every_element(eg, dim: int, name: str) -> None:
    from escnn import gspaces

    sym = every_kind(dim)
    G, obs_type, act_type = sym.to_escnn(name)
    assert obs_type.size == sym.obs_dim and act_type.size == sym.act_dim
    assert obs_type.gspace.fibergroup is G and isinstance(obs_type.gspace, gspaces.GSpace)
    assert len(obs_type.representations) == len(sym.obs_fields)
    mats = np.stack([sym.escnn_standard_matrix(G, e) for e in G.elements])
    assert sym.group(name).same_elements(mats)  # escnn's element set is exactly the numpy group's
    assert _worst_disagreement(sym, sym, name) < 1e-6
    # and the matrices compose like the escnn elements do
    for a in G.elements[:4]:
        for b in G.elements[-4:]:
            np.testing.assert_allclose(sym.escnn_standard_matrix(G, a @ b),
                                       sym.escnn_standard_matrix(G, a) @ sym.escnn_standard_matrix(G, b), atol=1e-9)


@pytest.mark.parametrize("dim,name", [(2, "D4"), (2, "D1"), (3, "Oh")])
def test_control_a_wrong_kind_is_caught(eg, dim: int, name: str) -> None:
    """The agreement check can fail: types built with the pseudovector declared a vector disagree on reflections."""
    wrong = every_kind(dim, [(n, "vector" if k == "pseudovector" else k) for n, k in EVERY_KIND])
    assert _worst_disagreement(every_kind(dim), wrong, name) > 1.0


def test_d1_and_c2_are_different_groups(eg) -> None:
    sym = every_kind(2)
    g_d1, g_c2 = sym.to_escnn("D1")[0], sym.to_escnn("C2")[0]
    assert g_d1 is not g_c2  # one escnn object cannot mean both the flip and the half turn
    assert sym.group("D1").same_elements(np.stack([escnn_standard_matrix(g_d1, e) for e in g_d1.elements]))
    assert sym.group("C2").same_elements(np.stack([escnn_standard_matrix(g_c2, e) for e in g_c2.elements]))


def test_errors(eg) -> None:
    sym3 = every_kind(3)
    with pytest.raises(ValueError, match="escnn 1.0.11 provides no tetrahedral group T"):
        sym3.to_escnn("T")
    with pytest.raises(ValueError, match="unknown group 'D4' for dim 3"):
        sym3.to_escnn("D4")
    with pytest.raises(ValueError, match=r"unknown escnn group 'SO\(2\)'"):
        escnn_standard_matrix(eg.so2_group(1), eg.so2_group(1).identity)
    with pytest.raises(ValueError, match="unknown 3D group 'D4'"):
        escnn_bridge.field_types(3, "D4", ["vector"], ["vector"])
    with pytest.raises(ValueError, match=r"unknown field kind\(s\) \['spinor'\]; allowed: \['scalar', "):
        escnn_bridge.field_types(2, "C4", ["vector", "spinor"], ["scalar"])


def test_factory_groups_map_to_matrices_without_a_prior_build(eg) -> None:
    """Groups straight from escnn's factories, never handed out by to_escnn before, map to matrices too."""
    for grp, name, dim in [(eg.dihedral_group(12), "D12", 2), (eg.cyclic_group(11), "C11", 2),
                           (eg.full_octa_group(), "Oh", 3)]:
        mats = np.stack([escnn_standard_matrix(grp, e) for e in grp.elements])
        assert finite_group(name, dim).same_elements(mats)
    r = escnn_standard_matrix(eg.dihedral_group(4), eg.dihedral_group(4).element((0, 1)))
    np.testing.assert_allclose(r, [[0.0, -1.0], [1.0, 0.0]], atol=1e-12)  # generator: counter-clockwise 90 degrees
    f = escnn_standard_matrix(eg.dihedral_group(4), eg.dihedral_group(4).element((1, 0)))
    np.testing.assert_allclose(f, [[1.0, 0.0], [0.0, -1.0]], atol=1e-12)  # the flip is y -> -y


_BUILD_O_AND_I = """
from gmdp_envs.point_mass_3d import make_symmetry
sym = make_symmetry(1)
for name in ("O", "I"):
    G, obs_type, act_type = sym.to_escnn(name)
    G.regular_representation  # builds every irrep (escnn's on-disk cache is read here)
"""


def test_escnn_groups_are_built_without_printing() -> None:
    pytest.importorskip("escnn")
    # In a fresh process: escnn caches its groups in memory, so only the first build reads its disk cache.
    r = subprocess.run([sys.executable, "-c", _BUILD_O_AND_I], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout == "" and "[Memory]" not in r.stderr
    # control: escnn's own cache prints when the group is built without going through gmdp_envs
    r = subprocess.run([sys.executable, "-c", "from escnn.group import octa_group; octa_group().regular_representation"],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0 and "[Memory]" in r.stdout
