"""One Gymnasium environment over a dm_control physics and task.

`DMControlTaskEnv` steps a dm_control `base.Task` on its `mujoco.Physics` exactly as
`dm_control.rl.control.Environment.step` does (``before_step``, ``physics.step``, ``after_step``,
``get_reward``), so rewards and dynamics are dm_control's, but it skips the `TimeStep` and
`OrderedDict` machinery (and shimmy's Dict conversion) on the hot path: a subclass encodes the
observation straight from the physics into one flat float32 vector whose fields are described by
the env's `GeometricSymmetry`.

Subclasses implement three small hooks:

* ``_observe()``: the flat observation of the current physics state;
* ``_set_state(state)``: write a validated observation back into the physics (called inside
  ``physics.reset_context()``, so everything else starts from MuJoCo's reset values);
* ``_check_state(state)`` (optional): extra validation, e.g. unit (cos, sin) pairs.
"""

from __future__ import annotations

from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from dm_control import mujoco as dm_mujoco
from dm_control.suite import base
from gymnasium import spaces

from gmdp_envs.symmetry import GeometricSymmetry

__all__ = ["DMControlTaskEnv", "CONTROL_TIMESTEP", "EPISODE_STEPS"]

#: Control timestep of every GMDP task (s); one env step is one control step.
CONTROL_TIMESTEP = 0.02
#: Episode length in control steps (dm_control's 20 s time limit); applied by `gym.make`.
EPISODE_STEPS = 1000


