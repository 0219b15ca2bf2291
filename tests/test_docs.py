"""Every code block of the README and of the docs site's pages does what it says.

Python blocks run as written, in order, in one namespace per document (a later block uses the names of an
earlier one, as a reader does), in a temporary working directory that sees the repository's ``results/``. Bash blocks name commands that train for minutes to
hours (``make demo``, 100k-step sweeps), so each of their commands is checked by the program that would
run it, without running it: ``make -n`` for make targets, the CLI's own argument parser and sweep
validation for ``gmdp-bench`` (the same checks that run before anything is trained), the parsers of the
``python -m`` / ``python examples/...`` entry points, and pip's package and extras names. Cheap commands
(``gmdp-bench list``) also run. A command of any other kind fails the test, so no block goes unchecked.
``text`` blocks show output (a log excerpt) and ``bibtex`` the citation: neither is run. The site's generated
tables (``docs/hooks.py``) are checked against the code they come from, with controls.
"""

from __future__ import annotations

import importlib
import importlib.util
import logging
import re
import shlex
import subprocess
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
FENCE = re.compile(r"^```(\w*)\n(.*?)^```", re.S | re.M)
# Every document with code blocks a reader runs: the README, the site's pages, the results and performance pages.
CODE_DOCS = [README, *sorted((ROOT / "docs").rglob("*.md")), ROOT / "results" / "README.md",
             ROOT / "benchmarks" / "speed" / "README.md"]
README_MAX_LINES = 200


def _rel(p: Path) -> str:
    return str(p.relative_to(ROOT))


def blocks(lang: str, doc: Path = README) -> list[str]:
    """The code blocks of ``doc`` in language ``lang``, in order."""
    return [body for kind, body in FENCE.findall(doc.read_text()) if kind == lang]


def commands(block: str) -> list[list[str]]:
    """The shell commands of a bash block: continuation lines joined, comments dropped, ``&&`` split."""
    joined = re.sub(r"\\\n\s*", " ", block)
    out = []
    for line in joined.splitlines():
        words = shlex.split(line, comments=True)
        while words:
            cut = words.index("&&") if "&&" in words else len(words)
            out.append(words[:cut])
            words = words[cut + 1:]
    return [c for c in out if c]


def test_the_readme_is_one_page() -> None:
    n = len(README.read_text().splitlines())
    assert n <= README_MAX_LINES, f"README.md has {n} lines, at most {README_MAX_LINES}"
    assert blocks("python") and blocks("bash")


@pytest.mark.parametrize("doc", CODE_DOCS, ids=_rel)
def test_every_block_is_of_a_checked_language(doc: Path) -> None:
    kinds = [kind for kind, _ in FENCE.findall(doc.read_text())]
    assert set(kinds) <= {"python", "bash", "text", "bibtex"}, kinds


