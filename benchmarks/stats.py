"""rliable statistics of a results store: per-run scores, final scores, interval estimates, compute per step.

Scores are returns over the maximum return each env declares (GMDP tasks: return / 1000), or raw returns
where an env declares none (:mod:`benchmarks.scores`). Aggregates over envs compare like with like: raw-return
envs are left out of them when normalized ones are there. A run's score at an eval step is the mean over that
step's eval episodes. rliable 1.2 ignores ``random_state``, so the global NumPy RNG is seeded right before
every bootstrap call (and its state put back after it, :func:`seeded`): a fixed ``seed`` gives identical CIs.
The figures (:mod:`benchmarks.plots`) and the report (:mod:`benchmarks.report`) both draw on these.
"""

from __future__ import annotations

import os
import warnings
from contextlib import contextmanager
from typing import Iterator, Mapping, Sequence

import numpy as np
import pandas as pd

from agents.caller import stacklevel_outside
from benchmarks.scores import RAW

DEFAULT_REPS = 2000
BASELINE_ALGO = "tdmpc"
_PACKAGE_DIR = os.path.dirname(os.path.abspath(__file__)) + os.sep  # warnings point past it, at the caller


def per_run_scores(df: pd.DataFrame) -> pd.DataFrame:
    """Mean score over the eval episodes of each (label, env, seed, env_step)."""
    if not len(df):
        return pd.DataFrame(columns=["label", "env", "seed", "env_step", "score"])
    return (df.groupby(["label", "env", "seed", "env_step"], as_index=False)["score"].mean()
            .sort_values(["label", "env", "seed", "env_step"], ignore_index=True))


def final_at(scores: pd.DataFrame) -> tuple[int, np.ndarray]:
    """The final step of one (label, env) and its runs' scores there, ordered by seed.

    The final step is the last eval step that all its runs reached, so partial runs do not compare later
    steps with earlier ones.
    """
    step = int(scores.groupby("seed")["env_step"].max().min())
    return step, scores[scores["env_step"] == step].sort_values("seed")["score"].to_numpy()


def final_score_matrices(df: pd.DataFrame) -> tuple[dict[str, np.ndarray], list[str]]:
    """Final scores per label as a (runs, tasks) matrix, and the task (env) order.

    Tasks are the envs every label has runs on. A run's final score is its score at its (label, env)'s
    final step (see :func:`final_steps`). rliable needs one run count per matrix: each label keeps its
    first ``n`` seeds in every env, ``n`` being its smallest seed count over the tasks.
    """
    mats, envs, _ = final_scores(df)
    return mats, envs


def final_steps(df: pd.DataFrame) -> dict[tuple[str, str], int]:
    """The final step of each (label, env) of the aggregates: the last eval step all its runs reached."""
    return final_scores(df)[2]


def final_scores(df: pd.DataFrame) -> tuple[dict[str, np.ndarray], list[str], dict[tuple[str, str], int]]:
    scores = per_run_scores(df)
    if not len(scores):
        return {}, [], {}
    labels = sorted(scores["label"].unique())
    envs = sorted(set.intersection(*(set(scores.loc[scores["label"] == lb, "env"]) for lb in labels)))
    dropped = sorted(set(scores["env"]) - set(envs))
    if dropped:
        warnings.warn(f"envs not run by every algorithm are left out of the aggregates: {dropped}",
                      stacklevel=stacklevel_outside(_PACKAGE_DIR))
    raw = sorted(set(envs) & raw_envs(df))
    if raw and len(raw) < len(envs):
        warnings.warn(f"envs scored by raw returns (they declare no maximum) are left out of the aggregates "
                      f"over normalized ones: {raw}", stacklevel=stacklevel_outside(_PACKAGE_DIR))
        envs = [e for e in envs if e not in raw]
    if not envs:
        return {}, [], {}
    out: dict[str, np.ndarray] = {}
    steps: dict[tuple[str, str], int] = {}
    for lb in labels:
        cols = []
        for env in envs:
            steps[lb, env], col = final_at(scores[(scores["label"] == lb) & (scores["env"] == env)])
            cols.append(col)
        n = min(len(c) for c in cols)
        out[lb] = np.stack([c[:n] for c in cols], axis=1)
    return out, envs, steps


def raw_envs(df: pd.DataFrame) -> set[str]:
    """The envs of ``df`` scored by raw returns (none in a frame without a ``score_unit`` column)."""
    if "score_unit" not in df:
        return set()
    return set(df.loc[df["score_unit"] == RAW, "env"])


@contextmanager
def seeded(seed: int) -> Iterator[None]:
    """Seed NumPy's global RNG for one rliable call, then put the caller's RNG state back.

    rliable 1.2 draws bootstrap indices from the global RNG whatever random_state says; restoring the
    state keeps a report or a plot from reseeding the user's process.
    """
    state = np.random.get_state()
    np.random.seed(seed)
    try:
        yield
    finally:
        np.random.set_state(state)


