"""gmdp_envs: Gymnasium tasks with a declared, numerically tested Euclidean symmetry (Geometric MDPs).

Importing this package registers every task with Gymnasium::

    import gymnasium as gym, gmdp_envs
    env = gym.make("GMDP/PointMass3D-5ball-v0")
    print(env.unwrapped.symmetry)      # group, observation and action fields

| id                                     | exact group | task                                                 |
|----------------------------------------|-------------|------------------------------------------------------|
| GMDP/PointMass2D-v0                    | D4          | dm_control point_mass easy                           |
| GMDP/Reacher-easy-v0                   | O(2)        | dm_control reacher easy                              |
| GMDP/Reacher-hard-v0                   | O(2)        | dm_control reacher hard                              |
| GMDP/Reacher-easy-tilted-v0            | D1          | reacher easy, its plane tilted 10 deg                |
| GMDP/PointMass3D-{1,2,3,5}ball-v0      | O(3)        | N balls in 3D, target 0.03                           |
| GMDP/PointMass3D-1ball-small-v0        | O(3)        | 1 ball in 3D, target 0.02                            |
| GMDP/PointMass3D-1ball-gravity-v0      | C_inf_v     | 1 ball, gravity 9.81 along -z, 6 N motors            |
| GMDP/PointMass3D-1ball-gravity-mild-v0 | C_inf_v     | 1 ball, gravity 1.0 along -z, 6 N motors             |
| GMDP/PointMass3D-v0                    | O(3)        | parametric: n_balls, target_size, gravity, max_force |

For any agent: ``symmetry.group_matrices(name)`` (a :class:`GroupMatrices`: stacked representation
matrices and batched transforms, e.g. for replay augmentation) and :func:`policy_equivariance` (how far a
policy is from equivariant); :func:`symmetry_gap` measures how far a task's dynamics and reward are from
symmetric under each element of a group (0 for its exact symmetries).

Each env class's docstring has Gymnasium's sections (spaces with their field and representation
tables, rewards, starting state, episode end, arguments, version history).

The env modules (and dm_control/MuJoCo) load only when an env is made; this package never
imports torch or escnn. Importing it chooses MuJoCo's GL backend (``MUJOCO_GL``) on a headless
machine where none is set, because dm_control reads it once, on its own import (`gmdp_envs._headless`).
"""

from __future__ import annotations

from gymnasium.envs.registration import register, registry

from gmdp_envs._headless import choose_gl_backend

choose_gl_backend()  # before any env module imports dm_control


from gmdp_envs.equivariance_probe import EquivarianceGap, policy_equivariance, probed_elements
from gmdp_envs.group_matrices import GroupMatrices
from gmdp_envs.point_groups import FiniteGroup, finite_group
from gmdp_envs.symmetry import KINDS, Field, GeometricSymmetry, make_fields
from gmdp_envs.task_symmetry import SymmetryGap, symmetry_gap

__all__ = [
    "DM_CONTROL_SUITE_TASKS",
    "ENV_IDS",
    "PARAMETRIC_ENV_IDS",
    "KINDS",
    "EquivarianceGap",
    "Field",
    "FiniteGroup",
    "GeometricSymmetry",
    "GroupMatrices",
    "SymmetryGap",
    "finite_group",
    "make_fields",
    "policy_equivariance",
    "probed_elements",
    "symmetry_gap",
]

_MAX_EPISODE_STEPS = 1000

# id -> (entry point, kwargs) of every fixed id.
_FIXED: dict[str, tuple[str, dict]] = {
    "GMDP/PointMass2D-v0": ("gmdp_envs.point_mass_2d:PointMass2DEnv", {}),
    "GMDP/Reacher-easy-v0": ("gmdp_envs.reacher:ReacherEnv", {"task": "easy"}),
    "GMDP/Reacher-hard-v0": ("gmdp_envs.reacher:ReacherEnv", {"task": "hard"}),
    **{
        f"GMDP/PointMass3D-{n}ball-v0": ("gmdp_envs.point_mass_3d:PointMass3DEnv", {"n_balls": n})
        for n in (1, 2, 3, 5)
    },
    "GMDP/PointMass3D-1ball-small-v0": (
        "gmdp_envs.point_mass_3d:PointMass3DEnv",
        {"n_balls": 1, "target_size": 0.02},
    ),
    # Gravity along -z breaks O(3) to C_inf_v; 6 N motors (point_mass_3d.GRAVITY_MAX_FORCE) hold the ball up.
    "GMDP/PointMass3D-1ball-gravity-v0": (
        "gmdp_envs.point_mass_3d:PointMass3DEnv",
        {"n_balls": 1, "gravity": 9.81, "max_force": 6.0},
    ),
    "GMDP/PointMass3D-1ball-gravity-mild-v0": (
        "gmdp_envs.point_mass_3d:PointMass3DEnv",
        {"n_balls": 1, "gravity": 1.0, "max_force": 6.0},
    ),
    "GMDP/Reacher-easy-tilted-v0": ("gmdp_envs.reacher:ReacherEnv", {"task": "easy", "tilt": 10.0}),
}
_PARAMETRIC: dict[str, tuple[str, dict]] = {
    "GMDP/PointMass3D-v0": ("gmdp_envs.point_mass_3d:PointMass3DEnv", {}),
}

#: The ids that are dm_control suite tasks, with their (domain, task) in `dm_control.suite.load`.
DM_CONTROL_SUITE_TASKS: dict[str, tuple[str, str]] = {
    "GMDP/PointMass2D-v0": ("point_mass", "easy"),
    "GMDP/Reacher-easy-v0": ("reacher", "easy"),
    "GMDP/Reacher-hard-v0": ("reacher", "hard"),
}
#: The registered fixed ids (each makes one specific task).
ENV_IDS: tuple[str, ...] = tuple(_FIXED)
#: Ids that take task parameters as `gym.make` kwargs (`n_balls`, `target_size`, `gravity`, `max_force`).
PARAMETRIC_ENV_IDS: tuple[str, ...] = tuple(_PARAMETRIC)

for _id, (_entry, _kwargs) in {**_FIXED, **_PARAMETRIC}.items():
    if _id not in registry:  # re-import (e.g. importlib.reload) must not warn about re-registering
        register(
            id=_id,
            entry_point=_entry,
            kwargs=_kwargs,
            max_episode_steps=_MAX_EPISODE_STEPS,
        )
