"""End-to-end gmdp-bench with real agents (smoke preset, tiny runs): sweep, status, plot, report, resume
after SIGKILL, sac resume, refusal of checkpoints with pickle payloads, failing runs, locks, and the Ray
launcher against a real local head."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest
import torch

import benchmarks
from benchmarks import spec
from benchmarks.store import RunFiles, RunLock, is_locked

ROOT = Path(__file__).resolve().parents[2]
HERE = Path(__file__).resolve().parent
ENV3D = "GMDP/PointMass3D-1ball-v0"
# Smoke preset: 400 env steps of random actions, then planning. 600 steps with an eval every 300 gives
# two checkpoints and two eval points per run; log_every (a field of both TD-MPCs) fills train.csv.
TINY = ["--preset", "smoke", "--steps", "600", "--eval-every", "300", "--eval-episodes", "1",
        "--threads", "1", "--progress", "never", "--set", "log_every=25"]


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": os.pathsep.join([str(HERE), str(ROOT)])}


def bench(*args: str, timeout: float = 300, **kw) -> subprocess.CompletedProcess:
    """Run the real CLI in a subprocess (real exit codes, real worker processes)."""
    return subprocess.run([sys.executable, "-m", "benchmarks.cli", *args], capture_output=True, text=True,
                          cwd=ROOT, env=_env(), timeout=timeout, **kw)


@pytest.fixture(scope="module")
def sweep(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The acceptance sweep in miniature: 2 algos x 1 env x 2 seeds, two workers."""
    out = tmp_path_factory.mktemp("bench") / "smoke-runs"
    r = bench("run", "--algos", "eq-tdmpc:O,tdmpc", "--envs", ENV3D, "--seeds", "2", "--workers", "2",
              "--out", str(out), *TINY)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "4 done" in r.stdout
    (out.parent / "stderr.log").write_text(r.stderr)  # what a log file of the sweep would hold
    return out


@pytest.mark.slow
def test_sweep_logs_one_line_per_eval_and_per_run(sweep: Path) -> None:
    # --progress never (as when stderr is a log file): no bars, but every eval and every finished run
    log = (sweep.parent / "stderr.log").read_text().splitlines()
    evals = [ln.split() for ln in log if ln.split()[:1] == ["eval"]]
    assert sorted((w[1], w[3]) for w in evals) == sorted((p.name, f"{s}/600") for p in sweep.iterdir()
                                                         if p.is_dir() for s in (300, 600))
    runs = {p.name: RunFiles(p).read_eval() for p in sweep.iterdir() if p.is_dir()}
    for w in evals:  # the logged return is the run's recorded mean return at that step
        ev = runs[w[1]]
        assert float(w[5]) == pytest.approx(ev.loc[ev["env_step"] == int(w[3].split("/")[0]), "return"].mean(),
                                            abs=0.051)
    assert sorted(ln.split()[1] for ln in log if ln.split()[:1] == ["done"]) == sorted(runs)


