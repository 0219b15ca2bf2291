"""Atomic file writes: the one helper behind agent checkpoints and the results store's files.

A file is written to a temporary file in the same folder, flushed to disk and renamed into place, so
a reader or a crash (even SIGKILL) sees the old file or the new one, never a part of one.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO

__all__ = ["atomic_write"]


def _fsync_dir(path: Path) -> None:
    """Make a rename durable (best effort: some file systems refuse to open directories)."""
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def atomic_write(path: str | os.PathLike[str], write: Callable[[BinaryIO], object]) -> None:
    """Replace ``path`` by what ``write(f)`` writes into the binary file ``f``, atomically and durably.

    The temporary file is removed if ``write`` or the rename fails; the old file is then left as it was.
    The new file is readable by everyone (``0644``): results and checkpoints are meant to be shared.
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)  # mkstemp makes 0600
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    _fsync_dir(path.parent)