def aggregate_estimates(df: pd.DataFrame, reps: int = DEFAULT_REPS, seed: int = 0
                        ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """IQM, mean, median, optimality gap of final scores: points (4,) and 95% CIs (2, 4) per label."""
    from rliable import library as rly, metrics

    mats, _ = final_score_matrices(df)
    def agg(x: np.ndarray) -> np.ndarray:
        return np.array([metrics.aggregate_iqm(x), metrics.aggregate_mean(x),
                         metrics.aggregate_median(x), metrics.aggregate_optimality_gap(x)])
    with seeded(seed):
        return rly.get_interval_estimates(mats, agg, reps=reps)


def curve_estimates(df: pd.DataFrame, env: str, reps: int = DEFAULT_REPS, seed: int = 0
                    ) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Per label on ``env``: (env steps (n,), IQM (n,), 95% CI (2, n)) over the steps all seeds reached."""
    from rliable import library as rly, metrics

    scores = per_run_scores(df[df["env"] == env])
    out: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
    for lb in sorted(scores["label"].unique()):
        s = scores[scores["label"] == lb]
        table = s.pivot(index="seed", columns="env_step", values="score").dropna(axis=1)
        if table.shape[1] == 0:
            continue
        steps = table.columns.to_numpy(dtype=np.int64)
        arr = table.to_numpy()[:, None, :]  # (runs, tasks=1, steps)
        def iqm_per_step(x: np.ndarray) -> np.ndarray:
            return np.array([metrics.aggregate_iqm(x[..., t]) for t in range(x.shape[-1])])
        with seeded(seed):
            point, interval = rly.get_interval_estimates({lb: arr}, iqm_per_step, reps=reps)
        out[lb] = (steps, point[lb], interval[lb])
    return out


def elapsed_at_steps(df: pd.DataFrame, env: str, normalized: bool = False) -> dict[str, pd.Series]:
    """Per label on ``env``: the mean over seeds of the runs' compute time at each eval step (seconds;
    ``normalized``: in calibration workloads, each run's time over its calibration seconds, NaN for a run
    recorded without a calibration). Seeds whose time at a step is unknown are left out of its mean."""
    if "elapsed_s" not in df or (normalized and "calibration_s" not in df):  # e.g. a frame made by hand
        return {}
    rows = df[(df["env"] == env) & (df["episode"] == 0)]
    t = rows["elapsed_s"].astype("float64")
    if normalized:
        t = t / rows["calibration_s"].astype("float64")
    per_seed = rows.assign(t=t).groupby(["label", "env_step"])["t"].mean()
    return {lb: s.droplevel(0) for lb, s in per_seed.groupby(level=0)}


def profile_estimates(df: pd.DataFrame, taus: np.ndarray | None = None, reps: int = DEFAULT_REPS,
                      seed: int = 0) -> tuple[np.ndarray, dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Score-distribution performance profiles of final scores: taus (n,), profile (n,), CIs (2, n)."""
    from rliable import library as rly

    mats, envs = final_score_matrices(df)
    if taus is None:  # normalized scores lie in [0, 1]; raw returns up to their largest final value
        top = 1.0 if not set(envs) & raw_envs(df) else max(float(m.max()) for m in mats.values())
        taus = np.linspace(0.0, top, 41)
    taus = np.asarray(taus, dtype=float)
    with seeded(seed):
        profiles, cis = rly.create_performance_profile(mats, taus, reps=reps)
    return taus, profiles, cis


def improvement_pairs(labels: Sequence[str], algo_of: Mapping[str, str],
                      baseline: str = BASELINE_ALGO) -> list[tuple[str, str]]:
    """(variant label, baseline label) pairs: every label that uses the symmetry (an ``eq-*`` algorithm, or
    the baseline with replay augmentation, ``<baseline>-aug``) against the plain baseline algorithm.

    A variant is paired with the baseline label that shares the most of its settings (``[k=v,...]`` and
    ``@preset``) and has none it lacks, so ``eq-tdmpc-O[seed_steps=250]`` meets ``tdmpc[seed_steps=250]``;
    where none fits, the baseline label without overrides if present, else the first one.
    """
    base = sorted(lb for lb in labels if algo_of.get(lb) == baseline)
    if not base:
        return []
    default = baseline if baseline in base else base[0]
    uses_symmetry = ("eq-", f"{baseline}-aug")
    from benchmarks.store import label_settings

    base_settings = {b: label_settings(b) for b in base}
    pairs = []
    for lb in sorted(labels):
        if not str(algo_of.get(lb, "")).startswith(uses_symmetry):
            continue
        fits = [b for b in base if base_settings[b] <= label_settings(lb)]
        pairs.append((lb, max(fits, key=lambda b: len(base_settings[b])) if fits else default))
    return pairs


def improvement_estimates(df: pd.DataFrame, reps: int = DEFAULT_REPS, seed: int = 0,
                          baseline: str = BASELINE_ALGO
                          ) -> tuple[dict[str, float], dict[str, np.ndarray]]:
    """P(eq variant > baseline) on final scores, keyed ``"X,Y"``: point and 95% CI (2,) per pair."""
    from rliable import library as rly, metrics

    mats, _ = final_score_matrices(df)
    algo_of = dict(zip(df["label"], df["algo"])) if len(df) else {}
    pairs = improvement_pairs(list(mats), algo_of, baseline)
    point: dict[str, float] = {}
    interval: dict[str, np.ndarray] = {}
    for x, y in pairs:
        with seeded(seed):
            p, ci = rly.get_interval_estimates({f"{x},{y}": (mats[x], mats[y])},
                                               metrics.probability_of_improvement, reps=reps)
        point.update({k: float(np.ravel(v)[0]) for k, v in p.items()})
        interval.update({k: np.ravel(v) for k, v in ci.items()})  # (2,): lower, upper
    return point, interval
