"""Results store: atomic writes, idempotent eval/train rows, locks, naming and the long-format loader."""

from __future__ import annotations

import datetime
import io
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pandas as pd
import pytest

from benchmarks import store
from benchmarks.store import RunFiles, RunLock, RunLocked
from run_folders import named_run


def _new_run(root: Path, algo: str = "tdmpc", seed: int = 0, **kw) -> RunFiles:
    """A run folder named by its run id, holding a run.json of ``kw``'s fields over a finished smoke run's."""
    return named_run(root, {"algo": algo, "group": None, "env": "GMDP/PointMass3D-1ball-v0", "seed": seed,
                             "preset": "smoke", "overrides": {}, "status": "done", "env_steps": 1000, "steps": 1000,
                             "timings": {"total_s": 3.0, "learn_s": 2.0, "eval_s": 1.0}, "steps_per_s": 500.0,
                             "param_counts": {"encoder": 10, "dynamics": 20}, **kw})


def test_round_trip_long_format(tmp_path: Path) -> None:
    for seed in (0, 1):
        f = _new_run(tmp_path, seed=seed)
        f.put_eval(500, [100.0 + seed, 200.0], wall_time=1.0)
        f.put_eval(1000, [300.0, 400.0], wall_time=2.0)
    df = store.load(tmp_path)
    assert len(df) == 8
    assert {"algo", "env", "seed", "preset", "env_step", "episode", "return", "score", "label"} <= set(df)
    # scored by the maximum return the env declares: GMDP tasks, return / 1000
    assert df["score"].tolist() == pytest.approx((df["return"] / 1000).tolist())
    assert set(df["score_unit"]) == {"return / 1000"}
    r = df[(df.seed == 1) & (df.env_step == 500) & (df.episode == 0)]
    assert r["return"].item() == 101.0
    runs = store.load_runs(tmp_path)
    assert runs["params"].tolist() == [30, 30]  # no "total" key: the components are summed
    assert set(runs["status"]) == {"done"}


def test_eval_rows_idempotent_by_step(tmp_path: Path) -> None:
    f = RunFiles(tmp_path)
    f.put_eval(100, [1.0, 2.0], wall_time=0.0)
    f.put_eval(200, [3.0, 4.0], wall_time=0.0)
    f.put_eval(100, [5.0, 6.0], wall_time=0.0)  # a re-done eval replaces, never duplicates
    ev = f.read_eval()
    assert ev["env_step"].tolist() == [100, 100, 200, 200]
    assert ev["return"].tolist() == [5.0, 6.0, 3.0, 4.0]


def test_eval_rows_past_the_resume_step_are_dropped(tmp_path: Path) -> None:
    f = RunFiles(tmp_path)
    f.drop_eval_after(0)  # no eval.csv yet: nothing to drop, nothing written
    assert not f.eval_path.exists()
    for step in (100, 200, 300):
        f.put_eval(step, [float(step)], wall_time=0.0)
    f.drop_eval_after(100)  # resumed from the checkpoint at 100: the evaluations at 200 and 300 are redone
    assert f.eval_steps() == [100] and f.read_eval()["return"].tolist() == [100.0]


def test_rewriting_a_table_keeps_every_float_bit_exact(tmp_path: Path) -> None:
    # 912.7555772777217 is one ulp off when read back with pandas' default float parser.
    ret = 912.7555772777217
    assert pd.read_csv(io.StringIO(f"r\n{ret!r}\n"))["r"][0] != ret  # the control: the default parser
    f = RunFiles(tmp_path)
    f.put_eval(100, [ret], wall_time=ret)
    for step in (200, 300):  # each new step rewrites the earlier rows
        f.put_eval(step, [1.0], wall_time=0.0)
    ev = f.read_eval()
    assert ev.loc[ev["env_step"] == 100, ["return", "wall_time"]].to_numpy().tolist() == [[ret, ret]]


