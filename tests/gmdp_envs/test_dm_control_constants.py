"""The constants gmdp_envs copies from dm_control's suite (where they are private) are still the suite's.

If dm_control changes one, this test fails naming it; then the copy (and the parity tests' expectations)
must follow.
"""

from __future__ import annotations

import pytest
from dm_control import suite
from dm_control.suite import point_mass, reacher

from gmdp_envs import reacher as gmdp_reacher
from gmdp_envs._physics_env import CONTROL_TIMESTEP, EPISODE_STEPS

# (our copy, the suite's private name, its value there)
COPIES = [
    ("gmdp_envs.reacher.TARGET_SIZES['easy']", gmdp_reacher.TARGET_SIZES["easy"], "reacher._BIG_TARGET",
     lambda: reacher._BIG_TARGET),
    ("gmdp_envs.reacher.TARGET_SIZES['hard']", gmdp_reacher.TARGET_SIZES["hard"], "reacher._SMALL_TARGET",
     lambda: reacher._SMALL_TARGET),
    ("EPISODE_STEPS * CONTROL_TIMESTEP", EPISODE_STEPS * CONTROL_TIMESTEP, "reacher._DEFAULT_TIME_LIMIT",
     lambda: reacher._DEFAULT_TIME_LIMIT),
    ("EPISODE_STEPS * CONTROL_TIMESTEP", EPISODE_STEPS * CONTROL_TIMESTEP, "point_mass._DEFAULT_TIME_LIMIT",
     lambda: point_mass._DEFAULT_TIME_LIMIT),
]


@pytest.mark.parametrize("ours, value, theirs, read", COPIES, ids=[c[2] for c in COPIES])
def test_copied_constant_equals_the_suites(ours, value, theirs, read) -> None:
    try:
        suite_value = read()
    except AttributeError:
        pytest.fail(f"dm_control.suite.{theirs} no longer exists: check what {ours} copies")
    assert value == pytest.approx(suite_value), f"{ours} = {value}, dm_control.suite.{theirs} = {suite_value}"


@pytest.mark.parametrize("domain, task", [("reacher", "easy"), ("reacher", "hard"), ("point_mass", "easy")])
def test_the_suites_control_timestep(domain: str, task: str) -> None:
    assert suite.load(domain, task).control_timestep() == pytest.approx(CONTROL_TIMESTEP)


def test_a_changed_constant_is_caught() -> None:
    """The control: a copy that differs from the suite's value fails the comparison."""
    with pytest.raises(AssertionError):
        test_copied_constant_equals_the_suites("copy", 0.06, "reacher._BIG_TARGET", lambda: reacher._BIG_TARGET)