@pytest.mark.slow
def test_sweep_store_contents(sweep: Path) -> None:
    runs = benchmarks.load_runs(sweep)
    assert len(runs) == 4 and set(runs["status"]) == {"done"}
    assert sorted(runs["label"].unique()) == ["eq-tdmpc-O", "tdmpc"]
    df = benchmarks.load(sweep)
    # 4 runs x 2 eval steps x 1 episode, long format, scores normalised by 1000
    assert len(df) == 8 and sorted(df["env_step"].unique()) == [300, 600]
    assert (df["score"] == df["return"] / 1000).all() and df["return"].between(0, 1000).all()
    meta = json.loads((Path(runs["path"][0]) / "run.json").read_text())
    for key in ("config", "versions", "git", "host", "started_at", "ended_at", "timings", "env_spec",
                "param_counts", "steps_per_s"):
        assert meta.get(key) is not None, key
    assert meta["config"]["preset"] == "smoke" and meta["versions"]["torch"]
    assert meta["env_spec"]["id"] == ENV3D and meta["param_counts"]["total"] > 0
    eq = runs[runs["label"] == "eq-tdmpc-O"].iloc[0]
    assert json.loads((Path(eq["path"]) / "run.json").read_text())["config"]["group"] == "O"
    # Every evaluation has its equivariance probe: under its own group for eq-tdmpc, the default for tdmpc.
    assert df["equivariance_mean"].notna().all() and (df["equivariance_max"] >= df["equivariance_mean"]).all()
    assert set(df.groupby("label")["equivariance_group"].unique().map(tuple)) == {("O",), ("I",)}
    assert df.loc[df["label"] == "eq-tdmpc-O", "equivariance_max"].max() < 1e-4
    assert meta["timings"]["probe_s"] > 0 and meta["probe_states"] == 4
    # Trained under the settings --threads asked for (agents.runtime, applied by the worker), scored by the
    # maximum return the env declares.
    assert meta["runtime"] == {"threads": 1, "flush_denormal": True, "keep_freed_memory": True}
    assert meta["max_return"] == 1000.0
    # Each attempt records its provenance and a calibration of its machine; evaluations, the run's compute
    # time at each (lost work apart: none here).
    (attempt,) = meta["history"]
    assert attempt["outcome"] == "done" and attempt["git"] == meta["git"] and attempt["versions"] == meta["versions"]
    assert attempt["host"]["cpu_model"] == meta["host"]["cpu_model"]
    assert attempt["calibration"]["seconds"] > 0 and attempt["calibration"]["threads"] == 1
    # ... and again after each of its two checkpoints (600 steps in chunks of 300), which the run's mean has
    cals = attempt["checkpoint_calibrations"]
    assert len(cals) == 2 and min(cals) > 0 and meta["timings"]["calibrate_s"] > 0
    assert runs["calibration_s"][0] == pytest.approx((attempt["calibration"]["seconds"] + sum(cals)) / 3)
    assert meta["timings"]["lost_s"] == 0.0 and 0 < attempt["wall_s"] == pytest.approx(meta["timings"]["total_s"])
    elapsed = RunFiles(Path(runs["path"][0])).read_eval().groupby("env_step")["elapsed_s"].first()
    assert elapsed.is_monotonic_increasing and 0 < elapsed.iloc[-1] <= meta["timings"]["total_s"]
    train = RunFiles(Path(runs["path"][0])).read_train()
    assert train["env_step"].is_monotonic_increasing and train["env_step"].max() == 600
    assert {"consistency_loss", "steps_per_s"} <= set(train)


@pytest.mark.slow
def test_axial_group_sweep_on_the_gravity_env(tmp_path: Path) -> None:
    """eq-tdmpc and tdmpc-aug with C8v, the largest exact axial group, on PointMass3D with gravity."""
    out = tmp_path / "gravity-runs"
    r = bench("run", "--algos", "eq-tdmpc:C8v,tdmpc-aug:C8v", "--envs", "GMDP/PointMass3D-1ball-gravity-v0",
              "--out", str(out), *TINY)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "2 done" in r.stdout and "not a symmetry" not in r.stderr  # C8v is exact: no inexact-group warning
    runs = benchmarks.load_runs(out)
    assert sorted(runs["label"]) == ["eq-tdmpc-C8v", "tdmpc-aug-C8v"] and set(runs["status"]) == {"done"}
    configs = {lab: json.loads((Path(p) / "run.json").read_text())["config"] for lab, p in zip(runs["label"], runs["path"])}
    assert configs["eq-tdmpc-C8v"]["group"] == "C8v" and configs["eq-tdmpc-C8v"]["backend"] == "fourier"
    assert configs["tdmpc-aug-C8v"]["augment"] == "C8v"
    df = benchmarks.load(out)
    assert set(df["equivariance_group"]) == {"C8v"}  # probed under the group the env keeps
    assert df.loc[df["label"] == "eq-tdmpc-C8v", "equivariance_max"].max() < 1e-4


@pytest.mark.slow
def test_rerun_skips_done_runs(sweep: Path) -> None:
    before = {p: p.stat().st_mtime_ns for p in sweep.glob("*/eval.csv")}
    r = bench("run", "--algos", "eq-tdmpc:O,tdmpc", "--envs", ENV3D, "--seeds", "2", "--out", str(sweep), *TINY)
    assert r.returncode == 0 and "4 skipped" in r.stdout, r.stdout + r.stderr[-2000:]
    assert before == {p: p.stat().st_mtime_ns for p in sweep.glob("*/eval.csv")}


@pytest.mark.slow
def test_status(sweep: Path) -> None:
    r = bench("status", str(sweep))
    assert r.returncode == 0, r.stderr
    lines = [ln for ln in r.stdout.splitlines() if "__" in ln]
    assert len(lines) == 4 and all(" done " in ln and "600/600" in ln for ln in lines)
    assert "total: 4 done" in r.stdout


