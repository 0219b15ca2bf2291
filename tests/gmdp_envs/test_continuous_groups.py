"""The continuous groups O3, SO3, O2, SO2: Haar sampling, the symmetry API's answers for them, matrices of
sampled elements and the policy-equivariance probe at sampled elements. The finite-group API is unchanged."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import gmdp_envs
from gmdp_envs import policy_equivariance
from gmdp_envs.continuous_groups import ContinuousGroup, continuous_group, continuous_group_names
from gmdp_envs.group_matrices import GroupMatrices
from gmdp_envs.point_groups import FiniteGroup

ENV3D, REACHER, ENV2D = "GMDP/PointMass3D-1ball-v0", "GMDP/Reacher-easy-v0", "GMDP/PointMass2D-v0"
NAMES = ["O3", "SO3", "O2", "SO2"]


def _sym(env_id: str):
    env = gym.make(env_id)
    sym = env.unwrapped.symmetry
    env.close()
    return sym


def _second_moments(g: np.ndarray) -> tuple[np.ndarray, float]:
    return np.einsum("nij,nkl->ijkl", g, g) / len(g), float((np.trace(g, axis1=1, axis2=2) ** 2).mean())


def _moments(g: np.ndarray, so2: bool = False) -> tuple[float, float, float]:
    """Distances of three moments from their Haar values: E[g] = 0, E[g_ij g_kl] and E[tr(g)^2]. For O(d)
    and SO(3), ``delta_ik delta_jl / d`` and 1 (the standard representation is absolutely irreducible); for
    SO(2) those of 3600 evenly spaced rotations (exact for these degrees)."""
    d = g.shape[1]
    if so2:
        t = 2 * np.pi * np.arange(3600) / 3600
        ref, ref_tr = _second_moments(np.stack([np.cos(t), -np.sin(t), np.sin(t), np.cos(t)], 1).reshape(-1, 2, 2))
    else:
        ref, ref_tr = np.einsum("ik,jl->ijkl", np.eye(d), np.eye(d)) / d, 1.0
    second, tr2 = _second_moments(g)
    return float(np.abs(g.mean(0)).max()), float(np.abs(second - ref).max()), abs(tr2 - ref_tr)


@pytest.mark.parametrize("name", NAMES)
def test_samples_are_haar_distributed_group_elements(name: str) -> None:
    d = int(name[-1])
    G = continuous_group(name, d)
    g = G.sample(20_000, np.random.default_rng(0))
    assert g.shape == (20_000, d, d) and g.dtype == np.float64
    assert np.abs(np.einsum("nji,njk->nik", g, g) - np.eye(d)).max() < 1e-12
    det = np.linalg.det(g)
    if G.proper:
        assert np.all(det > 0)
    else:
        assert 0.45 < (det < 0).mean() < 0.55  # both components, equally likely
    assert all(G.contains(x) for x in g[:50])
    # 20k samples: the moments' standard errors are about 0.01.
    so2 = name == "SO2"
    assert max(_moments(g, so2)) < 0.05
    # Left-invariance: h g has the same moments for a fixed h.
    h = G.sample(1, np.random.default_rng(5))[0]
    assert max(_moments(h @ g, so2)) < 0.05


def test_the_moment_check_has_teeth() -> None:
    """QR without the sign correction is a classic non-Haar sampler: the same check rejects it."""
    q, _ = np.linalg.qr(np.random.default_rng(0).standard_normal((20_000, 3, 3)))
    assert max(_moments(q)) > 0.1
    # ... and rotations by small angles only, which are group elements, fail it too.
    small = np.stack([np.linalg.qr(np.eye(3) + 0.3 * x)[0] * np.sign(np.diag(np.linalg.qr(np.eye(3) + 0.3 * x)[1]))
                      for x in np.random.default_rng(1).standard_normal((2000, 3, 3))])
    assert continuous_group("O3", 3).contains(small[0]) and max(_moments(small)) > 0.1
    # SO(2)'s own reference: the O(2) moments would reject its Haar measure.
    assert max(_moments(continuous_group("SO2", 2).sample(20_000, 0))) > 0.1


def test_sampling_is_reproducible_and_checks_its_arguments() -> None:
    G = continuous_group("O3", 3)
    assert np.array_equal(G.sample(4, 7), G.sample(4, np.random.default_rng(7)))
    assert not np.array_equal(G.sample(4, 7), G.sample(4, 8))
    assert G.sample(0, 0).shape == (0, 3, 3)
    for bad in (-1, 2.5, True):
        with pytest.raises(ValueError, match="n must be a non-negative integer"):
            G.sample(bad, 0)
    with pytest.raises(ValueError, match=r"unknown continuous group 'O2' for dim 3; allowed: \['O3', 'SO3'\]"):
        continuous_group("O2", 3)
    assert continuous_group_names(2) == ["O2", "SO2"] and continuous_group_names(3) == ["O3", "SO3"]
    assert not continuous_group("SO3", 3).contains(-np.eye(3)) and continuous_group("O3", 3).contains(-np.eye(3))
    assert not G.contains(np.ones((3, 3))) and not G.contains(np.eye(2))


@pytest.mark.parametrize("env_id,exact", [(ENV3D, {"O3": True, "SO3": True}), (REACHER, {"O2": True, "SO2": True}),
                                          (ENV2D, {"O2": False, "SO2": False})])
def test_symmetry_group_and_is_exact(env_id: str, exact: dict[str, bool]) -> None:
    sym = _sym(env_id)
    assert sym.continuous_groups() == list(exact)
    for name, ok in exact.items():
        G = sym.group(name)
        assert isinstance(G, ContinuousGroup) and G.name == name and G.dim == sym.dim
        assert sym.is_exact(name) is ok
    # The finite-group API is as before: finite names only, the same exact lists.
    assert all(isinstance(sym.group(n), FiniteGroup) for n in sym.available_groups())
    assert not set(sym.continuous_groups()) & set(sym.available_groups())
    assert not set(sym.continuous_groups()) & set(sym.exact_groups())


def test_is_exact_for_so_exact_groups() -> None:
    """A task exact under SO(3) only is not O(3)-symmetric; one exact under a finite group is neither."""
    spec = [("p", "vector")]
    so3 = gmdp_envs.GeometricSymmetry.from_spec(3, "SO(3)", spec, spec)
    assert so3.is_exact("SO3") and not so3.is_exact("O3")
    fin = gmdp_envs.GeometricSymmetry.from_spec(3, "O", spec, spec)
    assert not fin.is_exact("SO3") and not fin.is_exact("O3")
    so2 = gmdp_envs.GeometricSymmetry.from_spec(2, "SO(2)", spec, spec)
    assert so2.is_exact("SO2") and not so2.is_exact("O2")


@pytest.mark.parametrize("env_id,name", [(ENV3D, "O3"), (ENV3D, "SO3"), (REACHER, "O2"), (REACHER, "SO2")])
def test_rho_of_sampled_elements_is_an_orthogonal_homomorphism(env_id: str, name: str) -> None:
    sym = _sym(env_id)
    g = sym.group(name).sample(64, np.random.default_rng(3))
    for a, b in zip(g[:32], g[32:]):
        for rho in (sym.rho_obs, sym.rho_act):
            assert np.allclose(rho(a @ b), rho(a) @ rho(b), atol=1e-12)
            assert np.allclose(rho(a).T @ rho(a), np.eye(rho(a).shape[0]), atol=1e-12)


def test_group_matrices_refuse_a_continuous_group_and_sample_it() -> None:
    sym = _sym(ENV3D)
    for call in (sym.group_matrices, sym.rho_obs_group, sym.rho_act_group):
        with pytest.raises(ValueError, match=r"O3 is a continuous group.*sample\(n, rng\)") as err:
            call("O3")
        assert len(str(err.value).splitlines()) == 1
    mats = GroupMatrices.sample(sym, "O3", 5, 0)
    assert mats.order == 6 and np.array_equal(mats.elements[0], np.eye(3))
    assert np.allclose(mats.rho_obs[3], sym.rho_obs(mats.elements[3]))
    with pytest.raises(ValueError, match="O is a finite group"):
        GroupMatrices.sample(sym, "O", 5, 0)


def _radial_pd(s: np.ndarray) -> np.ndarray:
    u = -3.0 * s[:3] - 0.5 * s[3:6]
    return u / max(1.0, float(np.linalg.norm(u)))


def test_policy_equivariance_probes_sampled_elements() -> None:
    sym = _sym(ENV3D)
    states = np.random.default_rng(0).normal(size=(5, 6)).astype(np.float32)
    gap = policy_equivariance(_radial_pd, sym, "O3", states, n_elements=64, rng=1)
    assert gap.group == "O3" and gap.per_element.shape == (65,) and gap.max < 1e-5
    # Clipping per coordinate commutes with the cube group's signed permutations only: O sees nothing,
    # Haar-random elements of O(3) see it.
    box = lambda s: np.clip(-3.0 * s[:3] - 0.5 * s[3:6], -1.0, 1.0)  # noqa: E731
    assert policy_equivariance(box, sym, "O", states).max < 1e-5
    assert policy_equivariance(box, sym, "O3", states, n_elements=64, rng=1).max > 0.1
    again = policy_equivariance(box, sym, "O3", states, n_elements=64, rng=1)
    assert again.mean == policy_equivariance(box, sym, "O3", states, n_elements=64, rng=1).mean  # seeded


def test_probed_elements_are_the_probes_elements() -> None:
    sym = _sym(ENV3D)
    finite = gmdp_envs.probed_elements(sym, "O")
    assert finite.order == 24 and np.array_equal(finite.elements, sym.group("O").elements)
    drawn = gmdp_envs.probed_elements(sym, "O3", n_elements=8, rng=3)
    assert drawn.order == 9 and np.array_equal(drawn.elements[0], np.eye(3))
    assert np.array_equal(drawn.elements, gmdp_envs.probed_elements(sym, "O3", n_elements=8, rng=3).elements)
    assert not np.allclose(drawn.elements, gmdp_envs.probed_elements(sym, "O3", n_elements=8, rng=4).elements)
    # A policy whose gap is the element's index shows each probed element in its slot of per_element.
    index = {m.tobytes(): k for k, m in enumerate(drawn.rho_act)}
    states = np.zeros((1, 6), dtype=np.float64)
    gap = policy_equivariance(lambda s, rho: np.array([index[rho.tobytes()], 0.0, 0.0]), sym, "O3", states,
                              noise_frame=True, n_elements=8, rng=3)
    np.testing.assert_allclose(gap.per_element, np.arange(9))
