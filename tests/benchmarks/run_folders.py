"""Run folders for the benchmark tests, named as the runner names them (``from run_folders import named_run``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

from benchmarks import run_naming
from benchmarks.store import RunFiles


def named_run(root: Path, meta: Mapping[str, Any]) -> RunFiles:
    """A new folder under ``root`` named by the run id of ``meta`` (its algo, group, env, seed, preset and
    overrides), holding ``meta`` with that ``run_id`` as its run.json."""
    rid = run_naming.run_id_of(meta)
    files = RunFiles(Path(root) / rid)
    files.dir.mkdir(parents=True)
    files.write_meta({**meta, "run_id": rid})
    return files
