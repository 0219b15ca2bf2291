"""Markdown report of a results store: one table per env, one row per algorithm variant."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pandas as pd

from benchmarks.plots import with_seeds
from benchmarks.stats import (DEFAULT_REPS, curve_estimates, elapsed_at_steps, final_at, improvement_pairs,
                              per_run_scores, seeded)
from benchmarks.scores import score_unit
from benchmarks.store import DAMAGED, load, load_runs

THRESHOLD = 0.8  # "steps to 80% of the best final score"
# Below this best final score, "80% of the best" is 80% of noise (a policy that learned nothing scores
# ~1e-100 on the point masses): steps to 80% are then left out.
MIN_BEST_SCORE = 0.1


def _fmt_duration(seconds: float | None) -> str:
    if seconds is None or not np.isfinite(seconds):
        return "—"
    s = int(round(seconds))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


def _fmt_int(n: float | None) -> str:
    return "—" if n is None or not np.isfinite(n) else f"{int(n):,}"


def _compute_line(done: pd.DataFrame, what: str) -> str:
    """What the finished runs in ``done`` cost, per label and in all: the sum of their wall times (a run's
    lost attempts included)."""
    if not len(done):
        return f"Compute{what}: no finished run yet."
    hours = done["wall_s"].astype(float).groupby(done["label"]).sum() / 3600
    per_label = ", ".join(f"{lb} {h:.1f} h" for lb, h in hours.items())
    return (f"Compute{what}: {hours.sum():.1f} h over {len(done)} finished runs ({per_label}; the sum of their "
            "wall times).")


def _fmt_norm(units: float | None, calibrated: tuple[int, int] | None = None) -> str:
    """A time in calibration workloads, in thousands; ``calibrated``: (seeds with a calibration, seeds), named
    where the mean is over some of the seeds only."""
    if units is None or not np.isfinite(units):
        return "—"
    part = f" ({calibrated[0]} of {calibrated[1]} seeds)" if calibrated and calibrated[0] < calibrated[1] else ""
    return f"{units / 1000:.1f}k{part}"


def _fmt_rate(x: float | None) -> str:
    return "—" if x is None or not np.isfinite(x) else f"{x:.1f}"


def _probe_summary(df: pd.DataFrame, env: str, label: str, step: int | None) -> dict[str, object]:
    """Equivariance probe at the final step: mean over seeds of its mean, max over seeds of its max, group."""
    at = df[(df["env"] == env) & (df["label"] == label) & (df["env_step"] == step)]
    per_seed = at.drop_duplicates("seed").dropna(subset=["equivariance_mean"])
    if not len(per_seed):
        return {"equivariance": np.nan, "equivariance_max": np.nan, "probe_group": None}
    return {"equivariance": float(per_seed["equivariance_mean"].mean()),
            "equivariance_max": float(per_seed["equivariance_max"].max()),
            "probe_group": ",".join(sorted(set(per_seed["equivariance_group"].astype(str))))}


def env_table(df: pd.DataFrame, runs: pd.DataFrame, env: str, reps: int = DEFAULT_REPS,
              seed: int = 0) -> pd.DataFrame:
    """Summary rows of ``env``: one per label, with the report's columns (numbers, not strings)."""
    from rliable import library as rly, metrics

    scores = per_run_scores(df[df["env"] == env])
    labels = sorted(set(scores["label"]) | set(runs.loc[runs["env"] == env, "label"]))
    finals: dict[str, np.ndarray] = {}
    final_step: dict[str, int] = {}
    curves: dict[str, pd.Series] = {}
    for lb in labels:
        s = scores[scores["label"] == lb]
        if not len(s):
            continue
        final_step[lb], finals[lb] = final_at(s)
        table = s.pivot(index="seed", columns="env_step", values="score").dropna(axis=1)
        curves[lb] = table.mean(axis=0)
    best = max((float(v.mean()) for v in finals.values()), default=float("nan"))
    raw_s, norm = elapsed_at_steps(df, env), elapsed_at_steps(df, env, normalized=True)
    rows = []
    for lb in labels:
        r = runs[(runs["env"] == env) & (runs["label"] == lb)]
        done = r[r["status"] == "done"]  # a run's cost is known once it has finished
        row = {"algorithm": lb, "runs": len(r), "done": len(done),
               "failed": int((r["status"] == "failed").sum()), "final_step": final_step.get(lb),
               "score": np.nan, "ci_low": np.nan, "ci_high": np.nan, "iqm": np.nan,
               "steps_to_80": None, "cpu_to_80_s": np.nan, "cpu_to_80_norm": np.nan, "calibrated": None,
               "wall_s": float(done["wall_s"].astype(float).mean()) if len(done) else np.nan,
               "steps_per_s": float(done["steps_per_s"].astype(float).mean()) if len(done) else np.nan,
               "params": float(r["params"].astype(float).mean()) if len(r) else np.nan,
               **_probe_summary(df, env, lb, final_step.get(lb))}
        if lb in finals:
            x = finals[lb][:, None]  # (runs, 1 task)
            with seeded(seed):
                pt, ci = rly.get_interval_estimates(
                    {lb: x}, lambda m: np.array([metrics.aggregate_mean(m), metrics.aggregate_iqm(m)]),
                    reps=reps)
            row.update(score=float(pt[lb][0]), iqm=float(pt[lb][1]), ci_low=float(ci[lb][0, 0]),
                       ci_high=float(ci[lb][1, 0]))
            if np.isfinite(best) and best >= MIN_BEST_SCORE:
                curve = curves[lb]
                hit = curve[curve >= THRESHOLD * best]
                row["steps_to_80"] = int(hit.index[0]) if len(hit) else None
                if len(hit):
                    at = df[(df["env"] == env) & (df["label"] == lb) & (df["env_step"] == hit.index[0])
                            & (df["episode"] == 0)]
                    row["cpu_to_80_s"] = float(raw_s.get(lb, {}).get(hit.index[0], np.nan))
                    row["cpu_to_80_norm"] = float(norm.get(lb, {}).get(hit.index[0], np.nan))
                    if "calibration_s" in at:  # the seeds the normalized mean is over
                        row["calibrated"] = (int(at["calibration_s"].notna().sum()), len(at))
        rows.append(row)
    return pd.DataFrame(rows)


