"""benchmarks/stats.py: the rliable statistics behind the plots and the report: shapes, reproducibility,
sanity of the CIs.

The inputs are small score tables drawn here from a seeded RNG (test inputs, not results), in the
long format that ``benchmarks.load`` returns.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from benchmarks import stats
from benchmarks.store import PROBE_COLUMNS

ENVS = ("GMDP/A-v0", "GMDP/B-v0")
STEPS = (1000, 2000, 3000)


def _frame(n_seeds: int = 5, rng_seed: int = 0) -> pd.DataFrame:
    rng = np.random.default_rng(rng_seed)
    rows = []
    for algo, label, skill in (("tdmpc", "tdmpc", 0.4), ("eq-tdmpc", "eq-tdmpc-O", 0.7)):
        for env in ENVS:
            for seed in range(n_seeds):
                for k, step in enumerate(STEPS):
                    for ep in range(2):
                        ret = 1000 * np.clip(skill * (k + 1) / len(STEPS) + rng.normal(0, 0.1), 0, 1)
                        rows.append({"algo": algo, "label": label, "env": env, "seed": seed, "env_step": step,
                                     "episode": ep, "return": ret, "score": ret / 1000})
    return pd.DataFrame(rows).assign(**{c: np.nan for c in PROBE_COLUMNS})  # as the store loads runs without a probe


def test_final_score_matrices_shape_and_values() -> None:
    df = _frame()
    mats, envs = stats.final_score_matrices(df)
    assert envs == sorted(ENVS) and set(mats) == {"tdmpc", "eq-tdmpc-O"}
    assert mats["tdmpc"].shape == (5, 2)
    last = df[(df.label == "tdmpc") & (df.env == ENVS[0]) & (df.seed == 3) & (df.env_step == 3000)]
    assert mats["tdmpc"][3, 0] == pytest.approx(last["score"].mean())


def test_aggregate_cis_shapes_reproducible_and_sane() -> None:
    df = _frame()
    p1, i1 = stats.aggregate_estimates(df, reps=300, seed=7)
    p2, i2 = stats.aggregate_estimates(df, reps=300, seed=7)
    _, i3 = stats.aggregate_estimates(df, reps=300, seed=8)
    for lb in ("tdmpc", "eq-tdmpc-O"):
        assert p1[lb].shape == (4,) and i1[lb].shape == (2, 4)
        np.testing.assert_array_equal(i1[lb], i2[lb])  # same seed, same CIs
        assert np.all(i1[lb][0] <= p1[lb] + 1e-12) and np.all(p1[lb] <= i1[lb][1] + 1e-12)
    assert not np.array_equal(i1["tdmpc"], i3["tdmpc"])  # the seed matters
    assert p1["eq-tdmpc-O"][0] > p1["tdmpc"][0]  # IQM ranks the better algorithm first
    assert p1["tdmpc"][3] == pytest.approx(1 - p1["tdmpc"][1], abs=1e-9)  # gap = 1 - mean (scores < 1)


def test_curve_estimates_per_env() -> None:
    curves = stats.curve_estimates(_frame(), ENVS[1], reps=200, seed=0)
    steps, point, ci = curves["eq-tdmpc-O"]
    assert steps.tolist() == list(STEPS) and point.shape == (3,) and ci.shape == (2, 3)
    assert np.all(np.diff(point) > 0)  # the synthetic scores rise with steps
    again = stats.curve_estimates(_frame(), ENVS[1], reps=200, seed=0)
    np.testing.assert_array_equal(again["eq-tdmpc-O"][2], ci)


def test_profiles_and_probability_of_improvement() -> None:
    df = _frame()
    taus, prof, cis = stats.profile_estimates(df, reps=200, seed=0)
    assert prof["tdmpc"].shape == taus.shape and cis["tdmpc"].shape == (2, len(taus))
    assert prof["tdmpc"][0] == 1.0 and np.all(np.diff(prof["tdmpc"]) <= 0)
    p, ci = stats.improvement_estimates(df, reps=200, seed=0)
    assert list(p) == ["eq-tdmpc-O,tdmpc"] and ci["eq-tdmpc-O,tdmpc"].shape == (2,)
    assert 0.5 < p["eq-tdmpc-O,tdmpc"] <= 1.0


def test_improvement_pairs_every_symmetric_variant_with_the_plain_baseline() -> None:
    algo_of = {"eq-tdmpc-O": "eq-tdmpc", "tdmpc-aug-O": "tdmpc-aug", "sac-aug-O": "sac-aug", "sac": "sac",
               "tdmpc": "tdmpc"}
    assert stats.improvement_pairs(list(algo_of), algo_of) == [("eq-tdmpc-O", "tdmpc"), ("tdmpc-aug-O", "tdmpc")]
    assert stats.improvement_pairs(["eq-tdmpc-O", "sac"], algo_of) == []  # no baseline, no pair


def test_improvement_pairs_match_the_baseline_run_with_the_same_settings() -> None:
    labels = ["eq-tdmpc-O[seed_steps=250]", "eq-tdmpc-O[seed_steps=5000]", "tdmpc[seed_steps=250]",
              "tdmpc[seed_steps=5000]", "eq-tdmpc-O[backend=fourier,seed_steps=5000]", "tdmpc@cpu",
              "eq-tdmpc-O[seed_steps=1000]"]
    algo_of = {lb: lb.split("[")[0].split("@")[0].replace("-O", "") for lb in labels}
    assert dict(stats.improvement_pairs(labels, algo_of)) == {
        "eq-tdmpc-O[seed_steps=250]": "tdmpc[seed_steps=250]",
        "eq-tdmpc-O[seed_steps=5000]": "tdmpc[seed_steps=5000]",
        # a baseline with a setting the variant lacks (tdmpc@cpu) never fits
        "eq-tdmpc-O[backend=fourier,seed_steps=5000]": "tdmpc[seed_steps=5000]",
        "eq-tdmpc-O[seed_steps=1000]": "tdmpc@cpu",  # none fits: the first baseline label
    }


def test_bootstraps_leave_the_callers_global_rng_as_it_was() -> None:
    np.random.seed(123)
    expected = np.random.random(3)
    np.random.seed(123)
    stats.curve_estimates(_frame(), ENVS[0], reps=50, seed=0)
    stats.aggregate_estimates(_frame(), reps=50, seed=0)
    np.testing.assert_array_equal(np.random.random(3), expected)
    # Control: inside, the global RNG is reseeded (what rliable draws from), so the check above can fail.
    with stats.seeded(0):
        inside = np.random.random(3)
    np.random.seed(0)
    np.testing.assert_array_equal(inside, np.random.random(3))


def test_unequal_seed_counts_use_the_common_number() -> None:
    df = _frame()
    df = df[~((df.label == "tdmpc") & (df.env == ENVS[0]) & (df.seed == 4))]
    mats, _ = stats.final_score_matrices(df)
    assert mats["tdmpc"].shape == (4, 2) and mats["eq-tdmpc-O"].shape == (5, 2)


def test_left_out_envs_warn_at_the_callers_line() -> None:
    df = _frame(n_seeds=2)
    df = df[~((df.label == "tdmpc") & (df.env == ENVS[1]))]  # B-v0 run by one algorithm only
    with pytest.warns(UserWarning, match=r"left out of the aggregates: \['GMDP/B-v0'\]") as rec:
        stats.aggregate_estimates(df, reps=50)  # final_score_matrices, two calls below this line
    assert {w.filename for w in rec} == {__file__}
