"""Tests of the irrep-basis ("fourier") equivariant MLP backend, built on numpy groups (no escnn needed).

What is tested: exact equivariance for every element of D2, D4, D8, O, I, Oh, Ih, C4v, C8v (float32, 1e-4), the
initialization distribution, the hand-written kernels against composite torch ops, vmap over stacked
parameters, no stale state after in-place updates, the segment logic, and the errors for unsupported
groups and bad input. Agreement with escnn (same span, counts, init distribution, whole networks):
tests/agents/test_fourier_vs_escnn.py.
"""

from __future__ import annotations

import contextlib
import functools
import subprocess
import sys

import numpy as np
import pytest
import torch

from agents.equivariant import irreps
from agents.equivariant.fourier_mlp import FourierLinear, FourierMLP
from gmdp_envs.symmetry import GeometricSymmetry, make_fields

GROUPS = ("D2", "D4", "D8", "O", "I", "Oh", "Ih", "C4v", "C8v")
OBS_2D = [("pos", "vector"), ("vel", "vector"), ("cos", "scalar"), ("sin", "pseudoscalar")]
OBS_3D = [("pos", "vector"), ("vel", "vector"), ("spin", "pseudovector"), ("c", "scalar"), ("s", "pseudoscalar")]
ACT_2D = [("torque", "pseudoscalar"), ("force", "vector")]
ACT_3D = [("force", "vector"), ("torque", "pseudovector")]


def symmetry(name: str) -> GeometricSymmetry:
    """An O(d)-symmetric obs/act layout like the envs' (every field kind) for the group ``name``."""
    dim = 2 if name.startswith("D") else 3  # C{N}v: the axial 3D groups
    obs, act = (OBS_2D, ACT_2D) if dim == 2 else (OBS_3D, ACT_3D)
    return GeometricSymmetry(dim, f"O({dim})", make_fields(obs, dim), make_fields(act, dim))


@functools.lru_cache(maxsize=None)
def setup(name: str):
    """(numpy group, obs repr, act repr) for the layout of :func:`symmetry`."""
    G, obs, act = irreps.from_symmetry(symmetry(name), name)
    return G, irreps.directsum(obs), irreps.directsum(act)


directsum = irreps.directsum


def rotated(rep, seed: int):
    """``rep`` in a random orthogonal basis (exercises the non-identity change of basis of a repr)."""
    q, _ = np.linalg.qr(np.random.default_rng(seed).standard_normal((rep.size, rep.size)))
    return irreps.change_basis(rep, q, f"{rep.name}_rot{seed}")


def randomize(module: torch.nn.Module, seed: int = 0) -> None:
    """Random values in every parameter, biases and LayerNorm affine included."""
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in module.parameters():
            p.copy_(torch.randn(p.shape, generator=gen, dtype=p.dtype) * 0.5)


def max_equivariance_error(net, in_rep, out_rep, x: torch.Tensor) -> float:
    y = net(x)
    err = 0.0
    for g in in_rep.group.elements:
        rin = torch.as_tensor(in_rep(g), dtype=x.dtype)
        rout = torch.as_tensor(out_rep(g), dtype=x.dtype)
        err = max(err, (net(x @ rin.T) - y @ rout.T).abs().max().item())
    return err


@contextlib.contextmanager
def float64():
    """Build modules in float64 (their constant bases then keep full precision, for exact fits)."""
    old = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    try:
        yield
    finally:
        torch.set_default_dtype(old)