@pytest.mark.slow
def test_plot(sweep: Path, tmp_path: Path) -> None:
    out = tmp_path / "plots"
    r = bench("plot", str(sweep), "--out", str(out), "--reps", "200")
    assert r.returncode == 0, r.stderr[-3000:]
    names = {p.name for p in out.iterdir()}
    slug = ENV3D.replace("/", "_")
    for stem in ("aggregate", f"curve_{slug}", "profile", "improvement"):
        for ext in ("png", "pdf"):
            assert f"{stem}.{ext}" in names and (out / f"{stem}.{ext}").stat().st_size > 1000
    # plotting the same runs again gives the same bytes (a committed figure stays clean in git)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    r = bench("plot", str(sweep), "--out", str(out), "--reps", "200")
    assert r.returncode == 0 and {p.name: p.read_bytes() for p in out.iterdir()} == before


@pytest.mark.slow
def test_report(sweep: Path, tmp_path: Path) -> None:
    r = bench("report", str(sweep), "--reps", "200", "--out", str(tmp_path / "report.md"))
    assert r.returncode == 0, r.stderr[-3000:]
    text = (tmp_path / "report.md").read_text()
    assert text.strip() == r.stdout.strip()
    assert not (sweep / "report.md").exists()  # the store is only read
    assert f"## {ENV3D}" in text
    summary, per_run = text.split("\nRuns (")
    summary = summary.split("\nIQM score")[0]  # the summary table, not the IQM and separation tables
    rows = [ln for ln in summary.splitlines() if ln.startswith(("| eq-tdmpc-O", "| tdmpc"))]
    assert len(rows) == 2
    assert len([ln for ln in per_run.splitlines() if ln.startswith(("| eq-tdmpc-O", "| tdmpc"))]) == 4  # 2 seeds each
    for row in rows:
        cells = [c.strip() for c in row.strip("|").split("|")]
        assert cells[1] == "2 (2/0)" and cells[2] == "600"
        # score, CPU time to 80% (— here: nothing learned), wall time, params, equivariance
        assert "[" in cells[3] and cells[6] == "— / —" and cells[7] != "—" and int(cells[9].replace(",", "")) > 0
        assert cells[10].endswith("(O)" if row.startswith("| eq-tdmpc-O") else "(I)"), cells[10]


@pytest.mark.slow
def test_eq_tdmpc_default_backend_needs_no_escnn(tmp_path: Path) -> None:
    """``gmdp-bench run --algos eq-tdmpc:O`` with the default backend (auto) runs fourier: it needs no escnn
    (CI runs it in the numpy-2 venv, where escnn is not installed)."""
    out = tmp_path / "default"
    r = bench("run", "--algos", "eq-tdmpc:O", "--envs", ENV3D, "--seeds", "1", "--out", str(out), *TINY)
    assert r.returncode == 0 and "1 done" in r.stdout, r.stdout + r.stderr[-3000:]
    runs = benchmarks.load_runs(out)
    config = json.loads((Path(runs["path"][0]) / "run.json").read_text())["config"]
    assert config["backend"] == "fourier" and config["group"] == "O"
    assert len(benchmarks.load(out)) == 2  # two evaluations


@pytest.mark.parametrize("algo, env_id, group", [("eq-tdmpc:O3", "GMDP/PointMass3D-2ball-v0", "O3"),
                                                 ("eq-tdmpc:O2", "GMDP/Reacher-easy-v0", "O2")])
def test_continuous_group_sweep_needs_no_escnn(tmp_path: Path, algo: str, env_id: str, group: str) -> None:
    """``gmdp-bench run --algos eq-tdmpc:O3`` (2ball) and ``eq-tdmpc:O2`` (Reacher-easy) at preset smoke run the
    vector backend to the end with an equivariance probe at float32 round-off (CI runs it in the numpy-2
    venv too, where escnn is not installed)."""
    out = tmp_path / "continuous"
    r = bench("run", "--algos", algo, "--envs", env_id, "--seeds", "1", "--out", str(out), *TINY)
    assert r.returncode == 0 and "1 done" in r.stdout, r.stdout + r.stderr[-3000:]
    run_dir = Path(benchmarks.load_runs(out)["path"][0])
    config = json.loads((run_dir / "run.json").read_text())["config"]
    assert config["backend"] == "vector" and config["group"] == group
    probes = _eval_probes(run_dir)
    assert len(probes) == 2 and all(mx < 1e-4 for _, _, mx in probes), probes


