"""Agent checkpoint files: what they may hold, writing them atomically, reading them without running code.

A checkpoint is a dict written with ``torch.save`` that holds only tensors and plain data (str, int, float,
bool, None, and lists, tuples and dicts of those). It is read with ``torch.load(weights_only=True)``, whose
restricted unpickler builds nothing but tensors and plain containers; anything else is refused with a
one-line :class:`CheckpointError` that names the file and the entry, before any of it is used. The layout
(entries and their types, format version) is declared by each agent class and checked here too.
"""

from __future__ import annotations

import math
import pickle
import pickletools
import re
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from agents.atomic import atomic_write

__all__ = ["CheckpointError", "UnreadableCheckpoint", "write", "read", "check_plain", "check_values", "check_layout",
           "check_bit_generator_state", "check_counters", "env_entry", "make_saved_env"]

_PLAIN = (str, int, float, bool, type(None))
_ALLOWED = "tensors, numbers, strings, bools, None, and lists, tuples and dicts of those"


class CheckpointError(ValueError):
    """A checkpoint file that cannot be used: unreadable, refused, or of another layout (one-line message)."""


class UnreadableCheckpoint(CheckpointError):
    """A damaged file (truncated, not a torch file, not a dict), as opposed to one refused for what it holds:
    a training run may fall back to an earlier checkpoint for this one, never for a refused one."""


def _first_bad(obj: Any) -> tuple[str, str] | None:
    """(entry path, what it is) of the first value that is not a tensor or plain data, else None."""
    todo: list[tuple[str, Any]] = [("", obj)]
    seen: set[int] = set()  # the unpickler can build self-referencing containers
    while todo:
        where, obj = todo.pop()
        if type(obj) is torch.Tensor or type(obj) in _PLAIN:  # exact: np.float64 is a float, but not plain
            continue
        if id(obj) in seen:
            continue
        if isinstance(obj, (list, tuple)):
            seen.add(id(obj))
            todo.extend(reversed([(f"{where}[{i}]", v) for i, v in enumerate(obj)]))
        elif isinstance(obj, dict):
            seen.add(id(obj))
            for k in obj:
                if type(k) not in (str, int):
                    return where or "(top level)", f"a dict key of type {type(k).__name__}"
            todo.extend(reversed([(f"{where}.{k}" if where else str(k), v) for k, v in obj.items()]))
        else:
            mod, name = type(obj).__module__, type(obj).__qualname__
            return where or "(top level)", f"a {name if mod == 'builtins' else f'{mod}.{name}'} object"
    return None


def check_plain(obj: Any, path: str | Path) -> None:
    """Raise CheckpointError naming the first entry of ``obj`` that is not a tensor or plain data."""
    bad = _first_bad(obj)
    if bad is not None:
        raise CheckpointError(f"{path}: refused: entry '{bad[0]}' holds {bad[1]}; a checkpoint holds only "
                              f"{_ALLOWED}")


def _value_problem(obj: Any) -> tuple[str, str] | None:
    """(entry path, what is wrong) of the first non-finite number, or tensor that views more memory than its
    storage holds (stride tricks: an expanded 20000 x 20000 view of one number), of plain data ``obj``."""
    todo: list[tuple[str, Any]] = [("", obj)]
    seen: set[int] = set()
    while todo:
        where, obj = todo.pop()
        if type(obj) is float and not math.isfinite(obj):
            return where, f"is {obj}, not a finite number"
        if type(obj) is torch.Tensor:
            if obj.numel() and (any(st == 0 and n > 1 for st, n in zip(obj.stride(), obj.shape))
                                or obj.numel() * obj.element_size() > obj.untyped_storage().nbytes()):
                return where, (f"is a {tuple(obj.shape)} view of {obj.untyped_storage().nbytes():,} bytes "
                               "(its elements overlap); a checkpoint holds dense tensors")
            if (obj.is_floating_point() or obj.is_complex()) and not bool(torch.isfinite(obj).all()):
                return where, "is a tensor holding NaN or infinite values"
        elif isinstance(obj, (list, tuple, dict)) and id(obj) not in seen:
            seen.add(id(obj))
            if isinstance(obj, dict):
                todo.extend(reversed([(f"{where}.{k}" if where else str(k), v) for k, v in obj.items()]))
            else:
                todo.extend(reversed([(f"{where}[{i}]", v) for i, v in enumerate(obj)]))
    return None


