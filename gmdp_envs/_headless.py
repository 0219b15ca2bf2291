"""The one place MuJoCo's OpenGL backend is chosen, before dm_control is imported.

dm_control reads ``MUJOCO_GL`` once, when it is first imported, and with it unset tries GLFW first, which
warns on every import on a machine with no display. `gmdp_envs` calls :func:`choose_gl_backend` on import,
so before any of its env modules imports dm_control; the CLI, the benchmarks and the tests rely on that
choice and set none of their own. An explicit ``MUJOCO_GL`` always wins; where there is no display we
choose EGL (or OSMesa) if its library exists; nothing is set where there is a display (dm_control's own
choice, GLFW, is right) or where neither library is found (non-rendering use keeps working).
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
