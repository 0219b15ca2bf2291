"""The escnn view of a Geometric MDP's symmetry: escnn groups, field types and element matrices.

:meth:`GeometricSymmetry.to_escnn <gmdp_envs.symmetry.GeometricSymmetry.to_escnn>` and
:meth:`~gmdp_envs.symmetry.GeometricSymmetry.escnn_standard_matrix` are thin calls into this module.
escnn (the ``gmdp[escnn]`` extra) is imported inside the functions, so this module, like the rest of
:mod:`gmdp_envs`, imports with numpy alone; a missing escnn is a one-line ImportError naming the extra.

Every escnn group handed out is a subgroup of escnn's O(2)/O(3), built together with its inclusion map, so
the matrix of an element is O(d)'s standard representation of its image. Builds are cached by ``(dim,
name)``; escnn's groups are singletons that carry their name, so :func:`escnn_standard_matrix` finds a
group's build again from the group alone.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import numpy as np

from gmdp_envs.point_groups import GROUPS_3D, finite_group, parse_axial_name, parse_planar_name

__all__ = ["field_types", "escnn_standard_matrix"]

# escnn's names of the 3D groups it builds, to ours; 2D names (C{N}, D{N}) are the same in both.
_ESCNN_3D_NAMES = {"Octahedral": "O", "FullOctahedral": "Oh", "Icosahedral": "I", "FullIcosahedral": "Ih"}


class _Build(NamedTuple):
    """One escnn group with what the bridge needs of it."""

    group: Any  # the escnn group (the singleton escnn's factories return)
    reps: dict[str, Any]  # field kind -> escnn representation of ``group``
    standard: Any  # O(dim)'s standard representation (element -> matrix)
    inclusion: Callable[[Any], Any]  # element of ``group`` -> element of escnn's O(dim)


def field_types(dim: int, name: str, obs_kinds: Sequence[str], act_kinds: Sequence[str]) -> tuple[Any, Any, Any]:
    """``(G, obs_type, act_type)``: escnn group ``name`` and field types on ``escnn.gspaces.no_base_space(G)``.

    ``obs_kinds`` and ``act_kinds`` are the field kinds in order (``"scalar"``, ``"pseudoscalar"``,
    ``"vector"``, ``"pseudovector"``); each field gets one representation: O(d)'s trivial, determinant,
    standard and determinant-twisted standard representations restricted to ``G``. So for every element
    ``e`` of ``G``, with ``g = escnn_standard_matrix(G, e)``, the block of a field in
    ``obs_type.representation(e)`` is ``1``, ``det(g)``, ``g`` or ``det(g) g``.

    ``G`` is the escnn singleton of the group: ``C{N}`` -> ``cyclic_group(N)``, ``D{N}`` ->
    ``dihedral_group(N)`` (flip ``y -> -y``), ``O`` -> ``octa_group()``, ``Oh`` -> ``full_octa_group()``,
    ``I`` -> ``ico_group()``, ``Ih`` -> ``full_ico_group()``. An unknown ``name``, ``T``, which escnn
    lacks, and the axial 3D groups (``C{N}``, ``C{N}v``), are a ValueError whether or not escnn is installed. Imports escnn (ImportError naming the
    ``gmdp[escnn]`` extra if missing); the first build of a group may take seconds (escnn caches its bases
    on disk).
    """
    finite_group(name, dim)  # validate dim and name
    _subgroup_id(dim, name)  # refuse T, which escnn lacks, whether or not escnn is installed
    _require_escnn("GeometricSymmetry.to_escnn")
    from escnn import nn  # noqa: PLC0415 - lazy on purpose, see module docstring

    build = _build(dim, name)
    unknown = sorted(set(obs_kinds).union(act_kinds) - set(build.reps))
    if unknown:
        raise ValueError(f"unknown field kind(s) {unknown}; allowed: {list(build.reps)}")
    gspace = _gspace(dim, name)
    obs_type = nn.FieldType(gspace, [build.reps[kind] for kind in obs_kinds])
    act_type = nn.FieldType(gspace, [build.reps[kind] for kind in act_kinds])
    return build.group, obs_type, act_type


def escnn_standard_matrix(group: Any, element: Any) -> np.ndarray:
    """``(dim, dim)`` orthogonal matrix of ``element`` of an escnn group.

    ``group`` is a group returned by :func:`field_types` (``GeometricSymmetry.to_escnn``), or the same
    object from escnn's factories: ``cyclic_group(N)`` (rotations by ``2 pi k / N``), ``dihedral_group(N)``
    (flip ``y -> -y``), ``octa_group()``, ``full_octa_group()``, ``ico_group()``, ``full_ico_group()``.
    """
    name = getattr(group, "name", None)
    dim, our_name = (2, name) if parse_planar_name(name) else (3, _ESCNN_3D_NAMES.get(name))
    # Another escnn group may share a name (e.g. a cyclic group built outside the factories): only the
    # very object of the build has the inclusion map below.
    build = _build(dim, our_name) if our_name is not None else None
    if build is None or build.group is not group:
        raise ValueError(
            f"unknown escnn group {name!r}: allowed are escnn's cyclic_group(N), dihedral_group(N), "
            f"octa_group(), full_octa_group(), ico_group(), full_ico_group() (see GeometricSymmetry.to_escnn)"
        )
    return np.asarray(build.standard(build.inclusion(element)), dtype=np.float64)


def _require_escnn(what: str) -> None:
    """ImportError in one line, naming the extra to install, when escnn is missing."""
    try:
        import escnn  # noqa: F401, PLC0415
    except ImportError:
        raise ImportError(f"{what} needs escnn, which is not installed: pip install 'gmdp[escnn]'") from None


def _quiet_escnn_cache() -> None:
    """Silence escnn's on-disk irrep cache, which prints ``[Memory]... Loading ...`` to stdout on every hit.

    escnn 1.0.11 builds it with joblib ``Memory(verbose=2)`` for the octahedral and icosahedral irreps; a
    verbosity of 0 keeps the cache and drops only those prints.
    """
    from escnn.group.groups import ico, octa  # noqa: PLC0415

    for cached in (octa._build_octa_irrep_picklable, ico._build_ico_irrep_picklable):
        if hasattr(cached, "_verbose"):  # a joblib MemorizedFunc (not a plain function if caching is off)
            cached._verbose = 0


@functools.lru_cache(maxsize=None)
def _parent(dim: int) -> tuple[Any, dict[str, Any]]:
    """escnn's O(dim) and its representations of each field kind, in the standard basis of R^dim."""
    from escnn import group as eg  # noqa: PLC0415

    _quiet_escnn_cache()

    # maximum_frequency 1 suffices: only the trivial, determinant and standard irreps are restricted.
    parent = eg.o2_group(1) if dim == 2 else eg.o3_group(1)
    std = parent.standard_representation()
    if dim == 2:
        # det(g) g = Q g Q^T with Q the rotation by 90 degrees (it commutes with rotations, negates reflections).
        q = np.array([[0.0, -1.0], [1.0, 0.0]])
        pseudo = eg.change_basis(std, q, name="gmdp_pseudovector")
    else:
        # O(3) irrep (0, 1): SO(3)'s l=1 irrep with trivial inversion; same basis change as the standard rep.
        pseudo = eg.change_basis(parent.irrep(0, 1), std.change_of_basis, name="gmdp_pseudovector")
    reps = {
        "scalar": parent.trivial_representation,
        "pseudoscalar": parent.irrep(1, 0),  # the O(d) irrep that is -1 on reflections: the determinant
        "vector": std,
        "pseudovector": pseudo,
    }
    return parent, reps


