"""The ten findings of the hostile-files audit, each reproduced from the outside and shown handled.

Every test drives only what a user touches: ``gmdp-bench`` (``benchmarks.cli.main``), ``agents.load`` and the
files of a finished smoke sweep (tdmpc, PointMass3D-1ball, 600 env steps, an evaluation every 200, 2 seeds).
Each one mutates seed 0's run the way the audit did and asserts what a researcher must see: one line naming
the file, no traceback, nothing of the run changed, and seed 1 untouched. ``test_run_files.py``,
``test_checkpoint.py`` and ``test_bench_cli.py`` test the mechanisms behind these outcomes in detail.
"""

from __future__ import annotations

import glob
import json
import os
import shutil
from pathlib import Path

import gymnasium as gym
import pytest
import torch

import agents
import gmdp_envs  # noqa: F401 - registers the ids
from benchmarks.cli import main

pytestmark = pytest.mark.slow  # one 2-run smoke sweep, then a resume per case

ENV = "GMDP/PointMass3D-1ball-v0"
SWEEP = ["--algos", "tdmpc", "--envs", ENV, "--preset", "smoke", "--eval-every", "200", "--eval-episodes", "1",
         "--seeds", "2", "--threads", "1", "--progress", "never"]


def _run(out: Path, steps: int = 600, *extra: str) -> int:
    return main(["run", *SWEEP, "--steps", str(steps), "--out", str(out), *extra])


@pytest.fixture(scope="module")
def finished(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("sweep") / "runs"
    assert _run(out) == 0
    return out


@pytest.fixture
def store(finished: Path, tmp_path: Path) -> Path:
    dest = tmp_path / "runs"
    shutil.copytree(finished, dest)
    return dest


def _dir(store: Path, seed: int) -> Path:
    (d,) = [Path(p) for p in glob.glob(str(store / f"tdmpc__*__s{seed}__*"))]
    return d


def _snapshot(d: Path) -> dict[str, bytes]:
    """The run's files (live progress and the lock aside)."""
    return {p.name: p.read_bytes() for p in sorted(d.iterdir())
            if p.is_file() and p.name not in (".lock", "progress.json")}


def _one_line_naming(err: str, name: str) -> list[str]:
    """The lines of ``err`` (printed and logged) that name ``name``, the logger's prefix cut off."""
    lines = [line[line.index("/"):] if "/" in line else line for line in err.splitlines() if name in line]
    assert lines, err
    assert "Traceback" not in err, err
    return lines


# ---------------------------------------------------------------------------------- finding 1
@pytest.mark.parametrize("meta", [{}, {"timings": [1]}, {"env_steps": "abc"}], ids=["empty", "timings", "steps"])
@pytest.mark.parametrize("command", ["status", "report", "plot", "run"])
def test_1_a_run_json_of_wrong_keys_or_types_is_named_and_the_rest_goes_on(
        store: Path, meta: dict, command: str, capsys: pytest.CaptureFixture, caplog: pytest.LogCaptureFixture) -> None:
    d0, d1 = _dir(store, 0), _dir(store, 1)
    run_json = d0 / "run.json"
    run_json.write_text(json.dumps({**json.loads(run_json.read_text()), **meta} if meta else {}))
    seed1 = _snapshot(d1)
    argv = {"status": ["status", str(store)], "report": ["report", str(store)],
            "plot": ["plot", str(store), "--out", str(store.parent / "plots")]}.get(command)
    rc = main(argv) if argv else _run(store)
    out, err = capsys.readouterr()
    (line,) = set(_one_line_naming(out + err + caplog.text, "run.json"))
    assert "damaged" in line
    assert _snapshot(d1) == seed1
    if command == "status":
        assert rc == 0 and d1.name in out


# ---------------------------------------------------------------------------------- finding 2
@pytest.fixture(scope="module")
def sac_checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    env = gym.make(ENV)
    agent = agents.make("sac", env, preset="smoke", seed=0)
    agent.learn(env, 200)
    path = tmp_path_factory.mktemp("sac") / "sac.pt"
    agent.save(path)
    return path


def test_2_a_checkpoint_of_another_algorithm_is_refused_and_nothing_is_recorded(
        store: Path, sac_checkpoint: Path, capsys: pytest.CaptureFixture,
        caplog: pytest.LogCaptureFixture) -> None:
    d0 = _dir(store, 0)
    shutil.copy(sac_checkpoint, d0 / "checkpoint.pt")
    before = _snapshot(d0)
    rc = _run(store, 800)  # seed 0 must resume from its checkpoint to go on to 800
    out, err = capsys.readouterr()
    refused = [x for x in _one_line_naming(out + err + caplog.text, "checkpoint.pt") if "refused" in x]
    assert refused and all("algorithm is 'sac'" in x for x in refused) and rc != 0
    assert {k: v for k, v in _snapshot(d0).items() if k != "run.json"} == {k: v for k, v in before.items()
                                                                          if k != "run.json"}
    assert json.loads((d0 / "run.json").read_text())["status"] != "done"


# ---------------------------------------------------------------------------------- finding 3
def test_3_a_worker_dead_before_it_recorded_its_attempt_is_not_reported_done(
        store: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture) -> None:
    # Workers are spawned interpreters: a sitecustomize on their PYTHONPATH kills each one at startup.
    hook = tmp_path / "hook"
    hook.mkdir()
    (hook / "sitecustomize.py").write_text("import os\nos._exit(1)\n")
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(filter(None, [str(hook), os.environ.get("PYTHONPATH")])))
    rc = _run(store, 800)  # both runs are done at 600 and asked for 800
    monkeypatch.undo()
    capsys.readouterr()
    assert rc != 0
    assert main(["status", str(store)]) == 0
    out = capsys.readouterr().out
    for seed in (0, 1):
        d = _dir(store, seed)
        assert json.loads((d / "run.json").read_text())["status"] != "done"
        (line,) = [x for x in out.splitlines() if x.startswith(d.name)]
        assert line.split()[1] == "failed", line  # "<run id>  <status>  <steps>/<target> ..."


