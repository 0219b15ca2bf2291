"""Results store of ``gmdp-bench``: plain files, one folder per run, atomic writes, a lock per run.

Layout of a sweep directory::

    DIR/<run id>/run.json        resolved config, versions, git commit, host, runtime settings, status,
                                 timings, env spec, the env's maximum return (scores: benchmarks.scores)
    DIR/<run id>/eval.csv        env_step, episode, return, wall_time (one row per evaluation episode), and
                                 the equivariance probe of the evaluation (runs from before it lack them)
    DIR/<run id>/train.csv       the agent's log dicts (one row per dict)
    DIR/<run id>/checkpoint.pt   ``agent.save`` of the last finished chunk (for resume)
    DIR/<run id>/checkpoint.prev.pt  the one before it (resume falls back to it if checkpoint.pt is damaged)
    DIR/<run id>/progress.json   live progress for the sweep's progress bars
    DIR/<run id>/.lock           ``flock`` target: held by the process training the run

Every file is replaced as a whole (written to a temporary file in the same folder, fsynced, then
``os.replace``d), so a reader or a SIGKILL never sees half a file. CSVs are small (one row per eval
episode / log dict), so rewriting them is cheap and keeps writes idempotent. A run folder whose files
cannot be read anyway (a disk error, a bad copy, an edit) raises :class:`DamagedRun`; the loaders report
it as a run of status ``damaged`` and leave it out, so one damaged folder never stops the others.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import errno
import fcntl
import io
import json
import logging
import math
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping, Sequence

import numpy as np
import pandas as pd

from agents.atomic import atomic_write
from benchmarks import run_files
from benchmarks.run_naming import json_default, variant_name

logger = logging.getLogger(__name__)

RUN_JSON = "run.json"
EVAL_CSV = "eval.csv"
TRAIN_CSV = "train.csv"
CHECKPOINT = "checkpoint.pt"
PREVIOUS_CHECKPOINT = "checkpoint.prev.pt"
PROGRESS_JSON = "progress.json"
LOCK_FILE = ".lock"

EVAL_COLUMNS = ("env_step", "episode", "return", "wall_time")
#: eval.csv columns of the equivariance probe (benchmarks.probe), the same on every row of an evaluation:
#: mean and max of |pi(rho_S(g) s) - rho_A(g) pi(s)| and the group they are over (empty without a probe).
PROBE_COLUMNS = ("equivariance_mean", "equivariance_max", "equivariance_group")
#: eval.csv column: the run's compute seconds when the evaluation was recorded (run.json's ``total_s`` then:
#: its attempts' time, lost work left out). Runs recorded without it get it from :func:`elapsed_at_evals`.
ELAPSED = "elapsed_s"
#: The status the loaders give a run folder whose files cannot be read.
DAMAGED = "damaged"


class DamagedRun(ValueError):
    """A file of a run folder that exists but cannot be read; the message is one line naming the file."""


# --------------------------------------------------------------------------- atomic writes
def atomic_write_text(path: str | os.PathLike[str], text: str) -> None:
    """Atomically write a UTF-8 text file."""
    data = text.encode("utf-8")
    atomic_write(path, lambda f: f.write(data))


def _finite_or_none(obj: Any) -> Any:
    """Replace non-finite floats by None so that run.json stays strict JSON."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _finite_or_none(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite_or_none(v) for v in obj]
    return obj


def atomic_write_json(path: str | os.PathLike[str], obj: Any) -> None:
    """Atomically write ``obj`` as indented, strict JSON (NaN/inf become null)."""
    text = json.dumps(_finite_or_none(json.loads(json.dumps(obj, default=json_default))),
                      indent=2, sort_keys=False, allow_nan=False)
    atomic_write_text(path, text + "\n")


def atomic_write_csv(path: str | os.PathLike[str], df: pd.DataFrame) -> None:
    """Atomically write a DataFrame as CSV (no index)."""
    atomic_write_text(path, df.to_csv(index=False))


def read_json(path: str | os.PathLike[str]) -> dict[str, Any] | None:
    """Read a JSON file; None if it does not exist."""
    try:
        with open(path, encoding="utf-8") as f:
            return json.load(f)
    except FileNotFoundError:
        return None


