"""Tests of the irrep-basis ("fourier") equivariant MLP backend against escnn.

What is proven: exact equivariance for every element of D4, D8, O, I, Oh (float32, 1e-4), parameter
counts equal to escnn's, the same span of linear maps as escnn's ``nn.Linear`` (both directions, by
least squares), escnn's initialization distribution, equality of whole networks with EscnnMLP after
copying fitted weights, vmap over stacked parameters, no stale state after in-place updates, and the
errors for unsupported groups and bad input.
"""

from __future__ import annotations

import contextlib
import functools

import numpy as np
import pytest
import scipy.linalg
import torch

escnn = pytest.importorskip("escnn")
from escnn import group as egroup  # noqa: E402
from escnn import gspaces  # noqa: E402
from escnn import nn as enn  # noqa: E402
from escnn.nn.init import _generalized_he_init_variances  # noqa: E402

from agents.equivariant.fourier import FourierLinear, FourierMLP  # noqa: E402

GROUPS = ("D4", "D8", "O", "I", "Oh")
OBS_2D = [("pos", "vector"), ("vel", "vector"), ("cos", "scalar"), ("sin", "pseudoscalar")]
OBS_3D = [("pos", "vector"), ("vel", "vector"), ("spin", "pseudovector"), ("c", "scalar"), ("s", "pseudoscalar")]
ACT_2D = [("torque", "pseudoscalar"), ("force", "vector")]
ACT_3D = [("force", "vector"), ("torque", "pseudovector")]


@functools.lru_cache(maxsize=None)
def setup(name: str):
    """(escnn group, obs repr, act repr) for an obs/act layout like the envs', via gmdp_envs if possible."""
    dim = 2 if name.startswith("D") else 3
    obs, act = (OBS_2D, ACT_2D) if dim == 2 else (OBS_3D, ACT_3D)
    try:
        from gmdp_envs.symmetry import GeometricSymmetry, make_fields

        sym = GeometricSymmetry(dim, f"O({dim})", make_fields(obs, dim), make_fields(act, dim))
        G, obs_t, act_t = sym.to_escnn(name)
        return G, obs_t.representation, act_t.representation
    except ImportError:
        pass
    G = {"D4": lambda: egroup.dihedral_group(4), "D8": lambda: egroup.dihedral_group(8),
         "O": egroup.octa_group, "I": egroup.ico_group, "Oh": egroup.full_octa_group}[name]()
    if dim == 2:
        kinds = {"vector": G.irrep(1, 1), "scalar": G.trivial_representation, "pseudoscalar": G.irrep(1, 0)}
    elif name == "Oh":
        kinds = {"vector": G.irrep((1,), (1,), 0), "pseudovector": G.irrep((0,), (1,), 0),
                 "scalar": G.trivial_representation, "pseudoscalar": G.irrep((1,), (0,), 0)}
    else:
        kinds = {"vector": G.irrep(1), "pseudovector": G.irrep(1), "scalar": G.trivial_representation,
                 "pseudoscalar": G.trivial_representation}
    return G, directsum([kinds[k] for _, k in obs]), directsum([kinds[k] for _, k in act])


def directsum(reps):
    """escnn's directsum, reusing the representation if it exists (escnn forbids duplicate names)."""
    name = "_".join(f"[{r.name}]" for r in reps)
    return reps[0].group.representations.get(name) or escnn.group.directsum(reps, name=name)


def rotated(rep, seed: int):
    """``rep`` in a random orthogonal basis (exercises the non-identity change of basis of a repr)."""
    name = f"{rep.name}_rot{seed}"
    if name in rep.group.representations:
        return rep.group.representations[name]
    q, _ = np.linalg.qr(np.random.default_rng(seed).standard_normal((rep.size, rep.size)))
    return escnn.group.Representation(rep.group, name, list(rep.irreps), q @ rep.change_of_basis)


def randomize(module: torch.nn.Module, seed: int = 0) -> None:
    """Random values in every parameter, biases and LayerNorm affine included."""
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in module.parameters():
            p.copy_(torch.randn(p.shape, generator=gen, dtype=p.dtype) * 0.5)


_IRREP_MATRICES: dict = {}


def rep_matrix(rep, k: int, g) -> np.ndarray:
    """``rep(g)`` for the ``k``-th element ``g``, from cached irrep matrices (escnn re-evaluates every irrep
    of a directsum per call, and hashing an element of Oh takes a millisecond)."""
    blocks = []
    for irr_id in rep.irreps:
        key = (rep.group.name, tuple(irr_id), k)
        if key not in _IRREP_MATRICES:
            _IRREP_MATRICES[key] = rep.group.irrep(*irr_id)(g)
        blocks.append(_IRREP_MATRICES[key])
    return rep.change_of_basis @ scipy.linalg.block_diag(*blocks) @ rep.change_of_basis_inv


