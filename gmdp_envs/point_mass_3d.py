"""GMDP/PointMass3D-*: N point masses reaching a target in free 3D space (O(3)-symmetric, or C_inf_v with gravity).

A new task written like a dm_control suite domain (MJCF model, `Physics`, `base.Task`, and a
`control.Environment` constructor, :func:`balls`), following ``point_mass``:

* model: N balls (radius 0.01, mass 0.3 kg), each on three slide joints x, y, z (damping 1, no
  limits), each joint driven by a motor of gear ``max_force`` (0.1 N); gravity ``gravity`` m/s^2 along
  -z (0: off), contacts off, no walls; a target sphere of radius ``target_size`` (0.03, or 0.02 for
  "small") at the origin;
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
    "BALL_MASS",
    "DEFAULT_MAX_FORCE",
    "GRAVITY_MAX_FORCE",
]

EXACT_GROUP = "O(3)"
#: The exact group with gravity along -z: rotations about z and reflections in vertical planes.
GRAVITY_EXACT_GROUP = "Cinfv"
#: Mass of each ball (kg), as in the model.
BALL_MASS = 0.3
#: The motors' gear (N per unit command) of the tasks without gravity.
DEFAULT_MAX_FORCE = 0.1
#: The gear of the registered gravity ids: a ball's weight at g = 9.81 (2.94 N) takes half the command.
GRAVITY_MAX_FORCE = 6.0
MAX_GRAVITY = 100.0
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

  <option timestep="{timestep}" gravity="{gravity}">
    <flag contact="disable"/>
  </option>

  <default>
    <joint type="slide" limited="false" damping="1"/>
    <motor gear="{gear}" ctrlrange="-1 1" ctrllimited="true"/>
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


def _check_gravity(gravity: float, max_force: float) -> tuple[float, float]:
    """``(gravity, max_force)`` as floats; ValueError unless the motors can hold a ball up against gravity."""
    g, f = float(gravity), float(max_force)
    if not (np.isfinite(g) and 0.0 <= g <= MAX_GRAVITY):
        raise ValueError(f"gravity must be in [0, {MAX_GRAVITY:g}] m/s^2 (along -z), got {gravity!r}")
    if not (np.isfinite(f) and f > 0.0):
        raise ValueError(f"max_force must be a positive force in N, got {max_force!r}")
    if f <= BALL_MASS * g:
        raise ValueError(
            f"max_force={f:g} N cannot hold a ball against gravity={g:g}: it must exceed the ball's weight "
            f"{BALL_MASS} kg x g = {BALL_MASS * g:.3g} N (the registered gravity ids use max_force={GRAVITY_MAX_FORCE:g})"
        )
    return g, f


def get_model_and_assets(
    n_balls: int = 1,
    target_size: float = DEFAULT_TARGET_SIZE,
    gravity: float = 0.0,
    max_force: float = DEFAULT_MAX_FORCE,
) -> tuple[str, dict[str, bytes]]:
    """The MJCF string for ``n_balls`` balls and dm_control's common assets."""
    n_balls, target_size = _check_params(n_balls, target_size)
    gravity, max_force = _check_gravity(gravity, max_force)
    bodies = "\n".join(_BALL_TEMPLATE.format(i=i) for i in range(n_balls))
    motors = "\n".join(
        f'    <motor name="ball{i}_{ax}" joint="ball{i}_{ax}"/>'
        for i in range(n_balls)
        for ax in "xyz"
    )
    xml = _MODEL_TEMPLATE.format(
        timestep=CONTROL_TIMESTEP,
        target_size=target_size,
        gravity=f"0 0 {-gravity!r}" if gravity else "0 0 0",
        gear=repr(max_force),
        bodies=bodies,
        motors=motors,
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
    gravity: float = 0.0,
    max_force: float = DEFAULT_MAX_FORCE,
) -> control.Environment:
    """The task as a dm_control `control.Environment` (like ``suite.load`` returns)."""
    physics = Physics.from_xml_string(*get_model_and_assets(n_balls, target_size, gravity, max_force))
    task = PointMass3D(n_balls=n_balls, target_size=target_size, random=random)
    return control.Environment(physics, task, time_limit=time_limit, **(environment_kwargs or {}))


def make_symmetry(n_balls: int = 1, gravity: float = 0.0) -> GeometricSymmetry:
    """Fields and exact group of ``n_balls`` 3D point masses: O(3), or Cinfv (C_inf_v) when ``gravity`` is on."""
    obs_spec = [(f"ball{i}_{k}", "vector") for i in range(n_balls) for k in ("pos", "vel")]
    act_spec = [(f"ball{i}_force", "vector") for i in range(n_balls)]
    return GeometricSymmetry.from_spec(3, GRAVITY_EXACT_GROUP if gravity else EXACT_GROUP, obs_spec, act_spec)


