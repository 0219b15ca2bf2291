"""mkdocs hooks: the site's generated tables, and the repository files it shows beside ``docs/``.

A page asks for a table with a marker ``<!-- gmdp:NAME ARG ... -->`` on a line of its own; the build replaces
it with what ``GENERATORS[NAME](*ARGS)`` makes from the code (the env ids and fields, the config fields and
presets, the ``gmdp-bench`` options, symmetry gaps), so a table cannot drift from the code. An unknown marker
fails the build. The site's home page is the README, and the files it and the other repository documents
link to (ARCHITECTURE.md, the results and their figures, the speed benchmarks, the examples) are added at
their repository paths, so their relative links work on the site as on GitHub.

Written here rather than with a plugin: mkdocs-gen-files and mkdocs-macros would add a dependency each for
the ~150 lines of table making below, which import the packages directly.
"""

from __future__ import annotations

import argparse
import ast
import contextlib
import dataclasses
import inspect
import io
import posixpath
import re
import shlex
import textwrap
import tokenize
from collections.abc import Callable, Iterator
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LINK = re.compile(r"\]\(([^)\s]+)\)")  # the target of a markdown link or image
MARKER = re.compile(r"^<!-- gmdp:(?P<name>[\w-]+)(?P<args>[^>]*?) -->$", re.M)
RHO = {"scalar": "1", "pseudoscalar": "det(g)", "vector": "g", "pseudovector": "det(g) g"}
# Repository files outside docs/ that the site carries at their own paths (globs relative to the root).
REPO_FILES = ("ARCHITECTURE.md", "CITATION.cff", "LICENSE", "examples/*.py", "benchmarks/speed/README.md",
              "results/**/*.md", "results/**/*.png", "results/**/*.csv", "results/**/run.json")


def _table(header: list[str], rows: list[list[object]]) -> str:
    cells = [[str(c).replace("|", "\\|").replace("\n", " ") for c in row] for row in rows]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return "\n".join(lines + ["| " + " | ".join(row) + " |" for row in cells])


# --- environments ----------------------------------------------------------------------------------------

def _env(env_id: str):  # noqa: ANN202 - a gymnasium env
    import gymnasium as gym

    import gmdp_envs  # noqa: F401 - registers the ids

    return gym.make(env_id).unwrapped


def env_ids(module: str = "") -> str:
    """Every registered GMDP id (of the env module ``module``, e.g. ``reacher``): dims and groups."""
    import gymnasium as gym

    import gmdp_envs

    rows = []
    for env_id in (*gmdp_envs.ENV_IDS, *gmdp_envs.PARAMETRIC_ENV_IDS):
        if module and gym.spec(env_id).entry_point.split(":")[0] != f"gmdp_envs.{module}":
            continue
        env = _env(env_id)
        sym = env.symmetry
        kwargs = ", ".join(f"{k}={v!r}" for k, v in gym.spec(env_id).kwargs.items())
        rows.append([f"`{env_id}`", kwargs or "-", sym.obs_dim, sym.act_dim, sym.exact_group or "-",
                     ", ".join(sym.exact_groups()) or "-", ", ".join(sym.continuous_groups()) or "-"])
        env.close()
    if not rows:
        raise ValueError(f"env-ids: no GMDP id is registered from gmdp_envs.{module}")
    return _table(["id", "gym.make kwargs", "obs dim", "act dim", "exact group", "exact finite groups",
                   "continuous groups"], rows)


def env_fields(env_id: str) -> str:
    """The observation and action fields of ``env_id``, with the block each takes in rho(g)."""
    env = _env(env_id)
    out = []
    for title, fields in (("Observation", env.symmetry.obs_fields), ("Action", env.symmetry.act_fields)):
        rows = [[f"{f.start}" if f.size == 1 else f"{f.start}:{f.stop}", f"`{f.name}`", f.kind, RHO[f.kind]]
                for f in fields]
        out.append(f"**{title}** ({fields[-1].stop} entries)\n\n" + _table(["entries", "field", "kind", "rho(g)"], rows))
    env.close()
    return "\n\n".join(out)


def gap_table(*argv: str) -> str:
    """``python -m gmdp_envs.gap_table ARGV``'s markdown table, with that command above it."""
    from gmdp_envs import gap_table as gap

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        gap.main(list(argv))
    command = "python -m gmdp_envs.gap_table " + shlex.join(argv)
    return f"```bash\n{command}\n```\n\n{buf.getvalue().strip()}"


# --- agents ----------------------------------------------------------------------------------------------

def field_descriptions(cls: type) -> dict[str, str]:
    """Each dataclass field of ``cls`` (its bases' first) -> the comment that ends its line in the source."""
    out: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass) or klass.__module__ == "builtins":
            continue
        source = textwrap.dedent(inspect.getsource(klass))
        comments = {tok.start[0]: tok.string.lstrip("#").strip()
                    for tok in tokenize.generate_tokens(io.StringIO(source).readline) if tok.type == tokenize.COMMENT}
        body = ast.parse(source).body[0].body
        for node in body:
            if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
                out[node.target.id] = comments.get(node.end_lineno, "")
    names = {f.name for f in dataclasses.fields(cls)}
    missing = sorted(n for n in names if not out.get(n))
    if missing:
        raise ValueError(f"{cls.__name__}: config fields without a one-line description: {', '.join(missing)}")
    return {n: d for n, d in out.items() if n in names}