def curve_table(df: pd.DataFrame, env: str, reps: int = DEFAULT_REPS, seed: int = 0) -> pd.DataFrame:
    """The numbers of ``env``'s sample-efficiency figure: IQM over seeds and its 95% CI per label and eval
    step (the steps all of a label's seeds reached), with the label's number of seeds."""
    n_seeds = df[df["env"] == env].groupby("label")["seed"].nunique()
    rows = [{"algorithm": lb, "seeds": int(n_seeds[lb]), "env_step": int(step), "iqm": float(point[k]),
             "ci_low": float(ci[0, k]), "ci_high": float(ci[1, k])}
            for lb, (steps, point, ci) in curve_estimates(df, env, reps, seed).items()
            for k, step in enumerate(steps)]
    return pd.DataFrame(rows, columns=["algorithm", "seeds", "env_step", "iqm", "ci_low", "ci_high"])


def separation_table(curve: pd.DataFrame, algo_of: dict[str, str]) -> pd.DataFrame:
    """Where the IQM curves of each symmetric variant and its baseline (``stats.improvement_pairs``) are apart:
    the eval steps both reached at which the variant's 95% CI lies wholly above the baseline's, or wholly
    below it (the unrounded intervals do not meet), and the steps where they overlap."""
    by = {lb: g.set_index("env_step") for lb, g in curve.groupby("algorithm")}
    rows = []
    for x, y in improvement_pairs(list(by), algo_of):
        steps = sorted(set(by[x].index) & set(by[y].index))
        a, b = by[x].loc[steps], by[y].loc[steps]
        above = [s for s in steps if a.at[s, "ci_low"] > b.at[s, "ci_high"]]
        below = [s for s in steps if a.at[s, "ci_high"] < b.at[s, "ci_low"]]
        rows.append({"variant": x, "baseline": y, "steps": steps, "above": above, "below": below,
                     "overlap": [s for s in steps if s not in above and s not in below]})
    return pd.DataFrame(rows, columns=["variant", "baseline", "steps", "above", "below", "overlap"])


