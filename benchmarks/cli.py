"""gmdp-bench: run benchmark sweeps into a results store, follow them, plot and report them.

examples:
  gmdp-bench list
  gmdp-bench run --algos eq-tdmpc:O,tdmpc --envs GMDP/PointMass3D-1ball-v0 --seeds 5 --out runs
  gmdp-bench status runs
  gmdp-bench plot runs --out runs/plots
  gmdp-bench report runs

exit codes: 0 success, 1 some run failed or its folder is damaged (the others finished), 2 bad
input (nothing written).
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import signal
import sys
import threading
from pathlib import Path
from typing import Iterator, Sequence

from agents.presets import PRESETS, Preset
from benchmarks.spec import SpecError
from benchmarks.store import StoreMismatch

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (the usage text goes to --help, not to every error)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message}\n")


def _int_at_least(minimum: int, what: str):
    """An argparse type: an integer >= ``minimum``, else an error naming ``what`` was expected."""
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            v = minimum - 1
        if v < minimum:
            raise argparse.ArgumentTypeError(f"expected a {what} integer, got {text!r}")
        return v
    return parse


_positive_int = _int_at_least(1, "positive")
_non_negative_int = _int_at_least(0, "non-negative")


def _steps(text: str) -> int:
    """Positive integer; accepts 1e5 and 100_000."""
    try:
        f = float(text.replace("_", ""))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if not f.is_integer() or f < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return int(f)


def _preset_defaults(record: Preset) -> str:
    """A preset's run defaults in words: ``15,000 steps, 5 evaluations (every 3,000) of 2 episodes``."""
    return (f"{record.steps:,} steps, {record.evals} evaluations (every {record.eval_every():,}) "
            f"of {record.eval_episodes} episode{'s' if record.eval_episodes != 1 else ''}")


def _add_bootstrap_args(parser: argparse.ArgumentParser) -> None:
    """The rliable bootstrap options shared by `plot` and `report`."""
    parser.add_argument("--reps", type=_positive_int, default=2000, help="bootstrap replications (default 2000)")
    parser.add_argument("--seed", type=int, default=0, help="bootstrap seed (default 0)")


def build_parser() -> argparse.ArgumentParser:
    """The command-line parser (exposed for documentation and tests)."""
    import agents  # the presets (no torch import)

    # The module docstring is the help text: plain text, its examples kept as written.
    head, _, rest = __doc__.partition("\n\n")
    p = _Parser(prog="gmdp-bench", description=head, epilog=rest,
                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    sub.add_parser("list", help="environments (dims, groups), algorithms and presets",
                   description="List the environments (id, dims, exact group, groups available), "
                               "algorithms and presets.")

    r = sub.add_parser("run", help="run a sweep (algos x envs x seeds) into a results directory",
                       formatter_class=argparse.RawDescriptionHelpFormatter,
                       description="Run every (algorithm, env, seed) into DIR; finished runs are skipped "
                                   "and partial ones resume from their checkpoint.",
                       epilog="--set rule: key=value goes to every selected algorithm whose config has "
                              "the key;\nan unknown key for all selected algorithms is an error. Values are "
                              "typed by the\nagent's config (non-numeric for a number is an error). "
                              "Use --algos eq-tdmpc:O (or tdmpc-aug:O) for\nthe group, --seeds for the seed, "
                              "--preset for the preset.\n\nDefaults per preset (agents.presets): "
                              + "; ".join(f"{p.name}: {_preset_defaults(p)}" for p in PRESETS.values()) + ".")
    r.add_argument("--algos", required=True,
                   help="comma list; a group per eq or aug algorithm as NAME:GROUP, e.g. "
                        "eq-tdmpc:O,tdmpc-aug:O,sac-aug:O,tdmpc")
    r.add_argument("--envs", required=True, help="comma list of env ids (see: gmdp-bench list)")
    seeds = r.add_mutually_exclusive_group()
    seeds.add_argument("--seeds", type=_positive_int, help="seeds 0..N-1 (default 1)")
    seeds.add_argument("--seed-list", help="explicit seeds, e.g. 0,3,7")
    r.add_argument("--steps", type=_steps,
                   help="environment steps per run (counting action repeat; default: the preset's)")
    r.add_argument("--preset", default=agents.DEFAULT_PRESET,
                   help=f"agent preset: {', '.join(agents.PRESETS)} (default {agents.DEFAULT_PRESET})")
    r.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                   help="config override (repeatable); see the rule below")
    r.add_argument("--eval-every", type=_steps, help="env steps between evaluations (default: steps / the preset's number of evaluations)")
    r.add_argument("--eval-episodes", type=_positive_int, help="episodes per evaluation (default: the preset's)")
    r.add_argument("--probe-states", type=_non_negative_int, default=4, metavar="N",
                   help="states of each evaluation at which the policy's equivariance gap is measured "
                        "(default 4; 0: no probe)")
    r.add_argument("--out", required=True, metavar="DIR", help="results directory (created if needed)")
    r.add_argument("--workers", type=_positive_int, default=1, help="parallel runs (local launcher; default 1)")
    r.add_argument("--threads", type=_positive_int, default=1,
                   help="torch threads per run (the one thread setting: presets set none), also its Ray "
                        "num_cpus (default 1: small networks gain little from more, and oversubscribed cores "
                        "slow torch down 10x; use --workers for throughput)")
    r.add_argument("--launcher", choices=("local", "ray"), default="local", help="default local")
    r.add_argument("--address", help="Ray cluster address (host:port or auto); default: start a local one")
    r.add_argument("--progress", choices=("auto", "always", "never"), default="auto",
                   help="progress bars (auto: when stderr is a terminal); one line per evaluation and per "
                        "finished run is logged to stderr in any case")

    s = sub.add_parser("status", help="state of every run in DIR",
                       description="Each run's state: done, running, partial (last step), failed (reason).")
    s.add_argument("dir", metavar="DIR")

    # plot and report read a store and write what they make; both bootstrap their CIs.
    for name, help_, description, out, out_help in (
            ("plot", "rliable figures (PNG and PDF)",
             "Aggregate metrics with 95% CIs, sample-efficiency curves per env, performance profiles and "
             "probability of improvement over tdmpc.", "OUTDIR", "figure directory (default DIR/plots)"),
            ("report", "markdown tables per env: per algorithm, IQM per evaluation, per run",
             "Final score with 95% CI, IQM, steps to 80% of the best final score, wall time, steps/s and "
             "parameter counts; the IQM with its 95% CI at each evaluation (the numbers of the curve "
             "figure); then one row per run (status, last evaluation, wall time, steps/s); printed, "
             "and written with --out.", "FILE", "markdown file to write it to (default: printed only)")):
        cmd = sub.add_parser(name, help=help_, description=description)
        cmd.add_argument("dir", metavar="DIR")
        cmd.add_argument("--out", metavar=out, help=out_help)
        if name == "plot":
            cmd.add_argument("--envs", help="comma list of the env ids to plot (default: every env of DIR); their final-score figures are drawn per env")
        _add_bootstrap_args(cmd)
    return p