def config(algo: str) -> str:
    """Every config field of agent ``algo``: type, published default (preset paper), description."""
    import agents

    cls = agents.agent_class(algo).config_class
    described = field_descriptions(cls)
    rows = [[f"`{f.name}`", getattr(f.type, "__name__", f.type), f"`{f.default!r}`", described[f.name]]
            for f in dataclasses.fields(cls)]
    return _table(["field", "type", "default (paper)", "description"], rows)


def presets() -> str:
    """Every preset: what it is for, its run defaults and its overrides per config family."""
    from agents import presets as p

    rows = [[f"`{r.name}`", r.about, f"{r.steps:,}", f"{r.evals} (every {r.eval_every():,})", r.eval_episodes,
             *(", ".join(f"`{k}={v}`" for k, v in r.agents[fam].items()) or "-" for fam in p.FAMILIES)]
            for r in p.PRESETS.values()]
    return _table(["preset", "for", "steps", "evaluations", "episodes each",
                   *(f"{fam} overrides" for fam in p.FAMILIES)], rows)


# --- gmdp-bench -------------------------------------------------------------------------------------------

def _subcommands(parser: argparse.ArgumentParser) -> Iterator[tuple[str, argparse.ArgumentParser]]:
    # argparse has no public accessor for its subparsers; _SubParsersAction.choices is what its help uses.
    for action in parser._actions:  # noqa: SLF001
        if isinstance(action, argparse._SubParsersAction):  # noqa: SLF001
            yield from action.choices.items()


def cli_options(parser: argparse.ArgumentParser) -> list[list[str]]:
    """One row per argument of ``parser``: the flags (or name), the value it takes, its default and help."""
    rows = []
    for a in parser._actions:  # noqa: SLF001
        if isinstance(a, argparse._SubParsersAction):  # noqa: SLF001
            continue
        flags = ", ".join(f"`{s}`" for s in a.option_strings) or f"`{a.metavar or a.dest}`"
        takes = ("one of " + ", ".join(a.choices)) if a.choices else (
            "" if a.nargs == 0 else (a.metavar or a.dest.upper()))
        default = "required" if a.required else ("-" if a.default in (None, [], argparse.SUPPRESS) else f"`{a.default}`")
        rows.append([flags, takes, default, (a.help or "").replace("%%", "%")])
    return rows


def cli() -> str:
    """The reference of every ``gmdp-bench`` subcommand, from its parser."""
    from benchmarks.cli import build_parser

    out = []
    for name, sub in _subcommands(build_parser()):
        usage = sub.format_usage().removeprefix("usage: ").strip()
        part = [f"### `gmdp-bench {name}`", sub.description or "", f"```text\n{usage}\n```",
                _table(["argument", "takes", "default", "what it does"], cli_options(sub))]
        if sub.epilog:
            part.append(f"```text\n{sub.epilog.strip()}\n```")
        out.append("\n\n".join(p for p in part if p))
    return "\n\n".join(out)


GENERATORS: dict[str, Callable[..., str]] = {"env-ids": env_ids, "env-fields": env_fields, "gap-table": gap_table,
                                              "config": config, "presets": presets, "cli": cli}


def render(markdown: str, where: str = "page") -> str:
    """``markdown`` with every ``<!-- gmdp:NAME ARGS -->`` marker replaced by its generated table."""
    def one(m: re.Match) -> str:
        name = m["name"]
        if name not in GENERATORS:
            raise ValueError(f"{where}: unknown marker gmdp:{name}; allowed: {', '.join(GENERATORS)}")
        return GENERATORS[name](*shlex.split(m["args"]))

    return MARKER.sub(one, markdown)


# --- mkdocs events ---------------------------------------------------------------------------------------

def on_files(files, config):  # noqa: ANN001, ANN201 - mkdocs' hook signature
    """Add the README as the home page and the repository files the documents link to."""
    from mkdocs.structure.files import File, InclusionLevel

    site = config["site_dir"]
    files.append(File.generated(config, "index.md", abs_src_path=str(ROOT / "README.md")))
    for pattern in REPO_FILES:
        for path in sorted(ROOT.glob(pattern)):
            rel = path.relative_to(ROOT).as_posix()
            if files.get_file_from_path(rel) is None:
                f = File(rel, src_dir=str(ROOT), dest_dir=site, use_directory_urls=config["use_directory_urls"])
                if f.is_documentation_page():
                    f.inclusion = InclusionLevel.NOT_IN_NAV
                files.append(f)
    return files


def relink(markdown: str, src_uri: str) -> str:
    """A repository document's relative links into ``docs/``, made relative to its place on the site."""
    base = posixpath.dirname(src_uri)

    def one(m: re.Match) -> str:
        path, sep, anchor = m[1].partition("#")
        if not path or re.match(r"[a-z]+:", path):
            return m[0]
        resolved = posixpath.normpath(posixpath.join(base, path))
        if not resolved.startswith("docs/"):
            return m[0]
        return f"]({posixpath.relpath(resolved.removeprefix('docs/'), base or '.')}{sep}{anchor})"

    return LINK.sub(one, markdown)


def on_page_markdown(markdown, page, config, files):  # noqa: ANN001, ANN201, ARG001 - mkdocs' hook signature
    """The generated tables; a repository document's links into docs/ point at the site's own pages."""
    if page.file.src_uri == "index.md" or not Path(page.file.abs_src_path).is_relative_to(ROOT / "docs"):
        markdown = relink(markdown, page.file.src_uri)
    return render(markdown, page.file.src_uri)