def _steps_text(steps: list[int], every: list[int]) -> str:
    """``steps``, a subset of the eval steps ``every``, as runs of consecutive evaluations: ``15k-40k, 55k``
    (— for none)."""
    if not steps:
        return "—"
    nxt = dict(zip(every, every[1:]))
    runs: list[list[int]] = [[steps[0]]]
    for s in steps[1:]:
        (runs[-1].append(s) if nxt.get(runs[-1][-1]) == s else runs.append([s]))
    k = (lambda v: f"{v / 1000:g}k")
    return ", ".join(k(r[0]) if len(r) == 1 else f"{k(r[0])}-{k(r[-1])}" for r in runs)


def _curve_lines(t: pd.DataFrame) -> list[str]:
    """``curve_table`` as markdown: one row per eval step, one column per label (— where not reached)."""
    labels = list(dict.fromkeys(t["algorithm"]))
    seeds = dict(zip(t["algorithm"], t["seeds"]))
    cells = {(r.algorithm, r.env_step): f"{r.iqm:.3f} [{r.ci_low:.3f}, {r.ci_high:.3f}]"
             for r in t.itertuples(index=False)}
    lines = ["| env steps | " + " | ".join(with_seeds(lb, seeds[lb]) for lb in labels) + " |",
             "|---|" + "---|" * len(labels)]
    for step in sorted(set(t["env_step"])):
        lines.append(f"| {_fmt_int(step)} | " + " | ".join(cells.get((lb, step), "—") for lb in labels) + " |")
    return lines


def run_table(df: pd.DataFrame, runs: pd.DataFrame, env: str) -> pd.DataFrame:
    """One row per run of ``env``: status, progress, the score of its last evaluation and its cost."""
    scores = per_run_scores(df[df["env"] == env])
    last = scores.sort_values("env_step").groupby(["label", "seed"]).tail(1).set_index(["label", "seed"])
    rows = []
    for r in runs[runs["env"] == env].sort_values(["label", "seed"]).itertuples(index=False):
        at = last.loc[(r.label, r.seed)] if (r.label, r.seed) in last.index else None
        rows.append({"algorithm": r.label, "seed": int(r.seed), "status": r.status,
                     "env_steps": r.env_steps, "target_steps": r.target_steps,
                     "last_eval_step": None if at is None else int(at["env_step"]),
                     "last_score": np.nan if at is None else float(at["score"]),
                     "wall_s": float(r.wall_s) if r.wall_s is not None else np.nan,
                     "steps_per_s": float(r.steps_per_s) if r.steps_per_s is not None else np.nan})
    return pd.DataFrame(rows)


