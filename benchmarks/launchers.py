"""Launchers: run a sweep's runs as independent processes, locally or as Ray tasks, with progress bars.

Both launchers hand each run to :func:`benchmarks.runner.run_in_worker` in a separate process and follow
progress through the store (each run's ``progress.json``), so the parent needs nothing from the workers
but the shared results directory (on a cluster: a shared file system).
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
import sys
import time
from pathlib import Path
from typing import Any, Sequence

from benchmarks.runner import DONE, FAILED, LOCKED, SKIPPED, child_main, is_done, run_in_worker
from benchmarks.spec import RunSpec
from benchmarks.store import DAMAGED, DamagedRun, RunFiles, RunLock, RunLocked

LAUNCHERS = ("local", "ray")
logger = logging.getLogger(__name__)
_POLL_S = 0.5


class SweepProgress:
    """What a sweep shows while it runs.

    Always: one log line per evaluation of a run (step, mean return, time since the run started) and
    one per finished run, on the ``benchmarks`` logger, so that a log file or CI output follows training.
    With ``enabled`` (a terminal): also tqdm bars, one for the sweep (runs finished) and one per active run
    (env steps, last eval, steps/s, ETA).
    """

    def __init__(self, specs: Sequence[RunSpec], root: Path, enabled: bool) -> None:
        self.root = root
        self.enabled = enabled
        self.bars: dict[str, Any] = {}
        self._shown: dict[str, tuple[Any, ...]] = {}
        self._logged: dict[str, int] = {}  # last eval step logged, per run
        self._started: dict[str, float] = {}
        self._free_positions: list[int] = []
        self._next_position = 1
        self.overall = None
        if enabled:
            from tqdm.auto import tqdm

            self._tqdm = tqdm
            self.overall = tqdm(total=len(specs), desc="sweep", unit="run", position=0, dynamic_ncols=True)

    def start(self, spec: RunSpec) -> None:
        """A worker started ``spec``: evals it already has (a resumed run) are not logged again."""
        self._logged[spec.run_id] = max(RunFiles(self.root / spec.run_id).eval_steps(), default=-1)
        self._started[spec.run_id] = time.monotonic()
        if not self.enabled:
            return
        pos = self._free_positions.pop(0) if self._free_positions else self._next_position
        self._next_position = max(self._next_position, pos + 1)
        self.bars[spec.run_id] = self._tqdm(total=spec.steps, desc=spec.run_id[:48], unit="step",
                                            position=pos, leave=False, dynamic_ncols=True)

    def _log_evals(self, spec: RunSpec, prog: dict[str, Any] | None) -> None:
        """Log every eval of ``spec`` recorded since the last one logged (read from its eval.csv)."""
        rid = spec.run_id
        if prog is not None and int(prog.get("eval_step") or -1) <= self._logged.get(rid, -1):
            return  # nothing new (the progress file names the newest eval step)
        ev = RunFiles(self.root / rid).read_eval()
        if not len(ev):
            return
        from tqdm import tqdm

        elapsed = tqdm.format_interval(time.monotonic() - self._started.get(rid, time.monotonic()))
        for step, returns in ev[ev["env_step"] > self._logged.get(rid, -1)].groupby("env_step")["return"]:
            logger.info("   eval  %s  step %s/%s  return %.1f (mean of %d), %s elapsed",
                        rid, f"{int(step):,}", f"{spec.steps:,}", float(returns.mean()), len(returns), elapsed)
            self._logged[rid] = int(step)

    def poll(self, specs: Sequence[RunSpec]) -> None:
        """Read the active runs' progress files: log new evals, redraw the bars."""
        for spec in specs:
            rid = spec.run_id
            prog = RunFiles(self.root / rid).read_progress()
            if not prog:
                continue
            self._log_evals(spec, prog)
            bar = self.bars.get(rid)
            if bar is None:
                continue
            n = int(prog.get("env_step") or 0)
            state = (n, prog.get("last_eval"), prog.get("steps_per_s"))
            if self._shown.get(rid) == state:
                continue  # nothing new: do not redraw
            self._shown[rid] = state
            if n != bar.n:
                bar.update(n - bar.n)
            post = {}
            if prog.get("last_eval") is not None:
                post["eval"] = f"{prog['last_eval']:.1f}"
            if prog.get("steps_per_s") is not None:
                post["sps"] = f"{prog['steps_per_s']:.1f}"
            if post:
                bar.set_postfix(post, refresh=False)
            bar.refresh()

    def finish(self, spec: RunSpec, result: dict[str, Any]) -> None:
        """Log the run's last evals and its outcome; free its bar."""
        if spec.run_id in self._started:
            self._log_evals(spec, None)
        msg = f"{result['status']:>7}  {spec.run_id}"
        if result.get("error"):
            msg += f"  ({result['error']})"
        bar = self.bars.pop(spec.run_id, None)
        if bar is not None:
            self._free_positions.append(bar.pos if bar.pos >= 0 else -bar.pos)
            self._free_positions.sort()
            bar.close()
        logger.info("%s", msg)
        if self.overall is not None:
            self.overall.update(1)

    def close(self) -> None:
        """Close every bar."""
        for bar in self.bars.values():
            bar.close()
        if self.overall is not None:
            self.overall.close()