# ---------------------------------------------------------------------------------- finding 4
@pytest.mark.parametrize("cut", ["600,0,3.3464", "600,0,6.0,1700000600.0,12.0,0.5,1.2"], ids=["return", "probe"])
def test_4_an_eval_csv_cut_inside_its_last_line_is_damaged(store: Path, cut: str, capsys: pytest.CaptureFixture,
                                                           caplog: pytest.LogCaptureFixture) -> None:
    eval_csv = _dir(store, 0) / "eval.csv"
    lines = eval_csv.read_text().splitlines()
    assert lines[-1].startswith("600,0,")
    eval_csv.write_text("\n".join([*lines[:-1], cut]) + "\n")
    assert main(["status", str(store)]) == 0
    out, err = capsys.readouterr()
    (line,) = set(_one_line_naming(out + err + caplog.text, "eval.csv"))
    assert "damaged" in line


# ---------------------------------------------------------------------------------- findings 5, 6, 7, 9
def _rewrite_checkpoint(path: Path, change) -> None:  # noqa: ANN001 - a function of the checkpoint dict
    ckpt = torch.load(path, weights_only=True)
    change(ckpt)
    torch.save(ckpt, path)


def test_5_a_checkpoint_with_negative_env_steps_empties_nothing(store: Path, capsys: pytest.CaptureFixture,
                                                               caplog: pytest.LogCaptureFixture) -> None:
    d0 = _dir(store, 0)
    _rewrite_checkpoint(d0 / "checkpoint.pt", lambda c: c["counters"].update(env_steps=-1000))
    eval_csv = (d0 / "eval.csv").read_bytes()
    rc = _run(store, 800)
    out, err = capsys.readouterr()
    assert rc != 0 and _one_line_naming(out + err + caplog.text, "checkpoint.pt")
    assert (d0 / "eval.csv").read_bytes() == eval_csv


HOSTILE_VALUES = {
    "NaN weight": lambda c: c["model"][next(iter(c["model"]))].fill_(float("nan")),
    "lr inf": lambda c: c["config"].update(lr=float("inf")),
    "env_steps 1e9": lambda c: c["counters"].update(env_steps=10**9),
    # the env's numpy RNG state: used only at the next learn(), where it failed as a raw TypeError
    "bad RNG state": lambda c: c["episode"].update(env_rng_state={"bit_generator": "PCG64", "has_uint32": 0,
                                                                  "uinteger": 0, "state": {"state": "abc", "inc": 1}}),
    # 4 bytes on disk, 1.6 GB as a dense tensor: refused as a view, before anything is materialized
    "stride-0 tensor": lambda c: c["buffer"].update(obs=torch.zeros(1).expand(20000, 20000)),
}


