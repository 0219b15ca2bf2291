"""benchmarks/provenance.py: what every attempt of a run records about the code, host and libraries."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

from benchmarks import provenance
from benchmarks.provenance import git_info, host_info


def test_git_info_names_the_uncommitted_files(tmp_path: Path) -> None:
    def git(*args: str) -> None:
        subprocess.run(["git", "-C", str(tmp_path), "-c", "user.name=t", "-c", "user.email=t@t", *args], check=True,
                       capture_output=True)

    git("init", "-q")
    (tmp_path / "a.py").write_text("x = 1\n")
    git("add", "a.py")
    git("commit", "-qm", "a")
    clean = git_info(tmp_path)
    assert len(clean["commit"]) == 40 and clean["dirty"] is False and "modified" not in clean
    (tmp_path / "a.py").write_text("x = 2\n")
    (tmp_path / "new.py").write_text("")  # untracked: not a change of the tree that ran
    assert git_info(tmp_path) == {"commit": clean["commit"], "dirty": True, "modified": ["a.py"]}
    # A tracked file of the results store that a run is writing is data, not a change of the code.
    (tmp_path / "store").mkdir()
    (tmp_path / "store" / "run.json").write_text("{}")
    git("add", "store/run.json")
    git("commit", "-qm", "store")
    (tmp_path / "store" / "run.json").write_text('{"status": "running"}')
    info = git_info(tmp_path, ignore=[tmp_path / "store"])
    assert info["dirty"] is True and info["modified"] == ["a.py"]
    assert git_info(tmp_path)["modified"] == ["a.py", "store/run.json"]  # control: not ignored
    git("checkout", "a.py")
    assert git_info(tmp_path, ignore=[tmp_path / "store"])["dirty"] is False


def test_host_info_records_the_cpu_model() -> None:
    info = host_info()
    assert info["cpu_count"] == os.cpu_count()
    if Path("/proc/cpuinfo").exists():
        assert info["cpu_model"] and info["cpu_model"] in Path("/proc/cpuinfo").read_text()


def test_an_attempts_provenance_has_every_part() -> None:
    rec = provenance.attempt_provenance()
    assert set(rec) == {"git", "host", "versions", "calibration"}
    assert rec["versions"]["torch"] and rec["versions"]["gymnasium"] and "python" in rec["versions"]
    assert rec["calibration"]["seconds"] > 0 and rec["host"]["hostname"]