def max_equivariance_error(net, in_rep, out_rep, x: torch.Tensor) -> float:
    y = net(x)
    err = 0.0
    for k, g in enumerate(in_rep.group.elements):
        rin = torch.as_tensor(rep_matrix(in_rep, k, g), dtype=x.dtype)
        rout = torch.as_tensor(rep_matrix(out_rep, k, g), dtype=x.dtype)
        err = max(err, (net(x @ rin.T) - y @ rout.T).abs().max().item())
    return err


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


def escnn_linear(G, in_rep, out_rep, in_fields=None, out_fields=None):
    """escnn nn.Linear between a repr (or ``*_fields`` regular fields) and another, on 0D gspace."""
    gs = gspaces.no_base_space(G)
    reg = G.regular_representation
    t_in = enn.FieldType(gs, [reg] * in_fields if in_fields else [in_rep])
    t_out = enn.FieldType(gs, [reg] * out_fields if out_fields else [out_rep])
    return enn.Linear(t_in, t_out, bias=True)


def fourier_linear(G, in_rep, out_rep, in_fields=None, out_fields=None) -> FourierLinear:
    with float64():
        return FourierLinear(G, in_fields or in_rep, out_fields or out_rep)


@contextlib.contextmanager
def private_escnn_bases():
    """escnn caches the sampled bases of its Linear layers process-wide: modules built here get their own,
    so that casting them (``.double()``) or building them in float64 cannot leak into other tests."""
    from escnn.nn.modules.basismanager import basisexpansion_singleblock as escnn_bases

    saved = dict(escnn_bases._stored_filters)
    escnn_bases._stored_filters.clear()
    try:
        yield
    finally:
        escnn_bases._stored_filters.clear()
        escnn_bases._stored_filters.update(saved)


@contextlib.contextmanager
def float64():
    """Build modules in float64 (their constant bases then keep full precision, for exact fits)."""
    old = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    try:
        with private_escnn_bases():
            yield
    finally:
        torch.set_default_dtype(old)


def fourier_design(layer: FourierLinear) -> np.ndarray:
    """Columns: the flattened expanded (matrix, bias) of each unit parameter vector (the map is linear)."""
    params = list(layer.parameters())
    cols = []
    with torch.no_grad():
        saved = [p.clone() for p in params]
        for p in params:
            p.zero_()
        for p in params:
            for k in range(p.numel()):
                p.view(-1)[k] = 1.0
                m, b = layer.expanded()
                cols.append(torch.cat([m.reshape(-1), b]).numpy())
                p.view(-1)[k] = 0.0
        for p, s in zip(params, saved):
            p.copy_(s)
    return np.stack(cols, axis=1)


def escnn_design(lin) -> np.ndarray:
    cols = []
    with torch.no_grad():
        w0, b0 = lin.weights.clone(), lin.bias.clone()
        for p in (lin.weights, lin.bias):
            p.zero_()
        for p in (lin.weights, lin.bias):
            for k in range(p.numel()):
                p[k] = 1.0
                m, b = lin.expand_parameters()
                cols.append(torch.cat([m.reshape(-1), b]).double().numpy())
                p[k] = 0.0
        lin.weights.copy_(w0)
        lin.bias.copy_(b0)
    return np.stack(cols, axis=1)


def relative_residual(design: np.ndarray, target: np.ndarray) -> float:
    coef, *_ = np.linalg.lstsq(design, target, rcond=None)
    return float(np.linalg.norm(design @ coef - target) / np.linalg.norm(target))


def layer_cases(name):
    G, obs, act = setup(name)
    cases = [
        dict(in_rep=rotated(obs, 3), out_rep=None, out_fields=2),  # in -> regular
        dict(in_rep=None, out_rep=None, in_fields=2, out_fields=1),  # regular -> regular
        dict(in_rep=None, out_rep=directsum([act, G.trivial_representation]), in_fields=2),  # regular -> out
    ]
    if G.order() <= 24:  # the segment logic is group-independent; skip the slow escnn bases of I, Oh
        # mixed sides: regular fields inside a direct sum are computed as regular segments
        cases.append(dict(in_rep=directsum([act, G.regular_representation, G.trivial_representation]),
                          out_rep=directsum([G.regular_representation, act])))
    return G, cases


@pytest.mark.parametrize("name", GROUPS)
def test_same_span_and_count_as_escnn_linear(name):
    G, cases = layer_cases(name)
    for case in cases:
        lin = escnn_linear(G, **case)
        four = fourier_linear(G, **case)
        n_escnn = lin.weights.numel() + lin.bias.numel()
        assert four.n_params == n_escnn
        d_four, d_escnn = fourier_design(four), escnn_design(lin)
        # No redundant parameters on either side, so equal spans <=> mutual fits.
        assert np.linalg.matrix_rank(d_four) == n_escnn == np.linalg.matrix_rank(d_escnn)
        randomize(lin, seed=1)
        randomize(four, seed=2)
        with torch.no_grad():
            m, b = lin.expand_parameters()
            m4, b4 = four.expanded()
        target_escnn = torch.cat([m.reshape(-1), b]).double().numpy()
        target_four = torch.cat([m4.reshape(-1), b4]).numpy()
        assert relative_residual(d_four, target_escnn) < 1e-5, ("escnn -> fourier", name, case)
        assert relative_residual(d_escnn, target_four) < 1e-5, ("fourier -> escnn", name, case)
        # A matrix outside the equivariant space is not fitted (the test can fail).
        junk = np.random.default_rng(0).standard_normal(d_four.shape[0])
        assert relative_residual(d_four, junk) > 0.1