def _fail(message: str) -> int:
    print(f"gmdp-bench: error: {message}", file=sys.stderr)
    return EXIT_USAGE


def cmd_list() -> int:
    """Print envs, algorithms and presets."""
    from benchmarks import spec

    print("Environments:")
    print(f"  {'id':36s} {'obs':>4s} {'act':>4s} {'dim':>3s} {'exact':6s} groups")
    for e in spec.env_ids():
        info = spec.env_info(e)
        groups = ",".join(info["available_groups"] + info["continuous_groups"])
        print(f"  {e:36s} {info['obs_dim']:4d} {info['act_dim']:4d} {info['dim'] or '-':>3} "
              f"{info['exact_group'] or '-':6s} {groups}")
    print("Algorithms:")
    for a in spec.algo_names():
        try:
            takes = " (takes a group: NAME:GROUP)" if spec.group_field(a) and spec.config_fields(a) else ""
        except SpecError as ex:
            takes = f" (unavailable: {ex})"
        print(f"  {a}{takes}")
    print("Presets:")
    for pr in spec.preset_names():
        record = spec.preset_record(pr)
        print(f"  {pr:6s} {record.about} ({_preset_defaults(record)})")
    return EXIT_OK


@contextlib.contextmanager
def _sigterm_ends_the_sweep() -> Iterator[None]:
    """While a sweep runs, SIGTERM (``kill PID``) exits through the launchers' cleanup, which stops the
    worker processes; the default action would end this process alone and leave them training."""
    def _exit(signum: int, frame: object) -> None:
        raise SystemExit(128 + signum)

    if threading.current_thread() is not threading.main_thread():  # only the main thread may set handlers
        yield
        return
    previous = signal.signal(signal.SIGTERM, _exit)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def cmd_run(a: argparse.Namespace) -> int:
    """Validate the whole sweep, then run it."""
    from benchmarks import spec
    from tqdm.contrib.logging import logging_redirect_tqdm

    from benchmarks.launchers import run_sweep
    from benchmarks.store import check_existing

    try:
        out = spec.check_out_dir(a.out)
        if a.address and a.launcher != "ray":
            raise SpecError("--address only applies to --launcher ray")
        threads = a.threads
        specs = spec.build_sweep(a.algos, a.envs, a.seeds, a.seed_list, a.preset, a.steps, a.eval_every,
                                 a.eval_episodes, a.sets, threads, a.probe_states)
        damaged = check_existing(specs, out)
    except (SpecError, StoreMismatch) as e:
        return _fail(str(e))
    show = sys.stderr.isatty() if a.progress == "auto" else a.progress == "always"
    # With bars on screen, log lines are written above them instead of through them.
    with logging_redirect_tqdm() if show else contextlib.nullcontext(), _sigterm_ends_the_sweep():
        results = [{"run_id": rid, "status": "damaged", "error": why, "env_steps": None}
                   for rid, why in damaged.items()]
        results += run_sweep([sp for sp in specs if sp.run_id not in damaged], out, launcher=a.launcher, workers=a.workers, address=a.address,
                             show_progress=show)
    counts: dict[str, int] = {}
    for r in results:
        counts[r["status"]] = counts.get(r["status"], 0) + 1
    summary = ", ".join(f"{n} {k}" for k, n in sorted(counts.items()))
    print(f"sweep: {len(results)} runs: {summary}  ->  {out}")
    bad = [r for r in results if r["status"] in ("failed", "damaged")]
    for r in bad:
        if r["status"] == "failed":
            print(f"  FAILED {r['run_id']}: {r['error']}", file=sys.stderr)
        else:
            print(f"  DAMAGED {r['run_id']}: {r['error']}; left alone (move the folder away to rerun the run "
                  "from scratch)", file=sys.stderr)
    for r in results:
        if r["status"] == "locked":
            print(f"  skipped {r['run_id']}: another process is running it", file=sys.stderr)
    return EXIT_FAILED if bad else EXIT_OK


