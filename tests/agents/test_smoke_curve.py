"""Training is bit-identical to the curve recorded from an earlier commit, under the same runtime settings.

It covers every (algorithm, env) that ``results/reference`` runs, so that the runs of one row, made in
different sessions from different commits, are runs of the same training code. The fixture
``data/smoke_curves.json`` names the commit it was recorded from; rerecord it only for a change meant to
alter results (``python tests/agents/smoke_curve.py tests/agents/data/smoke_curves.json``), and then rerun
the reference sweeps.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

import smoke_curve

HERE = Path(__file__).resolve().parent
FIXTURE = HERE / "data" / "smoke_curves.json"


@pytest.mark.slow
def test_smoke_curves_are_bit_identical_to_the_recorded_ones() -> None:
    recorded = json.loads(FIXTURE.read_text())
    assert recorded["variants"] == smoke_curve.variants_table() and recorded["chunks"] == list(smoke_curve.CHUNKS)
    now = smoke_curve.record_in_subprocess(HERE.parents[1])
    assert set(now) == set(recorded["curves"]) == set(smoke_curve.VARIANTS)
    for name, curve in recorded["curves"].items():
        assert len(curve["train"]) > 10 and any("consistency_loss" in r for r in curve["train"])
        assert now[name]["eval"] == curve["eval"], name  # floats compared exactly (JSON keeps every bit)
        assert now[name]["train"] == curve["train"], name
