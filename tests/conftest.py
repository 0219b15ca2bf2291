"""Test-wide setup: the library's MuJoCo GL backend choice, made before any test module imports dm_control
(and inherited by the subprocesses tests start); a pickle payload for the tests that check that loading a
checkpoint runs no code from it."""
from pathlib import Path

import pytest

import gmdp_envs  # noqa: F401 - importing it applies gmdp_envs' GL backend choice (gmdp_envs/_headless.py)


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
