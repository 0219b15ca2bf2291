"""GMDP/Reacher-{easy,hard}-v0: dm_control's ``reacher`` tasks with their O(2) symmetry exposed.

Model, task and reward are dm_control's own (`dm_control.suite.reacher`); the observation encodes
dm_control's ``position``/``to_target``/``velocity`` so that every field has a definite kind
(:func:`encode_observation`). :class:`ReacherEnv` documents the spaces, their representations, reward,
starting state and arguments.
"""

from __future__ import annotations

import math

import numpy as np
from dm_control.suite import reacher as _dm_reacher

from gmdp_envs._physics_env import DMControlTaskEnv
from gmdp_envs.symmetry import GeometricSymmetry

__all__ = ["ReacherEnv", "make_symmetry", "TARGET_SIZES"]

EXACT_GROUP = "O(2)"
#: dm_control's target radius per task, copied from dm_control.suite.reacher (private there: _BIG_TARGET,
#: _SMALL_TARGET); tests/gmdp_envs/test_dm_control_constants.py checks that they are still the suite's.
TARGET_SIZES = {"easy": 0.05, "hard": 0.015}
OBS_SPEC = (
    ("shoulder", "vector"),
    ("wrist_cos", "scalar"),
    ("wrist_sin", "pseudoscalar"),
    ("to_target", "vector"),
    ("shoulder_vel", "pseudoscalar"),
    ("wrist_vel", "pseudoscalar"),
)
ACT_SPEC = (("shoulder_torque", "pseudoscalar"), ("wrist_torque", "pseudoscalar"))


def make_symmetry() -> GeometricSymmetry:
    """The fields and exact group (O(2)) of the planar reacher."""
    return GeometricSymmetry.from_spec(2, EXACT_GROUP, OBS_SPEC, ACT_SPEC)


def encode_observation(dm_obs: dict[str, np.ndarray]) -> np.ndarray:
    """Encode a dm_control reacher observation dict as this env's float32 vector."""
    q = np.asarray(dm_obs["position"], dtype=np.float64)
    out = np.empty(8, dtype=np.float32)
    out[0], out[1] = np.cos(q[0]), np.sin(q[0])
    out[2], out[3] = np.cos(q[1]), np.sin(q[1])
    out[4:6] = dm_obs["to_target"]
    out[6:8] = dm_obs["velocity"]
    return out