@pytest.mark.parametrize("case", sorted(HOSTILE_VALUES))
def test_6_7_loadable_but_wrong_checkpoints_are_refused_on_load(finished: Path, tmp_path: Path, case: str) -> None:
    path = tmp_path / "checkpoint.pt"
    shutil.copy(_dir(finished, 0) / "checkpoint.pt", path)
    _rewrite_checkpoint(path, HOSTILE_VALUES[case])
    with pytest.raises(ValueError) as err:  # noqa: PT011 - the message is checked below
        agents.load(path, gym.make(ENV))
    text = str(err.value)
    assert text.startswith(f"{path}: ") and "\n" not in text, text
    if case == "stride-0 tensor":
        assert text.startswith(f"{path}: refused: entry 'buffer.obs' is a (20000, 20000) view"), text


class _Payload:
    def __reduce__(self):  # noqa: ANN204 - pickle's protocol
        return (print, ("payload ran",))


def test_9_an_old_format_pickle_with_a_payload_is_refused_not_set_aside(
        store: Path, capsys: pytest.CaptureFixture, caplog: pytest.LogCaptureFixture) -> None:
    d0 = _dir(store, 0)
    torch.save({"algo": "tdmpc", "config": _Payload()}, d0 / "checkpoint.pt", _use_new_zipfile_serialization=False)
    eval_csv = (d0 / "eval.csv").read_bytes()
    rc = _run(store, 800)
    out, err = capsys.readouterr()
    assert "payload ran" not in out + err
    assert [x for x in _one_line_naming(out + err + caplog.text, "checkpoint.pt") if "refused" in x]
    assert rc != 0 and (d0 / "checkpoint.pt").is_file() and (d0 / "eval.csv").read_bytes() == eval_csv


# ---------------------------------------------------------------------------------- finding 8
def test_8_a_killed_saves_temporary_file_is_removed_at_the_next_start(store: Path) -> None:
    d0 = _dir(store, 0)
    leftover = d0 / ".checkpoint.pt.x1y2z3.tmp"
    leftover.write_bytes(b"\0" * 4096)
    assert _run(store, 800) == 0
    assert not leftover.exists()


# ---------------------------------------------------------------------------------- finding 10
@pytest.mark.parametrize("extra,needle", [(["--set", "lr=nan"], "lr"), (["--set", "lr=inf"], "lr"),
                                          (["--set", "device=cuda:7"], "device")], ids=["nan", "inf", "device"])
def test_10_bad_config_values_are_refused_before_any_folder_is_made(
        tmp_path: Path, extra: list[str], needle: str, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "never"
    rc = _run(out, 600, *extra)
    _, err = capsys.readouterr()
    assert rc != 0 and not out.exists()
    assert needle in err and "Traceback" not in err and len(err.strip().splitlines()) == 1, err


def test_10_an_empty_out_is_refused(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                    capsys: pytest.CaptureFixture) -> None:
    monkeypatch.chdir(tmp_path)
    try:
        rc = main(["run", *SWEEP, "--steps", "600", "--out", ""])
    except SystemExit as ex:  # argparse's usage error
        rc = ex.code
    assert rc != 0 and list(tmp_path.iterdir()) == []
    assert "--out" in capsys.readouterr().err


def test_10_report_and_plot_outs(store: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    before = sorted(p.name for p in store.iterdir())
    assert main(["report", str(store)]) == 0  # printed only: the store is not written into
    assert sorted(p.name for p in store.iterdir()) == before
    capsys.readouterr()
    a_file = tmp_path / "a_file"
    a_file.write_text("")
    for argv in (["report", str(store), "--out", str(tmp_path)], ["plot", str(store), "--out", str(a_file)]):
        rc = main(argv)
        err = capsys.readouterr().err
        assert rc != 0 and "Traceback" not in err and len(err.strip().splitlines()) == 1, (argv, err)