def _eval_returns(run_dir: Path) -> list[tuple[int, float]]:
    ev = pd.read_csv(run_dir / "eval.csv")
    return list(zip(ev["env_step"].tolist(), ev["return"].tolist()))


def _eval_probes(run_dir: Path) -> list[tuple[int, float, float]]:
    ev = pd.read_csv(run_dir / "eval.csv")
    return list(zip(ev["env_step"].tolist(), ev["equivariance_mean"].tolist(), ev["equivariance_max"].tolist()))


def _sigterm_sweep(out: Path, cli: list[str]) -> tuple[int, bool]:
    """Start a one-run sweep with ``cli`` and SIGTERM only its own pid once the worker has written run.json;
    return the sweep's exit code and whether its worker still runs (holds the run's lock) 15 s later."""
    args = ["run", "--algos", "tdmpc", "--envs", ENV3D, "--seed-list", "0", *TINY, "--steps", "20000",
            "--out", str(out)]  # long enough to be mid-run when signalled
    proc = subprocess.Popen([sys.executable, *cli, *args], cwd=ROOT, env=_env(), stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.monotonic() + 240
        metas: list[Path] = []
        while not metas and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
            metas = list(out.glob("*/run.json"))  # written by the worker, under the run's lock
        assert metas and proc.poll() is None, "the worker did not start"
        os.kill(proc.pid, signal.SIGTERM)  # the sweep's process alone, as `kill PID` does
        code = proc.wait(timeout=60)
        deadline = time.monotonic() + 15
        while is_locked(metas[0].parent) and time.monotonic() < deadline:
            time.sleep(0.1)
        return code, is_locked(metas[0].parent)
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)  # the group this test started (the worker too), nothing else
        proc.wait()


@pytest.mark.slow
def test_sigterm_to_the_sweep_stops_its_workers(tmp_path: Path) -> None:
    """`kill PID` on gmdp-bench run stops its worker too and leaves the run resumable; the control runs the
    same sweep without the CLI's SIGTERM handler, whose worker outlives it."""
    code, worker_alive = _sigterm_sweep(tmp_path / "cli", ["-m", "benchmarks.cli"])
    assert code == 128 + signal.SIGTERM
    assert not worker_alive, "the worker outlived the sweep"
    assert " partial " in bench("status", str(tmp_path / "cli")).stdout

    no_handler = ["-c", "import contextlib, sys, benchmarks.cli as c; "
                        "c._sigterm_ends_the_sweep = contextlib.nullcontext; sys.exit(c.main(sys.argv[1:]))"]
    _, orphan_alive = _sigterm_sweep(tmp_path / "control", no_handler)
    assert orphan_alive, "the control's worker stopped: this test cannot tell the fix from its absence"


@pytest.mark.slow
def test_resume_after_sigkill_gives_the_same_curve(sweep: Path, tmp_path: Path) -> None:
    """Kill -9 a sweep right after its first checkpoint, rerun it: same eval curve as the uninterrupted
    run of the same seed in the module's sweep (same arguments, so the same run id)."""
    args = ["--algos", "tdmpc", "--envs", ENV3D, "--seed-list", "0", *TINY]
    killed = tmp_path / "killed"
    (ref_run,) = [p for p in sweep.iterdir() if p.name.startswith("tdmpc__") and "__s0__" in p.name]
    proc = subprocess.Popen([sys.executable, "-m", "benchmarks.cli", "run", *args, "--out", str(killed)],
                            cwd=ROOT, env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)  # its own process group: the sweep and its worker
    ckpt = killed / ref_run.name / "checkpoint.pt"
    try:
        deadline = time.monotonic() + 240
        while not ckpt.exists() and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        assert ckpt.exists(), "no checkpoint appeared"
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the group this test started, nothing else
        proc.wait()
    meta = json.loads((killed / ref_run.name / "run.json").read_text())
    assert meta["status"] == "running" and meta["env_steps"] < 600  # died mid-run, recording nothing
    r = bench("status", str(killed))
    assert " partial " in r.stdout, r.stdout

    r = bench("run", *args, "--out", str(killed))
    assert r.returncode == 0 and "1 done" in r.stdout, r.stderr[-3000:]
    resumed = json.loads((killed / ref_run.name / "run.json").read_text())
    assert resumed["status"] == "done" and resumed["attempts"] == 2
    assert resumed["history"][-1]["resumed_from"] >= 300
    # the killed attempt keeps its provenance and is marked as killed; the resumed one has its own
    first, second = resumed["history"]
    assert first["outcome"].startswith("killed") and first["calibration"]["seconds"] > 0 and first["git"]
    assert second["outcome"] == "done" and second["calibration"]["seconds"] > 0
    assert [s for s, _ in _eval_returns(ref_run)] == [300, 600]
    assert _eval_returns(killed / ref_run.name) == _eval_returns(ref_run)
    assert _eval_probes(killed / ref_run.name) == _eval_probes(ref_run)  # the probe resumes exactly too
    # the redone chunk left no duplicate or missing training rows
    cols = ["env_step", "consistency_loss"]
    pd.testing.assert_frame_equal(pd.read_csv(killed / ref_run.name / "train.csv")[cols],
                                  pd.read_csv(ref_run / "train.csv")[cols])


