"""How far the calibration brings together the times of seeds that did the same work
(benchmarks.calibration_spread)."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest

from benchmarks import calibration_spread


def _runs(rows: list[tuple[str, str, float | None, float | None]]) -> pd.DataFrame:
    """A load_runs-like frame: (label, status, wall_s, calibration_s) per run, all on one env and preset."""
    return pd.DataFrame([{"label": lb, "env": "E", "preset": "cpu", "target_steps": 1000, "status": st,
                          "wall_s": w, "calibration_s": c} for lb, st, w, c in rows])


def test_spread_compares_raw_and_normalized_times_of_the_same_work() -> None:
    runs = _runs([("a", "done", 100.0, 0.1), ("a", "done", 300.0, 0.3),  # a 3x slower machine: normalized apart
                  ("b", "done", 100.0, 0.1), ("b", "done", 300.0, 0.1),  # load the calibration missed
                  ("a", "failed", 900.0, 0.1), ("a", "done", 50.0, None),  # not finished / not calibrated
                  ("c", "done", 100.0, 0.1)])  # one run: nothing to compare
    t = calibration_spread.spread(runs).set_index("label")
    assert list(t.index) == ["a", "b"] and t.loc["a", "runs"] == 2
    assert t.loc["a", "raw_ratio"] == pytest.approx(3.0) and t.loc["a", "normalized_ratio"] == pytest.approx(1.0)
    assert t.loc["b", "raw_ratio"] == pytest.approx(3.0) and t.loc["b", "normalized_ratio"] == pytest.approx(3.0)
    assert t.loc["a", "calibration_s"] == "0.100-0.300" and t.loc["b", "raw_s"] == "100-300"


def test_main_prints_a_table_or_says_there_is_nothing(tmp_path, capsys) -> None:
    assert calibration_spread.main([str(tmp_path)]) == 0
    assert "no two finished, calibrated runs" in capsys.readouterr().out
    # the committed reference store has seeds that did the same work (its results page quotes this table)
    assert calibration_spread.main([str(Path(__file__).resolve().parents[2] / "results" / "reference")]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("| algorithm | env |") and any("| tdmpc | GMDP/PointMass3D-1ball-v0 |" in x for x in out)


def test_a_missing_store_is_a_one_line_error(tmp_path, capsys) -> None:
    with pytest.raises(SystemExit) as e:
        calibration_spread.main([str(tmp_path), str(tmp_path / "nope")])
    assert e.value.code == 2 and f"error: no results directory '{tmp_path / 'nope'}'" in capsys.readouterr().err
