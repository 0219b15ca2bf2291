"""One run of a sweep: make (or resume) the agent, learn in chunks, checkpoint, evaluate, record.

Order per chunk (``eval_every`` env steps): ``learn`` -> append train rows -> save checkpoint -> evaluate
-> probe the policy's equivariance (:mod:`benchmarks.probe`) -> write eval rows (idempotent by env_step).
A process killed anywhere resumes from the last checkpoint; since agents resume bit-exactly and evaluation
and probe use their own RNG derived from (seed, env_step), the resumed run records the same eval curve as
an uninterrupted one. The checkpoint before the last one is kept: a damaged last checkpoint is set aside
and the run resumes from that one (and so still records the same curve). A run with records but no
checkpoint at all trains again from zero; the evaluations of the lost attempt are dropped, not mixed in.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import logging
import math
import os
import socket
import sys
import time
import traceback
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

from agents.interface import Agent
from benchmarks import calibration, run_files
from benchmarks.probe import VisitedStates, pick_states, probe
from benchmarks.provenance import attempt_provenance
from benchmarks.spec import RunSpec
from benchmarks.store import DAMAGED, DamagedRun, RunFiles, RunLock, RunLocked

# Outcomes returned by execute_run (and the store's DAMAGED: a run folder that cannot be read, left alone).
DONE, FAILED, SKIPPED, LOCKED, INTERRUPTED = "done", "failed", "skipped", "locked", "interrupted"
_PROGRESS_INTERVAL_S = 1.0
_PROGRESS_SLICE = 100  # env steps per learn() call at least (see the chunk loop)
logger = logging.getLogger(__name__)  # notes of a run's worker, e.g. a checkpoint it had to skip


class NonFiniteLoss(FloatingPointError):
    """A logged loss (or other metric) became NaN or infinite."""


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


def eval_seed(seed: int, env_step: int) -> int:
    """Seed of the evaluation at ``env_step``: depends on nothing but (run seed, env step)."""
    return int(np.random.SeedSequence([int(seed), int(env_step), 0x6D6470]).generate_state(1)[0])


def _env_spec(env: Any) -> dict[str, Any] | None:
    spec = getattr(env, "spec", None)
    if spec is None:
        return None
    try:
        import json

        return json.loads(spec.to_json())
    except Exception:  # callables in kwargs cannot be serialised: keep the essentials
        return {"id": spec.id, "max_episode_steps": spec.max_episode_steps, "kwargs": repr(spec.kwargs)}


def _config_dict(config: Any) -> dict[str, Any]:
    if dataclasses.is_dataclass(config):
        return dataclasses.asdict(config)
    return dict(vars(config))


def _check_finite(row: Mapping[str, Any]) -> None:
    for k, v in row.items():
        if isinstance(v, (float, np.floating)) and not math.isfinite(float(v)):
            raise NonFiniteLoss(f"non-finite {k}={v} at env_step {row.get('env_step')}")


def _plain(v: Any) -> Any:
    if isinstance(v, np.generic):
        return v.item()
    if hasattr(v, "item") and getattr(v, "ndim", 1) == 0:  # 0-d torch tensors
        return v.item()
    return v


def _save_checkpoint(agent: Agent, files: RunFiles) -> None:
    """``agent.save`` into a temporary file (which it writes durably: ``agents.atomic``); the current
    checkpoint becomes the previous one, and the new one takes its place (a crash in between leaves the
    previous one, which resume falls back to)."""
    path = files.checkpoint_path
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    agent.save(tmp)
    if not tmp.is_file():
        raise RuntimeError(f"agent.save({tmp}) wrote no file at that path")
    if path.exists():
        os.replace(path, files.previous_checkpoint_path)
    os.replace(tmp, path)


def _resume(files: RunFiles, env: Any, spec: RunSpec, meta: dict[str, Any]) -> tuple[Agent | None, str | None]:
    """The agent of the run's newest readable checkpoint (None: there is none), and a note when that is not
    ``checkpoint.pt``. A damaged ``checkpoint.pt`` is renamed ``checkpoint.damaged.pt`` (kept for a look,
    and out of the way of the next save) once the previous one has loaded; a refused one
    (``CheckpointError``: what it holds, or not one of this run: :func:`run_files.check_checkpoint_of_run`)
    is never skipped."""
    import agents
    from agents.checkpoint import UnreadableCheckpoint

    def load(p: Path) -> Agent:
        agent = agents.load(p, env, check=lambda ckpt, config: run_files.check_checkpoint_of_run(
            ckpt, config, p, spec))
        run_files.check_checkpoint_step(agent, p, spec, meta)
        return agent

    path, prev = files.checkpoint_path, files.previous_checkpoint_path
    damage = None
    if path.exists():
        try:
            return load(path), None
        except UnreadableCheckpoint as e:
            damage = e
    if not prev.exists():
        if damage is None:
            return None, None
        raise DamagedRun(f"{damage}; there is no earlier checkpoint to resume from: to restart the run from "
                         f"scratch, move {files.dir} away (or delete it) and run the same command again")
    try:
        agent = load(prev)
    except UnreadableCheckpoint as e:
        raise DamagedRun(f"{damage or f'{path}: missing'}, and {e}: to restart the run from scratch, move "
                         f"{files.dir} away (or delete it) and run the same command again") from None
    if damage is None:  # killed between the two renames of a save: the previous one is the newest
        return agent, f"{path.name} missing; resumed from {prev.name}"
    os.replace(path, path.with_name("checkpoint.damaged.pt"))
    return agent, f"{damage}; set aside as checkpoint.damaged.pt, resumed from {prev.name}"


def execute_run(spec: RunSpec, root: str | os.PathLike[str],
                on_progress: Callable[[dict[str, Any]], None] | None = None) -> dict[str, Any]:
    """Train, evaluate and record one run under ``root``; resumes from its checkpoint if there is one.

    Returns ``{"run_id", "status", "error", "env_steps"}`` with status one of done, failed, skipped (was
    already done), locked (another process holds the run). Exceptions of the agent are caught and recorded
    in run.json as a failed run; KeyboardInterrupt leaves the run partial (resumable) and propagates.
    """
    files = RunFiles(Path(root) / spec.run_id)
    files.dir.mkdir(parents=True, exist_ok=True)
    lock = RunLock(files.dir)
    try:
        lock.acquire()
    except RunLocked as e:
        return {"run_id": spec.run_id, "status": LOCKED, "error": str(e), "env_steps": None}
    try:
        return _execute_locked(spec, files, on_progress)
    finally:
        lock.release()


def is_done(files: RunFiles, steps: int) -> bool:
    """Whether the run in ``files`` finished at least ``steps`` env steps, its last eval recorded (False for
    a damaged run folder: the worker reports it)."""
    try:
        meta = files.read_meta() or {}
        n = int(meta.get("env_steps", 0) or 0)
        return meta.get("status") == "done" and n >= steps and n in files.eval_steps()
    except DamagedRun:
        return False


def _base_meta(spec: RunSpec) -> dict[str, Any]:
    return {"run_id": spec.run_id, "algo": spec.algo, "group": spec.group, "label": spec.label,
            "env": spec.env, "seed": spec.seed, "preset": spec.preset, "overrides": dict(spec.overrides),
            "steps": spec.steps, "eval_every": spec.eval_every, "eval_episodes": spec.eval_episodes,
            "probe_states": spec.probe_states,
            "status": "pending", "env_steps": 0, "attempts": 0, "created_at": _now(),
            "timings": {"learn_s": 0.0, "eval_s": 0.0, "probe_s": 0.0, "save_s": 0.0, "setup_s": 0.0,
                        "total_s": 0.0}}


class _Progress:
    """The run's progress (``progress.json`` and the launcher's callback), published at most every
    ``_PROGRESS_INTERVAL_S`` unless forced."""

    def __init__(self, files: RunFiles, on_progress: Callable[[dict[str, Any]], None] | None,
                 fields: dict[str, Any]) -> None:
        self.files, self.on_progress, self.fields = files, on_progress, fields
        self._last = 0.0  # time.monotonic() of the last publication

    def publish(self, force: bool = False) -> None:
        """Write the progress file and call the callback (now if ``force``, else if the interval has passed)."""
        now = time.monotonic()
        if force or now - self._last >= _PROGRESS_INTERVAL_S:
            self._last = now
            self.fields["updated"] = time.time()
            self.files.write_progress(self.fields)
            if self.on_progress is not None:
                self.on_progress(dict(self.fields))


class _Attempt:
    """One attempt of a run: its record in ``run.json``'s history, and which of its time counts.

    The run's ``total_s`` counts an attempt's time up to the last point its work was on disk
    (:meth:`count`); an attempt that ends without finishing (killed, failed) loses its time after that
    point, counted in ``lost_s`` instead (a resume redoes that work).
    """

    def __init__(self, meta: dict[str, Any], files: RunFiles) -> None:
        self.meta, self.files = meta, files
        self.timings = meta.setdefault("timings", {})
        for k in ("learn_s", "eval_s", "probe_s", "save_s", "setup_s", "calibrate_s", "total_s", "lost_s"):
            self.timings.setdefault(k, 0.0)
        self.record = meta["history"][-1]
        self._t0 = time.perf_counter()
        self._counted = 0.0  # the attempt's seconds already in total_s

    @classmethod
    def start(cls, spec: RunSpec, files: RunFiles, meta: dict[str, Any]) -> _Attempt:
        """Mark the run as running and open a new attempt in its history (closing a killed one's record)."""
        # The protocol may be extended (more --steps) but the eval cadence of a run is fixed at its start.
        meta.update(steps=spec.steps, status="running", error=None, ended_at=None, pid=os.getpid(),
                    attempts=int(meta.get("attempts", 0)) + 1)
        meta.setdefault("started_at", _now())
        history = meta.setdefault("history", [])
        if history and "outcome" not in history[-1]:  # killed outright (SIGKILL, power): it could record nothing
            history[-1]["outcome"] = "killed (its work after its last checkpoint is not counted)"
        history.append({"attempt": meta["attempts"], "started_at": _now(), "resumed_from": None,
                        "host": socket.gethostname()})
        files.write_meta(meta)
        return cls(meta, files)

    def count(self) -> float:
        """Count the attempt's time since the last call into ``total_s`` (call it where the work done so far
        is on disk) and return the run's ``total_s``."""
        elapsed = time.perf_counter() - self._t0
        self.timings["total_s"] += elapsed - self._counted
        self._counted = elapsed
        self.record["wall_s"] = elapsed
        return self.timings["total_s"]

    def end(self, status: str, outcome: str, lost: bool) -> None:
        """Close the attempt's record and write ``run.json`` with the run's ``status``; ``lost``: the time
        since the last :meth:`count` is lost work (``lost_s``), not counted in ``total_s``."""
        elapsed = time.perf_counter() - self._t0
        if lost:
            self.record["lost_s"] = elapsed - self._counted
            self.timings["lost_s"] += elapsed - self._counted
            self.record["wall_s"] = elapsed
        else:
            self.count()
        self.meta.update(status=status, ended_at=_now())
        self.record.update(outcome=outcome, ended_at=_now())
        self.files.write_meta(self.meta)


def _execute_locked(spec: RunSpec, files: RunFiles,
                    on_progress: Callable[[dict[str, Any]], None] | None) -> dict[str, Any]:
    """:func:`execute_run` with the run's lock held: resume (or make) the agent, then chunk and evaluate
    until ``spec.steps``; a failure is recorded and returned, an interrupt recorded and raised."""
    leftovers = run_files.remove_leftover_temps(files.dir)  # under the lock: a killed save's, nobody's now
    if leftovers:
        logger.warning("%s: removed %d temporary files of a killed save: %s", spec.run_id, len(leftovers),
                       ", ".join(f"{name} ({size:,} bytes)" for name, size in leftovers))
    try:
        files.check()
        meta = files.read_meta() or _base_meta(spec)
        if (mismatch := run_files.meta_mismatch(meta, spec)) is not None:
            raise DamagedRun(f"{files.meta_path}: damaged ({mismatch})")
    except DamagedRun as e:  # left as it is: status, plot and report show it too
        return {"run_id": spec.run_id, "status": DAMAGED, "error": str(e), "env_steps": None}
    if is_done(files, spec.steps):
        return {"run_id": spec.run_id, "status": SKIPPED, "error": None, "env_steps": meta["env_steps"]}
    attempt = _Attempt.start(spec, files, meta)
    progress = _Progress(files, on_progress, {"run_id": spec.run_id, "env_step": int(meta.get("env_steps", 0)),
                                              "target": spec.steps, "last_eval": meta.get("last_eval"),
                                              "steps_per_s": meta.get("steps_per_s"), "status": "running"})
    try:
        agent, env, eval_env = _resume_or_make(spec, files, attempt)
        step = int(agent.env_steps)
        if step > 0 and step not in files.eval_steps():
            # Killed between checkpoint and eval rows: the eval of that checkpoint is still owed.
            _evaluate(agent, eval_env, spec, files, step, attempt, progress)
        while step < spec.steps:
            step = _train_chunk(agent, env, spec, files, attempt, progress)
            _evaluate(agent, eval_env, spec, files, step, attempt, progress)
            files.write_meta(meta)
            progress.publish(force=True)
        attempt.end("done", DONE, lost=False)
        progress.fields["status"] = "done"
        progress.publish(force=True)
        return {"run_id": spec.run_id, "status": DONE, "error": None, "env_steps": step}
    except KeyboardInterrupt:
        attempt.end("partial", INTERRUPTED, lost=True)
        raise
    except Exception as e:  # a failing run is recorded and the sweep goes on
        tb = traceback.format_exc()
        meta["error"] = {"type": type(e).__name__, "message": f"{type(e).__name__}: {e}".splitlines()[0],
                         "traceback": tb[-8000:]}
        attempt.end("failed", FAILED, lost=True)
        progress.fields["status"] = "failed"
        progress.publish(force=True)
        return {"run_id": spec.run_id, "status": FAILED, "error": meta["error"]["message"],
                "env_steps": meta.get("env_steps")}


def _resume_or_make(spec: RunSpec, files: RunFiles, attempt: _Attempt) -> tuple[Agent, Any, Any]:
    """Record the attempt's provenance, make the envs, then resume the agent from the run's checkpoint or
    make it anew; drops the records past the checkpoint. Returns (agent, training env, evaluation env)."""
    t0 = time.perf_counter()
    import gymnasium as gym

    import agents
    import gmdp_envs  # noqa: F401  (registers the suite in this process)
    from benchmarks.scores import max_return
    from benchmarks.spec import ensure_env_registered

    meta, record = attempt.meta, attempt.record
    ensure_env_registered(spec.env)
    # Provenance of this attempt, kept beside the earlier attempts' (run.json's top-level copies are the
    # latest attempt's); measured before anything of the run is built.
    record.update(attempt_provenance(ignore=[files.dir.parent]))
    env = gym.make(spec.env)
    eval_env = VisitedStates(gym.make(spec.env))  # the probe's states: those the evaluation visits
    agent, note = _resume(files, env, spec, meta)
    resumed = agent is not None
    if not resumed and int(meta.get("env_steps", 0) or 0) > 0:  # e.g. the run's folder copied without them
        note = f"no checkpoint of its {meta['env_steps']} env steps: trained again from zero"
    if note is not None:
        logger.warning("%s: %s", spec.run_id, note)
        record["checkpoint"] = note
    if not resumed:
        env.reset(seed=spec.seed)  # seeds the env RNG; the agent's own learn loop takes over from here
        agent = agents.make(spec.algo, env, preset=spec.preset, seed=spec.seed, **spec.agent_overrides())
    attempt.timings["setup_s"] += time.perf_counter() - t0
    step = int(agent.env_steps)
    record["resumed_from"] = step if resumed else None
    meta.update(config=_config_dict(agent.config), param_counts=dict(agent.param_counts()),
                env_spec=_env_spec(env), versions=record["versions"], git=record["git"], host=record["host"],
                calibration=record["calibration"], env_steps=step, max_return=max_return(env))
    # Rows logged after the checkpoint belong to a chunk (or an attempt) that died before saving: redone.
    # Dropped before run.json counts the step, so that no evaluation is ever past run.json's env steps.
    files.put_train([], after_step=step)
    files.drop_eval_after(step)
    files.write_meta(meta)
    return agent, env, eval_env


def _train_chunk(agent: Agent, env: Any, spec: RunSpec, files: RunFiles, attempt: _Attempt,
                 progress: _Progress) -> int:
    """Learn up to the next multiple of ``spec.eval_every``, append the chunk's train rows, save the
    checkpoint and record it in ``run.json``; returns the env step reached."""
    from agents import runtime

    meta, timings = attempt.meta, attempt.timings
    step = int(agent.env_steps)
    target = min(spec.steps, (step // spec.eval_every + 1) * spec.eval_every)
    rows: list[dict[str, Any]] = []

    def log(d: Mapping[str, Any]) -> None:
        row = {k: _plain(v) for k, v in d.items()}
        row["wall_time"] = time.time()
        _check_finite(row)
        rows.append(row)
        if "env_step" in row:
            progress.fields["env_step"] = int(row["env_step"])
        if row.get("steps_per_s") is not None:
            progress.fields["steps_per_s"] = float(row["steps_per_s"])
        progress.publish()

    # learn continues exactly where it stopped, so the chunk is trained in slices purely to report
    # progress between them (the agent may log only at episode ends).
    piece = max(_PROGRESS_SLICE, spec.eval_every // 10)
    while int(agent.env_steps) < target:
        t0 = time.perf_counter()
        before = int(agent.env_steps)
        agent.learn(env, min(piece, target - before), log=log)
        if int(agent.env_steps) <= before:
            raise RuntimeError(f"agent.learn({min(piece, target - before)}) did not advance env_steps ({before})")
        dt = time.perf_counter() - t0
        timings["learn_s"] += dt
        progress.fields["env_step"] = int(agent.env_steps)
        progress.fields["steps_per_s"] = (int(agent.env_steps) - before) / max(dt, 1e-9)
        progress.publish()
    files.put_train(rows, after_step=step)
    t0 = time.perf_counter()
    _save_checkpoint(agent, files)
    timings["save_s"] += time.perf_counter() - t0
    # The machine's speed again, after every chunk: load that comes or goes during a run is then in the
    # run's mean calibration (store.calibration_seconds), not only what the attempt's start saw.
    t0 = time.perf_counter()
    attempt.record.setdefault("checkpoint_calibrations", []).append(calibration.measure()["seconds"])
    timings["calibrate_s"] += time.perf_counter() - t0
    step = int(agent.env_steps)
    meta["env_steps"] = step
    meta["runtime"] = runtime.settings()  # what this chunk trained with (threads, denormals, malloc)
    meta["steps_per_s"] = step / timings["learn_s"] if timings["learn_s"] > 0 else None
    attempt.count()
    files.write_meta(meta)
    return step


def _evaluate(agent: Agent, eval_env: Any, spec: RunSpec, files: RunFiles, step: int, attempt: _Attempt,
              progress: _Progress) -> None:
    """Evaluate and probe the agent at ``step`` and append it to ``eval.csv``, with the run's compute time
    so far (``total_s``) as its ``elapsed_s``."""
    timings = attempt.timings
    t0 = time.perf_counter()
    eval_env.clear()
    returns = [float(r) for r in agent.evaluate(eval_env, spec.eval_episodes, seed=eval_seed(spec.seed, step))]
    if len(returns) != spec.eval_episodes:
        raise RuntimeError(f"agent.evaluate returned {len(returns)} returns, expected {spec.eval_episodes}")
    bad = [r for r in returns if not math.isfinite(r)]
    if bad:
        raise NonFiniteLoss(f"non-finite eval return {bad[0]} at env_step {step}")
    timings["eval_s"] += time.perf_counter() - t0
    t0 = time.perf_counter()
    gap = probe(agent, spec.algo, eval_env, pick_states(eval_env.states, spec.probe_states),
                seed=eval_seed(spec.seed, step))
    timings["probe_s"] += time.perf_counter() - t0
    files.put_eval(step, returns, wall_time=time.time(), elapsed_s=attempt.count(), probe=gap)
    attempt.meta["last_eval"] = float(np.mean(returns))
    # eval_step: the sweep's progress logs one line per new eval step.
    progress.fields.update(last_eval=attempt.meta["last_eval"], eval_step=step, env_step=step)


def run_in_worker(spec: RunSpec, root: str | os.PathLike[str]) -> dict[str, Any]:
    """:func:`execute_run` in a worker process of its own, under the CPU settings of a run: ``spec.threads``
    torch threads, denormals flushed, freed memory kept (``agents.runtime.configure``; process-wide)."""
    from agents import runtime

    runtime.configure(threads=spec.threads)
    return execute_run(spec, root)


def child_main(spec: RunSpec, root: str) -> int:
    """Entry point of a worker process: exit code 0 done, 1 failed, 3 locked, 4 skipped (already done),
    5 damaged (its files cannot be read; left alone)."""
    try:
        res = run_in_worker(spec, root)
    except KeyboardInterrupt:
        return 130
    code = {DONE: 0, FAILED: 1, LOCKED: 3, SKIPPED: 4, DAMAGED: 5}.get(res["status"], 1)
    sys.stdout.flush()
    return code