def _attempts(files: RunFiles) -> int:
    """The attempts run.json records (0: none, or unreadable: the worker reports that)."""
    try:
        return int((files.read_meta() or {}).get("attempts", 0))
    except DamagedRun:
        return 0


def _outcome_from_store(spec: RunSpec, root: Path, exitcode: int | None, attempts_before: int = 0) -> dict[str, Any]:
    """Result of a finished worker, from run.json; a worker that died by a signal, or before it recorded
    its attempt (run.json's ``attempts`` still ``attempts_before``), is recorded failed."""
    files = RunFiles(root / spec.run_id)
    if exitcode == 3:
        return {"run_id": spec.run_id, "status": LOCKED, "error": "locked by another process", "env_steps": None}
    if exitcode == 4:
        return {"run_id": spec.run_id, "status": SKIPPED, "error": None, "env_steps": None}
    try:
        files.check()
        meta = files.read_meta() or {}
    except DamagedRun as e:  # the worker left it alone (exit code 5), or it was damaged meanwhile
        return {"run_id": spec.run_id, "status": DAMAGED, "error": str(e), "env_steps": None}
    status = meta.get("status")
    recorded = int(meta.get("attempts", 0)) > attempts_before  # else run.json is an earlier attempt's
    if exitcode in (0, 1) and status in (DONE, FAILED) and recorded:
        err = (meta.get("error") or {}).get("message") if status == FAILED else None
        return {"run_id": spec.run_id, "status": status, "error": err, "env_steps": meta.get("env_steps")}
    why = (f"worker process killed by signal {-exitcode}" if exitcode is not None and exitcode < 0
           else f"worker process exited with code {exitcode}")
    if not recorded:
        why += " before it recorded its attempt"
    _record_crash(files, why, attempts_before if not recorded else None)
    return {"run_id": spec.run_id, "status": FAILED, "error": why, "env_steps": meta.get("env_steps")}


def _record_crash(files: RunFiles, why: str, attempts_before: int | None = None) -> None:
    """Mark a run failed after its worker died (only if nobody else holds it now), also one that run.json
    records as done when the worker died before recording its attempt (``attempts_before`` given)."""
    try:
        with RunLock(files.dir):
            meta = files.read_meta() or {}
            if meta.get("status") in ("running", "pending", None) or (
                    attempts_before is not None and meta and meta.get("status") != FAILED):
                meta.update(status="failed", error={"type": "WorkerDied", "message": why, "traceback": ""})
                files.write_meta(meta)
    except (RunLocked, FileNotFoundError, DamagedRun):  # held by another process, gone, or unreadable
        pass


def _proc_entry(spec: RunSpec, root: str) -> None:
    sys.exit(child_main(spec, root))


