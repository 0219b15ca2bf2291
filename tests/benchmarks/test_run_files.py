"""The validators of a run folder's files (benchmarks/run_files.py) and what the store, the runner and the CLI
do with files that fail them: the issue's findings on damaged and hostile run files, one test each (the
checkpoint entries' own findings are in tests/agents/test_checkpoint.py), and the committed results."""

from __future__ import annotations

import copy
import glob
import json
import shutil
from pathlib import Path

import gymnasium as gym
import pandas as pd
import pytest
import torch

import agents
from benchmarks import run_files, runner, spec
from benchmarks.cli import main
from benchmarks.store import DamagedRun, RunFiles, iter_run_dirs, load_runs

ROOT = Path(__file__).resolve().parents[2]
ENV3D = "GMDP/PointMass3D-1ball-v0"


def _spec(algo: str = "tdmpc", seed: int = 0, steps: int = 400, env: str = ENV3D) -> spec.RunSpec:
    (rs,) = spec.build_sweep(algo, env, None, str(seed), "smoke", steps, 200, 1, probe_states=1)
    return rs


def _run_folder(root: Path, rs: spec.RunSpec, env_steps: int = 400, status: str = "done") -> RunFiles:
    """A run folder as the runner leaves it (run.json, eval.csv with probe and elapsed_s, train.csv), without
    training: evaluations every 200 steps up to ``env_steps``."""
    files = RunFiles(root / rs.run_id)
    files.dir.mkdir(parents=True)
    meta = runner._base_meta(rs)
    meta.update(status=status, env_steps=env_steps, attempts=1, max_return=1000.0, last_eval=3.5,
                history=[{"attempt": 1, "started_at": meta["created_at"], "resumed_from": None, "host": "h",
                          "calibration": {"workload": "told-mlp", "version": 1, "seconds": 0.1, "rounds": 5,
                                          "threads": 1}, "checkpoint_calibrations": [0.1, 0.12],
                          "wall_s": 9.0, "lost_s": 0.0, "outcome": "done", "ended_at": meta["created_at"]}])
    files.write_meta(meta)
    probe = {"equivariance_mean": 0.5, "equivariance_max": 1.5, "equivariance_group": "I"}
    for step in range(200, env_steps + 1, 200):
        files.put_eval(step, [step / 100.0], wall_time=1.7e9 + step, probe=probe, elapsed_s=step / 50)
    files.put_train([{"env_step": s, "episode_return": 1.0, "value_loss": 0.25} for s in (100, 200, 300, 400)
                     if s <= env_steps], after_step=0)
    files.check()  # the control: as written, it passes
    return files


# --------------------------------------------------------------------------- finding 1: run.json's schema
BAD_META = {  # the three, and more of each kind: (change to a valid run.json, what the line names)
    "empty object": (lambda m: {}, "has no 'algo'"),
    "timings a list": (lambda m: {**m, "timings": [1]}, "'timings' is list [1], expected an object"),
    "env_steps a string": (lambda m: {**m, "env_steps": "abc"}, "'env_steps' is 'abc', expected an integer >= 0"),
    "negative seed": (lambda m: {**m, "seed": -1}, "'seed' is -1"),
    "unknown status": (lambda m: {**m, "status": "great"}, "'status' is 'great', expected one of"),
    "nan timing": (lambda m: {**m, "timings": {**m["timings"], "total_s": float("nan")}}, "'total_s' is nan"),
    "bad calibration": (lambda m: {**m, "history": [{**m["history"][0], "calibration": {
        **m["history"][0]["calibration"], "seconds": -1.0}}]}, "'history'[0].'calibration'.'seconds' is -1.0"),
    "bad checkpoint calibration": (lambda m: {**m, "history": [{**m["history"][0], "checkpoint_calibrations": [
        0.1, 0.0]}]}, "'history'[0].'checkpoint_calibrations'[1] is 0.0"),
    "another folder's": (lambda m: {**m, "run_id": "someone-else"}, "is not its folder's name"),
}


