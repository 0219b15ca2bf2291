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
