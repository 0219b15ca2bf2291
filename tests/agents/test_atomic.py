"""agents.atomic: the one atomic write (checkpoints, the results store, plots)."""

from __future__ import annotations

import stat

import pytest
import torch

from agents.atomic import atomic_write
from agents.checkpoint import read, write


def test_a_failing_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path) -> None:
    p = tmp_path / "f.bin"
    atomic_write(p, lambda f: f.write(b"old"))

    def half(f):
        f.write(b"new, but")
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        atomic_write(p, half)
    assert p.read_bytes() == b"old" and [x.name for x in tmp_path.iterdir()] == ["f.bin"]
    atomic_write(p, lambda f: f.write(b"new"))
    assert p.read_bytes() == b"new" and stat.S_IMODE(p.stat().st_mode) == 0o644


def test_checkpoints_are_written_through_it(tmp_path, monkeypatch) -> None:
    import agents.checkpoint

    used = []
    monkeypatch.setattr(agents.checkpoint, "atomic_write", lambda path, fn: used.append(path) or atomic_write(path, fn))
    write({"w": torch.arange(3)}, tmp_path / "c.pt")
    assert used == [tmp_path / "c.pt"] and torch.equal(read(tmp_path / "c.pt")["w"], torch.arange(3))
    assert [x.name for x in tmp_path.iterdir()] == ["c.pt"]
