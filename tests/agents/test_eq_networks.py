"""Equivariant building blocks: every network is equivariant/invariant for every group element (float32, 1e-4),
with both backends, exact parameter counting, eval-mode caching that follows in-place updates, export, and
clear errors. Cases with the escnn backend skip where escnn is not installed."""

from __future__ import annotations

import importlib.util

import gymnasium as gym
import pytest
import torch

import gmdp_envs  # noqa: F401  (registers the envs)
from agents.equivariant import irreps
from agents.equivariant.escnn_mlp import EscnnMLP, RegularLayerNorm
from agents.equivariant.mlp import build_equivariant_mlp, equivariant_mlp_param_count
from agents.equivariant.networks import (
    build_component,
    component_param_count,
    default_latent_fields,
    make_spaces,
    match_hidden_fields,
)

needs_escnn = pytest.mark.skipif(importlib.util.find_spec("escnn") is None,
                                 reason="the escnn backend needs escnn (pip install 'gmdp[escnn]')")

CASES = [
    ("GMDP/PointMass2D-v0", "D4"),
    ("GMDP/Reacher-easy-v0", "D8"),
    ("GMDP/PointMass3D-1ball-v0", "O"),
    ("GMDP/PointMass3D-2ball-v0", "I"),
]
KINDS = ["encoder", "dynamics", "invariant", "q", "pi"]


def _case(env_id: str, name: str, backend: str):
    """(symmetry, spaces with 2 latent fields, [(rho_obs, rho_act, rho_latent) per element])."""
    env = gym.make(env_id)
    sym = env.unwrapped.symmetry
    if backend == "escnn":
        G, obs_type, act_type = sym.to_escnn(name)
        standard = sym.escnn_standard_matrix
    else:
        G, obs_type, act_type = irreps.from_symmetry(sym, name)
        standard = lambda group, e: group.standard_matrix(e)  # noqa: E731
    spaces = make_spaces(G, obs_type, act_type, latent_fields=2)
    mats = []
    for e in G.elements:
        g = standard(G, e)
        mats.append(tuple(torch.tensor(m, dtype=torch.float32)
                          for m in (sym.rho_obs(g), sym.rho_act(g), spaces.rho_latent(e))))
    env.close()
    return sym, spaces, mats


def _id(env_id: str, name: str, backend: str = "") -> str:
    return "-".join(x for x in (env_id.split("/")[1], name, backend) if x)


@pytest.fixture(scope="module", params=[pytest.param((*c, b), id=_id(*c, b), marks=[needs_escnn] * (b == "escnn"))
                                        for c in CASES for b in ("escnn", "fourier")])
def case(request):
    return _case(*request.param)


@pytest.fixture(scope="module", params=[pytest.param(c, id=_id(*c), marks=needs_escnn) for c in CASES])
def escnn_case(request):
    return _case(*request.param, "escnn")


def _perturb(module: torch.nn.Module, seed: int = 0) -> None:
    # Zero-initialized heads would be trivially invariant; random parameters make the test meaningful.
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in module.parameters():
            p.add_(0.3 * torch.randn(p.shape, generator=gen))


@pytest.mark.parametrize("kind", KINDS)
def test_component_equivariance_every_element(case, kind):
    sym, spaces, mats = case
    hidden = [3] if kind == "encoder" else [3, 2]
    torch.manual_seed(0)
    net = build_component(kind, spaces, hidden)
    _perturb(net)
    assert sum(p.numel() for p in net.parameters()) == component_param_count(kind, spaces, hidden)
    B = 7
    obs = torch.randn(B, sym.obs_dim)
    z = torch.randn(B, spaces.latent_dim)
    a = torch.randn(B, sym.act_dim)
    worst = 0.0
    for S, A, L in mats:
        if kind == "encoder":
            lhs, rhs = net(obs @ S.T), net(obs) @ L.T
        elif kind == "dynamics":
            lhs, rhs = net(z @ L.T, a @ A.T), net(z, a) @ L.T
        elif kind in ("invariant", "q"):
            lhs, rhs = net(z @ L.T, a @ A.T), net(z, a)
        else:
            lhs, rhs = net(z @ L.T), net(z) @ A.T
        worst = max(worst, (lhs - rhs).abs().max().item())
    scale = rhs.abs().max().item()
    print(f"{kind}: |G|={len(mats)} worst equivariance error {worst:.2e} (output scale {scale:.2e})")
    assert scale > 1e-3, "outputs are ~0: the test would prove nothing"
    assert worst < 1e-4


def _is_permutation(m: torch.Tensor) -> bool:
    """Zeros and ones only, exactly one 1 in every row and every column."""
    ones = m == 1
    return bool((ones | (m == 0)).all() and (ones.sum(0) == 1).all() and (ones.sum(1) == 1).all())


def test_latent_rep_is_permutation(case):
    _, spaces, mats = case
    for _, _, L in mats:
        assert _is_permutation(L)


def test_the_permutation_check_rejects_what_is_not_one() -> None:
    """The control of the check above (zeros and ones summing to one per column would pass the first)."""
    assert _is_permutation(torch.eye(3)[[2, 0, 1]])
    for bad in ([[1.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]],  # two ones in a row, an empty row
                [[0.5, 0.5], [0.5, 0.5]],  # rows and columns sum to one, no entry is one
                [[-1.0, 0.0], [0.0, 1.0]],  # a signed permutation is not a permutation
                [[1.0, 0.0], [0.0, 1.0 + 1e-7]]):
        assert not _is_permutation(torch.tensor(bad)), bad


