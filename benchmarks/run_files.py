"""What the files of a run folder may hold: one validator per file kind, and what ties them to their run.

Every reader of the results store (``status``, ``report``, ``plot``, ``run`` and its resume) goes through
:class:`benchmarks.store.RunFiles`, whose readers call these validators; a file that fails one is reported
as ``<file>: damaged (<what>)`` in one line and its run is left out. The validators check keys, types,
ranges and finite numbers, and how the files fit together (eval episodes per evaluation); they cannot
tell a wrong number inside its range from a right one.

* ``run.json`` (:func:`check_meta`): a JSON object with the run's identity (algo, env, seed, preset,
  status, steps, env steps), each known key of its type and range (unknown keys are kept: a newer gmdp
  may add some), the per-attempt ``history`` with its calibration, and a ``run_id`` equal to its folder's;
  the folder's name must also be the run id that its algo, group, env, seed, preset and overrides make
  (:func:`benchmarks.run_naming.run_id_of`), so a run.json copied into another run's folder is refused.
* ``eval.csv`` (:func:`check_eval`): whole lines, complete integer ``env_step`` / ``episode``, finite
  ``return`` and ``wall_time``; the optional ``elapsed_s`` and probe columns finite where given, the
  probe's three columns given together; each (env_step, episode) once, episodes 0..n-1 per evaluation.
* ``progress.json`` (:func:`check_progress`): the runner's live fields, each of its type; a reader drops
  a file that fails (it feeds only progress bars).
* ``train.csv`` (:func:`check_train`): whole lines, complete non-decreasing integer ``env_step``, no
  infinite value.
* a checkpoint against its run (:func:`check_checkpoint_of_run`, :func:`check_checkpoint_step`): the
  algorithm, env, seed and config of the run, and an env step the run saves at (the checkpoint's own
  entries are checked by ``agents.load``: ``agents.checkpoint.check_values`` and each agent's restore).

This module only reads; :func:`remove_leftover_temps` is the one exception, called under the run's lock.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import json
import math
import os
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np
import pandas as pd

from benchmarks import run_naming

__all__ = ["Invalid", "check_meta", "check_eval", "check_eval_of_meta", "check_train", "check_whole_lines",
           "meta_mismatch", "check_progress", "check_checkpoint_of_run", "check_checkpoint_step",
           "remove_leftover_temps", "STATUSES"]

#: The states a run.json may record (``partial``: interrupted; see ``benchmarks.store.run_state``).
STATUSES = ("pending", "running", "partial", "done", "failed")


class Invalid(ValueError):
    """What is wrong with a file's content, in a few words (the store adds the file's path)."""


# --------------------------------------------------------------------------- value checks
Check = Callable[[Any], str | None]  # None: fine; else what is wrong, e.g. "is -3, expected >= 0"


def _number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _int(lo: int = 0) -> Check:
    return lambda v: None if type(v) is int and v >= lo else f"is {v!r}, expected an integer >= {lo}"


def _num(lo: float | None = 0.0, above: bool = False) -> Check:
    """A finite number >= ``lo`` (> ``lo`` with ``above``; any with ``lo`` None)."""
    def check(v: Any) -> str | None:
        if not _number(v) or not math.isfinite(v):
            return f"is {v!r}, expected a finite number"
        if lo is not None and (v <= lo if above else v < lo):
            return f"is {v!r}, expected a number {'>' if above else '>='} {lo}"
        return None
    return check


def _of(*types: type) -> Check:
    names = " or ".join("null" if t is type(None) else {"dict": "an object", "list": "a list"}.get(
        t.__name__, f"a {t.__name__}") for t in types)

    def check(v: Any) -> str | None:
        if isinstance(v, types) and (bool in types or not isinstance(v, bool)):
            return None
        return f"is {type(v).__name__} {_short(v)}, expected {names}"
    return check


def _time(v: Any) -> str | None:
    if v is None:
        return None
    try:
        _dt.datetime.fromisoformat(v)
    except (TypeError, ValueError):
        return f"is {_short(v)}, expected an ISO date and time"
    return None


def _optional(check: Check) -> Check:
    return lambda v: None if v is None else check(v)


def _one_of(allowed: tuple[str, ...]) -> Check:
    return lambda v: None if v in allowed else f"is {_short(v)}, expected one of {', '.join(allowed)}"


def _short(v: Any) -> str:
    text = repr(v)
    return text if len(text) <= 40 else text[:37] + "..."


def _mapping(schema: Mapping[str, Check], required: tuple[str, ...] = ()) -> Check:
    """An object whose keys in ``schema`` pass their checks (``required`` ones present; others kept)."""
    def check(v: Any) -> str | None:
        if not isinstance(v, dict):
            return f"is {type(v).__name__} {_short(v)}, expected an object"
        for k in required:
            if k not in v:
                return f"has no {k!r}"
        for k, c in schema.items():
            if k in v and (what := c(v[k])) is not None:
                return (f"{k!r} {what}" if what.startswith(("is ", "has ")) else
                        f"{k!r}{what}" if what.startswith("[") else f"{k!r}.{what}")
        return None
    return check


def _values(check: Check) -> Check:
    """An object every value of which passes ``check``."""
    def inner(v: Any) -> str | None:
        if not isinstance(v, dict):
            return f"is {type(v).__name__} {_short(v)}, expected an object"
        return next((f"{k!r} {w}" for k, x in v.items() if (w := check(x)) is not None), None)
    return inner


def _items(check: Check) -> Check:
    """A list every item of which passes ``check``."""
    def inner(v: Any) -> str | None:
        if not isinstance(v, list):
            return f"is {type(v).__name__} {_short(v)}, expected a list"
        return next((f"[{i}] {w}" if w.startswith(("is ", "has ")) else f"[{i}].{w}"
                     for i, x in enumerate(v) if (w := check(x)) is not None), None)
    return inner


_str, _dict, _opt_str, _opt_dict = _of(str), _of(dict), _of(str, type(None)), _of(dict, type(None))
#: benchmarks.calibration's record of one measurement.
_CALIBRATION = _optional(_mapping({"workload": _str, "version": _int(0), "seconds": _num(0.0, above=True),
                                   "rounds": _int(1), "threads": _int(1)},
                                  required=("workload", "version", "seconds")))
_ATTEMPT = _mapping({"attempt": _int(1), "started_at": _time, "ended_at": _time, "resumed_from": _optional(_int(0)),
                     "host": _of(str, dict), "git": _dict, "versions": _dict, "calibration": _CALIBRATION,
                     "checkpoint_calibrations": _items(_num(0.0, above=True)),
                     "wall_s": _num(), "lost_s": _num(), "outcome": _str, "checkpoint": _str})
#: run.json's keys: those every reader needs (required), then the others, as the runner writes them.
META_REQUIRED = ("algo", "env", "seed", "preset", "status", "env_steps", "steps")
_META = _mapping({
    "run_id": _str, "algo": _str, "group": _opt_str, "label": _str, "env": _str, "seed": _int(0),
    "preset": _str, "overrides": _dict, "steps": _int(1), "eval_every": _int(1), "eval_episodes": _int(1),
    "probe_states": _int(0), "status": _one_of(STATUSES), "env_steps": _int(0), "attempts": _int(0),
    "created_at": _time, "started_at": _time, "ended_at": _time, "pid": _int(0),
    "timings": _values(_num()), "history": _items(_ATTEMPT), "calibration": _CALIBRATION,
    "config": _dict, "param_counts": _values(_int(0)), "env_spec": _opt_dict, "versions": _dict,
    "git": _dict, "host": _of(str, dict), "runtime": _dict, "max_return": _optional(_num(0.0, above=True)),
    "last_eval": _optional(_num(None)), "steps_per_s": _optional(_num()),
    "error": _optional(_mapping({"type": _str, "message": _str, "traceback": _str}, required=("message",))),
}, required=META_REQUIRED)


#: progress.json, as the runner writes it; it only feeds progress bars, so readers drop one that fails this.
_PROGRESS = _mapping({"run_id": _str, "env_step": _int(0), "eval_step": _optional(_int(0)), "target": _int(0),
                      "last_eval": _optional(_num(None)), "steps_per_s": _optional(_num()), "status": _str,
                      "updated": _num()})


def check_progress(progress: Any) -> dict[str, Any]:
    """``progress`` (a parsed progress.json) if it fits the runner's fields, else :class:`Invalid`."""
    what = _PROGRESS(progress)
    if what is not None:
        raise Invalid(what)
    return progress


