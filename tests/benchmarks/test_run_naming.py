"""Run ids: stable, and apart for different overrides."""

from __future__ import annotations

from benchmarks import run_naming


def test_run_id_is_stable_and_separates_overrides() -> None:
    a = run_naming.run_id("eq-tdmpc-O", "GMDP/PointMass3D-1ball-v0", 3, "cpu", {"lr": 1e-3, "batch_size": 64})
    b = run_naming.run_id("eq-tdmpc-O", "GMDP/PointMass3D-1ball-v0", 3, "cpu", {"batch_size": 64, "lr": 1e-3})
    c = run_naming.run_id("eq-tdmpc-O", "GMDP/PointMass3D-1ball-v0", 3, "cpu", {"lr": 3e-4, "batch_size": 64})
    assert a == b != c
    assert a.startswith("eq-tdmpc-O__GMDP_PointMass3D-1ball-v0__s3__cpu__") and "/" not in a
