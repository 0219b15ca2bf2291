"""The figures and the report of a store: what they show and say, byte-identical on the same data.

The inputs are the small score tables of ``test_bench_stats`` (test inputs, not results).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from test_bench_stats import ENVS, _frame

from benchmarks import calibration, plots, report, stats
from run_folders import named_run


def test_report_curve_table_gives_the_curve_figures_numbers() -> None:
    df = _frame()
    df = df[~((df.label == "tdmpc") & (df.env == ENVS[0]) & (df.seed == 1) & (df.env_step == 3000))]
    t = report.curve_table(df, ENVS[0], reps=100, seed=0)
    for label, (steps, point, ci) in stats.curve_estimates(df, ENVS[0], reps=100, seed=0).items():
        rows = t[t.algorithm == label]
        assert rows["env_step"].tolist() == steps.tolist() and rows["seeds"].eq(5).all()
        np.testing.assert_array_equal(rows["iqm"], point)
        np.testing.assert_array_equal(rows[["ci_low", "ci_high"]].to_numpy().T, ci)
    assert t[t.algorithm == "tdmpc"]["env_step"].max() == 2000  # 3,000: not every seed got there
    lines = report._curve_lines(t)
    assert lines[0] == "| env steps | eq-tdmpc-O (5 seeds) | tdmpc (5 seeds) |" and plots.with_seeds("x", 1) == "x (1 seed)"
    last = lines[-1].strip("|").split("|")
    r = t[(t.algorithm == "eq-tdmpc-O") & (t.env_step == 3000)].iloc[0]
    assert [c.strip() for c in last] == ["3,000", f"{r.iqm:.3f} [{r.ci_low:.3f}, {r.ci_high:.3f}]", "—"]


def test_make_plots_writes_png_and_pdf(tmp_path: Path) -> None:
    paths = plots.make_plots(_frame(n_seeds=3), tmp_path, reps=100, seed=0)
    names = sorted(p.name for p in paths)
    assert names == sorted(f"{stem}.{ext}" for stem in ("aggregate", "curve_GMDP_A-v0", "curve_GMDP_B-v0",
                                                       "profile", "improvement") for ext in ("png", "pdf"))
    assert all(p.stat().st_size > 1000 for p in paths)
    assert not [p for p in tmp_path.iterdir() if ".tmp" in p.name]


def test_replotting_the_same_data_gives_the_same_bytes(tmp_path: Path) -> None:
    df = _frame(n_seeds=3)
    first = plots.make_plots(df, tmp_path / "a", reps=100, seed=0)
    second = plots.make_plots(df, tmp_path / "b", reps=100, seed=0)
    assert [p.name for p in first] == [p.name for p in second]
    for a, b in zip(first, second):
        assert a.read_bytes() == b.read_bytes(), a.name
    assert all(b"/CreationDate" not in p.read_bytes() for p in first if p.suffix == ".pdf")
    # control: other data gives other bytes
    other = plots.make_plots(_frame(n_seeds=3, rng_seed=1), tmp_path / "c", reps=100, seed=0)
    assert other[0].read_bytes() != first[0].read_bytes()


def test_figures_say_what_they_summarize_and_score_axes_are_plain(tmp_path: Path,
                                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    import matplotlib.pyplot as plt

    saved: dict[str, object] = {}
    real_save = plots._save

    def keep(fig, out, name, formats):
        saved[name] = fig
        return real_save(fig, out, name, formats)

    monkeypatch.setattr(plots, "_save", keep)
    monkeypatch.setattr(plt, "close", lambda fig=None: None)  # keep the figures to inspect them
    df = _frame(n_seeds=3)
    df["score"] *= 1e-9  # nothing learned: autoscaled axes would show an offset like "1e-9"
    plots.make_plots(df, tmp_path, reps=50, seed=0)
    assert set(saved) == {"aggregate", "curve_GMDP_A-v0", "curve_GMDP_B-v0", "profile", "improvement"}
    for name, fig in saved.items():
        text = " ".join(t.get_text() for t in fig.findobj(lambda a: hasattr(a, "get_text")))
        envs = [name.replace("curve_GMDP_", "GMDP/")] if name.startswith("curve") else list(ENVS)
        assert all(e in text for e in envs) and "3 seeds" in text and "95%" in text, (name, text)
        if not name.startswith("curve"):
            assert "final score at 3,000 env steps" in text, (name, text)
    agg, curve, prof = saved["aggregate"], saved["curve_GMDP_B-v0"], saved["profile"]
    legend = [t.get_text() for t in curve.axes[0].get_legend().get_texts()]
    assert legend == ["eq-tdmpc-O (3 seeds)", "tdmpc (3 seeds)"]  # each curve with its own seed count
    score_axes = [ax.xaxis for ax in agg.axes] + [curve.axes[0].yaxis, prof.axes[0].xaxis]
    for axis in score_axes:
        axis.axes.figure.canvas.draw()
        lim = axis.axes.get_xlim() if axis.axis_name == "x" else axis.axes.get_ylim()
        assert lim == plots.SCORE_LIMITS and axis.get_offset_text().get_text() == ""
        labels = [t.get_text() for t in axis.get_ticklabels()]
        assert labels and not any("e" in lb for lb in labels), labels


def test_steps_to_80_only_when_something_was_learned(tmp_path: Path) -> None:
    df = _frame(n_seeds=2)
    df = df[df["env"] == ENVS[0]].copy()
    runs = pd.DataFrame({"env": ENVS[0], "label": ["tdmpc", "eq-tdmpc-O"], "status": "done", "wall_s": 1.0,
                         "steps_per_s": 1.0, "params": 1.0})
    learned = report.env_table(df, runs, ENVS[0], reps=50).set_index("algorithm")
    assert learned.loc["eq-tdmpc-O", "steps_to_80"] is not None
    df["score"] *= 1e-3  # best final score 7e-4: "80% of the best" would be noise
    flat = report.env_table(df, runs, ENVS[0], reps=50).set_index("algorithm")
    assert flat["steps_to_80"].isna().all()


def test_report_table_from_store(tmp_path: Path) -> None:
    df = _frame(n_seeds=2)
    # eq-tdmpc-O reaches 90% of its final return in A-v0 at 2,000 steps, so that its steps to 80% is neither
    # the first nor the last eval step (tdmpc never reaches 80% of eq-tdmpc-O's best there).
    eq_a = (df.label == "eq-tdmpc-O") & (df.env == ENVS[0])
    df.loc[eq_a & (df.env_step == 2000), "return"] = 0.9 * df.loc[eq_a & (df.env_step == 3000), "return"].to_numpy()
    for (label, algo, env, seed), g in df.groupby(["label", "algo", "env", "seed"]):
        f = named_run(tmp_path, {
            "algo": algo, "group": "O" if algo == "eq-tdmpc" else None, "env": env, "seed": seed, "preset": "cpu",
            "overrides": {}, "status": "done", "env_steps": 3000, "steps": 3000, "timings": {"total_s": 3725.0},
            "steps_per_s": 12.5, "param_counts": {"total": 1234 if algo == "tdmpc" else 1200},
            "history": [{"calibration": {"workload": calibration.WORKLOAD, "version": calibration.VERSION,
                                         "seconds": 0.1 * (1 + seed)}}]})
        for step, gs in g.groupby("env_step"):  # compute time 1 s an env step
            f.put_eval(int(step), gs["return"].tolist(), wall_time=0.0, elapsed_s=float(step))
    # An unfinished run (here interrupted: "partial") counts as a run but not in the cost columns.
    running = named_run(tmp_path, {"algo": "eq-tdmpc", "group": "O", "env": ENVS[0], "seed": 2, "preset": "cpu",
                                   "overrides": {}, "status": "running", "env_steps": 0, "steps": 3000,
                                   "timings": {"total_s": 5.0}, "steps_per_s": 99.0})
    text = report.render(tmp_path, reps=100, seed=0)
    assert f"## {ENVS[0]}" in text and f"## {ENVS[1]}" in text
    section = text.split(f"## {ENVS[1]}")[0]
    cells = {ln.split("|")[1].strip(): [c.strip() for c in ln.strip("|").split("|")]
             for ln in section.split("\nIQM score")[0].splitlines() if ln.startswith(("| eq-tdmpc-O", "| tdmpc"))}
    eq = cells["eq-tdmpc-O"]
    assert eq[1] == "3 (2/0)" and eq[2] == "3,000" and eq[7] == "1:02:05" and eq[8] == "12.5" and eq[9] == "1,200"
    # Score and steps to 80%, from the stored evaluations: episode mean per seed, then the seed mean.
    ev = report.load(tmp_path)
    curve = ev[ev.env == ENVS[0]].groupby(["label", "env_step", "seed"])["score"].mean().groupby(
        ["label", "env_step"]).mean()
    final = curve.xs(3000, level="env_step")
    reached = curve[curve >= report.THRESHOLD * final.max()].reset_index()
    assert reached["label"].tolist() == ["eq-tdmpc-O"] * 2 and reached["env_step"].min() == 2000
    assert eq[3].startswith(f"{final['eq-tdmpc-O']:.3f} [") and eq[5] == "2,000"
    # CPU time to 80%: the seeds' time at 2,000 steps, raw and over each seed's calibration (0.1 s, 0.2 s)
    assert eq[6] == "0:33:20 / 15.0k" and cells["tdmpc"][6] == "— / —"
    # a normalized mean over some of the seeds says over how many
    assert report._fmt_norm(15000.0, (1, 2)) == "15.0k (1 of 2 seeds)" and report._fmt_norm(15000.0, (2, 2)) == "15.0k"
    assert cells["tdmpc"][3].startswith(f"{final['tdmpc']:.3f} [") and cells["tdmpc"][5] == "—"
    t = report.env_table(report.load(tmp_path), report.load_runs(tmp_path), ENVS[0], reps=100)
    assert t.set_index("algorithm").loc["eq-tdmpc-O", "score"] > t.set_index("algorithm").loc["tdmpc", "score"]
    # The per-run table: every run, the running one too, with its last evaluation and its cost.
    runs = [ln.strip("|").split("|") for ln in section.split("\nRuns (")[1].splitlines() if ln.startswith("| eq-tdmpc-O")]
    per_seed = ev[(ev.env == ENVS[0]) & (ev.label == "eq-tdmpc-O") & (ev.env_step == 3000)].groupby("seed")["score"].mean()
    assert [[c.strip() for c in r] for r in runs] == [
        ["eq-tdmpc-O", "0", "done", "3,000 / 3,000", f"3,000: {per_seed[0]:.3f}", "1:02:05", "12.5"],
        ["eq-tdmpc-O", "1", "done", "3,000 / 3,000", f"3,000: {per_seed[1]:.3f}", "1:02:05", "12.5"],
        ["eq-tdmpc-O", "2", "partial", "0 / 3,000", "—", "0:00:05", "99.0"]]
    # What the env and the store cost: the finished runs' wall times summed (2 x 3,725 s a label and env; the
    # unfinished run's 5 s left out).
    assert "Compute: 4.1 h over 4 finished runs (eq-tdmpc-O 2.1 h, tdmpc 2.1 h;" in section
    assert "Compute of the whole store: 8.3 h over 8 finished runs (eq-tdmpc-O 4.1 h, tdmpc 4.1 h;" in text
    # A store whose runs are all unfinished says so instead of summing nothing.
    only = tmp_path / "only_running"
    only.mkdir()
    running.dir.rename(only / running.dir.name)
    assert "Compute of the whole store: no finished run yet." in report.render(only, reps=10, seed=0)


def test_report_shows_the_equivariance_probe_of_the_final_evaluation(tmp_path: Path) -> None:
    for algo, group, gaps in (("eq-tdmpc", "O", [(0.0, 0.0), (2e-7, 5e-7)]), ("tdmpc", None, [(0.3, 0.9), (0.5, 1.1)])):
        for seed, (mean, mx) in enumerate(gaps):
            f = named_run(tmp_path, {"algo": algo, "group": group, "env": ENVS[0], "seed": seed, "preset": "cpu",
                                     "overrides": {}, "status": "done", "env_steps": 2000, "steps": 2000})
            f.put_eval(1000, [10.0], wall_time=0.0,
                       probe={"equivariance_mean": 9.0, "equivariance_max": 9.0, "equivariance_group": "I"})
            f.put_eval(2000, [20.0], wall_time=0.0,
                       probe={"equivariance_mean": mean, "equivariance_max": mx,
                              "equivariance_group": group or "I"})
    text = report.render(tmp_path, reps=50, seed=0)
    assert "equivariance mean / max (group)" in text
    cells = {ln.split("|")[1].strip(): [c.strip() for c in ln.strip("|").split("|")]
             for ln in text.split("\nIQM score")[0].splitlines() if ln.startswith(("| eq-tdmpc-O", "| tdmpc"))}
    assert cells["eq-tdmpc-O"][10] == "1e-07 / 5e-07 (O)"  # mean over seeds of the mean, max of the max
    assert cells["tdmpc"][10] == "0.4 / 1.1 (I)"
    # Runs from before the probe (no columns in eval.csv) show a dash.
    for p in tmp_path.glob("tdmpc__*/eval.csv"):
        p.write_text("env_step,episode,return,wall_time\n2000,0,20.0,0.0\n")
    row = next(ln for ln in report.render(tmp_path, reps=50).splitlines() if ln.startswith("| tdmpc"))
    assert row.rstrip().endswith("| — |")


@pytest.mark.filterwarnings("ignore:envs not run by every algorithm")
def test_without_a_common_env_the_final_figures_are_drawn_per_env(tmp_path: Path) -> None:
    df = _frame(n_seeds=2)
    df = df[((df.label == "tdmpc") & (df.env == ENVS[0])) | ((df.label == "eq-tdmpc-O") & (df.env == ENVS[1]))]
    with pytest.warns(UserWarning, match="drawn per env"):
        paths = plots.make_plots(df, tmp_path, reps=50, seed=0, formats=("png",))
    # A-v0: tdmpc only (no improvement figure); B-v0: eq-tdmpc-O only
    assert sorted(p.name for p in paths) == sorted(f"{stem}_{env}.png" for stem in ("aggregate", "profile", "curve")
                                                   for env in ("GMDP_A-v0", "GMDP_B-v0"))


def test_envs_selects_what_is_plotted_and_names_an_unknown_one(tmp_path: Path) -> None:
    plots.make_plots(_frame(n_seeds=2), tmp_path, reps=50, seed=0, formats=("png",))
    whole = (tmp_path / "aggregate.png").read_bytes()
    paths = plots.make_plots(_frame(n_seeds=2), tmp_path, reps=50, seed=0, formats=("png",), envs=[ENVS[1]])
    # the selection's final-score figures are named for its env: the whole store's stay as they were
    assert sorted(p.name for p in paths) == sorted(f"{s}.png" for s in ("aggregate_GMDP_B-v0", "curve_GMDP_B-v0",
                                                                          "profile_GMDP_B-v0", "improvement_GMDP_B-v0"))
    assert (tmp_path / "aggregate.png").read_bytes() == whole
    with pytest.raises(ValueError, match=r"no evaluation results of GMDP/C-v0; the envs here: GMDP/A-v0, GMDP/B-v0"):
        plots.make_plots(_frame(n_seeds=2), tmp_path, reps=50, envs=["GMDP/C-v0"])


def test_raw_return_envs_are_labelled_and_kept_out_of_normalized_aggregates(tmp_path: Path) -> None:
    df = _frame(n_seeds=2).assign(score_unit="return / 1000")
    raw = df["env"] == ENVS[1]
    df.loc[raw, "score"] = df.loc[raw, "return"]  # B-v0 declares no maximum: raw returns
    df.loc[raw, "score_unit"] = "raw return"
    with pytest.warns(UserWarning, match=r"raw returns .* left out of the aggregates over normalized ones"):
        mats, envs = stats.final_score_matrices(df)
    assert envs == [ENVS[0]] and mats["tdmpc"].shape == (2, 1) and mats["tdmpc"].max() <= 1.0
    assert plots.score_label(df, [ENVS[0]]) == "normalized score (return / 1000)"
    assert plots.score_label(df, [ENVS[1]]) == "raw return (the env declares no maximum)"
    only_raw = df[raw]
    assert stats.final_score_matrices(only_raw)[1] == [ENVS[1]]  # alone, raw envs are aggregated
    taus, _, _ = stats.profile_estimates(only_raw, reps=20)
    assert taus[-1] == max(m.max() for m in stats.final_score_matrices(only_raw)[0].values()) > 1.0


def test_separation_table_names_the_steps_where_the_intervals_do_not_meet() -> None:
    steps = [5000, 10000, 15000, 20000, 25000]
    base = pd.DataFrame({"algorithm": "tdmpc", "seeds": 5, "env_step": steps, "iqm": 0.5,
                         "ci_low": 0.4, "ci_high": 0.6})
    # above at 10k-15k and 25k, below at 5k; at 20k the intervals touch (0.6 == 0.6): overlap, not apart
    low = [0.1, 0.61, 0.7, 0.6, 0.65]
    high = [0.39, 0.9, 0.9, 0.9, 0.9]
    var = pd.DataFrame({"algorithm": "eq-tdmpc-O", "seeds": 5, "env_step": steps, "iqm": 0.7,
                        "ci_low": low, "ci_high": high})
    t = report.separation_table(pd.concat([base, var]), {"tdmpc": "tdmpc", "eq-tdmpc-O": "eq-tdmpc"})
    r = t.iloc[0]
    assert (r.variant, r.baseline) == ("eq-tdmpc-O", "tdmpc")
    assert r.above == [10000, 15000, 25000] and r.below == [5000] and r.overlap == [20000]
    assert report._steps_text(r.above, r.steps) == "10k-15k, 25k"
    assert report._steps_text([], r.steps) == "—"
    # control: shift the variant's interval into the baseline's and nothing is apart
    var["ci_low"], var["ci_high"] = 0.45, 0.55
    t = report.separation_table(pd.concat([base, var]), {"tdmpc": "tdmpc", "eq-tdmpc-O": "eq-tdmpc"})
    assert t.iloc[0].above == [] and t.iloc[0].below == [] and len(t.iloc[0].overlap) == 5


@pytest.mark.parametrize("n", [3, 10, 11, 25])
def test_every_label_of_a_store_gets_its_own_color(n: int) -> None:
    colors = plots._colors([f"algo-{i}" for i in range(n)])
    assert len({tuple(np.round(c, 6)) for c in colors.values()}) == n
