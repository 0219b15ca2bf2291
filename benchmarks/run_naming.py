"""How runs are named: the folder name (run id) of a run and the display name of an algorithm variant.

The run id is a function of what defines the run (algorithm, group, env, seed, preset and ``--set``
overrides), so the runner finds a run again from its command line, and a run.json that names another run
than its folder's is detected (:func:`benchmarks.run_files.check_meta`).
"""

from __future__ import annotations

import hashlib
import json
from typing import Any, Mapping

__all__ = ["json_default", "overrides_hash", "slug", "run_id", "run_id_of", "variant_name", "algo_label"]


def json_default(obj: Any) -> Any:
    """JSON fallback for numpy scalars/arrays, paths, tuples and other odd config values."""
    if hasattr(obj, "tolist"):
        return obj.tolist()
    if isinstance(obj, (set, frozenset)):
        return sorted(obj)
    return str(obj)


def overrides_hash(overrides: Mapping[str, Any]) -> str:
    """Short stable hash of the overrides (order-independent, type-sensitive: 1 and 1.0 differ)."""
    blob = json.dumps({k: overrides[k] for k in sorted(overrides)}, default=json_default, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:8]


def slug(text: str) -> str:
    """File-name safe version of an id (run folders, figure names): '/' and ':' become '_'."""
    return "".join(c if c.isalnum() or c in "-._" else "_" for c in text)


def run_id(algo_label: str, env_id: str, seed: int, preset: str, overrides: Mapping[str, Any]) -> str:
    """Folder name of a run: ``<algo[-group]>__<env>__s<seed>__<preset>__<overrides hash>``."""
    return f"{slug(algo_label)}__{slug(env_id)}__s{seed}__{slug(preset)}__{overrides_hash(overrides)}"


def run_id_of(meta: Mapping[str, Any]) -> str:
    """The run id that a run.json's identity (algo, group, env, seed, preset, overrides) makes."""
    return run_id(variant_name(meta["algo"], meta.get("group")), meta["env"], meta["seed"], meta["preset"],
                  meta.get("overrides") or {})


def variant_name(algo: str, group: str | None) -> str:
    """The one name of an algorithm with its group, in run ids and labels: ``eq-tdmpc-O``, ``tdmpc``."""
    return f"{algo}-{group}" if group else str(algo)


def algo_label(algo: str, group: str | None, overrides: Mapping[str, Any]) -> str:
    """Display name of an algorithm variant: ``eq-tdmpc-O``, plus ``[k=v,...]`` for extra overrides."""
    base = variant_name(algo, group)
    if overrides:
        base += "[" + ",".join(f"{k}={overrides[k]}" for k in sorted(overrides)) + "]"
    return base