def read_csv(path: str | os.PathLike[str] | io.BytesIO, columns: Sequence[str] = ()) -> pd.DataFrame:
    """Read a CSV; an empty frame with ``columns`` if the file does not exist or is empty.

    Floats are parsed exactly (``round_trip``): pandas' default parser can be one ulp off, and the store
    rewrites its tables on every new row, so the error would otherwise creep into earlier rows.
    """
    try:
        return pd.read_csv(path, float_precision="round_trip")
    except (FileNotFoundError, pd.errors.EmptyDataError):
        return pd.DataFrame(columns=list(columns))


# --------------------------------------------------------------------------- locks
class RunLocked(RuntimeError):
    """Raised when another process holds a run's lock."""


class RunLock:
    """An exclusive, non-blocking ``flock`` on ``<run dir>/.lock``.

    The kernel drops the lock when its holder dies (also on SIGKILL), so a stale lock file never blocks a
    resume; a second sweep on the same DIR sees the lock held and leaves that run alone.
    """

    def __init__(self, run_dir: str | os.PathLike[str]) -> None:
        self.path = Path(run_dir) / LOCK_FILE
        self._fd: int | None = None

    def acquire(self) -> None:
        """Take the lock or raise :class:`RunLocked` at once (never waits)."""
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as e:
            os.close(fd)
            if e.errno in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
                raise RunLocked(f"run {self.path.parent.name} is locked by another process") from None
            raise
        # The pid is informative only (status shows it); the flock is what counts.
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self._fd = fd

    def release(self) -> None:
        """Drop the lock (idempotent)."""
        if self._fd is not None:
            with contextlib.suppress(OSError):
                fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> "RunLock":
        self.acquire()
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


def is_locked(run_dir: str | os.PathLike[str]) -> bool:
    """Whether some live process holds the run's lock (read-only probe: creates nothing)."""
    path = Path(run_dir) / LOCK_FILE
    try:
        fd = os.open(path, os.O_RDONLY)
    except FileNotFoundError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except OSError:
        return True
    else:
        fcntl.flock(fd, fcntl.LOCK_UN)
        return False
    finally:
        os.close(fd)


# --------------------------------------------------------------------------- one run's files
def _in_run_dir(name: str) -> property:
    """A read-only path attribute: the file ``name`` in the run folder."""
    return property(lambda self: self.dir / name, doc=f"The run's {name}.")