def check_meta(meta: Any, run_dir: str | os.PathLike[str] | None = None) -> dict[str, Any]:
    """``meta`` (a parsed run.json) if it fits the schema above, else :class:`Invalid` saying what not;
    ``run_dir``: its folder, whose name a recorded ``run_id`` and the run id its identity makes must be."""
    if not isinstance(meta, dict):
        raise Invalid(f"holds a JSON {type(meta).__name__}, not an object")
    what = _META(meta)
    if what is not None:
        raise Invalid(what)
    if run_dir is not None:
        folder = Path(run_dir).name
        if "run_id" in meta and meta["run_id"] != folder:
            raise Invalid(f"its run_id {_short(meta['run_id'])} is not its folder's name {folder!r}")
        named = run_naming.run_id_of(meta)
        if named != folder:
            raise Invalid(f"its algo, group, env, seed, preset and overrides are those of run {named!r}, "
                          f"not of its folder {folder!r}")
    return meta


# --------------------------------------------------------------------------- the CSVs
def check_whole_lines(data: bytes) -> None:
    """The store writes every line of a CSV with its newline: a file that does not end in one was cut."""
    if data and not data.endswith(b"\n"):
        raise Invalid("its last line is cut (no newline at its end)")


def _integers(df: pd.DataFrame, col: str) -> None:
    if col not in df:
        raise Invalid(f"no {col!r} column")
    s = df[col]
    if len(s) and (not pd.api.types.is_numeric_dtype(s) or s.isna().any()):
        raise Invalid(f"column {col!r} holds missing or non-numeric values")
    if len(s) and (pd.api.types.is_bool_dtype(s) or not np.isfinite(s).all() or (s != np.floor(s)).any()
                   or (s < 0).any()):
        raise Invalid(f"column {col!r} holds values that are not integers >= 0")


