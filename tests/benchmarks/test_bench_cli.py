"""gmdp-bench argument handling: --help, list, and bad input (one stderr line, exit 2, nothing written)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from agents import presets
from benchmarks import spec
from benchmarks.cli import main
from run_folders import named_run

ENV3D = "GMDP/PointMass3D-1ball-v0"
ROOT = Path(__file__).resolve().parents[2]


def _run_args(out: Path, *extra: str, algos: str = "tdmpc", envs: str = ENV3D) -> list[str]:
    return ["run", "--algos", algos, "--envs", envs, "--preset", "smoke", "--out", str(out), *extra]


BAD_INPUTS = [
    ({"algos": "nope"}, (), "unknown algorithm 'nope'"),
    ({"envs": "GMDP/NoSuchEnv-v0"}, (), "unknown env 'GMDP/NoSuchEnv-v0'"),
    ({"algos": "tdmpc:O"}, (), "takes no symmetry group"),
    ({"algos": "eq-tdmpc:D4"}, (), "unknown group 'D4'"),  # a 2D group on a 3D task
    ({"algos": "sac-aug:D4"}, (), "unknown group 'D4'"),
    # augmentation stacks a finite group's elements (eq-tdmpc:O3 runs: test_continuous_group_sweep_needs_no_escnn)
    ({"algos": "tdmpc-aug:O3"}, (), "tdmpc-aug needs a finite group (O3 is continuous"),
    ({"algos": "sac-aug:O2", "envs": "GMDP/Reacher-easy-v0"}, (), "sac-aug needs a finite group (O2 is continuous"),
    ({}, ("--set", "augment=O"), "--algos tdmpc-aug:<group>"),
    ({}, ("--probe-states", "-1"), "non-negative integer"),
    ({}, ("--preset", "fast"), "unknown preset 'fast'"),
    ({}, ("--set", "no_such_key=1"), "unknown --set key 'no_such_key'"),
    ({}, ("--set", "lr=abc"), "lr"),
    ({}, ("--set", "batch_size=-3"), "batch_size"),
    ({}, ("--set", "horizon=1e9"), "max_buffer_size (100000) must be >= 2*horizon (2000000000, from horizon="),
    ({}, ("--set", "seed=3"), "--seeds"),
    ({}, ("--set", "nokeyvalue"), "key=value"),
    ({}, ("--seeds", "0"), "positive integer"),
    ({}, ("--seeds", "2", "--seed-list", "0,1"), "not allowed with"),
    ({}, ("--seed-list", "0,x"), "--seed-list"),
    ({}, ("--steps", "ten"), "positive integer"),
    ({}, ("--launcher", "slurm"), "invalid choice"),
    ({}, ("--address", "127.0.0.1:1"), "--address only applies"),
    ({}, ("--set", "lr=nan"), "lr must be a finite number, got nan"),
    ({}, ("--set", "lr=inf"), "lr must be a finite number, got inf"),
    ({}, ("--set", "device=cuda:x"), "device must be 'cpu' or 'cuda[:N]'"),
]
if not __import__("torch").cuda.is_available():  # a CUDA machine has cuda: only a missing device is bad input
    BAD_INPUTS.append(({}, ("--set", "device=cuda"), "device 'cuda' is not available here (0 CUDA devices)"))


def _exit_code(args: list[str]) -> int:
    """main()'s exit code, whether it returns it or argparse raises SystemExit."""
    try:
        return main(args)
    except SystemExit as e:
        return int(e.code)


@pytest.mark.parametrize("kw,extra,needle", BAD_INPUTS, ids=[b[2][:24] for b in BAD_INPUTS])
def test_bad_run_input_exits_2_and_writes_nothing(tmp_path: Path, capsys: pytest.CaptureFixture,
                                                  kw: dict, extra: tuple, needle: str) -> None:
    out = tmp_path / "sweep"
    assert _exit_code(_run_args(out, *extra, **kw)) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err, err
    assert len(err.splitlines()) == 1, err  # one clear line, no usage dump or traceback
    assert not out.exists()