@pytest.mark.slow
def test_threads_flag_is_the_thread_count_a_run_trains_with(tmp_path: Path) -> None:
    """--threads 2 with a preset that once set one thread itself (smoke): the run trains with 2 torch threads."""
    r = bench("run", "--algos", "tdmpc", "--envs", ENV3D, "--out", str(tmp_path), "--preset", "smoke",
              "--steps", "100", "--eval-every", "100", "--eval-episodes", "1", "--threads", "2",
              "--probe-states", "0", "--progress", "never")
    assert r.returncode == 0 and "1 done" in r.stdout, r.stderr[-3000:]
    (run,) = tmp_path.iterdir()
    meta = json.loads((run / "run.json").read_text())
    assert meta["runtime"] == {"threads": 2, "flush_denormal": True, "keep_freed_memory": True}
    assert "num_threads" not in meta["config"]


@pytest.mark.slow
def test_damaged_folders_and_checkpoints_do_not_stop_the_sweep(sweep: Path, tmp_path: Path) -> None:
    """Four runs copied from the module's sweep and extended to 900 steps: a damaged last checkpoint falls
    back to the previous one (same curve), a damaged one with none before it says how to restart, a damaged
    run.json is left alone, and the healthy run goes on; one line each."""
    out = tmp_path / "copied"
    shutil.copytree(sweep, out, ignore=shutil.ignore_patterns("plots", "report.md"))
    runs = {(p.name.split("__")[0], p.name.split("__")[2]): p for p in out.iterdir()}
    fallback, restart, damaged, healthy = (runs[("tdmpc", "s0")], runs[("tdmpc", "s1")],
                                           runs[("eq-tdmpc-O", "s0")], runs[("eq-tdmpc-O", "s1")])
    reference = sweep / fallback.name
    assert (fallback / "checkpoint.prev.pt").exists()  # the checkpoint at 300 is kept beside the one at 600
    for run in (fallback, restart):
        ckpt = run / "checkpoint.pt"
        ckpt.write_bytes(ckpt.read_bytes()[:5000])  # truncated
    (restart / "checkpoint.prev.pt").unlink()
    (damaged / "run.json").write_text('{"run_id": "eq-td')
    before = {p.name: p.read_bytes() for p in damaged.iterdir() if p.is_file()}

    r = bench("run", "--algos", "eq-tdmpc:O,tdmpc", "--envs", ENV3D, "--seeds", "2", "--out", str(out), *TINY,
              "--steps", "900")
    assert r.returncode == 1 and "4 runs: 1 damaged, 2 done, 1 failed" in r.stdout, r.stdout + r.stderr[-3000:]
    (line,) = [ln for ln in r.stderr.splitlines() if "DAMAGED" in ln]
    assert damaged.name in line and f"{damaged / 'run.json'}: damaged (JSONDecodeError" in line
    assert {p.name: p.read_bytes() for p in damaged.iterdir() if p.is_file()} == before  # left alone

    meta = json.loads((fallback / "run.json").read_text())
    assert meta["status"] == "done" and meta["history"][-1]["resumed_from"] == 300
    assert "not a readable checkpoint" in meta["history"][-1]["checkpoint"]
    assert "resumed from checkpoint.prev.pt" in meta["history"][-1]["checkpoint"]
    assert (fallback / "checkpoint.damaged.pt").exists()
    assert _eval_returns(fallback)[:2] == _eval_returns(reference) and _eval_returns(fallback)[2][0] == 900
    assert f"{fallback.name}: {fallback / 'checkpoint.pt'}: not a readable checkpoint" in r.stderr

    error = json.loads((restart / "run.json").read_text())["error"]["message"]
    assert "\n" not in error and "there is no earlier checkpoint" in error
    assert f"to restart the run from scratch, move {restart} away" in error
    assert json.loads((healthy / "run.json").read_text())["env_steps"] == 900
    states = [ln.split()[1] for ln in bench("status", str(out)).stdout.splitlines() if "__" in ln.split()[0]]
    assert sorted(states) == ["damaged", "done", "done", "failed"]