def check_values(ckpt: Mapping[str, Any], path: str | Path) -> None:
    """Raise CheckpointError naming the first entry of the plain data ``ckpt`` that holds a non-finite number
    (NaN returns, ``lr = inf``) or a tensor that is not dense. What training writes is always finite (a
    non-finite loss fails the run before its save), and dense, so the loaded state takes no more memory
    than the file."""
    bad = _value_problem(ckpt)
    if bad is not None:
        raise CheckpointError(f"{path}: refused: entry '{bad[0] or '(top level)'}' {bad[1]}")


#: numpy bit generators whose states a checkpoint may hold (an env's, an action space's).
_BIT_GENERATORS = ("PCG64", "PCG64DXSM", "MT19937", "Philox", "SFC64")


def check_bit_generator_state(state: Any, entry: str) -> None:
    """Raise ValueError unless ``state`` is None or a state numpy's bit generator of that name takes (tried
    on a throwaway generator: nothing else is touched), so that a damaged one fails on load, not in learn."""
    if state is None:
        return
    name = state.get("bit_generator") if isinstance(state, dict) else None
    if name not in _BIT_GENERATORS:
        raise ValueError(f"entry '{entry}' is not a numpy bit generator state (bit_generator {name!r}; "
                         f"allowed: {', '.join(_BIT_GENERATORS)})")
    try:
        getattr(np.random, name)().state = state
    except (TypeError, ValueError, KeyError, OverflowError) as e:
        raise ValueError(f"entry '{entry}' is not a {name} state ({type(e).__name__}: {e})") from None


def check_counters(counters: Any, entry: str, names: tuple[str, ...]) -> dict[str, int]:
    """``counters`` if it is a dict of exactly ``names``, each an int >= 0; else ValueError."""
    if not isinstance(counters, dict) or set(counters) != set(names):
        have = sorted(map(str, counters)) if isinstance(counters, dict) else type(counters).__name__
        raise ValueError(f"entry '{entry}' holds {have}, expected {sorted(names)}")
    for k in names:
        if type(counters[k]) is not int or counters[k] < 0:
            raise ValueError(f"entry '{entry}.{k}' is {counters[k]!r}, expected an integer >= 0")
    return counters


def write(state: Mapping[str, Any], path: str | Path) -> None:
    """Check that ``state`` is plain data, then ``torch.save`` it atomically (:func:`agents.atomic.atomic_write`:
    a crash leaves the old file or the new one, never half of one)."""
    path = Path(path)
    state = dict(state)
    check_plain(state, path)  # an agent never writes what the loader would refuse
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, lambda f: torch.save(state, f))


class _Node:
    """A value of the simulated pickle stack: the globals it was built from, and for dicts their items."""

    __slots__ = ("taint", "value", "items")

    def __init__(self, taint: set[str] | None = None, value: Any = None) -> None:
        self.taint, self.value, self.items = taint or set(), value, {}


_MARK = object()
_IN_PLACE = {"APPEND", "APPENDS", "SETITEM", "SETITEMS", "ADDITEMS", "BUILD"}


def _tainted_entries(pkl: bytes, unsafe: set[str]) -> list[tuple[str, str]]:
    """(entry path, global) for each dict entry of the pickle ``pkl`` that is built from a GLOBAL in
    ``unsafe`` (the deepest dict entry that holds it).

    Ours because torch's public ``get_unsafe_globals_in_checkpoint`` names the globals but not the entry,
    and its unpickler takes no stand-in for a blocked module's global (``posix.system``) to find it with.

    Reads the opcodes with :mod:`pickletools` and only tracks which stack value came from what: nothing is
    imported, called or constructed.
    """
    stack: list[Any] = []
    marks: list[int] = []
    memo: dict[Any, Any] = {}
    root: _Node | None = None
    for op, arg, _ in pickletools.genops(pkl):
        name, before = op.name, op.stack_before
        if name == "MARK":
            marks.append(len(stack))
            stack.append(_MARK)
            continue
        if name in ("PUT", "BINPUT", "LONG_BINPUT", "MEMOIZE"):
            memo[len(memo) if name == "MEMOIZE" else arg] = stack[-1]
            continue
        if name in ("GET", "BINGET", "LONG_BINGET"):
            stack.append(memo.get(arg, _Node()))
            continue
        if name == "DUP":
            stack.append(stack[-1])
            continue
        if pickletools.markobject in before:
            top = marks.pop()
            n_below = before.index(pickletools.markobject)
            popped = stack[top - n_below:top] + stack[top + 1:]
            del stack[top - n_below:]
        else:
            popped = stack[len(stack) - len(before):] if before else []
            del stack[len(stack) - len(before):]
        taint = set().union(*(n.taint for n in popped if isinstance(n, _Node)))
        qual = ".".join(str(arg).split(" ", 1)) if name == "GLOBAL" else ""  # arg: "module name"
        if qual in unsafe:
            taint.add(qual)
        if name == "STOP":
            root = popped[0] if popped and isinstance(popped[0], _Node) else None
        elif name in _IN_PLACE:
            target = popped[0]
            target.taint |= taint
            if name in ("SETITEM", "SETITEMS"):
                pairs = popped[1:]
                for k, v in zip(pairs[::2], pairs[1::2]):
                    target.items[k.value] = v
            stack.append(target)
        elif op.stack_after:
            stack.append(_Node(taint, arg))
    found: list[tuple[str, str]] = []

    def walk(node: _Node, where: str) -> None:
        for key, child in node.items.items():
            if isinstance(child, _Node) and child.taint:
                sub = f"{where}.{key}" if where else str(key)
                if any(isinstance(c, _Node) and c.taint for c in child.items.values()):
                    walk(child, sub)
                else:
                    found.append((sub, sorted(child.taint)[0]))

    if root is not None:
        walk(root, "")
    return found