def test_argparse_errors_exit_2(capsys: pytest.CaptureFixture, tmp_path: Path) -> None:
    assert _exit_code(_run_args(tmp_path / "x", "--seeds", "-1")) == 2
    assert _exit_code(["frobnicate"]) == 2
    assert _exit_code([]) == 2


def test_unwritable_out_dir(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a dir")
    assert main(_run_args(blocker / "sub")) == 2
    assert "cannot be created" in capsys.readouterr().err
    assert main(_run_args(blocker)) == 2
    assert "not a directory" in capsys.readouterr().err
    if os.geteuid() != 0:  # root may write anywhere: the permission case only means something for users
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        try:
            assert main(_run_args(ro / "sweep")) == 2
            assert "not writable" in capsys.readouterr().err
        finally:
            ro.chmod(0o700)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"] + (["ro"] if os.geteuid() != 0 else [])


def test_set_rule_applies_to_algos_that_have_the_key() -> None:
    # log_every is a TD-MPC field; a SAC-only or TD-MPC-only key reaches only the algos having it
    runs = spec.build_sweep("tdmpc", ENV3D, 2, None, "smoke", 800, 400, 1, ["lr=3e-4", "log_every=5"])
    assert len(runs) == 2 and [r.seed for r in runs] == [0, 1]
    assert runs[0].overrides == {"lr": 3e-4, "log_every": 5}
    assert isinstance(runs[0].overrides["log_every"], int)  # typed by the agent's config
    assert runs[0].run_id != spec.build_sweep("tdmpc", ENV3D, 1, None, "smoke", 800, 400, 1, [])[0].run_id


def test_defaults_and_seed_list() -> None:
    runs = spec.build_sweep("tdmpc", ENV3D, None, "3,7", "smoke")
    assert [r.seed for r in runs] == [3, 7]
    smoke = presets.get("smoke")
    assert (runs[0].steps, runs[0].eval_every, runs[0].eval_episodes) == (smoke.steps, smoke.steps // 10, 1)
    # The one default preset: agents.make's, the CLI's and build_sweep's.
    import agents
    from benchmarks.cli import build_parser

    args = build_parser().parse_args(["run", "--algos", "tdmpc", "--envs", ENV3D, "--out", "x"])
    assert args.preset == agents.DEFAULT_PRESET == spec.build_sweep("tdmpc", ENV3D)[0].preset


def test_eq_group_parsed_into_label() -> None:
    runs = spec.build_sweep("eq-tdmpc:O,tdmpc", ENV3D, 1, None, "smoke", 800, 400, 1)
    assert [(r.algo, r.group, r.label) for r in runs] == [("eq-tdmpc", "O", "eq-tdmpc-O"),
                                                         ("tdmpc", None, "tdmpc")]
    assert runs[0].agent_overrides() == {"group": "O"}
    assert runs[0].run_id.startswith("eq-tdmpc-O__")


def test_continuous_groups_in_a_sweep() -> None:
    """eq-tdmpc:O3 is labelled eq-tdmpc-O3; a continuous group of the wrong dim lists the allowed ones."""
    runs = spec.build_sweep("eq-tdmpc:O3,eq-tdmpc:SO3", ENV3D, 1, None, "smoke", 800, 400, 1)
    assert [(r.group, r.label) for r in runs] == [("O3", "eq-tdmpc-O3"), ("SO3", "eq-tdmpc-SO3")]
    assert runs[0].agent_overrides() == {"group": "O3"}
    with pytest.raises(spec.SpecError, match="unknown group 'O2' for GMDP/PointMass3D-1ball-v0.*Ih, .*O3, SO3"):
        spec.build_sweep("eq-tdmpc:O2", ENV3D)
    assert spec.build_sweep("eq-tdmpc:O2", "GMDP/Reacher-easy-v0", 1, None, "smoke", 800, 400, 1)[0].label == \
        "eq-tdmpc-O2"


def test_aug_group_goes_to_the_augment_field() -> None:
    runs = spec.build_sweep("tdmpc-aug:O,sac-aug:O,sac-aug", ENV3D, 1, None, "smoke", 800, 400, 1)
    assert [(r.algo, r.group, r.label) for r in runs] == [("tdmpc-aug", "O", "tdmpc-aug-O"),
                                                         ("sac-aug", "O", "sac-aug-O"), ("sac-aug", None, "sac-aug")]
    assert runs[0].agent_overrides() == {"augment": "O"} and runs[2].agent_overrides() == {}
    assert runs[0].run_id.startswith("tdmpc-aug-O__") and runs[0].probe_states == 4
    with pytest.raises(spec.SpecError, match="takes no symmetry group.*eq-tdmpc, tdmpc-aug, sac-aug"):
        spec.build_sweep("sac:O", ENV3D)
    with pytest.raises(spec.SpecError, match="--set augment=... is not allowed; use --algos tdmpc-aug:<group>"):
        spec.build_sweep("tdmpc", ENV3D, sets=["augment=O"])
    with pytest.raises(spec.SpecError, match="unknown group 'D4' for GMDP/PointMass3D-1ball-v0"):
        spec.build_sweep("tdmpc-aug:D4", ENV3D)
    with pytest.raises(spec.SpecError, match="--probe-states must be >= 0"):
        spec.build_sweep("tdmpc", ENV3D, probe_states=-1)
    assert spec.build_sweep("tdmpc", ENV3D, probe_states=0)[0].probe_states == 0


def test_eval_every_is_rounded_to_the_action_repeat_with_a_note(caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level("WARNING", logger="benchmarks"):
        (run,) = spec.build_sweep("tdmpc", ENV3D, 1, None, "smoke", 1000, 250, 1)  # action repeat 4
    assert run.eval_every == 252
    (note,) = [r.getMessage() for r in caplog.records]
    assert "--eval-every 250" in note and "tdmpc 4" in note and "252" in note
    caplog.clear()
    with caplog.at_level("WARNING", logger="benchmarks"):
        runs = spec.build_sweep("tdmpc,sac", ENV3D, 1, None, "smoke", 1000, 300, 1)  # 4 and 1
    assert [r.eval_every for r in runs] == [300, 300] and not caplog.records  # a multiple already: no note
    (run,) = spec.build_sweep("tdmpc", ENV3D, 1, None, "smoke", 1000, 250, 1, ["action_repeat=5"])
    assert run.eval_every == 250  # the repeat of the resolved config counts


def test_help_and_list(capsys: pytest.CaptureFixture) -> None:
    """Every command's --help and ``list``, in-process (argparse exits 0 after the help). The module entry
    point runs in processes of its own in the damaged-run test below and in tests/benchmarks/test_bench_sweep.py."""
    for cmd in ([], ["run"], ["status"], ["plot"], ["report"]):
        assert _exit_code([*cmd, "--help"]) == 0, cmd
        out = capsys.readouterr().out
        assert out.startswith("usage: gmdp-bench") and f"usage: gmdp-bench {' '.join(cmd)}".strip() in out, cmd
        assert "``" not in out and ":func:" not in out, out  # plain text, not RST
        assert "%%" not in out, out  # argparse formats help= with %, but prints a description as written
        if cmd == ["run"]:
            assert "--set rule" in out and "--launcher" in out
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    for needle in (ENV3D, "GMDP/PointMass2D-v0", "O(3)", "Ih", "D4", "tdmpc", "eq-tdmpc", "smoke", "paper",
                   "tdmpc-aug (takes a group", "sac-aug (takes a group"):
        assert needle in out
    assert "  sac\n" in out  # plain sac takes none


def test_status_plot_report_on_missing_dir(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    for cmd in ("status", "plot", "report"):
        assert main([cmd, str(tmp_path / "none")]) == 2
        assert "no results directory" in capsys.readouterr().err
    assert not (tmp_path / "none").exists()


def test_status_plot_report_name_a_damaged_run_in_one_line_and_go_on(tmp_path: Path, capsys: pytest.CaptureFixture,
                                                                     caplog: pytest.LogCaptureFixture) -> None:
    runs = {}
    for algo, group in (("tdmpc", None), ("eq-tdmpc", "O")):
        for seed in (0, 1, 2):
            f = runs[algo, seed] = named_run(tmp_path, {
                "algo": algo, "group": group, "env": ENV3D, "seed": seed, "preset": "smoke", "overrides": {},
                "status": "done", "env_steps": 1000, "steps": 1000, "max_return": 1000.0})
            f.put_eval(500, [100.0 + seed], wall_time=0.0)
            f.put_eval(1000, [200.0 + 10 * seed], wall_time=0.0)
    bad = runs["tdmpc", 2]
    bad.meta_path.write_text('{"algo": "tdm')  # cut off mid-write by a bad copy
    damaged = f"{bad.meta_path}: damaged (JSONDecodeError"

    assert main(["status", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    (line,) = [ln for ln in out.splitlines() if ln.startswith(f"{bad.dir.name} ")]
    assert " damaged " in line and damaged in line
    assert out.count(" done ") == 5 and "total: 1 damaged, 5 done" in out

    # report in a process of its own: what a user sees on stderr
    r = subprocess.run([sys.executable, "-m", "benchmarks.cli", "report", str(tmp_path), "--reps", "50"],
                       capture_output=True, text=True, cwd=ROOT, timeout=300,
                       env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert r.returncode == 0, r.stderr[-2000:]
    assert "| tdmpc | 2 (2/0) |" in r.stdout and "| eq-tdmpc-O | 3 (3/0) |" in r.stdout
    assert "## Damaged runs (left out)" in r.stdout and damaged in r.stdout
    assert "Score: return / 1000." in r.stdout
    (warning,) = [ln for ln in r.stderr.splitlines() if "damaged" in ln]
    assert warning.startswith(f"run {bad.dir.name} is damaged and left out: ") and damaged in warning

    with caplog.at_level("WARNING", logger="benchmarks"):
        assert main(["plot", str(tmp_path), "--out", str(tmp_path / "plots"), "--reps", "50"]) == 0
    assert [rec.getMessage() for rec in caplog.records if "damaged" in rec.getMessage()] == [warning]
    assert (tmp_path / "plots" / "aggregate.png").stat().st_size > 1000


def test_plot_envs_names_an_unknown_or_empty_selection(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    f = named_run(tmp_path, {"algo": "tdmpc", "group": None, "env": ENV3D, "seed": 0, "preset": "smoke",
                             "overrides": {}, "status": "done", "env_steps": 500, "steps": 500, "max_return": 1000.0})
    f.put_eval(500, [100.0], wall_time=0.0)
    for envs, message in (("GMDP/Nope-v0", f"no evaluation results of GMDP/Nope-v0; the envs here: {ENV3D}"),
                          (" , ", "--envs ' , ' names no env")):
        assert main(["plot", str(tmp_path), "--out", str(tmp_path / "plots"), "--envs", envs]) == 2
        assert capsys.readouterr().err.strip() == f"gmdp-bench: error: {message}"
    assert not (tmp_path / "plots").exists()


def test_make_demo_trains_what_gmdp_bench_trains_at_preset_demo() -> None:
    """``make demo``'s sweep, as make would run it, equals ``gmdp-bench run --preset demo`` without --steps."""
    from benchmarks.cli import build_parser

    dry = subprocess.run(["make", "-n", "demo", "DEMO_OUT=x"], cwd=ROOT, capture_output=True, text=True, check=True)
    (line,) = [ln for ln in dry.stdout.splitlines() if "gmdp-bench run" in ln]
    words = line.split()
    start = next(i for i, w in enumerate(words) if w.endswith("/gmdp-bench")) + 1
    args = build_parser().parse_args(words[start:])
    assert (args.steps, args.eval_every, args.eval_episodes) == (None, None, None)  # the preset's, not flags
    made = spec.build_sweep(args.algos, args.envs, args.seeds, args.seed_list, args.preset, args.steps,
                            args.eval_every, args.eval_episodes, args.sets, args.threads, args.probe_states)
    plain = spec.build_sweep(args.algos, args.envs, args.seeds, preset="demo", sets=args.sets)
    demo = presets.get("demo")
    assert made == plain and {(r.steps, r.eval_every, r.eval_episodes) for r in made} == {
        (demo.steps, demo.eval_every(), demo.eval_episodes)}


def test_an_empty_out_is_bad_input_not_the_current_directory(tmp_path: Path, capsys: pytest.CaptureFixture,
                                                              monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    for args in (_run_args(Path("x"))[:-1] + [""], ["plot", str(tmp_path), "--out", " "],
                 ["report", str(tmp_path), "--out", ""]):
        assert _exit_code(args) == 2
        err = capsys.readouterr().err.strip()
        assert err == "gmdp-bench: error: --out is empty; give a path", err
    assert list(tmp_path.iterdir()) == []  # nothing trained or written into the current directory


def _tiny_store(root: Path) -> Path:
    f = named_run(root / "store", {"algo": "tdmpc", "group": None, "env": ENV3D, "seed": 0, "preset": "smoke",
                                   "overrides": {}, "status": "done", "env_steps": 200, "steps": 200,
                                   "max_return": 1000.0, "timings": {"total_s": 2.0}})
    f.put_eval(200, [1.0], wall_time=1.0)
    return f.dir.parent


def test_report_writes_a_file_only_with_out_and_names_a_bad_out_in_one_line(tmp_path: Path,
                                                                            capsys: pytest.CaptureFixture,
                                                                            monkeypatch: pytest.MonkeyPatch) -> None:
    store = _tiny_store(tmp_path)
    before = sorted(p.relative_to(store) for p in store.rglob("*"))
    assert main(["report", str(store), "--reps", "20"]) == 0
    assert "| tdmpc " in capsys.readouterr().out
    assert sorted(p.relative_to(store) for p in store.rglob("*")) == before  # a committed store stays clean
    blocker = tmp_path / "file"
    blocker.write_text("")
    for out, needle in [(tmp_path, "is a directory; give a file name"), (blocker / "r.md", "cannot be created")]:
        assert main(["report", str(store), "--out", str(out)]) == 2
        err = capsys.readouterr().err.strip()
        assert needle in err and len(err.splitlines()) == 1, err
    from benchmarks import store as store_module

    def full(*a, **k):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(store_module, "atomic_write_text", full)
    assert main(["report", str(store), "--reps", "20", "--out", str(tmp_path / "r.md")]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"gmdp-bench: error: cannot write the report to {tmp_path / 'r.md'}: No space left on device"


def test_plot_names_a_file_as_out_and_an_unwritable_out_in_one_line(tmp_path: Path, capsys: pytest.CaptureFixture,
                                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    store = _tiny_store(tmp_path)
    blocker = tmp_path / "file.png"
    blocker.write_text("")
    assert main(["plot", str(store), "--out", str(blocker)]) == 2
    err = capsys.readouterr().err.strip()
    assert "exists and is not a directory" in err and len(err.splitlines()) == 1, err
    import matplotlib.figure

    def full(*a, **k):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", full)
    assert main(["plot", str(store), "--reps", "20", "--out", str(tmp_path / "plots")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("gmdp-bench: error: cannot write the figures into") and len(err.splitlines()) == 1, err
