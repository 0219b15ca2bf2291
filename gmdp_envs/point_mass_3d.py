"""GMDP/PointMass3D-*: N point masses reaching a target in free 3D space (O(3)-symmetric).

A new task written like a dm_control suite domain (MJCF model, `Physics`, `base.Task`, and a
`control.Environment` constructor, :func:`balls`), following ``point_mass``:

* model: N balls (radius 0.01, mass 0.3 kg), each on three slide joints x, y, z (damping 1, no
  limits), each joint driven by a motor of gear 0.1; gravity off, contacts off, no walls; a target
  sphere of radius ``target_size`` (0.03, or 0.02 for "small") at the origin;
* action: per ball a 3D force command, clipped RADIALLY to norm <= 1 (u = a / max(1, |a|)), which
  keeps the task O(3)-symmetric; per-coordinate clipping would keep only the cube group;
* reward: dm_control's point_mass reward averaged over balls, the control term written through the
  rotation-invariant norm of each ball's force.

:class:`PointMass3DEnv` documents the spaces, their representations, reward, starting state and arguments.
"""

from __future__ import annotations

import collections

import numpy as np
from dm_control import mujoco
from dm_control.rl import control
from dm_control.suite import base, common
from dm_control.utils import rewards

from gmdp_envs._physics_env import CONTROL_TIMESTEP, EPISODE_STEPS, DMControlTaskEnv
from gmdp_envs.symmetry import GeometricSymmetry

__all__ = [
    "PointMass3DEnv",
    "PointMass3D",
    "Physics",
    "balls",
    "get_model_and_assets",
    "make_symmetry",
    "DEFAULT_TARGET_SIZE",
    "SMALL_TARGET_SIZE",
    "INIT_RADIUS",
]

EXACT_GROUP = "O(3)"
DEFAULT_TARGET_SIZE = 0.03
SMALL_TARGET_SIZE = 0.02
#: Radius of the ball in which initial positions are drawn uniformly.
INIT_RADIUS = 0.3
MAX_BALLS = 64

_MODEL_TEMPLATE = """\
<mujoco model="3d point masses">
  <include file="./common/skybox.xml"/>
  <include file="./common/visual.xml"/>
  <include file="./common/materials.xml"/>

  <option timestep="{timestep}" gravity="0 0 0">
    <flag contact="disable"/>
  </option>

  <default>
    <joint type="slide" limited="false" damping="1"/>
    <motor gear=".1" ctrlrange="-1 1" ctrllimited="true"/>
    <geom contype="0" conaffinity="0"/>
  </default>

  <worldbody>
    <light name="light" pos="0 0 1.5" dir="0 0 -1"/>
    <camera name="fixed" pos="0 -1.0 0.7" xyaxes="1 0 0 0 0.57 0.82"/>
    <!-- visual floor only (contacts are off): the task is free space -->
    <geom name="floor" type="plane" pos="0 0 -0.4" size=".5 .5 .1" material="grid"/>
    <geom name="target" type="sphere" pos="0 0 0" size="{target_size}" material="target"/>
{bodies}
  </worldbody>

  <actuator>
{motors}
  </actuator>
</mujoco>
"""

_BALL_TEMPLATE = """\
    <body name="ball{i}" pos="0 0 0">
      <joint name="ball{i}_x" axis="1 0 0"/>
      <joint name="ball{i}_y" axis="0 1 0"/>
      <joint name="ball{i}_z" axis="0 0 1"/>
      <geom name="ball{i}" type="sphere" size=".01" material="self" mass=".3"/>
    </body>"""