class DMControlTaskEnv(gym.Env[np.ndarray, np.ndarray]):
    """A Gymnasium env that runs a dm_control task on its physics without dm_env overhead.

    The env never terminates or truncates by itself (dm_control tasks have no termination);
    the 1000-step limit comes from the `TimeLimit` wrapper that `gym.make` adds.

    Args:
        physics: the dm_control physics of the task.
        task: the dm_control task (its ``random`` is reseeded from ``self.np_random`` on reset).
        symmetry: the observation/action fields and exact symmetry group of the task.
        render_mode: ``None`` or ``"rgb_array"``.
        width, height: size of rendered frames in pixels. With ``render_mode="rgb_array"`` the model's
            offscreen framebuffer is enlarged to fit them if needed (it is made at the first render).
        camera_id: MuJoCo camera used by `render` (index or name).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}
    #: Bounds of one step's reward (dm_control's rewards lie in [0, 1]): with the 1000-step limit, returns
    #: lie in [0, 1000], and gmdp-bench scores them as return / 1000.
    reward_range = (0.0, 1.0)

    def __init__(
        self,
        physics: dm_mujoco.Physics,
        task: base.Task,
        symmetry: GeometricSymmetry,
        render_mode: str | None = None,
        width: int = 320,
        height: int = 240,
        camera_id: int | str = 0,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode={render_mode!r} is not supported; allowed: None or 'rgb_array'"
            )
        if int(width) <= 0 or int(height) <= 0:
            raise ValueError(f"width and height must be positive, got width={width}, height={height}")
        self._physics = physics
        self._task = task
        self.symmetry = symmetry
        self.render_mode = render_mode
        self._width = int(width)
        self._height = int(height)
        self._camera_id = camera_id
        if render_mode is not None:
            # MuJoCo renders offscreen into a framebuffer of the model's <global offwidth/offheight> (640 x 480
            # by default) and refuses larger frames; dm_control builds it at the first render, from these.
            vis = physics.model.vis.global_
            vis.offwidth, vis.offheight = max(vis.offwidth, self._width), max(vis.offheight, self._height)
        timestep = float(physics.model.opt.timestep)
        n_sub = CONTROL_TIMESTEP / timestep
        if abs(n_sub - round(n_sub)) > 1e-8:
            raise ValueError(f"physics timestep {timestep} does not divide the control timestep")
        self._n_sub_steps = int(round(n_sub))
        self._obs_dim = symmetry.obs_dim
        self._act_dim = symmetry.act_dim
        if physics.model.nu != self._act_dim:
            raise ValueError(
                f"the model has {physics.model.nu} actuators but the symmetry declares "
                f"{self._act_dim} action entries"
            )
        self.observation_space = spaces.Box(-np.inf, np.inf, (self._obs_dim,), np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (self._act_dim,), np.float32)

    # --- properties ---------------------------------------------------------------------
    @property
    def physics(self) -> dm_mujoco.Physics:
        """The dm_control physics (read it, but reset through `reset`)."""
        return self._physics

    @property
    def task(self) -> base.Task:
        """The dm_control task whose rewards this env returns."""
        return self._task

    @property
    def dt(self) -> float:
        """Control timestep in seconds."""
        return CONTROL_TIMESTEP

    # --- gymnasium API ------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode: random (from ``self.np_random``) or at ``options["state"]``.

        ``options={"state": obs}`` starts at exactly the state that observation encodes and draws
        nothing from ``self.np_random`` (so restoring a saved RNG state and a saved observation, in
        either order, resumes identically). A random reset reseeds the dm_control task's
        `RandomState` with one draw from ``self.np_random`` and runs the task's own
        ``initialize_episode``, so the initial-state distribution is dm_control's.
        """
        super().reset(seed=seed)
        state = None
        if options:
            unknown = set(options) - {"state"}
            if unknown:
                raise ValueError(f"unknown reset option(s) {sorted(unknown)}; allowed: ['state']")
            state = options.get("state")
        if state is None:
            self._task.random.seed(int(self.np_random.integers(0, 2**32)))
            with self._physics.reset_context():
                self._task.initialize_episode(self._physics)
        else:
            checked = self._validate_state(state)
            with self._physics.reset_context():
                self._set_state(checked)
        return self._observe(), {}

    def step(
        self, action: np.ndarray
    ) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        """Apply ``action`` for one control step; same order of calls as dm_control's step."""
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (self._act_dim,):
            raise ValueError(f"action must have shape ({self._act_dim},), got shape {tuple(a.shape)}")
        if not np.isfinite(a).all():
            raise ValueError(f"action must be finite, got {a.tolist()}")
        physics = self._physics
        self._task.before_step(a, physics)
        physics.step(self._n_sub_steps)
        self._task.after_step(physics)
        reward = float(self._task.get_reward(physics))
        return self._observe(), reward, False, False, {}

    def render(self) -> np.ndarray | None:
        """An (height, width, 3) uint8 frame when ``render_mode == "rgb_array"``, else None."""
        if self.render_mode is None:
            gym.logger.warn("render() called with render_mode=None; pass render_mode='rgb_array'")
            return None
        return self._physics.render(
            height=self._height, width=self._width, camera_id=self._camera_id
        )

    # --- exact checkpoints -------------------------------------------------------------
    # The observation is float32 while MuJoCo runs in float64: an agent that must resume a run
    # bit-identically saves this snapshot beside the observation.
    def get_snapshot(self) -> dict[str, np.ndarray]:
        """The simulator's exact state: physics state, solver warm start, task-side model values."""
        physics = self._physics
        snap = {
            "physics": physics.get_state().copy(),
            "qacc_warmstart": physics.data.qacc_warmstart.copy(),
        }
        snap.update({k: np.array(v, copy=True) for k, v in self._task_snapshot().items()})
        return snap

    def set_snapshot(self, snapshot: dict[str, np.ndarray]) -> np.ndarray:
        """Continue from a `get_snapshot` of this task exactly; returns the observation there."""
        expected = set(self.get_snapshot())
        if set(snapshot) != expected:
            raise ValueError(f"snapshot keys {sorted(snapshot)} do not match this env's {sorted(expected)}")
        physics = self._physics
        with physics.reset_context():
            physics.set_state(np.asarray(snapshot["physics"], dtype=np.float64))
            self._set_task_snapshot(snapshot)
        physics.data.qacc_warmstart[:] = snapshot["qacc_warmstart"]
        return self._observe()

    def _task_snapshot(self) -> dict[str, np.ndarray]:
        """Task state that lives in the model rather than in the physics state (e.g. a target)."""
        return {}

    def _set_task_snapshot(self, snapshot: dict[str, np.ndarray]) -> None:
        """Write back what `_task_snapshot` returned (inside ``physics.reset_context()``)."""

    # --- helpers ------------------------------------------------------------------------
    def _validate_state(self, state: Any) -> np.ndarray:
        s = np.asarray(state, dtype=np.float64)
        if s.shape != (self._obs_dim,):
            raise ValueError(
                f"state must be an observation of shape ({self._obs_dim},), got shape {tuple(s.shape)}"
            )
        if not np.isfinite(s).all():
            raise ValueError("state must be finite, got NaN or inf entries")
        self._check_state(s)
        return s

    def _check_state(self, state: np.ndarray) -> None:
        """Extra validation of a state of the right shape; raise ValueError if invalid."""

    def _observe(self) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def _set_state(self, state: np.ndarray) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    @staticmethod
    def _check_unit(state: np.ndarray, i: int, name: str, tol: float = 1e-3) -> None:
        """Raise ValueError unless (state[i], state[i+1]) is a unit (cos, sin) pair to ``tol``."""
        norm = float(np.hypot(state[i], state[i + 1]))
        if abs(norm - 1.0) > tol:
            raise ValueError(
                f"state entries {i}:{i + 2} ({name}) must be a unit (cos, sin) pair to {tol}, "
                f"got norm {norm:.6f}"
            )
