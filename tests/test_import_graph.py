"""The packages' imports form no circle, and the layers import downwards only.

Every module of ``gmdp_envs``, ``agents`` and ``benchmarks`` is parsed (not imported) and every import
statement in it counts, wherever it is: at module level, inside functions (lazy imports) or inside
``try`` blocks. An edge goes to the module the statement names (``from a.b import c`` names ``a.b.c`` where
that is a module, else ``a.b``); the parent packages that Python imports first are not edges, since they are
already being imported when a submodule's code runs. Imports through ``importlib`` with a computed name
(the agents' registry) are not seen. The cycle search is the standard library's (``graphlib``).
"""

from __future__ import annotations

import ast
import graphlib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("gmdp_envs", "agents", "benchmarks")  # from the bottom layer up: each may import only those below


def module_files(root: Path, packages: tuple[str, ...]) -> dict[str, Path]:
    """Dotted module name -> file, for every ``.py`` file of ``packages`` under ``root``."""
    mods = {}
    for pkg in packages:
        for path in sorted((root / pkg).rglob("*.py")):
            parts = list(path.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            mods[".".join(parts)] = path
    return mods


def _known(name: str, mods: dict[str, Path]) -> str | None:
    """``name`` or its nearest enclosing module among ``mods`` (``a.b.func`` -> ``a.b``), None outside them."""
    while name and name not in mods:
        name = name.rpartition(".")[0]
    return name or None


def imports_of(name: str, path: Path, mods: dict[str, Path]) -> set[str]:
    """The modules among ``mods`` that module ``name`` (file ``path``) imports, anywhere in its code."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: up (level - 1) packages from this module's package
                base = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                source = ".".join(base + ([node.module] if node.module else []))
            else:
                source = node.module
            # ``from a.b import c``: the submodule a.b.c where there is one, else the module a.b itself.
            targets = [f"{source}.{a.name}" if f"{source}.{a.name}" in mods else source for a in node.names]
        else:
            continue
        found.update(t for t in (_known(t, mods) for t in targets) if t is not None)
    found.discard(name)
    return found


def import_graph(root: Path, packages: tuple[str, ...]) -> dict[str, set[str]]:
    """Module -> the modules of ``packages`` it imports."""
    mods = module_files(root, packages)
    return {name: imports_of(name, path, mods) for name, path in mods.items()}


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import circle of ``graph`` (its first module repeated at the end), or None."""
    try:
        graphlib.TopologicalSorter(graph).prepare()
    except graphlib.CycleError as e:
        return list(e.args[1])
    return None


def upward_imports(graph: dict[str, set[str]], layers: tuple[str, ...]) -> list[tuple[str, str]]:
    """``(module, imported)`` pairs where a module imports a package of a higher layer than its own."""
    rank = {pkg: i for i, pkg in enumerate(layers)}
    top = lambda m: rank[m.split(".")[0]]  # noqa: E731
    return sorted((m, t) for m, targets in graph.items() for t in targets if top(t) > top(m))


@pytest.fixture(scope="module")
def graph() -> dict[str, set[str]]:
    return import_graph(ROOT, PACKAGES)


def test_the_walk_sees_every_module_and_its_lazy_imports(graph: dict[str, set[str]]) -> None:
    # Every package and a deep module are in the graph, and known function-level imports are edges.
    some = {"gmdp_envs", "agents", "benchmarks", "agents.equivariant.fourier_mlp", "benchmarks.speed.env_step"}
    assert some <= set(graph)
    assert "agents.equivariant.fourier_mlp" in graph["agents.equivariant.mlp"]  # inside build_equivariant_mlp
    assert "agents.equivariant.irreps" in graph["agents.equivariant.mlp"]  # relative, inside as_repr


def test_no_import_circle(graph: dict[str, set[str]]) -> None:
    assert find_cycle(graph) is None, " -> ".join(find_cycle(graph))


def test_layers_import_downwards_only(graph: dict[str, set[str]]) -> None:
    # gmdp_envs imports neither agents nor benchmarks; agents does not import benchmarks.
    assert upward_imports(graph, PACKAGES) == []


def test_controls_a_planted_circle_and_an_upward_import_are_found(tmp_path: Path) -> None:
    low, high = tmp_path / "low", tmp_path / "high"
    for pkg in (low, high):
        pkg.mkdir()
        (pkg / "__init__.py").write_text("")
    (low / "a.py").write_text("import os\n\n\ndef f():\n    from . import b\n    return b\n")  # lazy, relative
    (low / "b.py").write_text("from low.c import thing\n")
    (low / "c.py").write_text("try:\n    import low.a as a\nexcept ImportError:\n    a = None\nthing = 1\n")
    (high / "d.py").write_text("import low.b\n")
    planted = import_graph(tmp_path, ("low", "high"))
    cycle = find_cycle(planted)
    assert cycle is not None and cycle[0] == cycle[-1] and set(cycle) == {"low.a", "low.b", "low.c"}
    assert upward_imports(planted, ("low", "high")) == []
    (low / "e.py").write_text("def g():\n    from high import d\n")
    assert upward_imports(import_graph(tmp_path, ("low", "high")), ("low", "high")) == [("low.e", "high.d")]
    (low / "c.py").write_text("thing = 1\n")  # the circle broken
    assert find_cycle(import_graph(tmp_path, ("low", "high"))) is None


def private_imports(root: Path, packages: tuple[str, ...]) -> list[tuple[str, str]]:
    """``(module, name)`` for each ``from M import _name`` in ``packages`` that takes a private name of another
    module (of this project or a third party). A private submodule of one's own package (``from
    gmdp_envs._physics_env import ...`` in gmdp_envs) is the package's own business and does not count."""
    mods = module_files(root, packages)
    found = []
    for name, path in mods.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if not isinstance(node, ast.ImportFrom) or node.module == "__future__":
                continue
            if node.level:
                base = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                source = ".".join(base + ([node.module] if node.module else []))
            else:
                source = node.module or ""
            for alias in node.names:
                own_submodule = f"{source}.{alias.name}" in mods and source.split(".")[0] == name.split(".")[0]
                if alias.name.startswith("_") and not own_submodule:
                    found.append((name, f"{source}.{alias.name}"))
                hidden = [p for p in source.split(".")[1:] if p.startswith("_")]
                if hidden and source.split(".")[0] != name.split(".")[0]:  # a private module of another package
                    found.append((name, f"{source}.{alias.name}"))
    return found


# The one third-party private import, and why: torch's dispatch-mode base class lives in a private module
# (torch.profiler misattributes small CPU ops, see benchmarks/speed/op_profile.py); torch is pinned by the
# Makefile's TORCH_SPEC, and the test below fails naming it if it moves.
PINNED_THIRD_PARTY = [("benchmarks.speed.op_profile", "torch.utils._python_dispatch.TorchDispatchMode")]


def test_no_module_imports_another_modules_private_names() -> None:
    found = private_imports(ROOT, PACKAGES)
    assert [f for f in found if f[1].split(".")[0] in PACKAGES] == []  # of the project: none at all
    assert [f for f in found if f[1].split(".")[0] not in PACKAGES] == PINNED_THIRD_PARTY


def test_the_pinned_third_party_private_names_exist() -> None:
    import importlib

    for _, name in PINNED_THIRD_PARTY:
        module, _, attr = name.rpartition(".")
        assert hasattr(importlib.import_module(module), attr), f"{name} is gone: see {PINNED_THIRD_PARTY}"


def test_control_a_private_import_is_found(tmp_path: Path) -> None:
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "_inner.py").write_text("thing = 1\n_hidden = 2\n")
    (pkg / "a.py").write_text("from pkg._inner import thing\nfrom __future__ import annotations\n")
    assert private_imports(tmp_path, ("pkg",)) == []  # a package's own private module
    (pkg / "b.py").write_text("def f():\n    from pkg._inner import _hidden\n    from torch.utils._x import Mode\n")
    assert private_imports(tmp_path, ("pkg",)) == [("pkg.b", "pkg._inner._hidden"), ("pkg.b", "torch.utils._x.Mode")]