def run_local(specs: Sequence[RunSpec], root: Path, workers: int = 1,
              progress: SweepProgress | None = None) -> list[dict[str, Any]]:
    """Run each spec in its own fresh (spawned) process, at most ``workers`` at a time."""
    ctx = mp.get_context("spawn")  # fresh interpreters: no forked torch/MuJoCo state, crash isolation
    pending = list(specs)
    active: dict[str, tuple[Any, RunSpec]] = {}
    results: list[dict[str, Any]] = []
    attempts: dict[str, int] = {}  # run.json's attempts when its worker started
    try:
        while pending or active:
            while pending and len(active) < workers:
                spec = pending.pop(0)
                p = ctx.Process(target=_proc_entry, args=(spec, str(root)), name=f"gmdp-run-{spec.run_id}")
                attempts[spec.run_id] = _attempts(RunFiles(root / spec.run_id))
                p.start()
                active[spec.run_id] = (p, spec)
                if progress:
                    progress.start(spec)
            time.sleep(_POLL_S)
            if progress:
                progress.poll([spec for _, spec in active.values()])
            for rid, (p, spec) in list(active.items()):
                if p.exitcode is not None:
                    p.join()
                    res = _outcome_from_store(spec, root, p.exitcode, attempts[rid])
                    results.append(res)
                    del active[rid]
                    if progress:
                        progress.finish(spec, res)
    finally:
        for p, _ in active.values():  # interrupted: stop workers; their runs stay resumable
            p.terminate()
        for p, _ in active.values():
            p.join(timeout=10)
    return results


def _ray_entry(spec: RunSpec, root: str) -> dict[str, Any]:
    return run_in_worker(spec, root)


def run_ray(specs: Sequence[RunSpec], root: Path, address: str | None = None,
            progress: SweepProgress | None = None) -> list[dict[str, Any]]:
    """Run each spec as a Ray task with ``num_cpus = spec.threads``.

    ``address``: an existing cluster (``host:port`` or ``auto``); None starts a local Ray instance for
    this sweep. Workers must see ``root`` at the same path (a shared file system on a real cluster).
    """
    try:
        import ray
    except ImportError:
        raise RuntimeError("the ray launcher needs ray: pip install 'gmdp[ray]'") from None
    started_here = not ray.is_initialized()
    if started_here:
        kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False,
                                  "configure_logging": False}
        if address:
            ray.init(address=address, **kwargs)
        else:
            ray.init(**kwargs)
    try:
        by_ref: dict[Any, RunSpec] = {}
        for spec in specs:
            task = ray.remote(num_cpus=spec.threads, max_retries=0)(_ray_entry)
            by_ref[task.remote(spec, str(root))] = spec
            if progress:
                progress.start(spec)
        results: list[dict[str, Any]] = []
        while by_ref:
            done, _ = ray.wait(list(by_ref), num_returns=1, timeout=_POLL_S)
            if progress:
                progress.poll(list(by_ref.values()))
            for ref in done:
                spec = by_ref.pop(ref)
                try:
                    res = ray.get(ref)
                except Exception as e:  # the worker died (OOM, node lost): record it, go on
                    why = f"ray task failed: {type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}"
                    _record_crash(RunFiles(root / spec.run_id), why)
                    res = {"run_id": spec.run_id, "status": FAILED, "error": why, "env_steps": None}
                results.append(res)
                if progress:
                    progress.finish(spec, res)
        return results
    finally:
        if started_here:
            ray.shutdown()


def run_sweep(specs: Sequence[RunSpec], root: str | os.PathLike[str], launcher: str = "local",
              workers: int = 1, address: str | None = None, show_progress: bool | None = None
              ) -> list[dict[str, Any]]:
    """Run a validated sweep into ``root``; returns one result dict per run (status done/failed/...)."""
    if launcher not in LAUNCHERS:
        raise ValueError(f"unknown launcher {launcher!r}; allowed: {', '.join(LAUNCHERS)}")
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    root = Path(root).absolute()
    root.mkdir(parents=True, exist_ok=True)
    enabled = sys.stderr.isatty() if show_progress is None else show_progress
    # Finished runs are skipped here, without starting a worker (the worker checks again under the lock).
    results = [{"run_id": s.run_id, "status": SKIPPED, "error": None, "env_steps": None}
               for s in specs if is_done(RunFiles(root / s.run_id), s.steps)]
    skipped = {r["run_id"] for r in results}
    todo = [s for s in specs if s.run_id not in skipped]
    prog = SweepProgress(todo, root, enabled)
    try:
        if not todo:
            return results
        if launcher == "local":
            return results + run_local(todo, root, workers, prog)
        return results + run_ray(todo, root, address, prog)
    finally:
        prog.close()


__all__ = ["LAUNCHERS", "run_sweep", "run_local", "run_ray", "SweepProgress", "SKIPPED"]