def _object_pickle(path: Path) -> bytes:
    """The pickle of a checkpoint's object: ``data.pkl`` of torch's zip format, or the fourth pickle of its
    legacy format (after the magic number, the protocol version and the system info)."""
    if zipfile.is_zipfile(path):
        with zipfile.ZipFile(path) as z:
            (pkl,) = [n for n in z.namelist() if n.endswith("/data.pkl") and n.count("/") == 1]
            return z.read(pkl)
    with open(path, "rb") as f:
        for _ in range(3):
            for _ in pickletools.genops(f):  # reads opcodes up to the pickle's STOP, runs nothing
                pass
        return f.read()


def _refusal(path: Path, error: Exception) -> CheckpointError:
    """The one-line error for a file torch's restricted unpickler refused, naming the entry if it can."""
    try:
        unsafe = set(torch.serialization.get_unsafe_globals_in_checkpoint(path))
    except Exception:  # opcodes torch's unpickler does not implement at all: no names to report
        unsafe = set()
    # torch's legacy (non-zip) format is read by the same restricted unpickler, which names what it refused.
    unsafe |= set(re.findall(r"GLOBAL (\S+) was not an allowed global", str(error)))
    entries: list[tuple[str, str]] = []
    try:
        pickled = _object_pickle(path)
    except Exception:  # no zip with a data.pkl, and not torch's legacy pickles either: not a checkpoint file
        pickled = None
    try:
        entries = _tainted_entries(pickled, unsafe) if pickled is not None else []
    except Exception:  # damaged: report without the entry
        entries = []
    tail = f"a checkpoint holds only {_ALLOWED}, and loading one runs no code from it"
    if entries:
        where, what = entries[0]
        more = f" (and {len(entries) - 1} more)" if len(entries) > 1 else ""
        return CheckpointError(f"{path}: refused: entry '{where}' holds a pickled object ({what}){more}; {tail}")
    if unsafe:
        return CheckpointError(f"{path}: refused: it holds pickled objects ({', '.join(sorted(unsafe))}); {tail}")
    reason = str(error).split("WeightsUnpickler error:", 1)[-1]
    reason = next((ln.strip() for ln in reason.splitlines() if ln.strip()), type(error).__name__)[:200]
    if pickled is not None and re.search(r"Unsupported (global|operand)|is blocked|unrecognized function", reason):
        return CheckpointError(f"{path}: refused: torch's restricted unpickler refuses what it holds ({reason}); "
                               f"{tail}")
    return UnreadableCheckpoint(f"{path}: not a readable checkpoint (torch's restricted unpickler: {reason})")