def _finite(df: pd.DataFrame, col: str, complete: bool, lo: float | None = None) -> None:
    s = df[col]
    if not len(s):
        return
    if not pd.api.types.is_numeric_dtype(s) or pd.api.types.is_bool_dtype(s) or (complete and s.isna().any()):
        raise Invalid(f"column {col!r} holds missing or non-numeric values")
    given = s.dropna()
    if not np.isfinite(given).all():
        raise Invalid(f"column {col!r} holds infinite values")
    if lo is not None and (given < lo).any():
        raise Invalid(f"column {col!r} holds values below {lo}")


#: eval.csv's probe columns (benchmarks.store.PROBE_COLUMNS), given together or not at all on a row.
_PROBE = ("equivariance_mean", "equivariance_max", "equivariance_group")


def check_eval(df: pd.DataFrame) -> pd.DataFrame:
    """``df`` (a parsed eval.csv) if it fits the schema of the module docstring, else :class:`Invalid`."""
    for col in ("env_step", "episode"):
        _integers(df, col)
    for col in ("return", "wall_time"):
        if col not in df:
            raise Invalid(f"no {col!r} column")
        _finite(df, col, complete=True)
    if "elapsed_s" in df:
        _finite(df, "elapsed_s", complete=False, lo=0.0)
    if any(c in df for c in _PROBE):
        if not all(c in df for c in _PROBE):
            raise Invalid(f"has only some of the probe columns {', '.join(_PROBE)}")
        for col in _PROBE[:2]:
            _finite(df, col, complete=False, lo=0.0)
        group = df[_PROBE[2]]
        if len(group) and not group.dropna().map(lambda g: isinstance(g, str) and g != "").all():
            raise Invalid(f"column {_PROBE[2]!r} holds values that are not group names")
        given = df[list(_PROBE)].notna()
        if len(df) and not given.eq(given.iloc[:, 0], axis=0).all().all():
            raise Invalid("a row holds only some of its probe values")
    if len(df):
        if df.duplicated(["env_step", "episode"]).any():
            raise Invalid("an evaluation episode (env_step, episode) is recorded twice")
        per_step = df.groupby("env_step")["episode"]
        if not (per_step.max() + 1 == per_step.count()).all():
            raise Invalid("an evaluation's episodes are not numbered 0..n-1")
    return df


