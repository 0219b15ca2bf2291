"""Where a library's warning points: the first frame outside the library, i.e. the user's line."""

from __future__ import annotations

import sys

__all__ = ["stacklevel_outside"]


def stacklevel_outside(*dirs: str) -> int:
    """``stacklevel`` for a ``warnings.warn`` in the function calling this one, such that the warning names
    the first frame on the call stack whose file lies outside every folder of ``dirs`` (each ending in a
    path separator): the user's code rather than the library's, however deep the library's calls go."""
    level, frame = 2, sys._getframe(2)  # level 1: our caller's line; 2: the frame that called it
    while frame is not None and frame.f_code.co_filename.startswith(dirs):
        frame, level = frame.f_back, level + 1
    return level