@functools.lru_cache(maxsize=None)
def _gspace(dim: int, name: str) -> Any:
    from escnn import gspaces  # noqa: PLC0415

    return gspaces.no_base_space(_build(dim, name).group)


def _subgroup_id(dim: int, name: str) -> tuple:
    """escnn's id of the finite group ``name`` as a subgroup of O(dim); ValueError for T."""
    if dim == 2:
        kind, n = parse_planar_name(name)
        # O(2) ids: (None, N) = C_N; (axis, N) = D_N whose reflection axis is at angle axis/2 (0: y -> -y).
        return (None, n) if kind == "C" else (0.0, n)
    if parse_axial_name(name) is not None:
        # escnn's axial subgroups of O(3) are its cyclic_group(N) / dihedral_group(N) singletons, the very
        # objects of the 2D C{N} / D{N}: one escnn group cannot carry both meanings (see D1 below).
        raise ValueError(
            f"the escnn bridge has no axial 3D groups ({name}): escnn's are the same objects as its 2D groups; "
            "use backend='fourier' (C{N}v, C1, C2)"
        )
    if name == "T":
        raise ValueError(
            "escnn 1.0.11 provides no tetrahedral group T (neither O(3) nor its ico/octa subgroups build it); "
            f"use one of {[n for n in GROUPS_3D if n != 'T']} (T is still available as a numpy FiniteGroup)"
        )
    return (name.endswith("h"), "octa" if name.startswith("O") else "ico")


@functools.lru_cache(maxsize=None)
def _build(dim: int, name: str) -> _Build:
    """The escnn group ``name`` with its field representations restricted from O(dim)."""
    from escnn.group import dihedral_group, directsum  # noqa: PLC0415

    parent, parent_reps = _parent(dim)
    std = parent_reps["vector"]
    if dim == 2 and name == "D1":
        # O(2)'s (0., 1) subgroup is escnn's cyclic_group(2) object, the same one as C2 (a rotation by pi):
        # one escnn group cannot carry two meanings, so D1 uses dihedral_group(1) with its own inclusion.
        G = dihedral_group(1)
        triv, sign = G.irrep(0, 0), G.irrep(1, 0)
        reps = {
            "scalar": triv,
            "pseudoscalar": sign,
            "vector": directsum([triv, sign], name="gmdp_vector"),  # the flip is diag(1, -1)
            "pseudovector": directsum([sign, triv], name="gmdp_pseudovector"),  # det(F) F = diag(-1, 1)
        }
        return _Build(G, reps, std, lambda e: parent.element((int(e.value[0]), 0.0)))
    sub_id = _subgroup_id(dim, name)
    G, inclusion, _ = parent.subgroup(sub_id)
    reps = {kind: parent.restrict_representation(sub_id, rep) for kind, rep in parent_reps.items()}
    reps["scalar"] = G.trivial_representation  # the same map, without a needless change of basis
    return _Build(G, reps, std, inclusion)