class PointMass3DEnv(DMControlTaskEnv):
    r"""The 3D point-mass task as a flat-vector Gymnasium env with its O(3) symmetry (C_inf_v with gravity).

    ## Description
    ``n_balls`` point masses (spheres of radius 0.01 m, 0.3 kg) move freely in 3D (three slide joints each,
    damping 1, no limits; contacts off, no walls) and have to reach a target of radius ``target_size`` at
    the origin. Rotations and reflections about the target act on every position, velocity and force as
    vectors and leave dynamics, radial clipping and reward unchanged: without gravity (the default) the
    exact group is O(3), and ``env.unwrapped.symmetry`` declares it with the field kinds below.

    ``gravity=g`` pulls every ball along -z with g m/s^2 and breaks O(3) down to the transformations that
    fix the z axis, the rotations about z and the reflections in vertical planes (Schoenflies C_inf_v,
    declared as ``"Cinfv"``): ``symmetry.exact_groups()`` then lists the axial ``C{N}`` and ``C{N}v`` only,
    and ``gmdp_envs.symmetry_gap`` measures how far every other element is from a symmetry. A ball
    weighs 0.3 g N, so the motors' ``max_force`` must exceed it (0.1 N, the default, carries a ball up to
    g = 0.33); the gravity ids use 6 N, so that at g = 9.81 holding a ball still takes half the command.

    | id                                          | gravity (m/s^2) | max_force (N) | exact group |
    |---------------------------------------------|-----------------|---------------|-------------|
    | ``GMDP/PointMass3D-{1,2,3,5}ball-v0``       | 0               | 0.1           | O(3)        |
    | ``GMDP/PointMass3D-1ball-gravity-v0``       | 9.81            | 6             | C_inf_v     |
    | ``GMDP/PointMass3D-1ball-gravity-mild-v0``  | 1.0             | 6             | C_inf_v     |

    A transformation ``g`` of R^3 acts on each field by the block in the ``rho(g)`` column (``rho_obs(g)``
    and ``rho_act(g)`` are block diagonal in field order). The task is also a dm_control `control.Environment`
    (`gmdp_envs.point_mass_3d.balls`).

    ## Action Space
    The action space is a `Box(-1, 1, (3 n_balls,), float32)`; ball ``i`` occupies entries 3i : 3i+3. Each
    ball's command ``a_i`` is clipped radially, ``u_i = a_i / max(1, |a_i|)``, and drives the motors of
    gear ``max_force`` (per-coordinate clipping would keep only the cube group):

    | Num         | Field           | Action                  | Min | Max | Unit                    | Kind   | rho(g) |
    |-------------|-----------------|-------------------------|-----|-----|-------------------------|--------|--------|
    | 3i : 3i+3   | `ball{i}_force` | force command of ball i | -1  | 1   | force (1 = max_force N) | vector | g      |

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
    averaged over the 3 axes, written through the norm, so the reward is invariant under O(3). Gravity
    leaves the reward as it is: it breaks the symmetry of the dynamics only (holding a ball up costs
    control reward through ``|u_i|``, the same in every direction of ``u_i``).

    ## Starting State
    Each ball uniform in the ball of radius 0.3 m around the target (a rotation invariant distribution: an
    isotropic direction and a radius 0.3 U^(1/3)), velocities 0, drawn from the env's ``np_random``; with
    gravity the balls start falling from there.
    ``reset(options={"state": obs})`` starts exactly at the state ``obs`` encodes.

    ## Episode End
    ### Termination
    The task never terminates.

    ### Truncation
    After 1000 steps (20 s at a control timestep of 0.02 s, as in dm_control), by the `TimeLimit` that
    `gymnasium.make` adds.

    ## Arguments
    The fixed ids set `n_balls`, `target_size`, `gravity` and `max_force` (table above; the "small" id:
    target 0.02); ``GMDP/PointMass3D-v0`` takes them from `gymnasium.make`, e.g.
    ``gym.make("GMDP/PointMass3D-v0", n_balls=4, target_size=0.03, gravity=2.0, max_force=6.0)``:

    | Parameter     | Type          | Default | Description                                                   |
    |---------------|---------------|---------|---------------------------------------------------------------|
    | `n_balls`     | **int**       | `1`     | number of balls, 1 to 64                                      |
    | `target_size` | **float**     | `0.03`  | target radius in m, in (0, 0.3] (the "small" ids: 0.02)       |
    | `gravity`     | **float**     | `0.0`   | g in m/s^2 along -z, in [0, 100]; 0: off, the O(3) task       |
    | `max_force`   | **float**     | `0.1`   | motor gear in N (a command of norm 1); must exceed 0.3 g      |
    | `render_mode` | **str, None** | `None`  | `None` or `"rgb_array"`                                       |
    | `width`       | **int**       | `320`   | rendered frame width (pixels)                                 |
    | `height`      | **int**       | `240`   | rendered frame height (pixels)                                |
    | `camera_id`   | **int, str**  | `0`     | MuJoCo camera for rendering (0: an oblique "fixed" view)      |

    ## Version History
    * v0: initial version; the arguments `gravity` and `max_force` and the gravity ids were added later,
      with defaults that leave the task without gravity exactly as it was (the same model).
    """

    def __init__(
        self,
        n_balls: int = 1,
        target_size: float = DEFAULT_TARGET_SIZE,
        gravity: float = 0.0,
        max_force: float = DEFAULT_MAX_FORCE,
        render_mode: str | None = None,
        width: int = 320,
        height: int = 240,
        camera_id: int | str = 0,
    ) -> None:
        n_balls, target_size = _check_params(n_balls, target_size)
        gravity, max_force = _check_gravity(gravity, max_force)
        physics = Physics.from_xml_string(*get_model_and_assets(n_balls, target_size, gravity, max_force))
        task = PointMass3D(n_balls, target_size, random=np.random.RandomState(0))
        super().__init__(
            physics, task, make_symmetry(n_balls, gravity), render_mode, width, height, camera_id
        )
        self.n_balls = n_balls
        self.target_size = target_size
        self.gravity = gravity
        self.max_force = max_force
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
