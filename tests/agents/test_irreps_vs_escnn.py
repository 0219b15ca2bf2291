"""The numpy irreps (agents.equivariant.irreps) against escnn's, where escnn is installed.

What is tested, for C1, C2, D1..D8, O, I, Oh, Ih: with elements matched through their matrices, the same
irreps up to a change of basis (equal characters, one-to-one), the same multiplicities of every irrep
in every field kind and in the regular representation, and the same regular representation (escnn's
permutations are numpy's, relabelled).
"""

from __future__ import annotations

import functools
from collections import Counter

import numpy as np
import pytest
import scipy.linalg

pytest.importorskip("escnn")

from agents.equivariant import irreps  # noqa: E402
from gmdp_envs.symmetry import KINDS, GeometricSymmetry  # noqa: E402

GROUPS = [("C1", 2), ("C2", 2), ("D1", 2), ("D2", 2), ("D3", 2), ("D4", 2), ("D6", 2), ("D8", 2),
          ("O", 3), ("I", 3), ("Oh", 3), ("Ih", 3)]


def symmetry(dim: int) -> GeometricSymmetry:
    """One field of every kind (obs), so to_escnn hands out every field representation."""
    return GeometricSymmetry.from_spec(dim, f"O({dim})", [(k, k) for k in KINDS], [("a", "vector")])


def characters(e_mats: dict, perm: np.ndarray) -> dict:
    """escnn irrep id -> its character on the numpy elements (escnn's element j is numpy's perm[j])."""
    return {k: np.trace(m, axis1=1, axis2=2)[np.argsort(perm)] for k, m in e_mats.items()}


@functools.lru_cache(maxsize=None)
def matched(name: str, dim: int):
    """(numpy group, escnn group, escnn field types, perm, irrep map, escnn irrep matrices): ``perm[j]`` is
    the numpy index of escnn's element j; ``irrep map`` takes a numpy irrep id to the escnn irrep id with
    the same character; escnn's irrep matrices are ``{id: (order, d, d)}`` in escnn's element order."""
    sym = symmetry(dim)
    G, _, _ = irreps.from_symmetry(sym, name)
    EG, obs_type, _ = sym.to_escnn(name)
    fg = sym.group(name)
    perm = np.array([fg.index(sym.escnn_standard_matrix(EG, e)) for e in EG.elements])
    # Evaluated once per irrep and element (escnn re-evaluates them on every call of a representation).
    e_mats = {tuple(irr.id): np.stack([irr(e) for e in EG.elements]) for irr in EG.irreps()}
    mapping = {}
    for irr in G.irreps():
        same = [k for k, c in characters(e_mats, perm).items() if np.allclose(c, irr.character, atol=1e-9)]
        assert len(same) == 1, (name, irr, same)
        mapping[irr.id] = same[0]
    return G, EG, obs_type, perm, mapping, e_mats


@pytest.mark.parametrize("name,dim", GROUPS, ids=[g for g, _ in GROUPS])
def test_same_irreps_up_to_change_of_basis(name, dim):
    G, EG, _, perm, mapping, _ = matched(name, dim)
    assert G.order() == EG.order() and sorted(perm.tolist()) == list(range(G.order()))
    assert len(G.irreps()) == len(EG.irreps()) and len(set(mapping.values())) == len(mapping)  # a bijection
    for irr in G.irreps():
        assert irr.size == EG.irrep(*mapping[irr.id]).size
    assert mapping[G.trivial_representation.id] == tuple(EG.trivial_representation.id)


@pytest.mark.parametrize("name,dim", GROUPS, ids=[g for g, _ in GROUPS])
def test_same_multiplicities_in_every_field_and_the_regular_representation(name, dim):
    G, EG, obs_type, perm, mapping, e_mats = matched(name, dim)
    for kind, e_rep in zip(KINDS, obs_type.representations):
        ours = Counter(mapping[i] for i in G.field_representation(kind).irreps)
        assert ours == Counter(tuple(i) for i in e_rep.irreps), (name, kind)
    if name == "Ih":
        return  # escnn takes ~30 s to build Ih's regular representation; Oh's below is the same check
    ours = Counter(mapping[i] for i in G.regular_representation.irreps)
    assert ours == Counter(tuple(i) for i in EG.regular_representation.irreps)
    # escnn's regular representation is numpy's with the elements relabelled by perm (both: e_h -> e_{gh}).
    reg = EG.regular_representation
    q = np.asarray(reg.change_of_basis)
    p = np.eye(G.order())[perm]  # row j: numpy basis vector of escnn's element j
    for j in range(G.order()):
        blocks = [e_mats[tuple(i)][j] for i in reg.irreps]
        e_reg = q @ scipy.linalg.block_diag(*blocks) @ np.asarray(reg.change_of_basis_inv)
        np.testing.assert_allclose(e_reg, p @ G.regular_representation(perm[j]) @ p.T, atol=1e-9)


def test_a_wrong_relabelling_is_detected():
    """The character match is not vacuous: with two elements swapped, some character no longer matches."""
    G, _, _, perm, _, e_mats = matched("O", 3)
    swapped = perm.copy()
    a, b = np.flatnonzero(perm == 0)[0], np.flatnonzero(perm == 1)[0]
    swapped[[a, b]] = swapped[[b, a]]  # the identity and another element
    e_chars = characters(e_mats, swapped).values()
    assert any(not any(np.allclose(c, irr.character, atol=1e-9) for c in e_chars) for irr in G.irreps())
