"""Test-wide setup: headless rendering must be chosen before dm_control is first imported; a pickle payload
for the tests that check that loading a checkpoint runs no code from it."""
import os
from pathlib import Path

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])


class CreatesFile:
    """A pickle payload: unpickling it creates (opens for writing) the file ``path``."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def __reduce__(self):
        return (open, (str(self.path), "w"))


@pytest.fixture
def payload(tmp_path: Path) -> CreatesFile:
    """A payload whose file (``payload.path``) must never appear when a checkpoint holding it is loaded."""
    return CreatesFile(tmp_path / "created-by-the-payload")
