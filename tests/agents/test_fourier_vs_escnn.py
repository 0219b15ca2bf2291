"""The fourier backend (numpy groups) against escnn's layers, where escnn is installed.

Both act on the same flat field layout; regular fields are indexed by group elements, which the two
number differently: escnn's matrices are compared after relabelling the elements (matched through their
orthogonal matrices). What is tested: the same parameter count and the same span of linear maps as
escnn's ``nn.Linear`` (both directions, by least squares), the same initialization distribution
(escnn's generalized He init: the two parametrizations differ by an orthogonal map), and equality of
whole networks with EscnnMLP after copying fitted weights.
"""

from __future__ import annotations

import contextlib
import functools

import numpy as np
import pytest
import scipy.linalg
import torch

escnn = pytest.importorskip("escnn")
from escnn import gspaces  # noqa: E402
from escnn import nn as enn  # noqa: E402
from escnn.nn.init import _generalized_he_init_variances  # noqa: E402

from agents.equivariant import irreps  # noqa: E402
from agents.equivariant.fourier_mlp import FourierLinear, FourierMLP  # noqa: E402
from tests.agents.test_fourier import float64, randomize, rotated, symmetry  # noqa: E402

GROUPS = ("D4", "D8", "O", "I", "Oh")


@functools.lru_cache(maxsize=None)
def setup(name: str):
    """Both sides for the layout of ``test_fourier.symmetry``: (numpy (G, obs, act), escnn (G, obs, act), perm),
    ``perm[j]`` the numpy index of escnn's element j."""
    sym = symmetry(name)
    G, obs, act = irreps.from_symmetry(sym, name)
    EG, obs_t, act_t = sym.to_escnn(name)
    fg = sym.group(name)
    perm = np.array([fg.index(sym.escnn_standard_matrix(EG, e)) for e in EG.elements])
    return (G, irreps.directsum(obs), irreps.directsum(act)), (EG, obs_t.representation, act_t.representation), perm


def escnn_rotated(rep, seed: int):
    """escnn's ``rep`` in the same random basis as ``test_fourier.rotated(numpy rep, seed)``."""
    name = f"{rep.name}_rot{seed}"
    if name in rep.group.representations:
        return rep.group.representations[name]
    q, _ = np.linalg.qr(np.random.default_rng(seed).standard_normal((rep.size, rep.size)))
    return escnn.group.Representation(rep.group, name, list(rep.irreps), q @ rep.change_of_basis)


def escnn_directsum(reps):
    """escnn's directsum, reusing the representation if it exists (escnn forbids duplicate names)."""
    name = "_".join(f"[{r.name}]" for r in reps)
    return reps[0].group.representations.get(name) or escnn.group.directsum(reps, name=name)


def relabel(parts, perm: np.ndarray) -> np.ndarray:
    """Orthogonal P mapping escnn's basis of a side to numpy's: ``parts`` lists ("flat", size) (a field
    layout, the same in both) and ("regular", n_fields) (entries relabelled by ``perm`` within each field)."""
    blocks = []
    for kind, n in parts:
        blocks += [np.eye(len(perm))[:, perm]] * n if kind == "regular" else [np.eye(n)]
    return scipy.linalg.block_diag(*blocks)


def layer_cases(name):
    """(numpy in, numpy out, escnn in, escnn out, P_in, P_out) per case: int sides are regular fields."""
    (G, obs, act), (EG, e_obs, e_act), perm = setup(name)
    reg, e_reg = G.regular_representation, EG.regular_representation
    triv, e_triv = G.trivial_representation, EG.trivial_representation
    cases = [  # in -> regular, regular -> regular, regular -> out (with a trivial part)
        (rotated(obs, 3), 2, escnn_rotated(e_obs, 3), 2, [("flat", obs.size)], [("regular", 2)]),
        (2, 1, 2, 1, [("regular", 2)], [("regular", 1)]),
        (2, irreps.directsum([act, triv]), 2, escnn_directsum([e_act, e_triv]), [("regular", 2)],
         [("flat", act.size + 1)]),
    ]
    if G.order() <= 24:  # the segment logic is group-independent; skip the slow escnn bases of I, Oh
        # mixed sides: regular fields inside a direct sum are computed as regular segments
        cases.append((irreps.directsum([act, reg, triv]), irreps.directsum([reg, act]),
                      escnn_directsum([e_act, e_reg, e_triv]), escnn_directsum([e_reg, e_act]),
                      [("flat", act.size), ("regular", 1), ("flat", 1)], [("regular", 1), ("flat", act.size)]))
    return [(a, b, c, d, relabel(pi, perm), relabel(po, perm)) for a, b, c, d, pi, po in cases]