@pytest.mark.parametrize("name", GROUPS)
def test_equivariant_for_every_element(name):
    G, obs, act = setup(name)
    torch.manual_seed(0)
    x = torch.randn(16, obs.size)
    trivial = G.trivial_representation
    latent = directsum([G.regular_representation] * 2)
    cases = [
        (obs, [3, 2], trivial, True),  # Q-like: LayerNorm + Tanh first, invariant output
        (obs, [2, 2], act, False),  # policy-like: action-type output
        (rotated(obs, 1), [2], rotated(directsum([act, trivial]), 2), False),  # non-trivial bases
        (obs, [], act, False),  # a single linear layer
        (directsum([latent, act]), [2], latent, False),  # dynamics-like: (z, a) -> z
        (directsum([act, latent, trivial]), [2], directsum([trivial, latent, act]), False),  # mixed segments
    ]
    for in_rep, hidden, out_rep, ln in cases:
        net = FourierMLP(G, in_rep, hidden, out_rep, first_layer_norm_tanh=ln)
        randomize(net)
        xin = x if in_rep.size == obs.size else torch.randn(16, in_rep.size)
        y = net(xin)
        assert y.shape == (16, out_rep.size) and y.dtype == torch.float32
        assert y.abs().max() > 1e-2  # a non-degenerate output, so equivariance is not vacuous
        assert max_equivariance_error(net, in_rep, out_rep, xin) < 1e-4, (name, hidden, ln)


def test_reset_parameters_draws_with_init_std():
    G, obs, _ = setup("O")
    torch.manual_seed(0)
    layer = FourierLinear(G, 8, 8)
    z = layer.weight / layer.init_std()
    assert abs(z.mean().item()) < 0.05 and abs(z.std().item() - 1.0) < 0.05


@pytest.mark.parametrize("name", ["D4", "O", "I"])
def test_fused_kernels_equal_composite_ops(name, monkeypatch):
    """The hand-written forward/backward (irrep blocks into one buffer, LayerNorm + Tanh) equal the
    composite torch ops used under torch.func, outputs and every gradient, in float64."""
    import agents.equivariant.fourier_kernels as fourier_kernels

    G, obs, act = setup(name)
    with float64():  # regular hidden fields, a generic input and a mixed output (act + scalar)
        net = FourierMLP(G, obs, [3, 2], directsum([act, G.trivial_representation]), first_layer_norm_tanh=True)
    randomize(net, seed=5)
    x = torch.randn(11, obs.size, dtype=torch.float64, requires_grad=True)
    wrt = [x, *net.parameters()]

    def run():
        y = net(x)
        return y, torch.autograd.grad((y * torch.arange(y.numel(), dtype=y.dtype).reshape(y.shape)).sum(), wrt)

    y_fast, g_fast = run()
    monkeypatch.setattr(fourier_kernels, "_is_plain", lambda *tensors: False)
    y_ref, g_ref = run()
    torch.testing.assert_close(y_fast, y_ref, atol=1e-12, rtol=1e-12)
    for a, b in zip(g_fast, g_ref):
        torch.testing.assert_close(a, b, atol=1e-10, rtol=1e-10)


def test_vmap_over_stacked_parameters_matches_loop():
    G, obs, _ = setup("O")
    nets = [FourierMLP(G, obs, [2, 2], G.trivial_representation, first_layer_norm_tanh=True) for _ in range(3)]
    for i, n in enumerate(nets):
        randomize(n, seed=i)
    params, buffers = torch.func.stack_module_state(nets)
    base = nets[0]

    def call(p, b, x):
        return torch.func.functional_call(base, (p, b), (x,))

    x = torch.randn(8, obs.size)
    y = torch.func.vmap(call, in_dims=(0, 0, None))(params, buffers, x)
    loop = torch.stack([n(x) for n in nets])
    torch.testing.assert_close(y, loop, atol=1e-5, rtol=1e-5)
    # Gradients through the vmapped ensemble equal the per-member gradients.
    y.square().sum().backward()
    for i, n in enumerate(nets):
        n(x).square().sum().backward()
        for k, p in n.named_parameters():
            torch.testing.assert_close(params[k].grad[i], p.grad, atol=1e-4, rtol=1e-4)
    # Batched inputs too (one batch per member).
    xs = torch.randn(3, 8, obs.size)
    y2 = torch.func.vmap(call)(params, buffers, xs)
    torch.testing.assert_close(y2, torch.stack([n(xi) for n, xi in zip(nets, xs)]), atol=1e-5, rtol=1e-5)


