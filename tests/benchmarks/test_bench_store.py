"""Results store: atomic writes, idempotent eval/train rows, locks, naming and the long-format loader."""

from __future__ import annotations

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


def _meta(run: str, algo: str = "tdmpc", seed: int = 0, **kw) -> dict:
    return {"run_id": run, "algo": algo, "group": kw.get("group"), "env": "GMDP/PointMass3D-1ball-v0",
            "seed": seed, "preset": "smoke", "overrides": {}, "status": kw.get("status", "done"),
            "env_steps": kw.get("env_steps", 1000), "steps": 1000,
            "timings": {"total_s": 3.0, "learn_s": 2.0, "eval_s": 1.0}, "steps_per_s": 500.0,
            "param_counts": {"encoder": 10, "dynamics": 20}}


def test_round_trip_long_format(tmp_path: Path) -> None:
    for seed in (0, 1):
        f = RunFiles(tmp_path / f"r{seed}")
        f.dir.mkdir()
        f.write_meta(_meta(f.dir.name, seed=seed))
        f.put_eval(500, [100.0 + seed, 200.0], wall_time=1.0)
        f.put_eval(1000, [300.0, 400.0], wall_time=2.0)
    df = store.load(tmp_path)
    assert len(df) == 8
    assert {"algo", "env", "seed", "preset", "env_step", "episode", "return", "score", "label"} <= set(df)
    assert df["score"].tolist() == pytest.approx((df["return"] / 1000).tolist())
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
    f = RunFiles(tmp_path / "r")
    f.dir.mkdir()
    f.write_meta(_meta("r", status="running", env_steps=500))
    assert store.load_runs(tmp_path)["status"].item() == "partial"  # nobody holds its lock
    with RunLock(f.dir):
        assert store.load_runs(tmp_path)["status"].item() == "running"


def test_run_id_is_stable_and_separates_overrides() -> None:
    a = store.run_id("eq-tdmpc-O", "GMDP/PointMass3D-1ball-v0", 3, "cpu", {"lr": 1e-3, "batch_size": 64})
    b = store.run_id("eq-tdmpc-O", "GMDP/PointMass3D-1ball-v0", 3, "cpu", {"batch_size": 64, "lr": 1e-3})
    c = store.run_id("eq-tdmpc-O", "GMDP/PointMass3D-1ball-v0", 3, "cpu", {"lr": 3e-4, "batch_size": 64})
    assert a == b != c
    assert a.startswith("eq-tdmpc-O__GMDP_PointMass3D-1ball-v0__s3__cpu__") and "/" not in a


def test_load_empty_dir(tmp_path: Path) -> None:
    df = store.load(tmp_path)
    assert isinstance(df, pd.DataFrame) and len(df) == 0 and "score" in df


def test_labels_show_only_overrides_that_tell_variants_apart(tmp_path: Path) -> None:
    variants = [("a", "eq-tdmpc", "O", {"log_every": 5, "eq_pi": True}),
                ("b", "eq-tdmpc", "O", {"log_every": 5, "eq_pi": False}),
                ("c", "tdmpc", None, {"log_every": 5}),
                ("d", "tdmpc", None, {"log_every": 5})]
    for name, algo, group, ov in variants:
        f = RunFiles(tmp_path / name)
        f.dir.mkdir()
        m = _meta(name, algo=algo, group=group)
        m["overrides"] = ov
        f.write_meta(m)
    labels = store.load_runs(tmp_path).set_index("run_id")["label"].to_dict()
    assert labels == {"a": "eq-tdmpc-O[eq_pi=True]", "b": "eq-tdmpc-O[eq_pi=False]", "c": "tdmpc", "d": "tdmpc"}


def test_probe_columns_round_trip_and_old_runs_still_load(tmp_path: Path) -> None:
    new, old = RunFiles(tmp_path / "new"), RunFiles(tmp_path / "old")
    for f, seed in ((new, 0), (old, 1)):
        f.dir.mkdir()
        f.write_meta(_meta(f.dir.name, seed=seed))
    probe = {"equivariance_mean": 1e-7, "equivariance_max": 3e-7, "equivariance_group": "O"}
    new.put_eval(500, [1.0, 2.0], wall_time=0.0, probe=probe)
    new.put_eval(1000, [3.0, 4.0], wall_time=0.0)  # an evaluation without a probe
    # A run folder from before the probe: eval.csv without its columns.
    old.eval_path.write_text("env_step,episode,return,wall_time\n500,0,5.0,0.0\n")
    df = store.load(tmp_path)
    assert list(df.columns[-3:]) == list(store.PROBE_COLUMNS) and len(df) == 5
    got = df[df["run_id"] == "new"].set_index(["env_step", "episode"])
    assert got.loc[(500, 1), "equivariance_mean"] == 1e-7 and got.loc[(500, 0), "equivariance_group"] == "O"
    assert pd.isna(got.loc[(1000, 0), "equivariance_max"])
    assert df.loc[df["run_id"] == "old", "equivariance_mean"].isna().all()
    assert df["equivariance_mean"].dtype == "float64"
    new.put_eval(500, [1.5, 2.5], wall_time=0.0, probe=probe)  # still idempotent by step
    assert new.read_eval()["env_step"].tolist() == [500, 500, 1000, 1000]
