"""The preset records (agents/presets.py): one per name, the only definition, read by the agents, gmdp-bench,
the Makefile's demo and the docs."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

import agents
from agents import presets

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("gmdp_envs", "agents", "benchmarks")


def test_one_record_per_name_with_every_family() -> None:
    assert tuple(presets.PRESETS) == agents.PRESETS == ("paper", "cpu", "demo", "smoke")
    assert presets.DEFAULT_PRESET == agents.DEFAULT_PRESET == "cpu"
    for name, record in presets.PRESETS.items():
        assert record.name == name and presets.get(name) is record
        assert set(record.agents) == set(presets.FAMILIES)
        assert record.steps >= record.evals >= 1 and record.eval_episodes >= 1
    assert presets.get("paper").overrides("tdmpc") == {} == presets.get("paper").overrides("sac")
    with pytest.raises(ValueError, match="unknown preset 'fast'; allowed: paper, cpu, demo, smoke"):
        presets.get("fast")
    with pytest.raises(ValueError, match="unknown config family 'dqn'; allowed: tdmpc, sac"):
        presets.get("cpu").overrides("dqn")
    with pytest.raises(ValueError, match="needs \\['tdmpc', 'sac'\\]"):
        presets.Preset("x", "a record without sac", {"tdmpc": {}}, steps=10, evals=1, eval_episodes=1)


def test_records_cannot_be_changed_by_a_caller() -> None:
    demo = presets.get("demo")
    with pytest.raises(TypeError):
        demo.agents["tdmpc"]["mlp_dim"] = 1  # type: ignore[index]
    got = demo.overrides("tdmpc")
    got["mlp_dim"] = 1  # a copy
    assert demo.overrides("tdmpc")["mlp_dim"] == 64
    with pytest.raises(AttributeError):
        demo.steps = 1  # type: ignore[misc]


@pytest.mark.parametrize("algo", agents.ALGOS)
def test_every_agent_resolves_every_preset_from_its_record(algo: str) -> None:
    family = agents.agent_class(algo).config_class.PRESET_FAMILY
    assert family in presets.FAMILIES
    for name, record in presets.PRESETS.items():
        config = agents.make_config(algo, name)
        assert config.preset == name
        for key, value in record.overrides(family).items():
            assert getattr(config, key) == value, (algo, name, key)


def test_eval_cadence() -> None:
    demo = presets.get("demo")
    assert (demo.steps, demo.eval_every(), demo.eval_episodes) == (15_000, 3_000, 2)
    assert presets.get("cpu").eval_every(50_000) == 5_000 and presets.get("smoke").eval_every(7) == 1


def preset_tables(source: str) -> list[int]:
    """Lines of ``source`` with a dict literal keyed by two or more preset names: a second preset table."""
    names = set(presets.PRESETS)
    return [node.lineno for node in ast.walk(ast.parse(source))
            if isinstance(node, ast.Dict)
            and len(names & {k.value for k in node.keys if isinstance(k, ast.Constant)}) >= 2]


def test_no_module_but_the_record_defines_presets() -> None:
    found = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            rel = str(path.relative_to(ROOT))
            lines = preset_tables(path.read_text())
            records = "Preset(" in path.read_text() and rel != "agents/presets.py"
            if lines or records:
                found[rel] = lines or "Preset("
    assert found == {}


def test_a_second_preset_table_is_found() -> None:
    assert preset_tables('STEPS = {"paper": 500_000, "demo": 12_000}\nx = {"cpu": 1}') == [1]


def test_the_docs_state_the_demo_record() -> None:
    demo = presets.get("demo")
    text = (ROOT / "docs" / "getting-started.md").read_text() + (ROOT / "results" / "README.md").read_text()
    assert re.search(rf"\b{demo.steps // 1000}k environment steps at preset `demo`", text)
    assert re.search(rf"evaluated on {demo.eval_episodes} episodes every {demo.eval_every() // 1000}k steps", text)
    assert f"2 x 2 runs, {demo.steps // 1000}k steps" in text
    assert f"{demo.overrides('tdmpc')['mlp_dim']} wide" in text
    steps = " / ".join(f"{s // 1000}k" for s in range(demo.eval_every(), demo.steps + 1, demo.eval_every()))
    assert f"per-seed returns at {steps} (mean of {demo.eval_episodes} episodes)" in text