def read(path: str | Path) -> dict[str, Any]:
    """Load a checkpoint with torch's restricted unpickler and check that it is a dict of plain data.

    Raises FileNotFoundError for a missing file and CheckpointError (one line) for anything else.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such checkpoint file")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as e:
        raise _refusal(path, e) from None
    except Exception as e:  # truncated or not a torch file: report it, not a traceback
        line = (str(e).strip().splitlines() or [type(e).__name__])[0][:200]
        raise UnreadableCheckpoint(f"{path}: not a readable checkpoint ({type(e).__name__}: {line})") from None
    if not isinstance(ckpt, dict):
        raise UnreadableCheckpoint(f"{path}: not an agent checkpoint (it holds a {type(ckpt).__name__}, "
                                   "not a dict)")
    check_plain(ckpt, path)
    check_values(ckpt, path)
    return ckpt


def check_layout(ckpt: Mapping[str, Any], path: str | Path, algo: str, fmt: int,
                 entries: Mapping[str, type | tuple[type, ...]],
                 optional: Mapping[str, type | tuple[type, ...]] | None = None) -> None:
    """Raise CheckpointError unless ``ckpt`` is of format ``fmt`` and has exactly ``entries`` (name -> type),
    plus any of ``optional`` (entries some configurations add, e.g. the fourier backend's basis version).

    An older format says so (it was written by an older gmdp), before its entries are looked at.
    """
    got = ckpt.get("format")
    if got != fmt:
        if isinstance(got, int) and not isinstance(got, bool) and got < fmt:
            raise CheckpointError(f"{path}: saved by an older gmdp ({algo} checkpoint format {got}, this "
                                  f"version reads format {fmt}); retrain, or resume it with the gmdp version "
                                  f"that wrote it")
        raise CheckpointError(f"{path}: {algo} checkpoint format {got!r} is not the format {fmt} this gmdp "
                              f"reads (a newer gmdp wrote it, or the file is damaged)")
    optional = dict(optional or {})
    missing = [k for k in entries if k not in ckpt]
    extra = [k for k in ckpt if k not in entries and k not in optional]
    if missing or extra:
        what = "; ".join(s for s in (missing and f"missing entries {', '.join(map(repr, missing))}",
                                     extra and f"unexpected entries {', '.join(map(repr, extra))}") if s)
        raise CheckpointError(f"{path}: not a {algo} checkpoint of format {fmt}: {what}")
    present = {**entries, **{k: t for k, t in optional.items() if k in ckpt}}
    for k, typ in present.items():
        if not isinstance(ckpt[k], typ) or (isinstance(ckpt[k], bool) and typ is int):
            names = " or ".join(t.__name__ for t in (typ if isinstance(typ, tuple) else (typ,)))
            raise CheckpointError(f"{path}: entry '{k}' is a {type(ckpt[k]).__name__}, expected {names}")


def env_entry(env: gym.Env) -> dict[str, Any]:
    """What ``agents.load`` needs to make the env again without being given one: its registered id, its
    ``gym.make`` kwargs (None where they are not plain data) and its time limit (None: no spec)."""
    spec = getattr(env, "spec", None)
    if spec is None:
        return {"id": None, "kwargs": None, "max_episode_steps": None}
    kwargs = dict(spec.kwargs)
    return {"id": spec.id, "kwargs": kwargs if _first_bad(kwargs) is None else None,
            "max_episode_steps": spec.max_episode_steps}


def make_saved_env(ckpt: Mapping[str, Any], path: str | Path) -> gym.Env:
    """The env a checkpoint's agent was built for, made by its registered id with its saved kwargs.

    Only an id already registered in this process is made (the file names no code to import); the kwargs
    are plain data. Raises CheckpointError saying what to pass instead otherwise.
    """
    saved = ckpt.get("env") or {"id": ckpt.get("env_id"), "kwargs": {}, "max_episode_steps": None}
    env_id, kwargs, limit = saved.get("id"), saved.get("kwargs"), saved.get("max_episode_steps")
    how = "pass the env to agents.load(path, env)"
    if not isinstance(env_id, str):
        raise CheckpointError(f"{path}: its agent was built for an env without a registered id; {how}")
    if env_id not in gym.registry:
        raise CheckpointError(f"{path}: its agent was built for env {env_id!r}, which is not registered in this "
                              f"process; import the package that registers it (e.g. gmdp_envs) or {how}")
    if not isinstance(kwargs, dict):
        raise CheckpointError(f"{path}: the gym.make arguments of its env {env_id!r} were not saved (they are "
                              f"not plain data); {how}")
    extra = {} if limit is None else {"max_episode_steps": int(limit)}
    try:
        return gym.make(env_id, **kwargs, **extra)
    except Exception as e:
        line = (str(e).strip().splitlines() or [type(e).__name__])[0][:200]
        raise CheckpointError(f"{path}: cannot make its env {env_id!r} ({type(e).__name__}: {line}); {how}") from e