@pytest.mark.parametrize("case", sorted(BAD_META))
def test_a_run_json_of_wrong_keys_or_types_is_damaged_in_one_line(tmp_path: Path, case: str,
                                                                    capsys: pytest.CaptureFixture) -> None:
    change, needle = BAD_META[case]
    bad, good = _spec(seed=0), _spec(seed=1)
    files = _run_folder(tmp_path, bad)
    _run_folder(tmp_path, good)
    meta = json.loads(files.meta_path.read_text())
    files.meta_path.write_text(json.dumps(change(meta)))
    with pytest.raises(DamagedRun) as err:
        files.check()
    assert str(err.value).startswith(f"{files.meta_path}: damaged (") and needle in str(err.value), str(err.value)
    assert "\n" not in str(err.value)
    runs = load_runs(tmp_path).set_index("run_id")
    assert runs["status"].to_dict() == {bad.run_id: "damaged", good.run_id: "done"}
    assert main(["status", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert f"{bad.run_id}  damaged  {files.meta_path}: damaged (" in out and "total: 1 damaged, 1 done" in out


def test_run_with_a_damaged_run_json_is_reported_not_a_traceback(tmp_path: Path,
                                                                 capsys: pytest.CaptureFixture) -> None:
    """`run` checks every run folder in the parent before any worker starts (today's main: a ValueError
    from int('abc') in the parent, the sweep ends in a traceback)."""
    rs = _spec()
    files = _run_folder(tmp_path, rs)
    files.meta_path.write_text(json.dumps({**json.loads(files.meta_path.read_text()), "env_steps": "abc"}))
    before = {p.name: p.read_bytes() for p in files.dir.iterdir()}
    code = main(["run", "--algos", "tdmpc", "--envs", ENV3D, "--seed-list", "0", "--preset", "smoke", "--steps",
                 "400", "--eval-every", "200", "--eval-episodes", "1", "--probe-states", "1", "--progress", "never",
                 "--out", str(tmp_path)])
    out, err = capsys.readouterr()
    assert code == 1 and "1 runs: 1 damaged" in out
    (line,) = [ln for ln in err.splitlines() if "DAMAGED" in ln]
    assert "'env_steps' is 'abc'" in line
    assert {p.name: p.read_bytes() for p in files.dir.iterdir()} == before


def test_report_and_plot_leave_a_damaged_run_out(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    bad = _run_folder(tmp_path, _spec(seed=0))
    _run_folder(tmp_path, _spec(seed=1))
    bad.meta_path.write_text(json.dumps({**json.loads(bad.meta_path.read_text()), "timings": [1]}))
    assert main(["report", str(tmp_path), "--reps", "20"]) == 0
    assert "| tdmpc " in capsys.readouterr().out
    assert main(["plot", str(tmp_path), "--out", str(tmp_path.parent / "plots"), "--reps", "20"]) == 0
    assert (tmp_path.parent / "plots" / "aggregate.png").exists()


# --------------------------------------------------------------------------- finding 3: a worker that died early
def test_a_worker_dead_before_it_recorded_its_attempt_is_not_reported_with_the_old_status(tmp_path: Path) -> None:
    from benchmarks.launchers import _outcome_from_store

    rs = _spec(steps=600)  # a run done at 400, now asked for 600
    files = _run_folder(tmp_path, _spec(steps=400))
    res = _outcome_from_store(rs, tmp_path, 1, attempts_before=1)  # run.json still says attempt 1, done
    assert res["status"] == "failed" and "before it recorded its attempt" in res["error"]
    meta = files.read_meta()
    assert meta["status"] == "failed" and "exited with code 1" in meta["error"]["message"]
    # The control: a worker that recorded its attempt is reported as run.json says.
    files.write_meta({**meta, "status": "done", "attempts": 2, "error": None})
    assert _outcome_from_store(rs, tmp_path, 0, attempts_before=1)["status"] == "done"


# --------------------------------------------------------------------------- finding 4: cut lines
CUT = {  # what the file's last line becomes
    "inside the return": "600,0,3.3464",
    "inside the probe": "600,0,6.0,1700000600.0,12.0,0.5,1.2",
    "inside the group, newline gone": None,
}


@pytest.mark.parametrize("case", sorted(CUT))
def test_an_eval_csv_cut_inside_its_last_line_is_damaged(tmp_path: Path, case: str) -> None:
    files = _run_folder(tmp_path, _spec(steps=600), env_steps=600)
    text = files.eval_path.read_text()
    lines = text.splitlines()
    assert lines[-1].startswith("600,0,")
    cut = "\n".join(lines[:-1] + [CUT[case]]) + "\n" if CUT[case] else text[:-2]  # "...,I\n" -> "...,"
    files.eval_path.write_text(cut)
    with pytest.raises(DamagedRun, match=r"eval.csv: damaged \("):
        files.check()


def test_a_train_csv_cut_inside_its_last_line_is_damaged(tmp_path: Path) -> None:
    files = _run_folder(tmp_path, _spec())
    files.train_path.write_bytes(files.train_path.read_bytes()[:-3])
    with pytest.raises(DamagedRun, match="its last line is cut"):
        files.check()
    with pytest.raises(DamagedRun):  # and nothing truncates it on top: put_train reads it through the check
        files.put_train([], after_step=0)


# --------------------------------------------------------------------------- findings 2, 5: checkpoints of the run
@pytest.fixture(scope="module")
def saved(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Checkpoints at 200 env steps (smoke preset: still seeding, no updates): tdmpc seeds 0 and 1, sac,
    eq-tdmpc:O, tdmpc with another learning rate, and tdmpc on another env of the same spaces."""
    out = tmp_path_factory.mktemp("ckpts")
    made = {"own": ("tdmpc", ENV3D, 0, {}), "seed 1": ("tdmpc", ENV3D, 1, {}), "sac": ("sac", ENV3D, 0, {}),
            "eq-tdmpc": ("eq-tdmpc", ENV3D, 0, {"group": "O"}), "lr": ("tdmpc", ENV3D, 0, {"lr": 0.01}),
            "env": ("tdmpc", "GMDP/PointMass3D-1ball-small-v0", 0, {})}
    paths = {}
    for name, (algo, env_id, seed, kw) in made.items():
        env = gym.make(env_id)
        agent = agents.make(algo, env, preset="smoke", seed=seed, **kw)
        agent.learn(env, 200)
        paths[name] = out / f"{name}.pt"
        agent.save(paths[name])
    return paths


@pytest.mark.parametrize("other,needle", [("seed 1", "its seed is 1, the run's 0"),
                                          ("sac", "its algorithm is 'sac', the run's 'tdmpc'"),
                                          ("eq-tdmpc", "its algorithm is 'eq-tdmpc'"),
                                          ("lr", "its config field 'lr' is 0.01"),
                                          ("env", "its env is 'GMDP/PointMass3D-1ball-small-v0'")])
def test_a_checkpoint_of_another_run_is_refused_before_anything_is_written(saved, tmp_path: Path,
                                                                           other: str, needle: str) -> None:
    from agents.checkpoint import CheckpointError, UnreadableCheckpoint

    rs = _spec(steps=600)
    files = _run_folder(tmp_path, rs, env_steps=200, status="partial")
    shutil.copy(saved["own"], files.previous_checkpoint_path)  # a readable own one to fall back to
    shutil.copy(saved[other], files.checkpoint_path)
    before = {p.name: p.read_bytes() for p in files.dir.iterdir()}
    with pytest.raises(CheckpointError) as err:
        runner._resume(files, gym.make(ENV3D), rs, files.read_meta())
    text = str(err.value)
    assert not isinstance(err.value, UnreadableCheckpoint)  # refused: never skipped for the previous one
    assert text.startswith(f"{files.checkpoint_path}: refused: it is not a checkpoint of run {rs.run_id}")
    assert needle in text and "\n" not in text, text
    assert {p.name: p.read_bytes() for p in files.dir.iterdir()} == before
    # The control: the run's own checkpoint resumes.
    shutil.copy(saved["own"], files.checkpoint_path)
    agent, note = runner._resume(files, gym.make(ENV3D), rs, files.read_meta())
    assert agent.env_steps == 200 and note is None


def test_a_checkpoint_with_negative_env_steps_empties_nothing(saved, tmp_path: Path) -> None:
    """Today's main: drop_eval_after(-1000) empties eval.csv, and only then does the run fail."""
    rs = _spec(steps=600)
    files = _run_folder(tmp_path, rs, env_steps=200, status="partial")
    ckpt = torch.load(saved["own"], weights_only=True)
    ckpt["counters"]["env_steps"] = -1000
    torch.save(ckpt, files.checkpoint_path)
    before = {p.name: p.read_bytes() for p in files.dir.iterdir() if p.name != "run.json"}
    res = runner.execute_run(rs, tmp_path)
    assert res["status"] == "failed" and "'counters.env_steps' is -1000" in res["error"], res
    assert {p.name: p.read_bytes() for p in files.dir.iterdir() if p.name not in ("run.json", ".lock",
                                                                                  "progress.json")} == before


def test_a_checkpoint_past_the_runs_steps_is_refused(saved, tmp_path: Path) -> None:
    rs = _spec(steps=600)
    files = _run_folder(tmp_path, rs, env_steps=600, status="failed")  # run.json: 600; the checkpoint: 200
    shutil.copy(saved["own"], files.checkpoint_path)
    with pytest.raises(ValueError, match="it is at env step 200, run.json at 600"):
        runner._resume(files, gym.make(ENV3D), rs, files.read_meta())


# --------------------------------------------------------------------------- finding 8: leftover temporary files
def test_leftover_temporary_files_of_a_killed_save_are_removed_at_the_next_start(tmp_path: Path, caplog) -> None:
    rs = _spec()
    files = _run_folder(tmp_path, rs)
    (files.dir / ".checkpoint.pt.4242.tmp").write_bytes(b"\0" * 5000)  # _save_checkpoint's, killed
    (files.dir / "..checkpoint.pt.4242.tmp.k2j3.tmp").write_bytes(b"\0" * 100)  # atomic_write's inside it
    (files.dir / "notes.tmp").write_text("the user's")  # not a temporary file of a save: kept
    with caplog.at_level("WARNING", logger="benchmarks.runner"):
        assert runner.execute_run(rs, tmp_path)["status"] == "skipped"  # done: only the leftovers go
    assert sorted(p.name for p in files.dir.iterdir() if p.name.endswith(".tmp")) == ["notes.tmp"]
    assert "removed 2 temporary files of a killed save: ..checkpoint.pt.4242.tmp.k2j3.tmp (100 bytes), " \
           ".checkpoint.pt.4242.tmp (5,000 bytes)" in caplog.text


# --------------------------------------------------------------------------- the committed results
def test_every_committed_run_passes_the_validators() -> None:
    roots = sorted({str(Path(p).parent.parent) for p in glob.glob(str(ROOT / "results/**/run.json"), recursive=True)})
    dirs = [d for r in roots for d in iter_run_dirs(r)]
    assert len(dirs) >= 90
    for d in dirs:
        RunFiles(d).check()


def test_validators_accept_what_the_runner_writes_and_older_runs() -> None:
    meta = runner._base_meta(_spec())
    run_files.check_meta(copy.deepcopy(meta))
    old = {k: v for k, v in meta.items() if k not in ("probe_states", "history", "attempts")}
    run_files.check_meta(old)  # from before those keys
    ev = pd.DataFrame({"env_step": [200, 400], "episode": [0, 0], "return": [1.0, 2.0], "wall_time": [1.0, 2.0],
                       "elapsed_s": [float("nan"), 4.0]})  # elapsed_s recorded from the second attempt on
    run_files.check_eval(ev)
    with pytest.raises(run_files.Invalid, match="episodes are not numbered"):
        run_files.check_eval(ev.assign(episode=[1, 0]))
    with pytest.raises(run_files.Invalid, match="recorded twice"):
        run_files.check_eval(ev.assign(env_step=[200, 200]))
