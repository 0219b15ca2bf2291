"""Pick MuJoCo's OpenGL backend on headless machines before dm_control is imported.

dm_control, with MUJOCO_GL unset, tries GLFW first, which warns on every import on a machine with
no display. Where there is no display we choose EGL (or OSMesa) ourselves if its library exists; an
explicit MUJOCO_GL always wins, and nothing is set where neither library is found (non-rendering
use keeps working).
"""

from __future__ import annotations

import ctypes.util
import os


def choose_gl_backend() -> str | None:
    """Set MUJOCO_GL (and PyOpenGL's platform) for a headless machine; return the backend in force."""
    if "MUJOCO_GL" in os.environ:
        return os.environ["MUJOCO_GL"]
    if os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"):
        return None  # a display exists: dm_control's own choice (GLFW) is right
    for backend, library in (("egl", "EGL"), ("osmesa", "OSMesa")):
        if ctypes.util.find_library(library):
            os.environ["MUJOCO_GL"] = backend
            os.environ.setdefault("PYOPENGL_PLATFORM", backend)
            return backend
    return None