def test_in_place_updates_take_effect_and_state_dict_roundtrips():
    G, obs, act = setup("D8")
    net = FourierMLP(G, obs, [2, 2], act)
    target = FourierMLP(G, obs, [2, 2], act)
    randomize(net, 1)
    target.eval()
    x = torch.randn(4, obs.size)
    before = target(x)
    with torch.no_grad():  # an EMA step on an eval-mode target, no .train(); .eval() refresh
        for pt, p in zip(target.parameters(), net.parameters()):
            pt.lerp_(p, 1.0)
    after = target(x)
    assert (after - before).abs().max() > 1e-3
    torch.testing.assert_close(after, net(x))
    # Only parameters are saved (the changes of basis are rebuilt from the group).
    sd = net.state_dict()
    assert set(sd) == {k for k, _ in net.named_parameters()}
    fresh = FourierMLP(G, obs, [2, 2], act)
    fresh.load_state_dict(sd)
    torch.testing.assert_close(fresh(x), net(x))


def test_zeroed_last_layer_gives_zero_output():
    G, obs, _ = setup("D4")
    net = FourierMLP(G, obs, [2], G.trivial_representation)
    with torch.no_grad():
        net.layers[-1].weight.zero_()
        net.layers[-1].bias.zero_()
    assert torch.all(net(torch.randn(5, obs.size)) == 0)


def test_unsupported_groups_and_bad_input_raise():
    sym = symmetry("D4")
    for name in ("C8", "C3"):  # complex-type irreps: no numpy group, the error names the escnn backend
        with pytest.raises(ValueError, match='backend="escnn"'):
            irreps.from_symmetry(sym, name)
    C2 = irreps.from_symmetry(sym, "C2")[0]  # real irreps only: supported
    reg = C2.regular_representation
    net = FourierMLP(C2, reg, [2], reg)
    randomize(net)
    assert max_equivariance_error(net, reg, reg, torch.randn(4, 2)) < 1e-5
    G, obs, act = setup("D4")
    with pytest.raises(ValueError, match="takes an agents.equivariant.irreps group"):
        FourierMLP(object(), obs, [2], act)  # e.g. an escnn group
    with pytest.raises(ValueError, match="positive integers"):
        FourierMLP(G, obs, [0], act)
    with pytest.raises(ValueError, match="needs at least one hidden layer"):
        FourierMLP(G, obs, [], act, first_layer_norm_tanh=True)
    D8 = setup("D8")[0]
    with pytest.raises(ValueError, match="representation of"):
        FourierMLP(G, D8.trivial_representation, [2], act)
    net = FourierMLP(G, obs, [2], act)
    with pytest.raises(ValueError, match=r"shape \(B, 6\)"):
        net(torch.randn(3, obs.size + 1))


def test_backend_dispatch_and_param_count_helper():
    from agents.equivariant.mlp import build_equivariant_mlp, equivariant_mlp_param_count

    G, obs, act = setup("Oh")
    net = build_equivariant_mlp("fourier", G, obs, [3, 2], act, first_layer_norm_tanh=True)
    assert isinstance(net, FourierMLP)
    assert sum(p.numel() for p in net.parameters()) == equivariant_mlp_param_count(G, obs, [3, 2], act, True)


def test_direct_sums_are_cut_into_regular_and_generic_segments():
    G, obs, act = setup("O")
    reg = G.regular_representation
    layer = FourierLinear(G, directsum([act, reg, reg, G.trivial_representation]), directsum([reg, act]))
    assert [(s.regular, s.n_fields, s.start, s.stop) for s in layer.in_segments] == [
        (False, None, 0, act.size), (True, 2, act.size, act.size + 48), (False, None, act.size + 48, act.size + 49)]
    assert [s.regular for s in layer.out_segments] == [True, False]
    # A basis that mixes the fields leaves one generic segment.
    assert [s.regular for s in FourierLinear(G, rotated(directsum([reg, act]), 5), 2).in_segments] == [False]


def test_building_and_running_imports_no_escnn():
    """The fourier backend is numpy + torch only: escnn stays unimported (it may not be installed)."""
    code = ("import sys, torch; from tests.agents.test_fourier import setup; from agents.equivariant.fourier_mlp "
            "import FourierMLP; G, obs, act = setup('I'); FourierMLP(G, obs, [2], act)(torch.zeros(3, obs.size)); "
            "print([m for m in sys.modules if m.split('.')[0] == 'escnn'])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
