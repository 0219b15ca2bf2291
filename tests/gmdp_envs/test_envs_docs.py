"""Every env class documents itself in Gymnasium's sections, and its tables say what the env declares.

The field tables of the Action Space and Observation Space sections (entries, field, kind, rho(g)) must be
the env's own `symmetry` fields, and the Arguments table its constructor's parameters.
"""

from __future__ import annotations

import inspect
import re

import gymnasium as gym
import pytest

import gmdp_envs

SECTIONS = ["## Description", "## Action Space", "## Observation Space", "## Rewards", "## Starting State",
            "## Episode End", "## Arguments", "## Version History"]
# The block of each field kind in rho(g), as in gmdp_envs.symmetry's table.
RHO = {"scalar": "1", "pseudoscalar": "det(g)", "vector": "g", "pseudovector": "det(g) g"}
IDS = [*gmdp_envs.ENV_IDS, *gmdp_envs.PARAMETRIC_ENV_IDS]


def _section(doc: str, title: str) -> str:
    start = doc.index(title) + len(title)
    following = [doc.index(t, start) for t in SECTIONS if t in doc[start:]]
    return doc[start:min(following, default=len(doc))]


def _table(text: str) -> list[dict[str, str]]:
    """The rows of the one markdown table in ``text``, as header -> cell."""
    lines = [line.strip() for line in text.splitlines() if line.strip().startswith("|")]
    cells = [[c.strip() for c in line.strip("|").split("|")] for line in lines]
    header, rows = cells[0], cells[2:]
    assert set(lines[1]) <= set("|- "), lines[1]
    return [dict(zip(header, r, strict=True)) for r in rows]


def _entries(num: str, i: int) -> tuple[int, int]:
    """``"0:2"`` -> (0, 2), ``"3"`` -> (3, 4), ``"6i+3 : 6i+6"`` -> (6i+3, 6i+6) for ball ``i``."""
    ends = []
    for expr in num.split(":"):
        m = re.fullmatch(r"(?:(\d+)i)?\s*\+?\s*(\d*)", expr.strip())
        assert m and expr.strip(), f"not an entry range: {num!r}"
        ends.append(int(m[1] or 0) * i + int(m[2] or 0))
    return (ends[0], ends[0] + 1) if len(ends) == 1 else (ends[0], ends[1])


def _documented_fields(section: str, n_copies: int) -> list[tuple[str, str, int, int]]:
    """(name, kind, start, stop) of every field in a section's table; ``{i}`` rows expanded per ball."""
    fields = []
    for row in _table(section):
        assert row["rho(g)"] == RHO[row["Kind"]], row
        name = row["Field"].strip("`")
        for i in range(n_copies if "{i}" in name else 1):
            fields.append((name.format(i=i), row["Kind"], *_entries(row["Num"], i)))
    return sorted(fields, key=lambda f: f[2])


@pytest.mark.parametrize("env_id", IDS)
def test_class_docstring_has_gymnasiums_sections_and_the_declared_fields(env_id: str) -> None:
    env = gym.make(env_id).unwrapped
    doc = inspect.getdoc(type(env))
    positions = [doc.find(t) for t in SECTIONS]
    assert all(p >= 0 for p in positions) and positions == sorted(positions), dict(zip(SECTIONS, positions))
    n = getattr(env, "n_balls", 1)
    for title, fields in (("## Action Space", env.symmetry.act_fields), ("## Observation Space", env.symmetry.obs_fields)):
        declared = [(f.name, f.kind, f.start, f.stop) for f in fields]
        assert _documented_fields(_section(doc, title), n) == declared, (env_id, title)
    documented = [row["Parameter"].strip("`") for row in _table(_section(doc, "## Arguments"))]
    assert documented == list(inspect.signature(type(env)).parameters), env_id
    env.close()


def test_control_a_wrong_table_is_caught() -> None:
    """The comparison can fail: a table with a kind (or an entry range) other than the declared one differs."""
    good = "| Num | Field | Kind | rho(g) |\n|---|---|---|---|\n| 0:2 | `pos` | vector | g |\n"
    assert _documented_fields(good, 1) == [("pos", "vector", 0, 2)]
    with pytest.raises(AssertionError):  # rho(g) does not belong to the kind
        _documented_fields(good.replace("| g |", "| det(g) |"), 1)
    assert _documented_fields(good.replace("vector | g", "pseudovector | det(g) g"), 1) != [("pos", "vector", 0, 2)]
    parametric = good.replace("0:2", "6i+3 : 6i+6").replace("pos", "ball{i}_vel")
    assert _documented_fields(parametric, 2) == [("ball0_vel", "vector", 3, 6), ("ball1_vel", "vector", 9, 12)]
