"""GMDP/PointMass2D-v0: dm_control's ``point_mass`` ``easy`` task with its D4 symmetry exposed.

Model, task and reward are dm_control's own (`dm_control.suite.point_mass`); :class:`PointMass2DEnv`
documents the spaces, their representations, reward, starting state and arguments.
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
    r"""dm_control ``point_mass`` ``easy`` as a flat-vector Gymnasium env with its symmetry.

    ## Description
    A 0.3 kg point mass (a sphere of radius 0.01 m) moves in a square arena on two axis-aligned slide joints
    (damping 1, limited to +-0.29 m) and has to reach a target of radius 0.015 m at the origin. Model, task
    and reward are dm_control's own (`dm_control.suite.point_mass`, ``easy``: the actuators are not
    randomized). The square walls and the per-coordinate action clamp keep exactly the signed permutations
    of the axes: the exact group is D4 (order 8), and ``env.unwrapped.symmetry`` declares it with the field
    kinds below. A transformation ``g`` of the plane acts on each field by the block in the ``rho(g)``
    column (``rho_obs(g)`` and ``rho_act(g)`` are block diagonal in field order).

    ## Action Space
    The action space is a `Box(-1, 1, (2,), float32)`, dm_control's motor commands (gear 0.1, clamped to
    [-1, 1] per coordinate):

    | Num | Field   | Action                       | Min | Max | Unit                | Kind   | rho(g) |
    |-----|---------|------------------------------|-----|-----|---------------------|--------|--------|
    | 0:2 | `force` | motor commands along x and y | -1  | 1   | force (1 = 0.1 N)   | vector | g      |

    ## Observation Space
    The observation space is a `Box(-inf, inf, (4,), float32)`, dm_control's ``position`` and ``velocity``
    concatenated:

    | Num | Field      | Observation          | Min  | Max | Unit           | Kind   | rho(g) |
    |-----|------------|----------------------|------|-----|----------------|--------|--------|
    | 0:2 | `position` | (x, y) of the mass   | -Inf | Inf | position (m)   | vector | g      |
    | 2:4 | `velocity` | (vx, vy) of the mass | -Inf | Inf | velocity (m/s) | vector | g      |

    ## Rewards
    dm_control's reward, in [0, 1] per step:

        tolerance(dist(mass, target), bounds=(0, 0.015), margin=0.015)
            * (mean_i tolerance(u_i, margin=1, value_at_margin=0, sigmoid="quadratic") + 4) / 5

    with ``u`` the clamped action. It depends on distances and on the set of action coordinates only, so it
    is invariant under D4.

    ## Starting State
    dm_control's: x and y each uniform in [-0.29, 0.29] (the joint range), velocity 0, drawn from the env's
    ``np_random``. ``reset(options={"state": obs})`` starts exactly at the state ``obs`` encodes (positions
    slightly past the joint limits are accepted; MuJoCo's soft limits push back).

    ## Episode End
    ### Termination
    The task never terminates.

    ### Truncation
    After 1000 steps (dm_control's 20 s at a control timestep of 0.02 s), by the `TimeLimit` that
    `gymnasium.make` adds.

    ## Arguments
    Passed to `gymnasium.make`, e.g. ``gym.make("GMDP/PointMass2D-v0", render_mode="rgb_array")``:

    | Parameter     | Type          | Default | Description                                                    |
    |---------------|---------------|---------|----------------------------------------------------------------|
    | `render_mode` | **str, None** | `None`  | `None` or `"rgb_array"`                                        |
    | `width`       | **int**       | `320`   | rendered frame width (pixels)                                  |
    | `height`      | **int**       | `240`   | rendered frame height (pixels)                                 |
    | `camera_id`   | **int, str**  | `0`     | MuJoCo camera for rendering (0: dm_control's top-down "fixed") |

    ## Version History
    * v0: initial version; observations and rewards are dm_control's ``point_mass`` ``easy`` (tested side
      by side with `dm_control.suite.load`).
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