def cmd_status(a: argparse.Namespace) -> int:
    """One line per run: state, steps, last eval, reason."""
    from benchmarks.store import RunFiles, existing_store, load_runs

    try:
        root = existing_store(a.dir)
    except StoreMismatch as e:
        return _fail(str(e))
    runs = load_runs(root)
    if not len(runs):
        print(f"no runs in {root}")
        return EXIT_OK
    width = max(len(r) for r in runs["run_id"])
    for r in runs.itertuples(index=False):
        if r.status == "damaged":  # its files cannot be read: the reason instead of the numbers
            print(f"{r.run_id:{width}s}  damaged  {r.error}")
            continue
        files = RunFiles(Path(r.path))
        meta = files.read_meta() or {}
        last = meta.get("last_eval")
        steps = r.env_steps
        if r.status == "running":  # live step from the worker's progress file, newer than run.json's
            prog = files.read_progress() or {}
            steps = max(steps, int(prog.get("env_step") or 0))
        line = f"{r.run_id:{width}s}  {r.status:8s} {steps:>9,}/{int(r.target_steps or 0):,}"
        if last is not None:
            line += f"  eval {last:7.1f}"
        if r.status == "failed" and r.error:
            line += f"  {r.error}"
        print(line)
    counts = runs["status"].value_counts().to_dict()
    print("total: " + ", ".join(f"{n} {k}" for k, n in sorted(counts.items())))
    return EXIT_OK


def cmd_plot(a: argparse.Namespace) -> int:
    """Write the rliable figures."""
    from benchmarks.plots import make_plots
    from benchmarks.store import existing_store

    from benchmarks.spec import check_out_dir

    try:
        root = existing_store(a.dir)
        out = check_out_dir(a.out if a.out is not None else root / "plots")
        envs = [e.strip() for e in a.envs.split(",") if e.strip()] if a.envs is not None else None
        if envs == []:
            raise ValueError(f"--envs {a.envs!r} names no env")
        paths = make_plots(root, out, reps=a.reps, seed=a.seed, envs=envs)
    except (SpecError, ValueError) as e:
        return _fail(str(e).splitlines()[0])
    except OSError as e:  # a disk that fills up, a folder made read-only meanwhile
        return _fail(f"cannot write the figures into {out}: {e.strerror or e}")
    for p in paths:
        print(p)
    return EXIT_OK


def cmd_report(a: argparse.Namespace) -> int:
    """Print the markdown report, and with --out write it to that file (the store is only read)."""
    from benchmarks.report import render
    from benchmarks.spec import check_out_file
    from benchmarks.store import atomic_write_text, existing_store

    try:
        root = existing_store(a.dir)
        out = check_out_file(a.out) if a.out is not None else None
        text = render(root, reps=a.reps, seed=a.seed)
    except (SpecError, ValueError) as e:
        return _fail(str(e).splitlines()[0])
    if out is not None:
        try:
            out.parent.mkdir(parents=True, exist_ok=True)
            atomic_write_text(out, text + "\n")
        except OSError as e:
            return _fail(f"cannot write the report to {out}: {e.strerror or e}")
    print(text)
    if out is not None:
        print(f"(written to {out})", file=sys.stderr)
    return EXIT_OK


def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point of ``gmdp-bench``; returns the exit code."""
    args = build_parser().parse_args(argv)
    # The package logs (per-eval progress, notes on the input); the command line shows them on stderr.
    logging.basicConfig(format="%(message)s", stream=sys.stderr)
    logging.getLogger("benchmarks").setLevel(logging.INFO)
    if args.command == "list":
        return cmd_list()
    if args.command == "run":
        return cmd_run(args)
    if args.command == "status":
        return cmd_status(args)
    if args.command == "plot":
        return cmd_plot(args)
    return cmd_report(args)


if __name__ == "__main__":
    sys.exit(main())