@dataclass(frozen=True)
class RunFiles:
    """Paths and idempotent read/write helpers of one run folder."""

    dir: Path

    meta_path = _in_run_dir(RUN_JSON)
    eval_path = _in_run_dir(EVAL_CSV)
    train_path = _in_run_dir(TRAIN_CSV)
    checkpoint_path = _in_run_dir(CHECKPOINT)
    previous_checkpoint_path = _in_run_dir(PREVIOUS_CHECKPOINT)
    progress_path = _in_run_dir(PROGRESS_JSON)

    def read_meta(self) -> dict[str, Any] | None:
        """run.json as a dict, or None if the run was never started; :class:`DamagedRun` if unreadable."""
        try:
            meta = read_json(self.meta_path)
        except (ValueError, OSError, RecursionError) as e:  # JSONDecodeError, UnicodeDecodeError: ValueErrors
            raise _damaged(self.meta_path, e) from None
        if meta is None:
            return None
        try:
            return run_files.check_meta(meta, self.dir)
        except run_files.Invalid as e:
            raise DamagedRun(f"{self.meta_path}: damaged ({e})") from None

    def check(self) -> None:
        """Raise :class:`DamagedRun` for the first of run.json, eval.csv and train.csv that cannot be read
        or does not pass its validator (:mod:`benchmarks.run_files`), also where eval.csv and run.json disagree."""
        meta = self.read_meta()
        ev = self.read_eval()
        if meta is not None:
            try:
                run_files.check_eval_of_meta(ev, meta)
            except run_files.Invalid as e:
                raise DamagedRun(f"{self.eval_path}: damaged ({e})") from None
        self.read_train()

    def write_meta(self, meta: Mapping[str, Any]) -> None:
        """Replace run.json."""
        atomic_write_json(self.meta_path, dict(meta))

    def read_eval(self) -> pd.DataFrame:
        """eval.csv (empty frame with the eval columns if absent); :class:`DamagedRun` if unreadable."""
        return _read_table(self.eval_path, EVAL_COLUMNS, run_files.check_eval)

    def put_eval(self, env_step: int, returns: Sequence[float], wall_time: float,
                 probe: Mapping[str, Any] | None = None, elapsed_s: float | None = None) -> None:
        """Record the eval episodes of ``env_step``, replacing any earlier rows of that step.

        ``probe``: the evaluation's :data:`PROBE_COLUMNS` values (repeated on each of its rows), or None.
        ``elapsed_s``: the run's compute seconds at this evaluation (the :data:`ELAPSED` column), or None.

        Idempotent by env_step: a crash after the checkpoint but before (or during) this write reruns the
        evaluation on resume and lands in exactly the same rows, never a duplicate or a gap.
        """
        old = self.read_eval()
        old = old[old["env_step"] != env_step] if len(old) else old
        new = pd.DataFrame({"env_step": [int(env_step)] * len(returns),
                            "episode": list(range(len(returns))),
                            "return": [float(r) for r in returns],
                            "wall_time": [float(wall_time)] * len(returns),
                            **({ELAPSED: [float(elapsed_s)] * len(returns)} if elapsed_s is not None else {}),
                            **{c: [probe.get(c)] * len(returns) for c in PROBE_COLUMNS if probe}})
        df = pd.concat([old, new], ignore_index=True) if len(old) else new
        atomic_write_csv(self.eval_path, df.sort_values(["env_step", "episode"], kind="stable"))

    def drop_eval_after(self, env_step: int) -> None:
        """Drop the evaluations recorded after ``env_step``: on a resume from ``env_step`` they belong to an
        attempt whose checkpoint is gone (lost with its machine, or damaged), and are redone."""
        old = self.read_eval()
        if len(old) and (old["env_step"] > env_step).any():
            atomic_write_csv(self.eval_path, old[old["env_step"] <= env_step])

    def eval_steps(self) -> list[int]:
        """Env steps at which evaluations are recorded."""
        df = self.read_eval()
        return sorted({int(s) for s in df["env_step"]}) if len(df) else []

    def read_train(self) -> pd.DataFrame:
        """train.csv (empty frame if absent); :class:`DamagedRun` if unreadable."""
        return _read_table(self.train_path, ("env_step",), run_files.check_train)

    def put_train(self, rows: Sequence[Mapping[str, Any]], after_step: int) -> None:
        """Append ``rows`` to train.csv, first dropping rows logged after ``after_step``.

        ``after_step`` is the env step of the checkpoint the chunk started from: rows past it can only come
        from a chunk that died before its checkpoint and is being redone, so dropping them avoids duplicates.
        """
        old = self.read_train()
        if len(old):
            old = old[old["env_step"] <= after_step]
        new = pd.DataFrame([dict(r) for r in rows])
        if not len(new) and not self.train_path.exists():
            return
        df = pd.concat([old, new], ignore_index=True) if len(old) else new
        atomic_write_csv(self.train_path, df)

    def write_progress(self, progress: Mapping[str, Any]) -> None:
        """Replace progress.json (polled by the sweep's progress bars)."""
        atomic_write_json(self.progress_path, dict(progress))

    def read_progress(self) -> dict[str, Any] | None:
        """progress.json, or None where there is none or it is damaged (it feeds only progress bars)."""
        try:
            progress = read_json(self.progress_path)
            return None if progress is None else run_files.check_progress(progress)
        except (ValueError, OSError, RecursionError):  # a damaged file only costs its progress bar
            return None


def _damaged(path: Path, error: BaseException) -> DamagedRun:
    line = (str(error).strip().splitlines() or [""])[0][:200]
    return DamagedRun(f"{path}: damaged ({type(error).__name__}: {line})")