def test_nonequivariant_map_is_detected(case):
    """Sanity check of the test itself: a plain random linear map fails the same check."""
    sym, spaces, mats = case
    lin = torch.nn.Linear(sym.obs_dim, spaces.latent_dim)
    obs = torch.randn(5, sym.obs_dim)
    worst = max((lin(obs @ S.T) - lin(obs) @ L.T).abs().max().item() for S, _, L in mats)
    assert worst > 1e-2


def test_eval_cache_follows_inplace_updates_and_export(escnn_case):
    _, spaces, _ = escnn_case
    g = spaces.group
    net = EscnnMLP(g, spaces.latent_act_repr(), [2, 3], spaces.latent_repr(), first_layer_norm_tanh=True)
    x = torch.randn(4, net.in_size)
    keys_train = set(net.state_dict())
    net.eval()
    y0 = net(x)
    assert set(net.state_dict()) == keys_train  # the cache never enters the state_dict
    with torch.no_grad():  # an EMA-style in-place update while in eval mode
        for p in net.parameters():
            p.mul_(0.5).add_(0.1)
    y1 = net(x)
    net.train()
    y_fresh = net(x)
    assert (y1 - y0).abs().max() > 1e-3
    assert torch.allclose(y1, y_fresh, atol=1e-6)
    with torch.no_grad():  # train mode without autograd also caches, and must follow updates too
        y_cached = net(x)
        for p in net.parameters():
            p.add_(0.05)
        y_updated = net(x)
    y_grad = net(x)  # autograd on: fresh expansion
    assert (y_updated - y_cached).abs().max() > 1e-3
    assert torch.allclose(y_updated, y_grad, atol=1e-6)
    y_fresh = y_grad.detach()
    plain = net.export()
    assert not any(isinstance(m, EscnnMLP) for m in plain.modules())
    assert torch.allclose(plain(x), y_fresh, atol=1e-5)


def test_state_dict_roundtrip_between_modes(escnn_case):
    _, spaces, _ = escnn_case
    g = spaces.group
    a = EscnnMLP(g, spaces.latent_repr(), [2], spaces.act_repr)
    b = EscnnMLP(g, spaces.latent_repr(), [2], spaces.act_repr)
    a.eval()  # saved in eval mode, loaded into a train-mode module: keys must match (strict)
    b.load_state_dict(a.state_dict())
    x = torch.randn(3, a.in_size)
    assert torch.equal(a(x), b(x))


@needs_escnn
def test_param_count_formula_complex_irreps():
    """C8 has complex-type irreps (dim End = 2): the Schur count must still equal the real module."""
    from escnn import group as eg

    G = eg.cyclic_group(8)
    rin = eg.directsum([G.irrep(1), G.irrep(0), G.irrep(3)])
    for hidden, ln in [([], False), ([2], True), ([2, 3], False)]:
        net = build_equivariant_mlp("escnn", G, rin, hidden, G.irrep(1), first_layer_norm_tanh=ln)
        assert sum(p.numel() for p in net.parameters()) == equivariant_mlp_param_count(G, rin, hidden, G.irrep(1), ln)


def test_regular_layer_norm_matches_plain_layer_norm():
    ln = RegularLayerNorm(3, 4)
    with torch.no_grad():
        ln.weight.copy_(torch.tensor([1.0, 2.0, -1.0]))
        ln.bias.copy_(torch.tensor([0.5, 0.0, 1.0]))
    x = torch.randn(5, 12)
    ref = torch.nn.functional.layer_norm(x, (12,)) * ln.weight.repeat_interleave(4) + ln.bias.repeat_interleave(4)
    assert torch.allclose(ln(x), ref, atol=1e-6)
    assert torch.allclose(ln.export()(x), ref, atol=1e-6)


def test_match_hidden_fields_hits_target():
    # A quadratic count like a two-hidden-layer MLP: the search must land within 2% when that is possible.
    def count(hs):
        return 10 * hs[0] + hs[0] * hs[1] * 24 + 5 * hs[1]

    target = 313_000
    hs = match_hidden_fields(count, target, [104, 104], tolerance=0.02)
    assert abs(count(hs) - target) / target < 0.02
    assert max(hs) - min(hs) <= 2
    assert default_latent_fields(50, 24) == 10 and default_latent_fields(50, 60) == 6
    assert default_latent_fields(1, 60) == 1


def test_errors():
    sym = gym.make("GMDP/PointMass2D-v0").unwrapped.symmetry
    G = irreps.from_symmetry(sym, "D4")[0]
    with pytest.raises(ValueError, match="unknown equivariant backend 'jax'; allowed: escnn, fourier"):
        build_equivariant_mlp("jax", G, G.regular_representation, [2], G.trivial_representation)
    with pytest.raises(ValueError, match="unknown component kind"):
        component_param_count("value", None, [1])


@needs_escnn
def test_escnn_mlp_errors():
    from escnn import group as eg

    G = eg.dihedral_group(4)
    with pytest.raises(ValueError, match="hidden_fields must be positive"):
        EscnnMLP(G, G.regular_representation, [0], G.trivial_representation)
    with pytest.raises(ValueError, match="first_layer_norm_tanh"):
        EscnnMLP(G, G.regular_representation, [], G.trivial_representation, first_layer_norm_tanh=True)
    net = EscnnMLP(G, G.regular_representation, [2], G.trivial_representation)
    with pytest.raises(ValueError, match="last dimension 8"):
        net(torch.zeros(2, 5))