@pytest.mark.slow
def test_a_run_without_its_checkpoints_trains_again_from_zero(sweep: Path, tmp_path: Path) -> None:
    """A run interrupted at 600 steps whose folder kept its records but lost its checkpoints (a new machine,
    a copy of the committed files): the same command trains it again from zero, says so, and drops the lost
    attempt's evaluations. Those are marked (return -1) so that any kept row would show."""
    src = next(p for p in sweep.iterdir() if p.name.startswith("tdmpc__") and "__s0__" in p.name)
    run = tmp_path / "copied" / src.name
    shutil.copytree(src, run, ignore=shutil.ignore_patterns("checkpoint*", ".lock", "progress.json"))
    meta = json.loads((run / "run.json").read_text())
    (run / "run.json").write_text(json.dumps({**meta, "status": "running"}))
    ev = pd.read_csv(run / "eval.csv")
    ev.assign(**{"return": -1.0}).to_csv(run / "eval.csv", index=False)

    r = bench("run", "--algos", "tdmpc", "--envs", ENV3D, "--seed-list", "0", "--out", str(run.parent), *TINY,
              "--steps", "300")
    assert r.returncode == 0 and "1 done" in r.stdout, r.stdout + r.stderr[-3000:]
    assert _eval_returns(run) == _eval_returns(src)[:1]  # retrained to 300; the stale 600 rows are gone
    assert pd.read_csv(run / "train.csv")["env_step"].max() <= 300
    meta = json.loads((run / "run.json").read_text())
    assert meta["history"][-1]["resumed_from"] is None
    assert meta["history"][-1]["checkpoint"] == "no checkpoint of its 600 env steps: trained again from zero"
    assert "trained again from zero" in r.stderr


