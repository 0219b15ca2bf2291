"""rliable figures of a results store: aggregates, sample-efficiency curves, profiles, P(improvement).

The numbers are :mod:`benchmarks.stats`'s; this module draws them (the axis labels say whether scores are
normalized or raw returns). rliable draws no legends; we add them.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import pandas as pd

from agents.atomic import atomic_write
from agents.caller import stacklevel_outside
from benchmarks.scores import RAW
from benchmarks.stats import (DEFAULT_REPS, aggregate_estimates, curve_estimates, elapsed_at_steps, final_scores,
                              improvement_estimates, profile_estimates)
from benchmarks.run_naming import slug

METRIC_NAMES = ("IQM", "Mean", "Median", "Optimality Gap")
SCORE_LIMITS = (-0.02, 1.02)  # scores are return / 1000, in [0, 1]; a small margin keeps the ends visible
_PACKAGE_DIR = os.path.dirname(os.path.abspath(__file__)) + os.sep  # warnings point past it, at the caller


def _as_frame(data: pd.DataFrame | str | os.PathLike[str]) -> pd.DataFrame:
    if isinstance(data, pd.DataFrame):
        return data
    from benchmarks.store import load

    return load(data)


def score_label(df: pd.DataFrame, envs: Sequence[str] | None = None) -> str:
    """Axis label (lower case) of the scores of ``envs`` (default: all) in the long frame ``df``."""
    rows = df if envs is None else df[df["env"].isin(envs)]
    units = set(rows["score_unit"]) if "score_unit" in df else set()
    if units == {RAW}:
        return "raw return (the env declares no maximum)"
    return f"normalized score ({units.pop() if len(units) == 1 else 'return / max return'})"


def _colors(labels: Sequence[str]) -> dict[str, Any]:
    import seaborn as sns

    labels = sorted(labels)
    # "colorblind" has 10 colors and repeats them past that; evenly spaced hues keep every label distinct.
    palette = "colorblind" if len(labels) <= 10 else "husl"
    return dict(zip(labels, sns.color_palette(palette, n_colors=max(len(labels), 1))))


def _save(fig: Any, out: Path, name: str, formats: Sequence[str]) -> list[Path]:
    paths = []
    for fmt in formats:
        p = out / f"{name}.{fmt}"
        # No creation date in the PDF: the same data gives the same bytes (PNGs carry none anyway).
        metadata = {"CreationDate": None} if fmt == "pdf" else None
        # Atomically: a reader never sees a half-written figure.
        atomic_write(p, lambda f: fig.savefig(f, bbox_inches="tight", dpi=150, format=fmt, metadata=metadata))
        paths.append(p)
    return paths



def _score_axis(axis: Any, step: float = 0.25) -> None:
    """Scores (and P(improvement)) lie in [0, 1]: fixed limits, so that equal scores look equal in every
    figure (autoscaling blew values near 0 up to 1e-11 ranges), and plain tick labels (no offset)."""
    from matplotlib.ticker import FormatStrFormatter, MultipleLocator

    axis.set_major_locator(MultipleLocator(step))
    axis.set_major_formatter(FormatStrFormatter("%g"))
    (axis.axes.set_xlim if axis.axis_name == "x" else axis.axes.set_ylim)(*SCORE_LIMITS)


def with_seeds(label: str, n: int) -> str:
    """A label with its number of seeds, as the curve figure's legend and the report's IQM table show it."""
    return f"{label} ({n} seed{'s' if n != 1 else ''})"


def _span(values: Sequence[int]) -> str:
    lo, hi = min(values), max(values)
    return f"{lo:,}" if lo == hi else f"{lo:,}-{hi:,}"


def _final_title(envs: Sequence[str], steps: Mapping[tuple[str, str], int], mats: Mapping[str, np.ndarray]
                 ) -> str:
    """What a figure of final scores summarizes: its envs, their final step(s) and the seeds per algorithm."""
    seeds = [m.shape[0] for m in mats.values()]
    where = envs[0] if len(envs) == 1 else f"{len(envs)} envs ({', '.join(envs)})"
    return (f"{where}\nfinal score at {_span(list(steps.values()))} env steps, "
            f"{_span(seeds)} seed{'s' if max(seeds) > 1 else ''} per algorithm")


def _title(fig: Any, text: str, above_in: float, x: float = 0.5) -> None:
    """A figure title ``above_in`` inches above the top of the axes area."""
    fig.suptitle(text, x=x, y=1.0 + above_in / fig.get_figheight(), va="bottom", fontsize="x-large")


def _caption(fig: Any, text: str, below_in: float, x: float = 0.5) -> None:
    """A caption ``below_in`` inches below the bottom of the axes area (bbox_inches="tight" keeps it)."""
    fig.text(x, -below_in / fig.get_figheight(), text, ha="center", va="top", fontsize="large")


def make_plots(data: pd.DataFrame | str | os.PathLike[str], out_dir: str | os.PathLike[str],
               reps: int = DEFAULT_REPS, seed: int = 0, formats: Sequence[str] = ("png", "pdf"),
               envs: Sequence[str] | None = None) -> list[Path]:
    """Write every figure of the store (or long DataFrame) ``data`` into ``out_dir``; returns the paths.

    Figures: ``curve_<env>`` (IQM vs env steps, one per env), ``curve_cpu_<env>`` (the same IQM against
    the runs' compute hours at each step, :func:`benchmarks.stats.elapsed_at_steps`), and over the envs every algorithm ran:
    ``aggregate`` (IQM/mean/median/optimality gap with CIs), ``profile`` (performance profiles),
    ``improvement`` (P(variant > tdmpc) for eq-tdmpc and tdmpc-aug; only when both exist). Where no env
    was run by every algorithm (a store of several tiers), those three are drawn per env instead
    (``aggregate_<env>``, ...), with a warning. ``envs``: plot only these envs of ``data`` (default: all); the
    final-score figures are then drawn per env too, so that plotting a few envs never overwrites the store's.
    Each is titled with its env(s), the step it summarizes and its seeds, and captioned with what its bands
    and intervals are. The same data gives byte-identical files.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from rliable import plot_utils

    df = _as_frame(data)
    if not len(df):
        raise ValueError(f"no evaluation results found in {data if not isinstance(data, pd.DataFrame) else 'frame'}")
    colors = _colors(df["label"].unique())  # of the whole store: a label keeps its color in every subset
    if envs is not None:
        unknown = sorted(set(envs) - set(df["env"]))
        if unknown:
            raise ValueError(f"no evaluation results of {', '.join(unknown)}; the envs here: "
                             f"{', '.join(sorted(df['env'].unique()))}")
        df = df[df["env"].isin(envs)]
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ci_text = f"95% stratified-bootstrap confidence intervals over runs (rliable, {reps} reps)"
    written: list[Path] = []
    whole_store = envs is None and bool(final_scores(df)[0])
    if envs is None and not whole_store:
        warnings.warn("no env was run by every algorithm here: the aggregate, profile and improvement figures "
                      "are drawn per env", stacklevel=stacklevel_outside(_PACKAGE_DIR))
    parts = ([(df, "")] if whole_store
             else [(df[df["env"] == env], f"_{slug(env)}") for env in sorted(df["env"].unique())])
    for part, suffix in parts:
        written += _final_figures(part, out, suffix, colors, ci_text, reps, seed, formats)

    for env in sorted(df["env"].unique()):
        curves = curve_estimates(df, env, reps, seed)
        if not curves:
            continue
        fig, ax = plt.subplots(figsize=(7, 5))
        for lb, (x, pt, ci) in curves.items():
            plot_utils.plot_sample_efficiency_curve(x, {lb: pt}, {lb: ci}, algorithms=[lb],
                                                    colors=colors, ax=ax, xlabel="Environment steps",
                                                    ylabel=f"IQM {score_label(df, [env])}", labelsize="large",
                                                    ticklabelsize="large")
        _score_axis(ax.yaxis)
        n_seeds = [int(df.loc[(df["env"] == env) & (df["label"] == lb), "seed"].nunique()) for lb in curves]
        ax.set_title(f"{env}: IQM over {_span(n_seeds)} seed{'s' if max(n_seeds) > 1 else ''}")
        seeds_of = dict(zip(curves, n_seeds))
        handles, names = ax.get_legend_handles_labels()
        ax.legend(handles, [with_seeds(nm, seeds_of[nm]) if nm in seeds_of else nm for nm in names],
                  loc="best", fontsize="medium")
        _caption(fig, f"Line: IQM over seeds of each run's mean evaluation score ({score_label(df, [env])}), at the "
                      f"steps every seed reached.\nBand: {ci_text}.", below_in=0.05)
        written += _save(fig, out, f"curve_{slug(env)}", formats)
        plt.close(fig)
        written += _cpu_curve(df, env, curves, colors, ci_text, formats, out)
    return written


def _cpu_curve(df: pd.DataFrame, env: str, curves: Mapping[str, tuple[np.ndarray, np.ndarray, np.ndarray]],
               colors: Mapping[str, Any], ci_text: str, formats: Sequence[str], out: Path) -> list[Path]:
    """``curve_cpu_<env>``: the IQM curve of ``curves`` against the runs' compute hours at each eval step."""
    import matplotlib.pyplot as plt

    hours = elapsed_at_steps(df, env)
    fig, ax = plt.subplots(figsize=(7, 5))
    for lb, (x, pt, ci) in curves.items():
        h = hours.get(lb, pd.Series(dtype="float64")).reindex(x).to_numpy() / 3600
        ok = np.isfinite(h)
        if not ok.any():
            continue
        ax.plot(h[ok], pt[ok], color=colors[lb], linewidth=2, label=lb)
        ax.fill_between(h[ok], ci[0][ok], ci[1][ok], color=colors[lb], alpha=0.2)
    if not ax.lines:
        plt.close(fig)
        return []
    _score_axis(ax.yaxis)
    ax.set_xlim(left=0)
    ax.set_xlabel("CPU hours per run (mean over seeds; one core, raw)", fontsize="large")
    ax.set_ylabel(f"IQM {score_label(df, [env])}", fontsize="large")
    ax.grid(alpha=0.3)
    ax.set_title(f"{env}: IQM against compute")
    ax.legend(loc="best", fontsize="medium")
    _caption(fig, "x: the runs' compute time at each evaluation (their time counted in run.json, lost work left "
                  "out), as recorded\non their machines; `gmdp-bench report` gives it normalized by each run's "
                  f"calibration too.\nBand: {ci_text}.", below_in=0.45)
    paths = _save(fig, out, f"curve_cpu_{slug(env)}", formats)
    plt.close(fig)
    return paths


def _final_figures(df: pd.DataFrame, out: Path, suffix: str, colors: Mapping[str, Any], ci_text: str, reps: int,
                   seed: int, formats: Sequence[str]) -> list[Path]:
    """make_plots' figures of final scores over the envs every algorithm of ``df`` ran, each name + ``suffix``."""
    import matplotlib.pyplot as plt
    from rliable import plot_utils

    mats, common, steps = final_scores(df)
    title = _final_title(common, steps, mats)
    written: list[Path] = []
    point, interval = aggregate_estimates(df, reps, seed)
    labels = sorted(point)
    fig, axes = plot_utils.plot_interval_estimates(point, interval, list(METRIC_NAMES), algorithms=labels,
                                                   colors=colors, xlabel=score_label(df, common).capitalize(),
                                                   subfigure_width=3.6,
                                                   # at least ~2 in tall, so the x label clears the ticks
                                                   row_height=max(0.5, 2.0 / len(labels)),
                                                   xlabel_y_coordinate=-0.15)
    for ax in np.ravel(axes):
        _score_axis(ax.xaxis, step=0.5)  # four panels side by side: fewer ticks
    # rliable centres its x label at 0.4 of the figure's width and titles each metric: align with those.
    _title(fig, title, above_in=0.45, x=0.4)
    _caption(fig, f"Bars: {ci_text}; line: point estimate. Optimality gap = 1 - score, lower is better.",
             below_in=0.75, x=0.4)
    written += _save(fig, out, f"aggregate{suffix}", formats)
    plt.close(fig)

    taus, profiles, cis = profile_estimates(df, reps=reps, seed=seed)
    fig, ax = plt.subplots(figsize=(7, 5))
    plot_utils.plot_performance_profiles(profiles, taus, performance_profile_cis=cis, colors=colors, ax=ax,
                                         xlabel=score_label(df, common).capitalize() + r" $\tau$",
                                         ylabel=r"Fraction of runs with score $> \tau$",
                                         labelsize="large", ticklabelsize="large")
    _score_axis(ax.xaxis)
    _score_axis(ax.yaxis)
    ax.set_title(title)
    ax.legend(loc="best", fontsize="medium")
    _caption(fig, f"Band: {ci_text}.", below_in=0.05)
    written += _save(fig, out, f"profile{suffix}", formats)
    plt.close(fig)

    p_imp, ci_imp = improvement_estimates(df, reps, seed)
    if p_imp:
        fig, ax = plt.subplots(figsize=(5, 1.0 + 0.6 * len(p_imp)))
        plot_utils.plot_probability_of_improvement(p_imp, ci_imp, ax=ax)
        _title(fig, title, above_in=0.45)  # above rliable's "Algorithm X / Y" headers
        _caption(fig, "P(X > Y): probability that a run of X has a higher final score than a run of Y.\n"
                      f"Bars: {ci_text}; line: point estimate.", below_in=0.5)
        written += _save(fig, out, f"improvement{suffix}", formats)
        plt.close(fig)
    return written
