"""The result tables of ``results/README.md`` and of the top-level README are ``gmdp-bench report``'s.

A table counts as a report table when its header line is one the report prints (the summary, the IQM at each
evaluation, the per-run table). Every row of such a table must be a row of the report of one of the stores
(``results/reference``, and ``results/seed-steps`` for the ``seed_steps`` sweep), rendered here as
``gmdp-bench report`` renders it (default bootstrap) from the committed run files. Only finished runs are
committed, so each store is rendered from its finished runs: a sweep still running in a working copy does not
change what is checked.
"""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import pytest

from benchmarks.report import render

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "results"
STORES = (RESULTS / "reference", RESULTS / "seed-steps")
# Each doc and how many report tables it must hold at least (so that dropping them fails the test too).
DOCS = {RESULTS / "README.md": 3, ROOT / "README.md": 1}

pytestmark = pytest.mark.slow  # renders the reference store's report with 2,000 bootstrap reps


def tables(text: str) -> list[list[str]]:
    """The markdown tables of ``text``: runs of lines starting with ``|``, header first."""
    out: list[list[str]] = []
    run: list[str] = []
    for line in text.splitlines() + [""]:
        if line.startswith("|"):
            run.append(line.rstrip())
        elif run:
            out.append(run)
            run = []
    return out


def _finished_copy(store: Path, dest: Path) -> Path:
    """The finished runs of ``store`` (run.json status done), copied to ``dest``."""
    dest.mkdir()
    for meta in sorted(store.glob("*/run.json")):
        if json.loads(meta.read_text()).get("status") == "done":
            shutil.copytree(meta.parent, dest / meta.parent.name,
                            ignore=shutil.ignore_patterns("checkpoint*", "progress.json", ".lock"))
    return dest


@pytest.fixture(scope="module")
def report_tables(tmp_path_factory: pytest.TempPathFactory) -> list[list[str]]:
    return [t for store in STORES
            for t in tables(render(_finished_copy(store, tmp_path_factory.mktemp("store") / store.name)))]


@pytest.mark.parametrize("doc", list(DOCS), ids=lambda p: str(p.relative_to(ROOT)))
def test_every_result_table_row_is_a_row_of_the_report(doc: Path, report_tables: list[list[str]]) -> None:
    headers = {t[0] for t in report_tables}
    checked = [t for t in tables(doc.read_text()) if t[0] in headers]
    assert len(checked) >= DOCS[doc], f"{doc.name}: {len(checked)} report tables, expected {DOCS[doc]}"
    for table in checked:
        rows = set().union(*(set(t[2:]) for t in report_tables if t[0] == table[0]))
        missing = [row for row in table[2:] if row not in rows]
        assert not missing, f"{doc.name}: rows that no store's `gmdp-bench report` prints: {missing}"


CURVE_HEADER = re.compile(r"^\| env steps( \| [^|]+ \(\d+ seeds?\))+ \|$")  # the report's IQM-per-evaluation tables


@pytest.mark.parametrize("doc", list(DOCS), ids=lambda p: str(p.relative_to(ROOT)))
def test_every_curve_table_has_a_header_of_the_report(doc: Path, report_tables: list[list[str]]) -> None:
    """A table of IQMs per evaluation whose algorithms or seed counts the report no longer prints would
    escape the row check above (it checks the tables of the report's headers): it fails here."""
    headers = {t[0] for t in report_tables}
    stale = [t[0] for t in tables(doc.read_text()) if CURVE_HEADER.match(t[0]) and t[0] not in headers]
    assert not stale, f"{doc.name}: IQM tables with columns no store's `gmdp-bench report` prints: {stale}"


def test_a_stale_curve_header_is_caught(report_tables: list[list[str]]) -> None:
    """Control: a report curve header with one seed count changed matches the pattern and no report header."""
    header = next(t[0] for t in report_tables if CURVE_HEADER.match(t[0]))
    stale = re.sub(r"\((\d+) seeds?\)", lambda m: f"({int(m.group(1)) + 1} seeds)", header, count=1)
    assert CURVE_HEADER.match(stale) and stale not in {t[0] for t in report_tables}


def test_a_changed_number_is_caught(report_tables: list[list[str]]) -> None:
    """Control: a row with one digit changed is not a report row."""
    row = next(r for t in report_tables for r in t[2:] if re.search(r"\d\.\d{3}", r))
    changed = re.sub(r"(\d\.\d\d)(\d)", lambda m: m.group(1) + str((int(m.group(2)) + 1) % 10), row, count=1)
    assert changed != row and all(changed not in t for t in report_tables)


def test_the_normalization_table_is_calibration_spreads(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """results/README.md's table of raw against normalized spreads is ``python -m benchmarks.calibration_spread
    results/reference results/calibration-rerun`` on the finished runs, row for row (control: the header
    must be found)."""
    from benchmarks import calibration_spread

    calibration_spread.main([str(_finished_copy(RESULTS / name, tmp_path / name))
                             for name in ("reference", "calibration-rerun")])
    expected = tables(capsys.readouterr().out)[0]
    found = [t for t in tables((RESULTS / "README.md").read_text()) if t[0] == expected[0]]
    assert len(found) == 1, "results/README.md has no table of python -m benchmarks.calibration_spread"
    assert found[0] == expected