def _check_params(n_balls: int, target_size: float) -> tuple[int, float]:
    if isinstance(n_balls, bool) or not isinstance(n_balls, (int, np.integer)):
        raise ValueError(f"n_balls must be an integer in [1, {MAX_BALLS}], got {n_balls!r}")
    if not 1 <= int(n_balls) <= MAX_BALLS:
        raise ValueError(f"n_balls must be an integer in [1, {MAX_BALLS}], got {n_balls}")
    size = float(target_size)
    if not (np.isfinite(size) and 0.0 < size <= INIT_RADIUS):
        raise ValueError(f"target_size must be in (0, {INIT_RADIUS}], got {target_size!r}")
    return int(n_balls), size


def get_model_and_assets(
    n_balls: int = 1, target_size: float = DEFAULT_TARGET_SIZE
) -> tuple[str, dict[str, bytes]]:
    """The MJCF string for ``n_balls`` balls and dm_control's common assets."""
    n_balls, target_size = _check_params(n_balls, target_size)
    bodies = "\n".join(_BALL_TEMPLATE.format(i=i) for i in range(n_balls))
    motors = "\n".join(
        f'    <motor name="ball{i}_{ax}" joint="ball{i}_{ax}"/>'
        for i in range(n_balls)
        for ax in "xyz"
    )
    xml = _MODEL_TEMPLATE.format(
        timestep=CONTROL_TIMESTEP, target_size=target_size, bodies=bodies, motors=motors
    )
    return xml, common.ASSETS


class Physics(mujoco.Physics):
    """Physics of the 3D point masses, with task-level accessors."""

    def ball_positions(self) -> np.ndarray:
        """(N, 3) ball positions (the balls' bodies sit at the origin, so positions are qpos)."""
        return self.data.qpos.reshape(-1, 3)

    def ball_velocities(self) -> np.ndarray:
        """(N, 3) ball velocities."""
        return self.data.qvel.reshape(-1, 3)

    def ball_forces(self) -> np.ndarray:
        """(N, 3) motor commands currently applied (already radially clipped by the task)."""
        return self.data.ctrl.reshape(-1, 3)


def radial_clip(action: np.ndarray, n_balls: int) -> np.ndarray:
    """Clip each ball's 3D force to norm <= 1 by rescaling it: u = a / max(1, |a|)."""
    a = np.asarray(action, dtype=np.float64).reshape(n_balls, 3)
    norms = np.sqrt((a * a).sum(axis=1, keepdims=True))
    return (a / np.maximum(norms, 1.0)).reshape(-1)


class PointMass3D(base.Task):
    """N balls to bring to the origin with small, radially clipped forces."""

    def __init__(
        self,
        n_balls: int = 1,
        target_size: float = DEFAULT_TARGET_SIZE,
        random: np.random.RandomState | int | None = None,
    ) -> None:
        """Args: number of balls, target radius, and dm_control's `random` (RandomState/seed)."""
        self._n_balls, self._target_size = _check_params(n_balls, target_size)
        super().__init__(random=random)

    @property
    def n_balls(self) -> int:
        """Number of balls."""
        return self._n_balls

    @property
    def target_size(self) -> float:
        """Target radius (m)."""
        return self._target_size

    def initialize_episode(self, physics: Physics) -> None:
        """Balls uniform in the ball of radius `INIT_RADIUS` (rotation invariant), at rest."""
        n = self._n_balls
        # Isotropic direction (normalised Gaussian) and radius r = R U^(1/3) give the uniform law.
        direction = self.random.standard_normal((n, 3))
        direction /= np.linalg.norm(direction, axis=1, keepdims=True)
        radius = INIT_RADIUS * np.cbrt(self.random.uniform(size=(n, 1)))
        physics.data.qpos[:] = (direction * radius).reshape(-1)
        physics.data.qvel[:] = 0.0
        super().initialize_episode(physics)

    def before_step(self, action: np.ndarray, physics: Physics) -> None:
        """Apply the radially clipped forces."""
        action = getattr(action, "continuous_actions", action)
        physics.set_control(radial_clip(action, self._n_balls))

    def get_observation(self, physics: Physics) -> collections.OrderedDict:
        """Per ball position and velocity (the env flattens these as ball0_pos, ball0_vel, ...)."""
        obs = collections.OrderedDict()
        pos, vel = physics.ball_positions(), physics.ball_velocities()
        for i in range(self._n_balls):
            obs[f"ball{i}_pos"] = pos[i].copy()
            obs[f"ball{i}_vel"] = vel[i].copy()
        return obs

    def get_reward(self, physics: Physics) -> float:
        """Mean over balls of point_mass's reward, with the control term through |u|^2."""
        size = self._target_size
        pos = physics.ball_positions()
        dist = np.sqrt((pos * pos).sum(axis=1))  # target at the origin
        near_target = rewards.tolerance(dist, bounds=(0.0, size), margin=size)
        u = physics.ball_forces()
        control_reward = 1.0 - (u * u).sum(axis=1) / 3.0
        small_control = (control_reward + 4.0) / 5.0
        return float(np.mean(near_target * small_control))