def test_train_rows_past_checkpoint_are_dropped(tmp_path: Path) -> None:
    f = RunFiles(tmp_path)
    f.put_train([{"env_step": 100, "loss": 1.0}, {"env_step": 200, "loss": 2.0}], after_step=0)
    # the chunk 200->300 died before its checkpoint; its rows are redone from the checkpoint at 200
    f.put_train([{"env_step": 300, "loss": 3.0}], after_step=200)
    f.put_train([{"env_step": 300, "loss": 3.5}], after_step=200)
    tr = f.read_train()
    assert tr["env_step"].tolist() == [100, 200, 300]
    assert tr["loss"].tolist() == [1.0, 2.0, 3.5]


def test_atomic_write_failure_keeps_old_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    p = tmp_path / "run.json"
    store.atomic_write_json(p, {"a": 1})

    def boom(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(store.os, "replace", boom)
    with pytest.raises(OSError, match="disk full"):
        store.atomic_write_json(p, {"a": 2})
    monkeypatch.undo()
    assert json.loads(p.read_text()) == {"a": 1}
    assert [x.name for x in tmp_path.iterdir()] == ["run.json"]  # the temp file was cleaned up


def test_atomic_write_survives_sigkill(tmp_path: Path) -> None:
    """A writer killed at a random moment leaves a complete old or new file, never a torn one."""
    target = tmp_path / "eval.json"
    code = textwrap.dedent(f"""
        from benchmarks.store import atomic_write_json
        i = 0
        while True:
            atomic_write_json({str(target)!r}, {{"i": i, "pad": ["x" * 64] * 2000}})
            i += 1
    """)
    proc = subprocess.Popen([sys.executable, "-c", code])
    try:
        deadline = time.monotonic() + 20
        while not target.exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        seen = set()
        for _ in range(20):  # read while it writes, then kill it mid-stream
            d = json.loads(target.read_text())
            assert len(d["pad"]) == 2000
            seen.add(d["i"])
            time.sleep(0.01)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait()
    d = json.loads(target.read_text())
    assert len(d["pad"]) == 2000 and len(seen) > 1


def test_nan_becomes_null_in_json(tmp_path: Path) -> None:
    store.atomic_write_json(tmp_path / "x.json", {"loss": float("nan"), "ok": 1.5})
    assert json.loads((tmp_path / "x.json").read_text()) == {"loss": None, "ok": 1.5}


def test_lock_excludes_second_holder_and_dies_with_process(tmp_path: Path) -> None:
    lock = RunLock(tmp_path)
    lock.acquire()
    try:
        assert store.is_locked(tmp_path)
        with pytest.raises(RunLocked):
            RunLock(tmp_path).acquire()  # a second descriptor, as another sweep would have
        # another process sees it too
        r = subprocess.run([sys.executable, "-c",
                            f"from benchmarks.store import is_locked; print(is_locked({str(tmp_path)!r}))"],
                           capture_output=True, text=True, check=True)
        assert r.stdout.strip() == "True"
    finally:
        lock.release()
    assert not store.is_locked(tmp_path)
    # a holder killed with SIGKILL releases it (the kernel drops flocks of dead processes)
    proc = subprocess.Popen([sys.executable, "-c",
                             f"from benchmarks.store import RunLock; import time; RunLock({str(tmp_path)!r}).acquire();"
                             "print('held', flush=True); time.sleep(60)"], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "held"
        assert store.is_locked(tmp_path)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait()
    assert not store.is_locked(tmp_path)


def test_interrupted_running_run_reads_partial(tmp_path: Path) -> None:
    f = _new_run(tmp_path, status="running", env_steps=500)
    assert store.load_runs(tmp_path)["status"].item() == "partial"  # nobody holds its lock
    with RunLock(f.dir):
        assert store.load_runs(tmp_path)["status"].item() == "running"


def test_load_empty_dir(tmp_path: Path) -> None:
    df = store.load(tmp_path)
    assert isinstance(df, pd.DataFrame) and len(df) == 0 and "score" in df


def test_labels_show_only_overrides_that_tell_variants_apart(tmp_path: Path) -> None:
    variants = {"a": ("eq-tdmpc", "O", {"log_every": 5, "eq_pi": True}),
                "b": ("eq-tdmpc", "O", {"log_every": 5, "eq_pi": False}),
                "c": ("tdmpc", None, {"log_every": 5}),
                "d": ("tdmpc", None, {"log_every": 5})}
    ids = {name: _new_run(tmp_path, algo=algo, group=group, seed=i, overrides=ov).dir.name
           for i, (name, (algo, group, ov)) in enumerate(variants.items())}
    by_id = store.load_runs(tmp_path).set_index("run_id")["label"].to_dict()
    labels = {name: by_id[rid] for name, rid in ids.items()}
    assert labels == {"a": "eq-tdmpc-O[eq_pi=True]", "b": "eq-tdmpc-O[eq_pi=False]", "c": "tdmpc", "d": "tdmpc"}
    # the settings read back from a label are the ones it was made with
    assert store.label_settings(labels["b"]) == {"eq_pi=False"} and store.label_settings(labels["c"]) == set()
    assert store.label_settings("tdmpc[a=1,b=x]@cpu") == {"a=1", "b=x", "@cpu"}


def test_probe_columns_round_trip_and_old_runs_still_load(tmp_path: Path) -> None:
    new, old = _new_run(tmp_path, seed=0), _new_run(tmp_path, seed=1)
    probe = {"equivariance_mean": 1e-7, "equivariance_max": 3e-7, "equivariance_group": "O"}
    new.put_eval(500, [1.0, 2.0], wall_time=0.0, probe=probe)
    new.put_eval(1000, [3.0, 4.0], wall_time=0.0)  # an evaluation without a probe
    # A run folder from before the probe: eval.csv without its columns.
    old.eval_path.write_text("env_step,episode,return,wall_time\n500,0,5.0,0.0\n")
    df = store.load(tmp_path)
    assert list(df.columns[-3:]) == list(store.PROBE_COLUMNS) and len(df) == 5
    got = df[df["run_id"] == new.dir.name].set_index(["env_step", "episode"])
    assert got.loc[(500, 1), "equivariance_mean"] == 1e-7 and got.loc[(500, 0), "equivariance_group"] == "O"
    assert pd.isna(got.loc[(1000, 0), "equivariance_max"])
    assert df.loc[df["run_id"] == old.dir.name, "equivariance_mean"].isna().all()
    assert df["equivariance_mean"].dtype == "float64"
    new.put_eval(500, [1.5, 2.5], wall_time=0.0, probe=probe)  # still idempotent by step
    assert new.read_eval()["env_step"].tolist() == [500, 500, 1000, 1000]


def _healthy_run(root: Path, seed: int = 0, **meta) -> RunFiles:
    f = _new_run(root, seed=seed, **meta)
    f.put_eval(1000, [300.0, 400.0], wall_time=1.0)
    f.put_train([{"env_step": 500, "value_loss": 0.1}, {"env_step": 1000, "value_loss": 0.2}], after_step=0)
    return f


DAMAGE = {  # file -> (what is written into it, what the one-line error says)
    "run.json": [(b'{"run_id": "r", "status": "do', "JSONDecodeError"), (b"\xff\xfe\x00", "UnicodeDecodeError"),
                 (b"[1, 2]", "holds a JSON list, not an object"), (b"[" * 100_000, "RecursionError")],
    "eval.csv": [(b"env_step,episode,return,wall_time\n1000,0,300.0,1.0\n1000,1", "its last line is cut"),
                 (b"env_step,episode,return,wall_time\n1000,0,300.0,1.0\n1000,1\n", "missing or non-numeric"),
                 (b"\x00\x9f\xffgarbage\n\x01,\x02\n", "damaged ("),
                 (b"step,ep,ret\n1,2,3\n", "no 'env_step' column"),
                 (b'env_step,episode,return\n1000,0,"a"\n1000,1,"b"\n', "'return' holds missing or non-numeric")],
    "train.csv": [(b"env_step,value_loss\n500,0.1\nfive hundred,0.2\n", "'env_step' holds missing or non-numeric")],
}


@pytest.mark.parametrize("name,content,message", [(n, c, m) for n, cases in DAMAGE.items() for c, m in cases])
def test_a_damaged_file_is_one_line_naming_it(tmp_path: Path, name: str, content: bytes, message: str) -> None:
    f = _healthy_run(tmp_path)
    f.check()  # the control: the same folder before the damage reads fine
    (f.dir / name).write_bytes(content)
    with pytest.raises(store.DamagedRun) as err:
        f.check()
    text = str(err.value)
    assert text.startswith(f"{f.dir / name}: damaged (") and message in text and "\n" not in text, text


@pytest.mark.parametrize("field,value", [("seed", 3), ("algo", "sac"), ("group", "O"), ("env", "GMDP/Reacher-easy-v0"),
                                         ("preset", "cpu"), ("overrides", {"lr": 0.1})])
def test_a_run_json_of_another_run_is_damaged(tmp_path: Path, field: str, value: object) -> None:
    f = _healthy_run(tmp_path)
    f.check()  # the control: its own run.json
    meta = json.loads(f.meta_path.read_text())
    f.meta_path.write_text(json.dumps({**meta, field: value}))  # run_id still the folder's: only the field lies
    with pytest.raises(store.DamagedRun) as err:
        f.check()
    assert (f"{f.meta_path}: damaged (its algo, group, env, seed, preset and overrides are those of run "
            in str(err.value)) and f"not of its folder {f.dir.name!r}" in str(err.value)


def test_a_damaged_progress_file_costs_only_its_progress_bar(tmp_path: Path) -> None:
    f = _healthy_run(tmp_path)
    good = {"run_id": f.dir.name, "env_step": 500, "target": 1000, "last_eval": None, "status": "running"}
    f.progress_path.write_text(json.dumps(good))
    assert f.read_progress() == good  # the control
    for content in ("[" * 100_000, '{"env_step": "abc"}', "[1]", '{"last_eval": "high"}', "\xff"):
        f.progress_path.write_text(content)
        assert f.read_progress() is None, content


def test_damaged_run_folders_are_reported_and_the_others_load(tmp_path: Path, caplog) -> None:
    r0, r1, r2 = (_healthy_run(tmp_path, seed=seed).dir.name for seed in range(3))
    (tmp_path / r0 / "run.json").write_text('{"status": ')
    (tmp_path / r1 / "eval.csv").write_bytes(b"\x00\xff\xfe")
    runs = store.load_runs(tmp_path).set_index("run_id")
    assert runs["status"].to_dict() == {r0: "damaged", r1: "damaged", r2: "done"}
    assert f"{r0}/run.json: damaged (JSONDecodeError" in runs.loc[r0, "error"]
    assert f"{r1}/eval.csv: damaged (" in runs.loc[r1, "error"]
    assert runs.loc[r1, "algo"] == "tdmpc" and pd.isna(runs.loc[r1, "label"])  # readable meta, no label
    assert runs.loc[r2, "label"] == "tdmpc"
    with caplog.at_level("WARNING", logger="benchmarks.store"):
        df = store.load(tmp_path)
    assert set(df["run_id"]) == {r2} and len(df) == 2
    assert sorted(r.getMessage().split(" is damaged")[0] for r in caplog.records) == [f"run {r0}", f"run {r1}"]


def test_scores_use_the_maximum_return_the_run_recorded(tmp_path: Path) -> None:
    cases = {"gmdp": {"max_return": 1000.0}, "half": {"max_return": 500.0}, "raw": {"max_return": None},
             # from before run.json held it: what the env declares now (GMDP: 1000), else raw returns
             "old-gmdp": {}, "old-other": {"env": "NoSuchModule:Gone-v0"}}
    ids = {_healthy_run(tmp_path, seed=i, **meta).dir.name: name for i, (name, meta) in enumerate(cases.items())}
    df = store.load(tmp_path).drop_duplicates("run_id").set_index("run_id").rename(index=ids)
    assert df.loc["gmdp", "score"] == df.loc["old-gmdp", "score"] == 0.3
    assert df.loc["half", "score"] == 0.6 and df.loc["half", "score_unit"] == "return / 500"
    assert df.loc["raw", "score"] == df.loc["old-other", "score"] == 300.0
    assert df["score_unit"].to_dict() == {"gmdp": "return / 1000", "half": "return / 500", "raw": "raw return",
                                          "old-gmdp": "return / 1000", "old-other": "raw return"}


def _evals(steps_walls: list[tuple[int, float]]) -> pd.DataFrame:
    return pd.DataFrame({"env_step": [s for s, _ in steps_walls], "wall_time": [w for _, w in steps_walls]})


def test_elapsed_at_evals_reconstructs_the_compute_time_of_runs_recorded_without_it() -> None:
    t0 = datetime.datetime(2026, 1, 1, tzinfo=datetime.timezone.utc).timestamp()
    iso = (lambda t: datetime.datetime.fromtimestamp(t, datetime.timezone.utc).isoformat())
    # attempt 1 from zero at t0: evals at +100 and +200; killed. Attempt 2 at t0 + 1000 resumes from 200:
    # its evals count from the time of 200's evaluation (200 s).
    ev = _evals([(100, t0 + 100), (200, t0 + 200), (300, t0 + 1150)])
    meta = {"history": [{"started_at": iso(t0), "resumed_from": None},
                        {"started_at": iso(t0 + 1000), "resumed_from": 200}]}
    assert store.elapsed_at_evals(ev, meta).tolist() == [100.0, 200.0, 350.0]
    # The eval of the resumed step recorded by the resumed attempt itself: attempt 2's offset comes only from
    # the run's end (total_s at ended_at); attempt 1 keeps its own.
    ev = _evals([(100, t0 + 100), (200, t0 + 1010), (300, t0 + 1110)])
    meta = {"status": "done", "ended_at": iso(t0 + 1110), "timings": {"total_s": 500.0},
            "history": [{"started_at": iso(t0), "resumed_from": None},
                        {"started_at": iso(t0 + 1000), "resumed_from": 200}]}
    assert store.elapsed_at_evals(ev, meta).tolist() == [100.0, 400.0, 500.0]
    meta.pop("status")  # control: without the run's end nothing tells attempt 2's offset
    assert store.elapsed_at_evals(ev, meta).isna().tolist() == [False, True, True]
    # A recorded column wins.
    ev["elapsed_s"] = [1.0, 2.0, 3.0]
    assert store.elapsed_at_evals(ev, meta).tolist() == [1.0, 2.0, 3.0]


def test_calibration_seconds_is_the_mean_over_attempts_of_the_current_workload() -> None:
    from benchmarks import calibration

    cal = {"workload": calibration.WORKLOAD, "version": calibration.VERSION}
    meta = {"history": [{"calibration": {**cal, "seconds": 0.1}}, {"calibration": {**cal, "seconds": 0.3}},
                        {"calibration": {**cal, "version": calibration.VERSION + 1, "seconds": 9.0},
                         "checkpoint_calibrations": [9.0]}, {}]}
    assert store.calibration_seconds(meta) == pytest.approx(0.2)
    assert store.calibration_seconds({"history": [{}]}) is None
    # the measurements after each checkpoint count as the attempt's start does (a load that came mid-run)
    meta["history"][1]["checkpoint_calibrations"] = [0.5, 0.7]
    assert store.calibration_seconds(meta) == pytest.approx((0.1 + 0.3 + 0.5 + 0.7) / 4)