def check_eval_of_meta(df: pd.DataFrame, meta: Mapping[str, Any]) -> None:
    """The evaluations of a checked eval.csv fit the checked run.json ``meta``: none past its env steps (an
    evaluation is recorded after run.json counts its step), none above the env's maximum return, and each
    with the run's number of episodes; and all the evaluations its env steps imply but the last (which a
    resume owes, if a run was killed between its checkpoint and its evaluation)."""
    every, n = meta.get("eval_every"), int(meta["env_steps"])
    if isinstance(every, int) and every > 0 and n > 0:
        have = df["env_step"].nunique() if len(df) else 0
        if have < n // every - 1:
            raise Invalid(f"it holds {have} evaluations; its run.json's {n:,} env steps at one every {every:,} "
                          f"imply at least {n // every - 1}")
    if not len(df):
        return
    if int(df["env_step"].max()) > meta["env_steps"]:
        raise Invalid(f"it holds an evaluation at env step {int(df['env_step'].max()):,}, past the "
                      f"{meta['env_steps']:,} env steps of its run.json")
    top = meta.get("max_return")
    if top is not None and float(df["return"].max()) > top * (1 + 1e-9):
        raise Invalid(f"it holds a return of {float(df['return'].max())}, above the env's maximum {top}")
    n = meta.get("eval_episodes")
    if n is not None:
        counts = df.groupby("env_step")["episode"].count()
        bad = counts[counts != n]
        if len(bad):
            raise Invalid(f"the evaluation at env step {int(bad.index[0])} has {int(bad.iloc[0])} episodes, "
                          f"its run.json {n}")


def check_train(df: pd.DataFrame) -> pd.DataFrame:
    """``df`` (a parsed train.csv) if it fits the schema of the module docstring, else :class:`Invalid`."""
    _integers(df, "env_step")
    if len(df) and (df["env_step"].diff().dropna() < 0).any():
        raise Invalid("column 'env_step' goes back")
    for col in df.columns:
        if pd.api.types.is_numeric_dtype(df[col]) and not pd.api.types.is_bool_dtype(df[col]):
            if np.isinf(df[col].to_numpy(dtype="float64")).any():
                raise Invalid(f"column {col!r} holds infinite values")
    return df


# --------------------------------------------------------------------------- a run's files and its spec
_IDENTITY = ("algo", "group", "env", "seed", "preset")


def meta_mismatch(meta: Mapping[str, Any], spec: Any) -> str | None:
    """What of a checked run.json's identity differs from the run ``spec`` (a ``RunSpec``) it is read
    for, or None: a run.json of another run (copied, or edited) is never continued as this one."""
    for key in _IDENTITY:
        if key in meta and meta[key] != getattr(spec, key):
            return f"it records {key} {_short(meta[key])}, not this run's {_short(getattr(spec, key))}"
    if "overrides" in meta and _plain(meta["overrides"]) != _plain(dict(spec.overrides)):
        return f"it records overrides {_short(meta['overrides'])}, not this run's {_short(dict(spec.overrides))}"
    return None