@pytest.mark.parametrize("name", ["D8", "O"])
def test_init_matches_escnn_generalized_he(name):
    """Each escnn basis weight corresponds to exactly one fourier weight (coefficient +-1) with the same std."""
    G, cases = layer_cases(name)
    for case in cases:
        lin = escnn_linear(G, **case)
        four = fourier_linear(G, **case)
        d_four = fourier_design(four)[:, : four.weight.numel()]
        d_escnn = escnn_design(lin)[:, : lin.weights.numel()]
        coef, *_ = np.linalg.lstsq(d_four, d_escnn, rcond=None)  # fourier weights of each escnn basis weight
        idx = np.abs(coef).argmax(axis=0)
        np.testing.assert_allclose(np.abs(coef[idx, np.arange(coef.shape[1])]), 1.0, atol=1e-5)
        assert np.abs(coef).sum(axis=0).max() < 1 + 1e-4  # one nonzero per column (escnn is float32)
        assert len(set(idx.tolist())) == coef.shape[1]
        escnn_std = _generalized_he_init_variances(lin.basisexpansion).double().numpy()
        np.testing.assert_allclose(four.init_std().numpy()[idx], escnn_std, rtol=1e-6)  # escnn: float32
        assert torch.all(four.bias == 0)


def test_reset_parameters_draws_with_init_std():
    G, obs, _ = setup("O")
    torch.manual_seed(0)
    layer = fourier_linear(G, None, None, in_fields=8, out_fields=8)
    z = layer.weight / layer.init_std()
    assert abs(z.mean().item()) < 0.05 and abs(z.std().item() - 1.0) < 0.05


@pytest.mark.parametrize("name", ["D4", "O"])
def test_whole_network_equals_escnn_mlp_after_fitting(name):
    """The same function class as EscnnMLP, LayerNorm + Tanh trunk included."""
    from agents.equivariant.escnn_mlp import EscnnMLP

    G, obs, act = setup(name)
    out = directsum([act, G.trivial_representation])
    with private_escnn_bases():  # it is cast to float64 below
        ref = EscnnMLP(G, obs, [2, 3], out, first_layer_norm_tanh=True)
    with float64():
        net = FourierMLP(G, obs, [2, 3], out, first_layer_norm_tanh=True)
    assert sum(p.numel() for p in net.parameters()) == sum(p.numel() for p in ref.parameters())
    randomize(ref, seed=3)
    with torch.no_grad():
        for layer, (m, b) in zip(net.layers, ref.expanded()):
            design = fourier_design(layer)
            target = torch.cat([m.reshape(-1), b]).double().numpy()
            coef, *_ = np.linalg.lstsq(design, target, rcond=None)
            torch.nn.utils.vector_to_parameters(torch.as_tensor(coef), layer.parameters())
        net.norm_weight.copy_(ref.norm.weight)
        net.norm_bias.copy_(ref.norm.bias)
    x = torch.randn(32, obs.size, dtype=torch.float64)
    y_ref = ref.double()(x)
    assert y_ref.abs().max() > 1e-2
    torch.testing.assert_close(net(x), y_ref, atol=1e-6, rtol=1e-5)  # escnn bases are float32
    torch.testing.assert_close(net.export()(x), net(x), atol=1e-12, rtol=1e-12)


@pytest.mark.parametrize("name", ["D4", "O", "I"])
def test_fused_kernels_equal_composite_ops(name, monkeypatch):
    """The hand-written forward/backward (irrep blocks into one buffer, LayerNorm + Tanh) equal the
    composite torch ops used under torch.func, outputs and every gradient, in float64."""
    import agents.equivariant.fourier as fourier_module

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
    monkeypatch.setattr(fourier_module, "_is_plain", lambda *tensors: False)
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
    for G in (egroup.cyclic_group(8), egroup.cyclic_group(3)):  # complex-type irreps
        with pytest.raises(ValueError, match='backend="escnn"'):
            FourierMLP(G, G.trivial_representation, [2], G.trivial_representation)
    C2 = egroup.cyclic_group(2)  # real irreps only: supported
    net = FourierMLP(C2, C2.regular_representation, [2], C2.regular_representation)
    assert max_equivariance_error(net, C2.regular_representation, C2.regular_representation,
                                  torch.randn(4, 2)) < 1e-5
    with pytest.raises(ValueError, match="finite group"):
        O2 = egroup.o2_group()
        FourierMLP(O2, O2.trivial_representation, [2], O2.trivial_representation)
    G, obs, act = setup("D4")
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