def _read_table(path: Path, columns: Sequence[str],
                check: Callable[[pd.DataFrame], pd.DataFrame]) -> pd.DataFrame:
    """A CSV of the store; :class:`DamagedRun` unless it is whole, parses and passes ``check``."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return pd.DataFrame(columns=list(columns))
    except OSError as e:
        raise _damaged(path, e) from None
    try:
        run_files.check_whole_lines(data)
        df = read_csv(io.BytesIO(data), columns)
        return check(df)
    except run_files.Invalid as e:
        raise DamagedRun(f"{path}: damaged ({e})") from None
    except ValueError as e:  # pandas' ParserError and UnicodeDecodeError are ValueErrors
        raise _damaged(path, e) from None


def iter_run_dirs(root: str | os.PathLike[str]) -> Iterator[Path]:
    """Run folders (those holding a run.json) directly under ``root``, sorted by name."""
    root = Path(root)
    if not root.is_dir():
        return
    for p in sorted(root.iterdir()):
        if p.is_dir() and (p / RUN_JSON).is_file():
            yield p


class StoreMismatch(ValueError):
    """A results store that does not fit what was asked of it (one line, meant for the user)."""


def existing_store(path: str | os.PathLike[str]) -> Path:
    """``path`` as a results directory; :class:`StoreMismatch` if there is no directory there."""
    p = Path(path)
    if not p.is_dir():
        raise StoreMismatch(f"no results directory {str(path)!r}")
    return p


def check_existing(runs: Sequence[Any], root: str | os.PathLike[str]) -> dict[str, str]:
    """An existing run keeps its eval protocol: :class:`StoreMismatch` for a run of ``runs`` (each with
    ``run_id``, ``eval_every``, ``eval_episodes``, ``probe_states``) that ``root`` holds with another one.

    Returns the runs whose folders cannot be read (run id -> the one-line reason): they are left alone.
    """
    damaged: dict[str, str] = {}
    for sp in runs:
        files = RunFiles(Path(root) / sp.run_id)
        try:
            files.check()
        except DamagedRun as e:
            damaged[sp.run_id] = str(e)
            continue
        meta = files.read_meta()
        if not meta:
            continue
        for key in ("eval_every", "eval_episodes", "probe_states"):
            if meta.get(key) is not None and meta[key] != getattr(sp, key):
                raise StoreMismatch(f"run {sp.run_id} in {root} was started with {key.replace('_', '-')} "
                                    f"{meta[key]}, not {getattr(sp, key)}; use another --out or the same value")
    return damaged


def run_state(meta: Mapping[str, Any], run_dir: str | os.PathLike[str]) -> str:
    """Effective state of a run: a "running" run.json whose lock is free was interrupted -> "partial"."""
    status = str(meta.get("status", "pending"))
    if status == "running" and not is_locked(run_dir):
        return "partial"
    if status == "pending" and int(meta.get("env_steps", 0) or 0) > 0:
        return "partial"
    return status


# --------------------------------------------------------------------------- loading
META_COLUMNS = ("run_id", "algo", "group", "label", "env", "seed", "preset", "overrides", "status")


def _assign_labels(rows: list[dict[str, Any]], overrides: list[Mapping[str, Any]]) -> None:
    """Label each run by ``algo[-group]``, adding only what tells variants in this store apart.

    Overrides shared by every run of an ``algo[-group]`` (a logging interval, a common learning rate)
    stay out of the label; keys whose values differ between its runs go in (``eq-tdmpc-O[eq_pi=False]``),
    and so does ``@preset`` when one store mixes presets of the same algorithm.
    """
    groups: dict[str, list[int]] = {}
    for i, r in enumerate(rows):
        base = variant_name(r["algo"], r["group"])
        groups.setdefault(base, []).append(i)
    for base, idx in groups.items():
        keys = sorted(set().union(*(overrides[i].keys() for i in idx)))
        varying = [k for k in keys
                   if len({json.dumps(overrides[i].get(k), default=json_default) for i in idx}) > 1]
        presets = {rows[i]["preset"] for i in idx}
        for i in idx:
            label = base
            if varying:
                label += "[" + ",".join(f"{k}={overrides[i].get(k, 'default')}" for k in varying) + "]"
            if len(presets) > 1:
                label += f"@{rows[i]['preset']}"
            rows[i]["label"] = label


def label_settings(label: str) -> set[str]:
    """The ``k=v`` items and ``@preset`` that :func:`_assign_labels` put in a label (``tdmpc[a=1]@cpu``)."""
    match = re.fullmatch(r"[^\[@]*(?:\[(.*)\])?(@.+)?", label)
    if match is None:
        return set()
    items, preset = match.groups()
    return set(items.split(",") if items else ()) | ({preset} if preset else set())


def _parse_time(text: Any) -> float | None:
    try:
        return _dt.datetime.fromisoformat(str(text)).timestamp()
    except ValueError:
        return None


def elapsed_at_evals(ev: pd.DataFrame, meta: Mapping[str, Any]) -> pd.Series:
    """The run's compute seconds at each row's evaluation: the :data:`ELAPSED` column where the run recorded
    it, else reconstructed from the evaluations' ``wall_time`` and the attempts in ``history``.

    Within attempt k (started at T_k) an evaluation at wall time w is at ``offset_k + w - T_k``. An attempt
    trained from zero has offset 0; one resumed from step r whose evaluation an earlier attempt recorded
    starts from that evaluation's time; the last attempt of a finished run ends at ``total_s``. These links
    are followed both ways until nothing changes; NaN where none reaches an attempt."""
    if ELAPSED in ev and ev[ELAPSED].notna().all():
        return ev[ELAPSED].astype("float64")
    attempts = [(t, a.get("resumed_from")) for a in meta.get("history") or []
                if (t := _parse_time(a.get("started_at"))) is not None]
    walls = ev.groupby("env_step")["wall_time"].first().sort_index()
    owner = {int(step): max((k for k, (t, _) in enumerate(attempts) if t <= w), default=None)
             for step, w in walls.items()}
    offset: dict[int, float] = {k: 0.0 for k, (_, r) in enumerate(attempts) if not r}
    ended = _parse_time(meta.get("ended_at"))
    total = (meta.get("timings") or {}).get("total_s")
    if attempts and meta.get("status") == "done" and ended is not None and total is not None:
        offset.setdefault(len(attempts) - 1, float(total) - (ended - attempts[-1][0]))
    links = [(k, owner.get(int(r)), int(r)) for k, (_, r) in enumerate(attempts) if r]
    changed = True
    while changed:  # attempt k starts at the time of step r's evaluation, recorded in attempt j < k
        changed = False
        for k, j, r in links:
            if j is None or j >= k:
                continue
            at_r = float(walls[r]) - attempts[j][0]
            if j in offset and k not in offset:
                offset[k], changed = offset[j] + at_r, True
            elif k in offset and j not in offset:
                offset[j], changed = offset[k] - at_r, True
    at_step = {step: offset[k] + float(walls[step]) - attempts[k][0]
               for step, k in owner.items() if k is not None and k in offset}
    return ev["env_step"].map(at_step).astype("float64")


def calibration_seconds(meta: Mapping[str, Any]) -> float | None:
    """Mean calibration time (:mod:`benchmarks.calibration`) of the run: over every measurement of its
    attempts that measured with the current workload version, the one at each attempt's start and those
    after each of its checkpoints (one per chunk of ``eval_every`` env steps, so each stands for the same
    work); None for a run recorded without one."""
    from benchmarks import calibration

    times = [float(t) for a in meta.get("history") or []
             if isinstance(c := a.get("calibration"), dict) and c.get("workload") == calibration.WORKLOAD
             and c.get("version") == calibration.VERSION
             for t in [c["seconds"], *(a.get("checkpoint_calibrations") or [])]]
    return float(np.mean(times)) if times else None


def load_runs(root: str | os.PathLike[str]) -> pd.DataFrame:
    """One row per run folder under ``root``: identity, state, steps, timings, parameter count, the maximum
    return scores are made with (NaN: raw returns).

    ``label`` names the algorithm variant for tables and plots (see :func:`_assign_labels`). A folder whose
    files cannot be read has status ``damaged`` and its reason in ``error`` (no label).
    """
    from benchmarks.scores import max_return_of

    rows = []
    all_overrides: list[Mapping[str, Any]] = []
    for d in iter_run_dirs(root):
        files = RunFiles(d)
        damage = None
        try:
            meta = files.read_meta() or {}
        except DamagedRun as e:
            meta, damage = {}, str(e)
        if damage is None:
            try:
                files.check()
            except DamagedRun as e:
                damage = str(e)
        ov = meta.get("overrides") or {}
        timings = meta.get("timings") or {}
        params = meta.get("param_counts") or {}
        env = meta.get("env")
        # Runs recorded before run.json held the maximum return get the one their env declares now.
        # Only a registered id is made: a module:EnvId id would import its module.
        max_ret = meta["max_return"] if "max_return" in meta else (max_return_of(env) if env and ":" not in env
                                                                   else None)
        rows.append({
            "run_id": d.name,
            "algo": meta.get("algo"),
            "group": meta.get("group"),
            "label": None,
            "env": env,
            "seed": meta.get("seed"),
            "preset": meta.get("preset"),
            "overrides": json.dumps(ov, sort_keys=True, default=json_default),
            "status": DAMAGED if damage else run_state(meta, d),
            "env_steps": int(meta.get("env_steps", 0) or 0),
            "target_steps": meta.get("steps"),
            # what the run cost: its counted time and its attempts' lost work
            "wall_s": (None if timings.get("total_s") is None
                       else float(timings["total_s"]) + float(timings.get("lost_s") or 0.0)),
            "calibration_s": calibration_seconds(meta),
            "learn_s": timings.get("learn_s"),
            "eval_s": timings.get("eval_s"),
            "steps_per_s": meta.get("steps_per_s"),
            "params": params.get("total", sum(v for v in params.values() if isinstance(v, (int, float)))
                                 if params else None),
            "max_return": max_ret,
            "error": damage or ((meta.get("error") or {}).get("message") if meta.get("error") else None),
            "path": str(d),
        })
        all_overrides.append(ov)
    healthy = [i for i, r in enumerate(rows) if r["status"] != DAMAGED]
    _assign_labels([rows[i] for i in healthy], [all_overrides[i] for i in healthy])
    cols = list(META_COLUMNS) + ["env_steps", "target_steps", "wall_s", "calibration_s", "learn_s", "eval_s",
                                 "steps_per_s", "params", "max_return", "error", "path"]
    return pd.DataFrame(rows, columns=cols)


def load(root: str | os.PathLike[str]) -> pd.DataFrame:
    """All eval episodes under ``root`` as one long-format DataFrame.

    Columns: run_id, algo, group, label, env, seed, preset, overrides, status, env_step, episode,
    return, score, score_unit, wall_time, elapsed_s (the run's compute seconds at the evaluation:
    :func:`elapsed_at_evals`), calibration_s (the run's, :func:`calibration_seconds`; NaN without one), and
    the :data:`PROBE_COLUMNS` (NaN where an evaluation has no
    probe, e.g. in runs from before it). One row per eval episode. ``score`` is the return over the maximum
    return the env declares (GMDP tasks: return / 1000), else the raw return; ``score_unit`` says which
    (:func:`benchmarks.scores.score_unit`). Runs without evaluations, and damaged ones, contribute no rows
    (see :func:`load_runs` for every run).
    """
    from benchmarks.scores import score_unit

    runs = load_runs(root)
    frames = []
    for r in runs.itertuples(index=False):
        try:
            if r.status == DAMAGED:
                raise DamagedRun(r.error)
            files = RunFiles(Path(r.path))
            ev = files.read_eval()
            meta = files.read_meta() or {}
        except DamagedRun as e:  # (or damaged since load_runs read it)
            logger.warning("run %s is damaged and left out: %s", r.run_id, e)
            continue
        if not len(ev):
            continue
        ev = ev.reindex(columns=[*ev.columns, *(c for c in PROBE_COLUMNS if c not in ev)])
        ev[ELAPSED] = elapsed_at_evals(ev, meta).to_numpy()
        ev["calibration_s"] = np.nan if r.calibration_s is None or pd.isna(r.calibration_s) else r.calibration_s
        for c in META_COLUMNS:
            ev[c] = getattr(r, c)
        max_ret = None if pd.isna(r.max_return) else float(r.max_return)
        ev["score"] = ev["return"].astype("float64") / (max_ret or 1.0)
        ev["score_unit"] = score_unit(max_ret)
        frames.append(ev)
    cols = list(META_COLUMNS) + list(EVAL_COLUMNS[:3]) + ["score", "score_unit", "wall_time", ELAPSED,
                                                          "calibration_s", *PROBE_COLUMNS]
    if not frames:
        return pd.DataFrame(columns=cols)
    df = pd.concat(frames, ignore_index=True)
    df["env_step"] = df["env_step"].astype("int64")
    df["episode"] = df["episode"].astype("int64")
    df["return"] = df["return"].astype("float64")
    df["seed"] = df["seed"].astype("int64")
    df[list(PROBE_COLUMNS[:2])] = df[list(PROBE_COLUMNS[:2])].astype("float64")
    return df[cols].sort_values(["env", "label", "seed", "env_step", "episode"], kind="stable",
                                ignore_index=True)
