"""Training equals the curve recorded from an earlier commit, under the same runtime settings.

It covers every agent variant (algorithm, group, backend, augmentation) that ``results/reference`` runs,
so that the runs of one row, made in different sessions from different commits, are runs of the same
training code. The first updates are compared to float rounding across CPUs, the bookkeeping of every row
exactly (``smoke_curve`` says what and why); the control shows that a 0.1% change of the learning rate is
caught. The fixture ``data/smoke_curves.json`` names the commit each curve was recorded from; rerecord it
only for a change meant to alter results (``python tests/agents/smoke_curve.py
tests/agents/data/smoke_curves.json``), and then rerun the reference sweeps. A new variant is added with
``--add NAME``, keeping the other curves.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

import smoke_curve

HERE = Path(__file__).resolve().parent
FIXTURE = HERE / "data" / "smoke_curves.json"
REFERENCE = HERE.parents[1] / "results" / "reference"


def variant_key(algo: str, config: dict) -> tuple:
    """What tells agent variants apart: the algorithm and its group, backend and augmentation group."""
    return algo, config.get("group"), config.get("backend"), config.get("augment") or None


def recorded() -> dict:
    return json.loads(FIXTURE.read_text())


@pytest.mark.slow
def test_smoke_curves_equal_the_recorded_ones() -> None:
    fixture = recorded()
    assert fixture["variants"] == smoke_curve.variants_table() and fixture["chunks"] == list(smoke_curve.CHUNKS)
    now = smoke_curve.record_in_subprocess(HERE.parents[1])
    assert set(now) == set(fixture["curves"]) == set(smoke_curve.VARIANTS)
    for name, curve in fixture["curves"].items():
        assert len(curve["train"]) > 10 and any("consistency_loss" in r for r in curve["train"])
        assert smoke_curve.curve_mismatches(now[name], curve, name) == []


def test_every_variant_the_reference_results_run_is_in_the_fixture() -> None:
    import dataclasses

    import agents

    covered = {variant_key(algo, dataclasses.asdict(agents.make_config(algo, "smoke", **overrides)))
               for algo, _, overrides in smoke_curve.VARIANTS.values()}
    runs = [json.loads(p.read_text()) for p in REFERENCE.glob("*/run.json")]
    ran = {variant_key(r["algo"], r["config"]) for r in runs if r["algo"] != "sac"}  # sac: SB3's loop
    assert len(ran) > 5 and ran <= covered, sorted(ran - covered, key=str)
    assert variant_key("eq-tdmpc", {"group": "O", "backend": "escnn"}) in covered
    assert variant_key("eq-tdmpc", {"group": "T", "backend": "fourier"}) not in covered  # the control


@pytest.mark.slow
def test_a_small_change_of_training_is_caught() -> None:
    """The control: the learning rate 0.1% higher moves the curve beyond the tolerance."""
    from agents.tdmpc.config import TDMPCConfig

    now = smoke_curve.record_in_subprocess(HERE.parents[1], ["tdmpc"], {"lr": TDMPCConfig().lr * 1.001})
    assert smoke_curve.curve_mismatches(now["tdmpc"], recorded()["curves"]["tdmpc"], "tdmpc") != []


def test_mismatches_tolerates_rounding_only() -> None:
    base = {"train": [{"n": 3, "loss": 0.25}], "eval": [[600, [1e-23]]]}
    assert smoke_curve.mismatches(base, base) == []
    assert smoke_curve.mismatches({"train": [{"n": 3, "loss": 0.25 * (1 + 1e-5)}], "eval": [[600, [1e-23]]]},
                                  base) == []
    assert smoke_curve.mismatches({"train": [{"n": 3, "loss": 0.25 * (1 + 1e-3)}], "eval": [[600, [1e-23]]]},
                                  base) == [".train[0].loss: 0.25025 != 0.25"]
    assert smoke_curve.mismatches({"train": [{"n": 4, "loss": 0.25}], "eval": [[600, [1e-23]]]}, base) != []
    assert smoke_curve.mismatches({"train": [], "eval": [[600, [1e-23]]]}, base) != []
    assert smoke_curve.mismatches({"train": [{"n": 3}], "eval": [[600, [1e-23]]]}, base) != []


def test_curve_mismatches_holds_the_first_rows_and_every_rows_bookkeeping() -> None:
    def row(step: int, n: int, loss: float) -> dict:
        return {"env_step": step, "n_updates": n, "horizon": 1, "consistency_loss": loss}

    early, late = smoke_curve.COMPARED_UNTIL, smoke_curve.COMPARED_UNTIL + 100
    base = {"train": [row(early, 20, 0.5), row(late, 45, 0.25)], "eval": [[late, [3.0]]]}
    grown = {"train": [row(early, 20, 0.5 * (1 + 1e-6)), row(late, 45, 0.3)], "eval": [[late, [7.0]]]}
    assert smoke_curve.curve_mismatches(grown, base) == []  # later losses and returns may have drifted
    moved = {"train": [row(early, 20, 0.5 * (1 + 1e-3)), row(late, 45, 0.25)], "eval": [[late, [3.0]]]}
    assert smoke_curve.curve_mismatches(moved, base) == [".train[0].consistency_loss: 0.5005 != 0.5"]
    fewer = {"train": [row(early, 20, 0.5), row(late, 44, 0.25)], "eval": [[late, [3.0]]]}
    assert smoke_curve.curve_mismatches(fewer, base) == [".train[1].n_updates: 44 != 45"]
    broken = {"train": [row(early, 20, 0.5), row(late, 45, float("nan"))], "eval": [[late, [float("inf")]]]}
    assert len(smoke_curve.curve_mismatches(broken, base)) == 2
    assert smoke_curve.curve_mismatches({"train": base["train"][:1], "eval": []}, base) != []