def _plain(obj: Any) -> Any:
    """JSON's view of a value (tuples are lists), so that a recorded value compares with a live one."""
    return json.loads(json.dumps(obj, default=str))


def _next_checkpoint_step(env_steps: int, eval_every: int) -> int:
    return (env_steps // eval_every + 1) * eval_every


def check_checkpoint_of_run(ckpt: Mapping[str, Any], config: Any, path: str | os.PathLike[str], spec: Any) -> None:
    """Refuse (``agents.checkpoint.CheckpointError``, one line) a checkpoint that is not one of the run
    ``spec`` (a ``RunSpec``): another algorithm, env, seed or config. ``ckpt``: the file's entries as
    ``agents.load`` checked them; ``config``: the config they restore (this runs before anything is built,
    so a config of huge networks costs nothing). A config field that the run leaves ``"auto"`` is resolved
    when the agent is built, so any value passes there."""
    import agents
    from agents.checkpoint import CheckpointError

    head = f"{path}: refused: it is not a checkpoint of run {spec.run_id}"
    algo = agents.algo_name(agents.agent_class(spec.algo))
    if ckpt.get("algo") != algo:
        raise CheckpointError(f"{head} (its algorithm is {_short(ckpt.get('algo'))}, the run's {algo!r})")
    saved_env = (ckpt.get("env") or {}).get("id", ckpt.get("env_id"))
    if saved_env is not None and saved_env != spec.env.rpartition(":")[2]:  # module:EnvId registers EnvId
        raise CheckpointError(f"{head} (its env is {_short(saved_env)}, the run's {spec.env!r})")
    expected = dataclasses.asdict(agents.make_config(spec.algo, spec.preset, spec.seed, **spec.agent_overrides()))
    got = dataclasses.asdict(config)
    for key, want in expected.items():
        if want != "auto" and got.get(key) != want:
            what = "seed" if key == "seed" else f"config field {key!r}"
            raise CheckpointError(f"{head} (its {what} is {_short(got.get(key))}, the run's {_short(want)})")


def check_checkpoint_step(agent: Any, path: str | os.PathLike[str], spec: Any, meta: Mapping[str, Any]) -> None:
    """Refuse the checkpoint at ``path`` whose restored ``agent`` is at an env step the run (``spec``, with the
    checked run.json ``meta``) never saves at, before anything of the run is dropped for that step.

    The run saves at the end of each chunk (a whole agent step past it at most), then records the step in
    run.json: its checkpoint.pt is at run.json's step or the next chunk's end, checkpoint.prev.pt a chunk
    before; chunks end at multiples of eval_every and at the run's steps (this attempt's or an earlier one's)."""
    from agents.checkpoint import CheckpointError

    step, n = int(agent.env_steps), int(meta.get("env_steps", 0))
    repeat = int(getattr(agent.config, "action_repeat", 1))
    ends = {n, _next_checkpoint_step(n, spec.eval_every), spec.steps, int(meta.get("steps", spec.steps)),
            max(0, (n - 1) // spec.eval_every * spec.eval_every)}
    if not any(0 <= step - end < repeat for end in ends):
        raise CheckpointError(f"{path}: refused: it is not a checkpoint of run {spec.run_id} (it is at env step "
                              f"{step:,}, run.json at {n:,}: the run saves at the ends of its chunks of "
                              f"{spec.eval_every:,} steps, never there)")


# --------------------------------------------------------------------------- leftovers of a killed save
def remove_leftover_temps(run_dir: str | os.PathLike[str]) -> list[tuple[str, int]]:
    """Remove the temporary files (``.<name>.*.tmp``) that a save killed before its rename left in
    ``run_dir``; returns (name, bytes) of each. Call it only under the run's lock: then nobody is writing."""
    removed = []
    for p in sorted(Path(run_dir).glob(".*.tmp")):
        if p.is_file() and not p.is_symlink():
            size = p.stat().st_size
            p.unlink()
            removed.append((p.name, size))
    return removed