@pytest.fixture(scope="module")
def sac_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The folder of an uninterrupted sac run of seed 0 (same arguments as the sweep: evals at 300, 600)."""
    out = tmp_path_factory.mktemp("bench") / "sac-runs"
    r = bench("run", "--algos", "sac", "--envs", ENV3D, "--seed-list", "0", "--out", str(out), *TINY)
    assert r.returncode == 0 and "1 done" in r.stdout, r.stderr[-3000:]
    (run,) = [p for p in out.iterdir() if p.name.startswith("sac__")]
    return run


@pytest.mark.slow
def test_sac_resumed_run_gives_the_same_curve(sac_run: Path, tmp_path: Path) -> None:
    """A sac run stopped at its first checkpoint (300 steps) and resumed by a second gmdp-bench process
    gives the same eval curve and training rows as the uninterrupted run."""
    args = ["--algos", "sac", "--envs", ENV3D, "--seed-list", "0", "--out", str(tmp_path), *TINY]
    r = bench("run", *args, "--steps", "300")
    assert r.returncode == 0 and "1 done" in r.stdout, r.stderr[-3000:]
    run = tmp_path / sac_run.name
    assert [s for s, _ in _eval_returns(run)] == [300]
    r = bench("run", *args)
    assert r.returncode == 0 and "1 done" in r.stdout, r.stderr[-3000:]
    resumed = json.loads((run / "run.json").read_text())
    assert resumed["status"] == "done" and resumed["attempts"] == 2 and resumed["history"][-1]["resumed_from"] == 300
    assert [s for s, _ in _eval_returns(sac_run)] == [300, 600]
    assert _eval_returns(run) == _eval_returns(sac_run)
    cols = ["env_step", "actor_loss", "critic_loss", "ent_coef"]
    train = pd.read_csv(run / "train.csv")[cols]
    assert train["actor_loss"].notna().sum() > 10  # the compared columns hold values after learning starts
    pd.testing.assert_frame_equal(train, pd.read_csv(sac_run / "train.csv")[cols])


@pytest.mark.slow
def test_resume_refuses_checkpoints_with_pickle_payloads(sweep: Path, sac_run: Path, tmp_path: Path,
                                                         payload) -> None:
    """Run folders received from someone else, one per algorithm, whose checkpoint entries carry a pickle
    payload: resuming them fails each run with one line naming the file and the entry; nothing runs."""
    out = tmp_path / "received"
    entry = {"tdmpc": "buffer", "eq-tdmpc": "model", "sac": "replay_buffer"}
    crafted: dict[Path, str] = {}
    for src in [p for p in sweep.iterdir() if "__s0__" in p.name] + [sac_run]:
        shutil.copytree(src, out / src.name)
        path = out / src.name / "checkpoint.pt"
        ckpt = torch.load(path, weights_only=True)  # our own sweep's file: trusted
        name = entry[ckpt["algo"]]
        torch.save({**ckpt, name: payload}, path)
        crafted[path] = name
    assert len(crafted) == 3
    before = {p: p.read_bytes() for p in crafted}
    r = bench("run", "--algos", "eq-tdmpc:O,tdmpc,sac", "--envs", ENV3D, "--seed-list", "0", "--out", str(out),
              *TINY, "--steps", "900")
    assert r.returncode == 1 and "3 failed" in r.stdout, r.stdout + r.stderr[-3000:]
    for path, name in crafted.items():
        message = f"{path}: refused: entry '{name}' holds a pickled object (io.open)"
        error = json.loads((path.parent / "run.json").read_text())["error"]["message"]
        assert error.startswith(f"CheckpointError: {message}") and "\n" not in error, error
        assert message in r.stderr
        assert path.read_bytes() == before[path]  # left as it was
    assert not payload.path.exists()


@pytest.mark.slow
def test_failing_runs_are_recorded_and_the_sweep_goes_on(tmp_path: Path) -> None:
    out = tmp_path / "fail"
    # one worker: the second run starts only after the first one failed
    envs = "bench_faulty_envs:GMDPTest/Raising-v0,bench_faulty_envs:GMDPTest/NaNReward-v0"
    r = bench("run", "--algos", "tdmpc", "--envs", envs, "--out", str(out), "--preset", "smoke",
              "--steps", "500", "--eval-every", "500", "--eval-episodes", "1", "--threads", "1",
              "--set", "log_every=1", "--progress", "never")
    assert r.returncode == 1, r.stdout + r.stderr[-3000:]
    assert "2 failed" in r.stdout
    assert r.stderr.count("FAILED") == 2 and "simulated env crash" in r.stderr
    runs = benchmarks.load_runs(out).set_index("env")
    for env in ("bench_faulty_envs:GMDPTest/Raising-v0", "bench_faulty_envs:GMDPTest/NaNReward-v0"):
        assert runs.loc[env, "status"] == "failed" and runs.loc[env, "error"]
        meta = json.loads((Path(runs.loc[env, "path"]) / "run.json").read_text())
        assert meta["error"]["traceback"] and meta["ended_at"]
    raising = json.loads((Path(runs.loc["bench_faulty_envs:GMDPTest/Raising-v0", "path"]) / "run.json").read_text())
    assert "simulated env crash" in raising["error"]["message"]
    st = bench("status", str(out))
    assert st.stdout.count(" failed ") == 2 and "simulated env crash" in st.stdout


def test_nan_loss_in_log_fails_the_run(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The harness itself rejects a non-finite logged metric (even if the agent does not raise)."""
    from agents.tdmpc.agent import TDMPC
    from benchmarks import runner

    def learn(self, env, n, log=None):
        self.trainer.env_steps += n
        log({"env_step": self.env_steps, "value_loss": float("nan")})

    monkeypatch.setattr(TDMPC, "learn", learn)
    (rs,) = spec.build_sweep("tdmpc", ENV3D, 1, None, "smoke", 100, 100, 1)
    res = runner.execute_run(rs, tmp_path)
    assert res["status"] == "failed" and "non-finite value_loss" in res["error"]
    meta = RunFiles(tmp_path / rs.run_id).read_meta()
    assert meta["status"] == "failed" and meta["error"]["type"] == "NonFiniteLoss"
    assert not (tmp_path / rs.run_id / "eval.csv").exists()