def escnn_linear(EG, in_side, out_side):
    """escnn nn.Linear between two sides (a Representation, or an int: that many regular fields)."""
    gs = gspaces.no_base_space(EG)

    def ftype(side):
        return enn.FieldType(gs, [EG.regular_representation] * side if isinstance(side, int) else [side])
    return enn.Linear(ftype(in_side), ftype(out_side), bias=True)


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


def to_numpy_basis(m: np.ndarray, b: np.ndarray, p_in: np.ndarray, p_out: np.ndarray) -> np.ndarray:
    """An escnn (matrix, bias) in numpy's bases, flattened like a design column."""
    return np.concatenate([(p_out @ m @ p_in.T).reshape(-1), p_out @ b])


def escnn_design(lin, p_in: np.ndarray, p_out: np.ndarray) -> np.ndarray:
    cols = []
    with torch.no_grad():
        w0, b0 = lin.weights.clone(), lin.bias.clone()
        for p in (lin.weights, lin.bias):
            p.zero_()
        for p in (lin.weights, lin.bias):
            for k in range(p.numel()):
                p[k] = 1.0
                m, b = (t.double().numpy() for t in lin.expand_parameters())
                cols.append(to_numpy_basis(m, b, p_in, p_out))
                p[k] = 0.0
        lin.weights.copy_(w0)
        lin.bias.copy_(b0)
    return np.stack(cols, axis=1)


def relative_residual(design: np.ndarray, target: np.ndarray) -> float:
    coef, *_ = np.linalg.lstsq(design, target, rcond=None)
    return float(np.linalg.norm(design @ coef - target) / np.linalg.norm(target))


@pytest.mark.parametrize("name", GROUPS)
def test_same_span_and_count_as_escnn_linear(name):
    G, EG = setup(name)[0][0], setup(name)[1][0]
    for n_in, n_out, e_in, e_out, p_in, p_out in layer_cases(name):
        lin = escnn_linear(EG, e_in, e_out)
        with float64():
            four = FourierLinear(G, n_in, n_out)
        n_escnn = lin.weights.numel() + lin.bias.numel()
        assert four.n_params == n_escnn
        d_four, d_escnn = fourier_design(four), escnn_design(lin, p_in, p_out)
        # No redundant parameters on either side, so equal spans <=> mutual fits.
        assert np.linalg.matrix_rank(d_four) == n_escnn == np.linalg.matrix_rank(d_escnn)
        randomize(lin, seed=1)
        randomize(four, seed=2)
        with torch.no_grad():
            target_escnn = to_numpy_basis(*(t.double().numpy() for t in lin.expand_parameters()), p_in, p_out)
            m4, b4 = four.expanded()
        target_four = torch.cat([m4.reshape(-1), b4]).numpy()
        assert relative_residual(d_four, target_escnn) < 1e-5, ("escnn -> fourier", name)
        assert relative_residual(d_escnn, target_four) < 1e-5, ("fourier -> escnn", name)
        # A matrix outside the equivariant space is not fitted (the test can fail).
        junk = np.random.default_rng(0).standard_normal(d_four.shape[0])
        assert relative_residual(d_four, junk) > 0.1
    # With two elements' labels swapped, escnn's regular -> regular maps leave the span (the relabelling matters).
    perm = setup(name)[2]
    wrong = perm.copy()
    a, b = np.flatnonzero(perm == 1)[0], np.flatnonzero(perm == 2)[0]
    wrong[[a, b]] = wrong[[b, a]]
    lin = escnn_linear(EG, 2, 1)
    with float64():
        four = FourierLinear(G, 2, 1)
    d_wrong = escnn_design(lin, relabel([("regular", 2)], wrong), relabel([("regular", 1)], wrong))
    mix = np.random.default_rng(1).standard_normal(d_wrong.shape[1])
    assert relative_residual(fourier_design(four), d_wrong @ mix) > 1e-2


