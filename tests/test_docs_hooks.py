"""The docs site's generated tables (docs/hooks.py) say what the code says, and the site's pages stay in their lanes.

`make docs` (CI) builds the site with ``--strict``; these tests check what the build cannot: that every
``gmdp-bench`` flag is in the CLI reference, that the env tables are the envs' own fields, that every config
field has its one-line description, and that only the results and performance pages carry measurements.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import re
from pathlib import Path

import gymnasium as gym
import pytest

import gmdp_envs

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("docs_hooks", ROOT / "docs" / "hooks.py")
hooks = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(hooks)

PAGES = sorted((ROOT / "docs").rglob("*.md"))
# The pages that may carry measurements (with their command, date and machine): results and performance.
MEASUREMENT_PAGES = {ROOT / "results" / "README.md", *ROOT.glob("results/*/README.md"),
                     ROOT / "benchmarks" / "speed" / "README.md"}


def _rows(table: str) -> list[list[str]]:
    lines = [line for line in table.splitlines() if line.startswith("|")]
    return [[c.strip() for c in line.strip("|").split("|")] for line in lines[2:]]


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_marker_renders(page: Path) -> None:
    text = page.read_text()
    out = hooks.render(text, page.name)
    assert "<!-- gmdp:" not in out
    if "<!-- gmdp:" in text:
        assert out.count("\n|") > text.count("\n|")  # a table came in


def test_an_unknown_marker_fails_the_build() -> None:
    with pytest.raises(ValueError, match="unknown marker gmdp:nope; allowed: env-ids"):
        hooks.render("text\n<!-- gmdp:nope x -->\n", "page.md")


def test_every_gmdp_bench_flag_is_in_the_cli_reference() -> None:
    from benchmarks.cli import build_parser

    reference = hooks.cli()
    names = list(dict(hooks._subcommands(build_parser())))
    assert names == ["list", "run", "status", "plot", "report"]
    for name, sub in hooks._subcommands(build_parser()):
        assert f"### `gmdp-bench {name}`" in reference
        for action in sub._actions:
            for flag in action.option_strings:
                assert f"`{flag}`" in reference, f"gmdp-bench {name} {flag}"


def test_a_missing_flag_is_caught() -> None:
    """Control: an option the parser has but the rows leave out is found missing."""
    parser = argparse.ArgumentParser()
    parser.add_argument("--kept", help="x")
    parser.add_argument("--dropped", help="y")
    rows = [r for r in hooks.cli_options(parser) if "--dropped" not in r[0]]
    assert any("`--kept`" in r[0] for r in rows) and not any("--dropped" in r[0] for r in rows)


@pytest.mark.parametrize("env_id", [*gmdp_envs.ENV_IDS, *gmdp_envs.PARAMETRIC_ENV_IDS])
def test_the_env_field_tables_are_the_envs_fields(env_id: str) -> None:
    obs_table, act_table = hooks.env_fields(env_id).split("**Action**")
    sym = gym.make(env_id).unwrapped.symmetry
    for table, fields in ((obs_table, sym.obs_fields), (act_table, sym.act_fields)):
        want = [[f"{f.start}" if f.size == 1 else f"{f.start}:{f.stop}", f"`{f.name}`", f.kind, hooks.RHO[f.kind]]
                for f in fields]
        assert _rows(table) == want


def test_the_env_id_table_lists_every_id_with_its_groups() -> None:
    rows = {r[0].strip("`"): r for r in _rows(hooks.env_ids())}
    assert set(rows) == {*gmdp_envs.ENV_IDS, *gmdp_envs.PARAMETRIC_ENV_IDS}
    sym = gym.make("GMDP/PointMass3D-1ball-gravity-v0").unwrapped.symmetry
    assert rows["GMDP/PointMass3D-1ball-gravity-v0"][4:6] == ["Cinfv", ", ".join(sym.exact_groups())]
    reacher = _rows(hooks.env_ids("reacher"))
    assert reacher and all("Reacher" in r[0] for r in reacher)


@pytest.mark.parametrize("algo", ["tdmpc", "eq-tdmpc", "sac"])
def test_every_config_field_has_its_description(algo: str) -> None:
    import agents

    rows = _rows(hooks.config(algo))
    cls = agents.agent_class(algo).config_class
    assert [r[0].strip("`") for r in rows] == [f.name for f in dataclasses.fields(cls)]
    assert all(r[3] for r in rows)


@dataclasses.dataclass
class _Undescribed:
    described: int = 1  # a field with its one-line description
    bare: int = 2


def test_a_field_without_a_description_fails() -> None:
    with pytest.raises(ValueError, match="_Undescribed: config fields without a one-line description: bare"):
        hooks.field_descriptions(_Undescribed)


def test_the_preset_table_is_the_records() -> None:
    from agents import presets

    rows = _rows(hooks.presets())
    assert [r[0].strip("`") for r in rows] == list(presets.PRESETS)
    demo = next(r for r in rows if r[0] == "`demo`")
    assert demo[2] == f"{presets.get('demo').steps:,}" and "`mlp_dim=64`" in demo[5]


def test_readme_links_into_docs_become_site_links() -> None:
    text = "[a](docs/agents.md#presets) [b](results/README.md) ![f](results/reference/plots/x.png)"
    assert hooks.relink(text, "index.md") == "[a](agents.md#presets) [b](results/README.md) ![f](results/reference/plots/x.png)"
    assert hooks.relink("[c](../../docs/agents.md)", "benchmarks/speed/README.md") == "[c](../../agents.md)"


# A measurement log: a date or a timing column. A speed-up ratio such as "1.82x" too, except in the README,
# whose headline says where the results and the cost target stand, with a link to the page that measured them.
MEASUREMENT_LOG = re.compile(r"\b20\d\d-\d\d-\d\d\b|\| (?:plan|step|update) ms \|")
RATIO = re.compile(r"\b\d+\.\d+x\b")


@pytest.mark.parametrize("page", [ROOT / "README.md", ROOT / "ARCHITECTURE.md", *PAGES],
                         ids=lambda p: str(p.relative_to(ROOT)))
def test_only_results_and_performance_carry_measurements(page: Path) -> None:
    assert page not in MEASUREMENT_PAGES
    text = page.read_text()
    found = MEASUREMENT_LOG.findall(text) + (RATIO.findall(text) if page.name != "README.md" else [])
    assert not found, f"{page.relative_to(ROOT)}: measurements belong on the results or performance page: {found}"


def test_a_measurement_is_found() -> None:
    text = "an O3 step is 1.82x tdmpc's (2026-12-22)\n| env | plan ms | step ms |"
    assert MEASUREMENT_LOG.findall(text) == ["2026-12-22", "| plan ms |"] and RATIO.findall(text) == ["1.82x"]


def test_architecture_is_reachable() -> None:
    assert "](ARCHITECTURE.md)" in (ROOT / "README.md").read_text()
    assert "ARCHITECTURE.md" in (ROOT / "mkdocs.yml").read_text()