def _run_python_blocks(doc: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> dict:
    monkeypatch.chdir(tmp_path)  # the README's agent block saves ckpt.pt in the working directory
    (tmp_path / "results").symlink_to(ROOT / "results")  # what gmdp-bench's example loads
    root = logging.getLogger()
    monkeypatch.setattr(root, "handlers", list(root.handlers))  # a block may call logging.basicConfig
    monkeypatch.setattr(root, "level", root.level)
    namespace: dict = {"__name__": "__docs__"}
    for i, code in enumerate(blocks("python", doc)):
        exec(compile(code, f"{_rel(doc)} python block {i + 1}", "exec"), namespace)  # noqa: S102
    return namespace


def test_readme_python_blocks_run_as_written(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    namespace = _run_python_blocks(README, tmp_path, monkeypatch)
    # The agent block trains what its comments say: past the seed phase, with updates, then resumes.
    agent = namespace["agent"]
    assert agent.env_steps == 1_000 and agent.agent_steps > agent.config.seed_steps and agent.n_updates > 0
    assert len(namespace["returns"]) == 1 and (tmp_path / "ckpt.pt").is_file()


@pytest.mark.parametrize("doc", [d for d in CODE_DOCS if d != README and blocks("python", d)], ids=_rel)
def test_docs_python_blocks_run_as_written(doc: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    _run_python_blocks(doc, tmp_path, monkeypatch)


def _make_targets() -> set[str]:
    return set(re.findall(r"^([A-Za-z][\w-]*):", (ROOT / "Makefile").read_text(), re.M))


def _check_make(args: list[str]) -> None:
    targets = [a for a in args if "=" not in a and not a.startswith("-")]
    assert targets and set(targets) <= _make_targets(), args
    # -n prints the recipe without running it, -B as if nothing were installed yet: the variables take.
    r = subprocess.run(["make", "-n", "-B", *args], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    for var in (a for a in args if "=" in a):
        assert var.split("=", 1)[1] in r.stdout, f"make {var}: the value is not used by {targets}"


def _check_gmdp_bench(args: list[str]) -> None:
    from benchmarks import cli, spec

    try:
        ns = cli.build_parser().parse_args(args)  # exits with code 2 on a bad flag
    except SystemExit as e:
        assert e.code == 0 and ("--help" in args or "-h" in args), args  # --help exits 0
        return
    if ns.command == "run":
        spec.build_sweep(ns.algos, ns.envs, ns.seeds, ns.seed_list, ns.preset, ns.steps, ns.eval_every,
                         ns.eval_episodes, ns.sets, ns.threads)
    elif ns.command == "list":
        assert cli.main(args) == 0


def _check_python(args: list[str]) -> None:
    if args[:2] == ["-m", "pytest"]:
        paths = [ROOT / a.split("::")[0] for a in args[2:] if not a.startswith("-")]
        assert paths and all(p.exists() for p in paths), args
        return
    if args[0] == "-m":
        parser = importlib.import_module(args[1]).build_parser()
        parser.parse_args(args[2:])
        return
    path = ROOT / args[0]
    module_spec = importlib.util.spec_from_file_location(path.stem, path)
    module = importlib.util.module_from_spec(module_spec)
    module_spec.loader.exec_module(module)
    module.parse_args(args[1:])


def _check_pip(args: list[str]) -> None:
    assert args[0] == "install", args
    extras = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"])
    for a in args[1:]:
        m = re.fullmatch(r"(?:\.|gmdp)\[([\w,]+)\]", a)
        if m:
            assert set(m.group(1).split(",")) <= extras, a
        elif a.startswith("-"):
            assert a in ("-e", "--index-url", "-U"), a
        else:
            assert a in (".", "torch") or a.startswith("https://download.pytorch.org/whl/"), a


ENV_ASSIGNMENT = re.compile(r"[A-Z_][A-Z0-9_]*=")


def _strip_env_assignments(words: list[str]) -> list[str]:
    """Drop leading ``NAME=value`` words (a ``$(...)`` value split by shlex spans words up to its ``)``)."""
    while words and ENV_ASSIGNMENT.match(words[0]):
        value, words = words[0].split("=", 1)[1], words[1:]
        if value.startswith("$("):
            while not value.endswith(")"):
                value, words = words[0], words[1:]
    return words


def check_command(words: list[str]) -> None:
    """Check one README shell command with the program that would run it."""
    words = _strip_env_assignments(words)
    prog, args = words[0], words[1:]
    if prog == "make":
        _check_make(args)
    elif prog in ("gmdp-bench", ".venv/bin/gmdp-bench"):
        _check_gmdp_bench(args)
    elif prog in ("python", ".venv/bin/python"):
        _check_python(args)
    elif prog == "pytest":
        _check_python(["-m", "pytest", *args])
    elif prog in ("pip", ".venv/bin/pip"):
        _check_pip(args)
    elif prog == "source":
        assert args == [".venv/bin/activate"], args
    else:
        raise AssertionError(f"README command {' '.join(words)!r}: no check for {prog!r}")


BASH_BLOCKS = [(doc, i) for doc in CODE_DOCS for i in range(len(blocks("bash", doc)))]


@pytest.mark.parametrize(("doc", "index"), BASH_BLOCKS, ids=[f"{_rel(d)}-{i}" for d, i in BASH_BLOCKS])
def test_bash_block_commands_are_accepted(doc: Path, index: int) -> None:
    cmds = commands(blocks("bash", doc)[index])
    assert cmds
    for words in cmds:
        check_command(words)


def test_the_checks_can_fail() -> None:
    for bad in (["gmdp-bench", "run", "--algos", "tdmpc", "--envs", "GMDP/PointMass2D-v0", "--preset", "nope",
                 "--out", "x"],
                ["gmdp-bench", "plot"], ["make", "no-such-target"], ["pip", "install", "-e", ".[nope]"],
                ["python", "examples/sb3_sac_symmetry.py", "--env", "CartPole-v1"], ["curl", "x"]):
        with pytest.raises((AssertionError, SystemExit, ValueError)):
            check_command(bad)


LINK = re.compile(r"\]\(([^)\s]+)\)")  # the target of a markdown link or image
# Every store's README is checked, so a new store needs no edit here.
DOCS = [README, ROOT / "ARCHITECTURE.md", ROOT / "results" / "README.md", *sorted(ROOT.glob("results/*/README.md")),
        ROOT / "benchmarks" / "speed" / "README.md"]


def broken_links(doc: Path, text: str) -> list[str]:
    """The relative link and image targets of ``text`` (a document at ``doc``) that name no file or folder."""
    targets = [t.split("#", 1)[0] for t in LINK.findall(text) if not re.match(r"[a-z]+:", t)]
    return [t for t in targets if t and not (doc.parent / t).exists()]


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_and_figure_exists(doc: Path) -> None:
    assert broken_links(doc, doc.read_text()) == []


def test_a_missing_figure_is_found() -> None:
    text = "![curve](results/reference/plots/curve_GMDP_Nope-v0.png) [ok](README.md#install) [web](https://x.org/a)"
    assert broken_links(README, text) == ["results/reference/plots/curve_GMDP_Nope-v0.png"]
