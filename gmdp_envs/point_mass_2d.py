"""GMDP/PointMass2D-v0: dm_control's ``point_mass`` ``easy`` task with its D4 symmetry exposed.

Model, task and reward are dm_control's own (`dm_control.suite.point_mass`): a 0.3 kg mass on two
axis-aligned slide joints (damping 1, limited to +-0.29 m: a square arena), motors of gear 0.1
clamped per coordinate to [-1, 1], target of radius 0.015 at the origin, and the reward

    tolerance(|target - mass|, bounds=(0, 0.015), margin=0.015)
        * (mean_i tolerance(u_i, margin=1, value_at_margin=0, sigmoid="quadratic") + 4) / 5.

The square walls and the per-coordinate action clamp keep exactly the signed permutations of the
axes: the exact group is D4 (order 8).

Observation (float32, 4 entries):

| entries | field      | kind   | meaning                          |
|---------|------------|--------|----------------------------------|
| 0:2     | `position` | vector | (x, y) of the mass (m)           |
| 2:4     | `velocity` | vector | (vx, vy) of the mass (m/s)       |

Action (float32, Box(-1, 1), 2 entries):

| entries | field   | kind   | meaning                                   |
|---------|---------|--------|-------------------------------------------|
| 0:2     | `force` | vector | motor commands along x and y (gear 0.1)   |

The observation equals dm_control's ``position`` and ``velocity`` concatenated.
"""

from __future__ import annotations

import numpy as np
from dm_control.suite import point_mass as _dm_point_mass

from gmdp_envs._physics_env import DMControlTaskEnv
from gmdp_envs.symmetry import GeometricSymmetry

__all__ = ["PointMass2DEnv", "make_symmetry"]

EXACT_GROUP = "D4"
OBS_SPEC = (("position", "vector"), ("velocity", "vector"))
ACT_SPEC = (("force", "vector"),)


def make_symmetry() -> GeometricSymmetry:
    """The fields and exact group (D4) of the planar point mass."""
    return GeometricSymmetry.from_spec(2, EXACT_GROUP, OBS_SPEC, ACT_SPEC)


class PointMass2DEnv(DMControlTaskEnv):
    """dm_control ``point_mass`` ``easy`` as a flat-vector Gymnasium env with its symmetry.

    Args:
        render_mode: ``None`` or ``"rgb_array"``.
        width, height: rendered frame size (pixels).
        camera_id: MuJoCo camera for rendering (default 0, dm_control's top-down "fixed").
    """

    def __init__(
        self,
        render_mode: str | None = None,
        width: int = 320,
        height: int = 240,
        camera_id: int | str = 0,
    ) -> None:
        physics = _dm_point_mass.Physics.from_xml_string(*_dm_point_mass.get_model_and_assets())
        # randomize_gains=False is what makes it the "easy" task (axis-aligned actuators).
        task = _dm_point_mass.PointMass(randomize_gains=False, random=np.random.RandomState(0))
        super().__init__(physics, task, make_symmetry(), render_mode, width, height, camera_id)
        self._qpos = physics.data.qpos
        self._qvel = physics.data.qvel

    def _observe(self) -> np.ndarray:
        obs = np.empty(4, dtype=np.float32)
        obs[:2] = self._qpos
        obs[2:] = self._qvel
        return obs

    def _set_state(self, state: np.ndarray) -> None:
        # Positions past the +-0.29 joint limits are accepted: MuJoCo's soft limits push back.
        self._physics.data.qpos[:] = state[:2]
        self._physics.data.qvel[:] = state[2:]
