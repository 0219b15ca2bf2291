"""Provenance of a run's attempt: the source tree's commit, the host, the package versions, a calibration.

Every attempt of a run records :func:`attempt_provenance` in ``run.json``'s ``history`` (and the run's
top-level copies are the latest attempt's), so that a result names the code, machine and libraries that
made it, and its times can be compared across machines (:mod:`benchmarks.calibration`).
"""

from __future__ import annotations

import os
import platform
import socket
import subprocess
from importlib import metadata
from pathlib import Path
from typing import Any, Sequence

from benchmarks import calibration

__all__ = ["attempt_provenance", "git_info", "host_info", "package_versions", "cpu_model"]

# The packages whose versions decide a result.
_VERSION_PACKAGES = ("gmdp", "numpy", "torch", "escnn", "gymnasium", "mujoco", "dm_control", "shimmy",
                     "stable_baselines3", "pandas", "rliable", "ray")


def attempt_provenance(ignore: Sequence[Path] = ()) -> dict[str, Any]:
    """``{"git", "host", "versions", "calibration"}`` of this process, for one attempt of a run; ``ignore``:
    folders whose tracked files are data, not code (the results store, see :func:`git_info`).

    Call it before anything of the run is built: the calibration then measures the bare machine (it touches
    none of the run's RNG streams).
    """
    return {"git": git_info(ignore=ignore), "host": host_info(), "versions": package_versions(),
            "calibration": calibration.measure()}


def package_versions() -> dict[str, str | None]:
    """Installed versions of the packages that decide a result."""
    out: dict[str, str | None] = {"python": platform.python_version()}
    for name in _VERSION_PACKAGES:
        try:
            out[name] = metadata.version(name.replace("_", "-"))
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def git_info(root: Path | None = None, ignore: Sequence[Path] = ()) -> dict[str, Any]:
    """Commit of the source tree the package runs from (or of ``root``), whether it has uncommitted changes,
    and which files. Tracked files under ``ignore`` (a results store that runs are writing) are data, not
    changes of the code that ran, and do not count."""
    root = root or Path(__file__).resolve().parent.parent
    def git(*args: str) -> str | None:
        try:
            r = subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True, timeout=10)
        except (OSError, subprocess.TimeoutExpired):
            return None
        return r.stdout.strip() if r.returncode == 0 else None
    commit = git("rev-parse", "HEAD")
    status = git("status", "--porcelain", "--untracked-files=no")
    modified = [line.split(maxsplit=1)[1] for line in (status or "").splitlines()]  # "XY path", from the top
    top = git("rev-parse", "--show-toplevel") if modified and ignore else None
    if top:
        dirs = [Path(d).resolve() for d in ignore]
        modified = [m for m in modified if not any((Path(top) / m).resolve().is_relative_to(d) for d in dirs)]
    out: dict[str, Any] = {"commit": commit, "dirty": None if status is None else bool(modified)}
    if modified:
        out["modified"] = sorted(modified)
    return out


def host_info() -> dict[str, Any]:
    """Where the run ran; the CPU model too, since float rounding (numpy's SIMD kernels) depends on it."""
    return {"hostname": socket.gethostname(), "platform": platform.platform(),
            "cpu_count": os.cpu_count(), "processor": platform.processor() or platform.machine(),
            "cpu_model": cpu_model()}


def cpu_model() -> str | None:
    """The CPU's model name: from /proc/cpuinfo on Linux, platform.processor() elsewhere (None if unknown)."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or None