def test_locked_run_is_left_alone(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """The CLI in-process; its worker is a process of its own, which finds the lock held here."""
    from benchmarks.cli import main

    (rs,) = spec.build_sweep("tdmpc", ENV3D, 1, None, "smoke", 400, 400, 1)
    run_dir = tmp_path / rs.run_id
    run_dir.mkdir(parents=True)
    from benchmarks.runner import _base_meta

    theirs = {**_base_meta(rs), "status": "running", "marker": "other sweep"}
    RunFiles(run_dir).write_meta(theirs)
    with RunLock(run_dir):  # as if a second sweep were training this run right now
        code = main(["run", "--algos", "tdmpc", "--envs", ENV3D, "--out", str(tmp_path), "--preset", "smoke",
                     "--steps", "400", "--eval-every", "400", "--eval-episodes", "1", "--progress", "never"])
    out, err = capsys.readouterr()
    assert code == 0, err
    assert "1 locked" in out and "another process is running it" in err
    assert RunFiles(run_dir).read_meta() == theirs
    assert sorted(p.name for p in run_dir.iterdir()) == [".lock", "run.json"]


def _ray_env() -> dict[str, str]:
    # A private test cluster: no token auth (Ray >= 2.5x enables it by default on some setups).
    return {**_env(), "RAY_AUTH_MODE": "disabled", "RAY_USAGE_STATS_ENABLED": "0"}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _pids_of_session(marker: str) -> list[int]:
    """Processes whose command line names this test's private Ray temp dir."""
    pids = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                if marker in (d / "cmdline").read_bytes().decode(errors="replace"):
                    pids.append(int(d.name))
            except OSError:
                pass
    return [p for p in pids if p != os.getpid()]


@pytest.fixture
def ray_head(tmp_path_factory: pytest.TempPathFactory):
    """A real local Ray head on 127.0.0.1 (own ports and temp dir), torn down by pid afterwards."""
    port = _free_port()
    temp_dir = Path("/tmp") / f"ray_gmdp_{os.getpid()}_{port}"  # short: Ray's socket paths are length-limited
    ray_bin = Path(sys.executable).with_name("ray")
    cmd = [str(ray_bin), "start", "--head", "--block", "--node-ip-address", "127.0.0.1", "--port", str(port),
           "--num-cpus", "2", "--include-dashboard", "false", "--temp-dir", str(temp_dir),
           "--disable-usage-stats"]
    proc = subprocess.Popen(cmd, cwd=ROOT, env=_ray_env(), stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:  # the GCS port accepts connections once the head is up
            assert proc.poll() is None, "ray start exited early"
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", port)) == 0:
                    break
            time.sleep(0.2)
        else:
            pytest.fail("the Ray head did not come up in 120 s")
        yield f"127.0.0.1:{port}"
    finally:
        try:
            os.killpg(proc.pid, signal.SIGTERM)
        except ProcessLookupError:
            pass
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        for pid in _pids_of_session(str(temp_dir)):  # Ray daemons that left the group
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        shutil.rmtree(temp_dir, ignore_errors=True)  # Ray's session files: the test leaves no folder behind
        assert not temp_dir.exists()


@pytest.mark.slow
def test_ray_launcher_against_local_head(ray_head: str, tmp_path: Path) -> None:
    out = tmp_path / "ray-runs"
    r = subprocess.run([sys.executable, "-m", "benchmarks.cli", "run", "--algos", "tdmpc", "--envs", ENV3D,
                        "--seeds", "1", "--launcher", "ray", "--address", ray_head, "--out", str(out),
                        "--preset", "smoke", "--steps", "400", "--eval-every", "400", "--eval-episodes", "1",
                        "--threads", "1", "--progress", "never"],
                       capture_output=True, text=True, cwd=ROOT, env=_ray_env(), timeout=400)
    assert r.returncode == 0, r.stdout + r.stderr[-3000:]
    runs = benchmarks.load_runs(out)
    assert len(runs) == 1 and runs["status"].item() == "done"
    meta = json.loads((Path(runs["path"].item()) / "run.json").read_text())
    assert meta["pid"] != os.getpid() and len(benchmarks.load(out)) == 1
