"""GMDP/Reacher-{easy,hard}-v0: dm_control's ``reacher`` tasks with their O(2) symmetry exposed.

GMDP/Reacher-easy-tilted-v0 is the easy task with the arm's plane tilted against gravity (``tilt``), which
leaves only the reflection that fixes the downhill direction (D1).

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

__all__ = ["ReacherEnv", "make_symmetry", "TARGET_SIZES", "TILTED_DEGREES"]

EXACT_GROUP = "O(2)"
#: The exact group of the tilted arm: the reflection y -> -y, which fixes the downhill direction -x.
TILTED_EXACT_GROUP = "D1"
#: The tilt of ``GMDP/Reacher-easy-tilted-v0`` (degrees): holding the outstretched arm level takes a third
#: of the shoulder's torque.
TILTED_DEGREES = 10.0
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


def make_symmetry(tilt: float = 0.0) -> GeometricSymmetry:
    """The fields and exact group of the planar reacher: O(2), or D1 when its plane is tilted."""
    return GeometricSymmetry.from_spec(2, TILTED_EXACT_GROUP if tilt else EXACT_GROUP, OBS_SPEC, ACT_SPEC)


def _check_tilt(tilt: float) -> float:
    t = float(tilt)
    if not (np.isfinite(t) and 0.0 <= t <= 90.0):
        raise ValueError(f"tilt must be an angle in degrees in [0, 90], got {tilt!r}")
    return t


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
    r"""dm_control ``reacher`` (``easy`` or ``hard``, level or tilted) as a flat-vector Gymnasium env with its symmetry.

    ## Description
    A two-link planar arm (links 0.12 m, an unlimited shoulder, a wrist limited to +-160 deg, joint damping
    0.01) has to touch a target with its fingertip (a sphere of radius 0.01 m). Model, task and reward are
    dm_control's own (`dm_control.suite.reacher`; ``easy``: target radius 0.05 m, ``hard``: 0.015 m).
    Contacts are off and nothing but the decorative arena depends on direction, so rotations about the
    shoulder and reflections (which negate joint angles and torques) are exact: the exact group is O(2),
    and ``env.unwrapped.symmetry`` declares it with the field kinds below. A transformation ``g`` of the
    plane acts on each field by the block in the ``rho(g)`` column (``rho_obs(g)`` and ``rho_act(g)`` are
    block diagonal in field order).

    ``tilt`` (degrees) tilts the arm's plane about its y axis, so that gravity (9.81 m/s^2, along the
    joints' axis in dm_control's level arm) gets the in-plane part ``9.81 sin(tilt)`` along -x. That leaves
    one symmetry, the reflection ``y -> -y`` (it fixes the downhill direction): the exact group is D1, and
    ``gmdp_envs.symmetry_gap`` measures how far the rotations and the other reflections are from one. At
    the 10 degrees of ``GMDP/Reacher-easy-tilted-v0`` holding the outstretched arm level takes about a
    third of the shoulder's 0.05 Nm.

    | id                              | task   | tilt (deg) | exact group |
    |---------------------------------|--------|------------|-------------|
    | ``GMDP/Reacher-easy-v0``        | easy   | 0          | O(2)        |
    | ``GMDP/Reacher-hard-v0``        | hard   | 0          | O(2)        |
    | ``GMDP/Reacher-easy-tilted-v0`` | easy   | 10         | D1          |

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
    under O(2) (tilted or not: gravity breaks the symmetry of the dynamics only).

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
    The ids fix `task` and `tilt`; the others are passed to `gymnasium.make`, e.g.
    ``gym.make("GMDP/Reacher-hard-v0", render_mode="rgb_array")``:

    | Parameter     | Type          | Default  | Description                                                    |
    |---------------|---------------|----------|----------------------------------------------------------------|
    | `task`        | **str**       | `"easy"` | `"easy"` (target radius 0.05 m) or `"hard"` (0.015 m)          |
    | `tilt`        | **float**     | `0.0`    | tilt of the arm's plane in degrees, in [0, 90]; 0 is level     |
    | `render_mode` | **str, None** | `None`   | `None` or `"rgb_array"`                                        |
    | `width`       | **int**       | `320`    | rendered frame width (pixels)                                  |
    | `height`      | **int**       | `240`    | rendered frame height (pixels)                                 |
    | `camera_id`   | **int, str**  | `0`      | MuJoCo camera for rendering (0: dm_control's top-down "fixed") |

    ## Version History
    * v0: initial version; rewards are dm_control's ``reacher`` and observations its ``position``,
      ``to_target`` and ``velocity`` encoded as above (tested side by side with `dm_control.suite.load`);
      the argument `tilt` and the tilted id were added later (``tilt=0`` is dm_control's model unchanged).
    """

    def __init__(
        self,
        task: str = "easy",
        tilt: float = 0.0,
        render_mode: str | None = None,
        width: int = 320,
        height: int = 240,
        camera_id: int | str = 0,
    ) -> None:
        if task not in TARGET_SIZES:
            raise ValueError(f"task={task!r} is not a reacher task; allowed: {sorted(TARGET_SIZES)}")
        self._target_size = TARGET_SIZES[task]
        self.tilt = _check_tilt(tilt)
        physics = _dm_reacher.Physics.from_xml_string(*_dm_reacher.get_model_and_assets())
        if self.tilt:  # tilt 0 leaves dm_control's model untouched
            g, t = float(np.linalg.norm(physics.model.opt.gravity)), np.deg2rad(self.tilt)  # 9.81 along -z
            physics.model.opt.gravity[:] = (-g * np.sin(t), 0.0, -g * np.cos(t))
        dm_task = _dm_reacher.Reacher(target_size=self._target_size, random=np.random.RandomState(0))
        super().__init__(physics, dm_task, make_symmetry(self.tilt), render_mode, width, height, camera_id)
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