class ReacherEnv(DMControlTaskEnv):
    r"""dm_control ``reacher`` (``easy`` or ``hard``) as a flat-vector Gymnasium env with its symmetry.

    ## Description
    A two-link planar arm (links 0.12 m, an unlimited shoulder, a wrist limited to +-160 deg, joint damping
    0.01) has to touch a target with its fingertip (a sphere of radius 0.01 m). Model, task and reward are
    dm_control's own (`dm_control.suite.reacher`; ``easy``: target radius 0.05 m, ``hard``: 0.015 m).
    Contacts are off and nothing but the decorative arena depends on direction, so rotations about the
    shoulder and reflections (which negate joint angles and torques) are exact: the exact group is O(2),
    and ``env.unwrapped.symmetry`` declares it with the field kinds below. A transformation ``g`` of the
    plane acts on each field by the block in the ``rho(g)`` column (``rho_obs(g)`` and ``rho_act(g)`` are
    block diagonal in field order).

    ## Action Space
    The action space is a `Box(-1, 1, (2,), float32)`, dm_control's motor commands (gear 0.05, clamped to
    [-1, 1]):

    | Num | Field             | Action                 | Min | Max | Unit                 | Kind         | rho(g) |
    |-----|-------------------|------------------------|-----|-----|----------------------|--------------|--------|
    | 0   | `shoulder_torque` | shoulder motor command | -1  | 1   | torque (1 = 0.05 Nm) | pseudoscalar | det(g) |
    | 1   | `wrist_torque`    | wrist motor command    | -1  | 1   | torque (1 = 0.05 Nm) | pseudoscalar | det(g) |

    ## Observation Space
    The observation space is a `Box(-inf, inf, (8,), float32)`, dm_control's observation with each joint
    angle as its (cos, sin):

    | Num | Field          | Observation                             | Min  | Max | Unit                     | Kind         | rho(g) |
    |-----|----------------|-----------------------------------------|------|-----|--------------------------|--------------|--------|
    | 0:2 | `shoulder`     | (cos, sin) of the shoulder angle        | -Inf | Inf | unitless                 | vector       | g      |
    | 2   | `wrist_cos`    | cos of the wrist angle                  | -Inf | Inf | unitless                 | scalar       | 1      |
    | 3   | `wrist_sin`    | sin of the wrist angle                  | -Inf | Inf | unitless                 | pseudoscalar | det(g) |
    | 4:6 | `to_target`    | target minus fingertip position, (x, y) | -Inf | Inf | position (m)             | vector       | g      |
    | 6   | `shoulder_vel` | shoulder angular velocity               | -Inf | Inf | angular velocity (rad/s) | pseudoscalar | det(g) |
    | 7   | `wrist_vel`    | wrist angular velocity                  | -Inf | Inf | angular velocity (rad/s) | pseudoscalar | det(g) |

    ## Rewards
    dm_control's sparse reward: 1 while the fingertip overlaps the target (the distance between their
    centres is at most the sum of their radii), else 0. It depends on a distance only, so it is invariant
    under O(2).

    ## Starting State
    dm_control's: shoulder angle uniform in [-pi, pi], wrist angle uniform in [-160, 160] deg, velocities
    0; the target at an angle uniform in [0, 2 pi) and a radius uniform in [0.05, 0.20] m from the shoulder;
    drawn from the env's ``np_random``. ``reset(options={"state": obs})`` starts exactly at the state
    ``obs`` encodes: the joint angles come back through atan2 and the target is placed at fingertip +
    ``to_target``.

    ## Episode End
    ### Termination
    The task never terminates.

    ### Truncation
    After 1000 steps (dm_control's 20 s at a control timestep of 0.02 s), by the `TimeLimit` that
    `gymnasium.make` adds.

    ## Arguments
    ``GMDP/Reacher-easy-v0`` and ``GMDP/Reacher-hard-v0`` fix `task`; the others are passed to
    `gymnasium.make`, e.g. ``gym.make("GMDP/Reacher-hard-v0", render_mode="rgb_array")``:

    | Parameter     | Type          | Default  | Description                                                    |
    |---------------|---------------|----------|----------------------------------------------------------------|
    | `task`        | **str**       | `"easy"` | `"easy"` (target radius 0.05 m) or `"hard"` (0.015 m)          |
    | `render_mode` | **str, None** | `None`   | `None` or `"rgb_array"`                                        |
    | `width`       | **int**       | `320`    | rendered frame width (pixels)                                  |
    | `height`      | **int**       | `240`    | rendered frame height (pixels)                                 |
    | `camera_id`   | **int, str**  | `0`      | MuJoCo camera for rendering (0: dm_control's top-down "fixed") |

    ## Version History
    * v0: initial version; rewards are dm_control's ``reacher`` and observations its ``position``,
      ``to_target`` and ``velocity`` encoded as above (tested side by side with `dm_control.suite.load`).
    """

    def __init__(
        self,
        task: str = "easy",
        render_mode: str | None = None,
        width: int = 320,
        height: int = 240,
        camera_id: int | str = 0,
    ) -> None:
        if task not in TARGET_SIZES:
            raise ValueError(f"task={task!r} is not a reacher task; allowed: {sorted(TARGET_SIZES)}")
        self._target_size = TARGET_SIZES[task]
        physics = _dm_reacher.Physics.from_xml_string(*_dm_reacher.get_model_and_assets())
        dm_task = _dm_reacher.Reacher(target_size=self._target_size, random=np.random.RandomState(0))
        super().__init__(physics, dm_task, make_symmetry(), render_mode, width, height, camera_id)
        model = physics.model
        self._target_geom = model.name2id("target", "geom")
        self._finger_geom = model.name2id("finger", "geom")
        self._qpos = physics.data.qpos
        self._qvel = physics.data.qvel
        self._geom_xpos = physics.data.geom_xpos

    def _observe(self) -> np.ndarray:
        q0, q1 = self._qpos.tolist()
        xpos = self._geom_xpos
        # Same float64 difference dm_control's Physics.finger_to_target computes.
        to_target = xpos[self._target_geom, :2] - xpos[self._finger_geom, :2]
        v0, v1 = self._qvel.tolist()
        return np.array(
            [math.cos(q0), math.sin(q0), math.cos(q1), math.sin(q1), *to_target.tolist(), v0, v1],
            dtype=np.float32,
        )

    def _check_state(self, state: np.ndarray) -> None:
        self._check_unit(state, 0, "shoulder")
        self._check_unit(state, 2, "wrist_cos, wrist_sin")

    def _set_state(self, state: np.ndarray) -> None:
        physics = self._physics
        model = physics.model
        # The target size lives in the model; dm_control's initialize_episode sets it, so do we.
        model.geom_size[self._target_geom, 0] = self._target_size
        data = physics.data
        # The wrist may be slightly past +-160 deg (soft limits); atan2 keeps that angle as is.
        data.qpos[0] = np.arctan2(state[1], state[0])
        data.qpos[1] = np.arctan2(state[3], state[2])
        data.qvel[:] = state[6:8]
        physics.forward()  # finger position for the current joint angles
        finger = data.geom_xpos[self._finger_geom, :2]
        model.geom_pos[self._target_geom, :2] = finger + state[4:6]

    def _task_snapshot(self) -> dict[str, np.ndarray]:
        model = self._physics.model
        return {"target_pos": model.geom_pos[self._target_geom], "target_size": model.geom_size[self._target_geom]}

    def _set_task_snapshot(self, snapshot: dict[str, np.ndarray]) -> None:
        model = self._physics.model
        model.geom_pos[self._target_geom] = snapshot["target_pos"]
        model.geom_size[self._target_geom] = snapshot["target_size"]