@pytest.mark.parametrize("name", ["D8", "O"])
def test_init_distribution_equals_escnn_generalized_he(name):
    """Weights ~ N(0, init_std^2) give the same distribution of matrices as escnn's generalized He init:
    with A = design * std (per parameter), A_fourier = A_escnn U for an orthogonal U."""
    G, EG = setup(name)[0][0], setup(name)[1][0]
    for n_in, n_out, e_in, e_out, p_in, p_out in layer_cases(name):
        lin = escnn_linear(EG, e_in, e_out)
        with float64():
            four = FourierLinear(G, n_in, n_out)
        nw = four.weight.numel()
        a_four = fourier_design(four)[:, :nw] * four.init_std().numpy()
        # escnn's generalized_he_init draws weights as randn * this (a std despite the function's name)
        escnn_std = _generalized_he_init_variances(lin.basisexpansion).double().numpy()
        a_escnn = escnn_design(lin, p_in, p_out)[:, : lin.weights.numel()] * escnn_std
        u, *_ = np.linalg.lstsq(a_escnn, a_four, rcond=None)
        np.testing.assert_allclose(a_escnn @ u, a_four, atol=1e-5)  # escnn's bases are float32
        np.testing.assert_allclose(u.T @ u, np.eye(nw), atol=1e-4)
        # Control: a std off by 2x on one irrep's block is detected.
        a_bad = a_four.copy()
        a_bad[:, : four.layout.w_sizes[0]] *= 2.0  # the first block
        u_bad, *_ = np.linalg.lstsq(a_escnn, a_bad, rcond=None)
        assert np.abs(u_bad.T @ u_bad - np.eye(nw)).max() > 0.5
        assert torch.all(four.bias == 0)


@pytest.mark.parametrize("name", ["D4", "O"])
def test_whole_network_equals_escnn_mlp_after_fitting(name):
    """The same function class as EscnnMLP, LayerNorm + Tanh trunk included."""
    from agents.equivariant.escnn_mlp import EscnnMLP

    (G, obs, act), (EG, e_obs, e_act), perm = setup(name)
    hidden = [2, 3]
    with private_escnn_bases():  # it is cast to float64 below
        ref = EscnnMLP(EG, e_obs, hidden, escnn_directsum([e_act, EG.trivial_representation]),
                       first_layer_norm_tanh=True)
    with float64():
        net = FourierMLP(G, obs, hidden, irreps.directsum([act, G.trivial_representation]), first_layer_norm_tanh=True)
    assert sum(p.numel() for p in net.parameters()) == sum(p.numel() for p in ref.parameters())
    randomize(ref, seed=3)
    sides = [[("flat", obs.size)], [("regular", hidden[0])], [("regular", hidden[1])], [("flat", act.size + 1)]]
    with torch.no_grad():
        for i, (layer, (m, b)) in enumerate(zip(net.layers, ref.expanded())):
            target = to_numpy_basis(m.double().numpy(), b.double().numpy(), relabel(sides[i], perm),
                                    relabel(sides[i + 1], perm))
            coef, *_ = np.linalg.lstsq(fourier_design(layer), target, rcond=None)
            torch.nn.utils.vector_to_parameters(torch.as_tensor(coef), layer.parameters())
        net.norm_weight.copy_(ref.norm.weight)
        net.norm_bias.copy_(ref.norm.bias)
    x = torch.randn(32, obs.size, dtype=torch.float64)
    y_ref = ref.double()(x)
    assert y_ref.abs().max() > 1e-2
    torch.testing.assert_close(net(x), y_ref, atol=1e-6, rtol=1e-5)  # escnn bases are float32
    torch.testing.assert_close(net.export()(x), net(x), atol=1e-12, rtol=1e-12)
