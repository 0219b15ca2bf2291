"""MuJoCo's GL backend: chosen by gmdp_envs alone, following the machine, and what dm_control then uses."""

from __future__ import annotations

import ctypes.util
import os
import re
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

from gmdp_envs._headless import choose_gl_backend

ROOT = Path(__file__).resolve().parents[2]
_GL_VARS = ("MUJOCO_GL", "PYOPENGL_PLATFORM", "DISPLAY", "WAYLAND_DISPLAY")


@pytest.fixture
def headless(monkeypatch: pytest.MonkeyPatch) -> Callable[..., None]:
    """A process environment without a display or GL variable (a copy: the real one is left alone); call the
    result with the GL libraries the machine should have."""
    monkeypatch.setattr(os, "environ", {k: v for k, v in os.environ.items() if k not in _GL_VARS})

    def libraries(*found: str) -> None:
        monkeypatch.setattr(ctypes.util, "find_library", lambda name: f"lib{name}.so.1" if name in found else None)

    return libraries


@pytest.mark.parametrize("found,expected", [(("EGL", "OSMesa"), "egl"), (("OSMesa",), "osmesa")])
def test_headless_picks_the_first_library_found(headless, found: tuple[str, ...], expected: str) -> None:
    headless(*found)
    assert choose_gl_backend() == expected
    assert os.environ["MUJOCO_GL"] == expected and os.environ["PYOPENGL_PLATFORM"] == expected


def test_headless_without_a_library_sets_nothing(headless) -> None:
    headless()
    assert choose_gl_backend() is None
    assert "MUJOCO_GL" not in os.environ and "PYOPENGL_PLATFORM" not in os.environ


def test_an_explicit_choice_wins(headless) -> None:
    headless("EGL")
    os.environ["MUJOCO_GL"] = "osmesa"
    assert choose_gl_backend() == "osmesa" and os.environ["MUJOCO_GL"] == "osmesa"
    assert "PYOPENGL_PLATFORM" not in os.environ


@pytest.mark.parametrize("display", ["DISPLAY", "WAYLAND_DISPLAY"])
def test_a_display_leaves_the_choice_to_dm_control(headless, display: str) -> None:
    headless("EGL", "OSMesa")
    os.environ[display] = ":0"
    assert choose_gl_backend() is None and "MUJOCO_GL" not in os.environ


def test_dm_control_uses_the_choice_made_on_import() -> None:
    """In a fresh headless process, importing gmdp_envs chooses before dm_control loads, and dm_control follows."""
    if not (ctypes.util.find_library("EGL") or ctypes.util.find_library("OSMesa")):
        pytest.skip("no EGL or OSMesa library on this machine: nothing is chosen")
    code = (
        "import os, gymnasium as gym, gmdp_envs\n"
        "chosen = os.environ['MUJOCO_GL']\n"
        "gym.make('GMDP/PointMass2D-v0').close()\n"
        "from dm_control import _render\n"
        "print(chosen, _render.BACKEND)\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in _GL_VARS}
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    chosen, used = r.stdout.split()
    assert chosen in ("egl", "osmesa") and used == chosen
    assert "glfw" not in r.stderr.lower()  # dm_control did not probe GLFW (its headless warning)


# A line that sets MUJOCO_GL: os.environ / monkeypatch / a dict literal for a subprocess / make or shell.
_SETS_GL = re.compile(
    r"""(setdefault|setenv|putenv)\(\s*["']MUJOCO_GL|["']MUJOCO_GL["']\s*(:|\]\s*=(?!=))|^\s*(export\s+)?MUJOCO_GL\s*[?:]?=""",
    re.M,
)


def test_the_pattern_finds_a_second_choice() -> None:
    """Control: every way the repository used to set MUJOCO_GL is found, reading it is not."""
    sets = ['os.environ.setdefault("MUJOCO_GL", "egl")', 'env = {**os.environ, "MUJOCO_GL": "egl"}',
            'monkeypatch.setenv("MUJOCO_GL", "egl")', "export MUJOCO_GL ?= egl", 'os.environ["MUJOCO_GL"] = "egl"']
    reads = ['if "MUJOCO_GL" in os.environ:', 'return os.environ["MUJOCO_GL"]', 'os.environ["MUJOCO_GL"] == "egl"']
    assert all(_SETS_GL.search(line) for line in sets)
    assert not any(_SETS_GL.search(line) for line in reads)


def test_no_other_code_sets_the_gl_backend() -> None:
    owner = ROOT / "gmdp_envs" / "_headless.py"
    files = [ROOT / "Makefile", ROOT / "pyproject.toml"]
    files += [p for d in ("gmdp_envs", "agents", "benchmarks", "examples", "tests") for p in (ROOT / d).rglob("*.py")]
    offenders = [
        f"{p.relative_to(ROOT)}: {m.group(0).strip()}"
        for p in files
        if p.exists() and p not in (owner, Path(__file__).resolve())
        for m in _SETS_GL.finditer(p.read_text())
    ]
    assert not offenders, offenders
    assert _SETS_GL.search(owner.read_text())  # and the one place does set it