def balls(
    n_balls: int = 1,
    target_size: float = DEFAULT_TARGET_SIZE,
    time_limit: float = EPISODE_STEPS * CONTROL_TIMESTEP,
    random: np.random.RandomState | int | None = None,
    environment_kwargs: dict | None = None,
) -> control.Environment:
    """The task as a dm_control `control.Environment` (like ``suite.load`` returns)."""
    physics = Physics.from_xml_string(*get_model_and_assets(n_balls, target_size))
    task = PointMass3D(n_balls=n_balls, target_size=target_size, random=random)
    return control.Environment(physics, task, time_limit=time_limit, **(environment_kwargs or {}))


def make_symmetry(n_balls: int = 1) -> GeometricSymmetry:
    """Fields and exact group (O(3)) of ``n_balls`` 3D point masses."""
    obs_spec = [(f"ball{i}_{k}", "vector") for i in range(n_balls) for k in ("pos", "vel")]
    act_spec = [(f"ball{i}_force", "vector") for i in range(n_balls)]
    return GeometricSymmetry.from_spec(3, EXACT_GROUP, obs_spec, act_spec)


class PointMass3DEnv(DMControlTaskEnv):
    r"""The 3D point-mass task as a flat-vector Gymnasium env with its O(3) symmetry.

    ## Description
    ``n_balls`` point masses (spheres of radius 0.01 m, 0.3 kg) move freely in 3D (three slide joints each,
    damping 1, no limits; gravity and contacts off, no walls) and have to reach a target of radius
    ``target_size`` at the origin. Rotations and reflections about the target act on every position,
    velocity and force as vectors and leave dynamics, radial clipping and reward unchanged: the exact group
    is O(3), and ``env.unwrapped.symmetry`` declares it with the field kinds below. A transformation ``g``
    of R^3 acts on each field by the block in the ``rho(g)`` column (``rho_obs(g)`` and ``rho_act(g)`` are
    block diagonal in field order). The task is also a dm_control `control.Environment`
    (`gmdp_envs.point_mass_3d.balls`).

    ## Action Space
    The action space is a `Box(-1, 1, (3 n_balls,), float32)`; ball ``i`` occupies entries 3i : 3i+3. Each
    ball's command ``a_i`` is clipped radially, ``u_i = a_i / max(1, |a_i|)``, and drives the motors of
    gear 0.1 (per-coordinate clipping would keep only the cube group):

    | Num         | Field           | Action                  | Min | Max | Unit              | Kind   | rho(g) |
    |-------------|-----------------|-------------------------|-----|-----|-------------------|--------|--------|
    | 3i : 3i+3   | `ball{i}_force` | force command of ball i | -1  | 1   | force (1 = 0.1 N) | vector | g      |

    ## Observation Space
    The observation space is a `Box(-inf, inf, (6 n_balls,), float32)`; ball ``i`` occupies entries
    6i : 6i+6:

    | Num         | Field         | Observation                       | Min  | Max | Unit           | Kind   | rho(g) |
    |-------------|---------------|-----------------------------------|------|-----|----------------|--------|--------|
    | 6i : 6i+3   | `ball{i}_pos` | position of ball i (target at 0)  | -Inf | Inf | position (m)   | vector | g      |
    | 6i+3 : 6i+6 | `ball{i}_vel` | velocity of ball i                | -Inf | Inf | velocity (m/s) | vector | g      |

    ## Rewards
    dm_control's point_mass reward averaged over balls, in [0, 1] per step:

        mean_i  tolerance(|x_i|, bounds=(0, target_size), margin=target_size) * ((1 - |u_i|^2 / 3) + 4) / 5

    For ``|u_i| <= 1``, ``1 - |u_i|^2 / 3`` is exactly point_mass's per-coordinate quadratic control term
    averaged over the 3 axes, written through the norm, so the reward is invariant under O(3).

    ## Starting State
    Each ball uniform in the ball of radius 0.3 m around the target (a rotation invariant distribution: an
    isotropic direction and a radius 0.3 U^(1/3)), velocities 0, drawn from the env's ``np_random``.
    ``reset(options={"state": obs})`` starts exactly at the state ``obs`` encodes.

    ## Episode End
    ### Termination
    The task never terminates.

    ### Truncation
    After 1000 steps (20 s at a control timestep of 0.02 s, as in dm_control), by the `TimeLimit` that
    `gymnasium.make` adds.

    ## Arguments
    ``GMDP/PointMass3D-{1,2,3,5}ball-v0`` and ``GMDP/PointMass3D-1ball-small-v0`` fix `n_balls` and
    `target_size`; ``GMDP/PointMass3D-v0`` takes them from `gymnasium.make`, e.g.
    ``gym.make("GMDP/PointMass3D-v0", n_balls=4, target_size=0.03)``:

    | Parameter     | Type          | Default | Description                                                   |
    |---------------|---------------|---------|---------------------------------------------------------------|
    | `n_balls`     | **int**       | `1`     | number of balls, 1 to 64                                      |
    | `target_size` | **float**     | `0.03`  | target radius in m, in (0, 0.3] (the "small" ids: 0.02)       |
    | `render_mode` | **str, None** | `None`  | `None` or `"rgb_array"`                                       |
    | `width`       | **int**       | `320`   | rendered frame width (pixels)                                 |
    | `height`      | **int**       | `240`   | rendered frame height (pixels)                                |
    | `camera_id`   | **int, str**  | `0`     | MuJoCo camera for rendering (0: an oblique "fixed" view)      |

    ## Version History
    * v0: initial version.
    """

    def __init__(
        self,
        n_balls: int = 1,
        target_size: float = DEFAULT_TARGET_SIZE,
        render_mode: str | None = None,
        width: int = 320,
        height: int = 240,
        camera_id: int | str = 0,
    ) -> None:
        n_balls, target_size = _check_params(n_balls, target_size)
        physics = Physics.from_xml_string(*get_model_and_assets(n_balls, target_size))
        task = PointMass3D(n_balls, target_size, random=np.random.RandomState(0))
        super().__init__(
            physics, task, make_symmetry(n_balls), render_mode, width, height, camera_id
        )
        self.n_balls = n_balls
        self.target_size = target_size
        self._qpos = physics.data.qpos.reshape(n_balls, 3)
        self._qvel = physics.data.qvel.reshape(n_balls, 3)

    def _observe(self) -> np.ndarray:
        obs = np.empty((self.n_balls, 2, 3), dtype=np.float32)
        obs[:, 0] = self._qpos
        obs[:, 1] = self._qvel
        return obs.reshape(-1)

    def _set_state(self, state: np.ndarray) -> None:
        s = state.reshape(self.n_balls, 2, 3)
        self._physics.data.qpos[:] = s[:, 0].reshape(-1)
        self._physics.data.qvel[:] = s[:, 1].reshape(-1)