def render(root: str | os.PathLike[str], reps: int = DEFAULT_REPS, seed: int = 0) -> str:
    """The markdown report of the store at ``root``."""
    all_runs = load_runs(root)
    if not len(all_runs):
        raise ValueError(f"no runs found in {root}")
    runs = all_runs[all_runs["status"] != DAMAGED]
    df = load(root)
    lines = [f"# gmdp-bench report: {Path(root)}", "",
             "Score = return over the maximum return the env declares (GMDP tasks: return / 1000; an env that "
             "declares none: its raw return, as its section says), mean over the final evaluation's episodes, "
             "then over seeds; 95% CI by "
             f"stratified bootstrap over seeds (rliable, {reps} reps, seed {seed}). IQM over seeds. "
             f"Steps to {THRESHOLD:.0%}: first eval step where the seed-mean score reaches {THRESHOLD:.0%} "
             f"of the best final score in that env (— where that best is below {MIN_BEST_SCORE}: nothing "
             f"was learned). CPU time to {THRESHOLD:.0%}: the runs' compute time when they recorded that "
             "evaluation (one core; lost work left out), mean over the seeds whose time is known, raw and "
             "normalized: each run's time divided by its machine's calibration time "
             "(`benchmarks.calibration`: the mean of its measurements at every attempt's start and after "
             "every checkpoint; — for runs recorded without one), in thousands of calibration workloads. "
             "Wall time and steps/s are per run (mean over the finished runs). "
             "Equivariance: |pi(rho_S(g) s) - rho_A(g) pi(s)| at the final evaluation, over every element of the "
             "group named and a few visited states: mean over seeds of its mean / max over seeds of its max.",
             ""]
    for env in sorted(runs["env"].dropna().unique()):
        t = env_table(df, runs, env, reps, seed)
        unit = score_unit(next(iter(runs.loc[runs["env"] == env, "max_return"].dropna()), None))
        lines += [f"## {env}", "", f"Score: {unit}.", "",
                  "| algorithm | runs (done/failed) | final step | score [95% CI] | IQM | steps to 80% "
                  "| CPU time to 80% (raw / normalized) | wall time | steps/s | params "
                  "| equivariance mean / max (group) |",
                  "|---|---|---|---|---|---|---|---|---|---|---|"]
        for r in t.itertuples(index=False):
            score = ("—" if not np.isfinite(r.score)
                     else f"{r.score:.3f} [{r.ci_low:.3f}, {r.ci_high:.3f}]")
            iqm = "—" if not np.isfinite(r.iqm) else f"{r.iqm:.3f}"
            eqv = ("—" if not np.isfinite(r.equivariance)
                   else f"{r.equivariance:.2g} / {r.equivariance_max:.2g} ({r.probe_group})")
            lines.append(f"| {r.algorithm} | {r.runs} ({r.done}/{r.failed}) | {_fmt_int(r.final_step)} | "
                         f"{score} | {iqm} | {_fmt_int(r.steps_to_80)} | "
                         f"{_fmt_duration(r.cpu_to_80_s)} / {_fmt_norm(r.cpu_to_80_norm, r.calibrated)} | {_fmt_duration(r.wall_s)} | "
                         f"{_fmt_rate(r.steps_per_s)} | {_fmt_int(r.params)} | {eqv} |")
        curve = curve_table(df, env, reps, seed)
        if len(curve):
            lines += ["", "IQM score [95% CI] over seeds at each evaluation (the numbers of the curve figure; "
                      "a label's steps are those all its seeds reached):", "", *_curve_lines(curve)]
            apart = separation_table(curve, dict(zip(df["label"], df["algo"])))
            if len(apart):
                lines += ["", "Where the IQM curves are apart: the variant's 95% CI wholly above, or wholly below, "
                          "the baseline's (unrounded intervals that do not meet), at the eval steps both reached:",
                          "", "| variant | baseline | CI above | CI below | overlap |", "|---|---|---|---|---|"]
                lines += [f"| {r.variant} | {r.baseline} | {_steps_text(r.above, r.steps)} | "
                          f"{_steps_text(r.below, r.steps)} | {_steps_text(r.overlap, r.steps)} |" for r in apart.itertuples(index=False)]
        lines += ["", "Runs (wall time and steps/s so far for a run not finished):", "",
                  "| algorithm | seed | status | env steps | last eval: step, score | wall time | steps/s |",
                  "|---|---|---|---|---|---|---|"]
        for r in run_table(df, runs, env).itertuples(index=False):
            last = "—" if not np.isfinite(r.last_score) else f"{_fmt_int(r.last_eval_step)}: {r.last_score:.3f}"
            lines.append(f"| {r.algorithm} | {r.seed} | {r.status} | {_fmt_int(r.env_steps)} / "
                         f"{_fmt_int(r.target_steps)} | {last} | {_fmt_duration(r.wall_s)} | {_fmt_rate(r.steps_per_s)} |")
        lines += ["", _compute_line(runs[(runs["env"] == env) & (runs["status"] == "done")], ""), ""]
    lines += ["## Compute", "", _compute_line(runs[runs["status"] == "done"], " of the whole store"), ""]
    failed = runs[runs["status"] == "failed"]
    if len(failed):
        lines += ["## Failed runs", ""]
        lines += [f"- `{r.run_id}`: {r.error}" for r in failed.itertuples(index=False)]
        lines.append("")
    damaged = all_runs[all_runs["status"] == DAMAGED]
    if len(damaged):
        lines += ["## Damaged runs (left out)", ""]
        lines += [f"- `{r.run_id}`: {r.error}" for r in damaged.itertuples(index=False)]
        lines.append("")
    return "\n".join(lines)
