"""The env side of training and evaluation: the env loop, the evaluation loop, exact-resume bookkeeping.

An algorithm (TD-MPC, eq-tdmpc) supplies the :class:`Learner` hooks: the action of a training step and
what it does with the transition (store it, update); :class:`Trainer` owns the counters, the running
episode and the bookkeeping that lets ``learn`` continue exactly where it stopped, also mid-episode and
in another env (a reloaded checkpoint). :func:`evaluate` is the one evaluation loop of every agent
(tdmpc, eq-tdmpc and SB3 SAC, whose training loop is SB3's own); SAC also uses :class:`EnvLink` and the
env snapshots. Nothing here draws random numbers: the algorithm's generators and the env's own RNG do.
"""

from __future__ import annotations

import time
import weakref
from collections.abc import Callable
from typing import Any, Protocol

import gymnasium as gym
import numpy as np
import torch
from torch import Tensor

__all__ = ["Learner", "Trainer", "EnvLink", "evaluate", "check_spaces", "max_episode_steps", "env_snapshot",
           "restore_env_snapshot"]

#: A policy as :func:`evaluate` calls it: ``policy(obs, first_step) -> action`` (float32, (A,)).
Policy = Callable[[np.ndarray, bool], np.ndarray]


def check_spaces(env: gym.Env) -> tuple[int, int]:
    """(obs_dim, act_dim) of a flat Box observation space and a Box(-1, 1) action space."""
    obs_space, act_space = env.observation_space, env.action_space
    if not isinstance(obs_space, gym.spaces.Box) or len(obs_space.shape) != 1:
        raise ValueError(f"observation space must be a flat Box, got {obs_space}")
    if not isinstance(act_space, gym.spaces.Box) or len(act_space.shape) != 1:
        raise ValueError(f"action space must be a flat Box, got {act_space}")
    if not (np.all(act_space.low == -1.0) and np.all(act_space.high == 1.0)):
        raise ValueError(f"action space must be Box(-1, 1) (rescale it with gymnasium's RescaleAction), got {act_space}")
    return int(obs_space.shape[0]), int(act_space.shape[0])


def max_episode_steps(env: gym.Env) -> int:
    """Episode length in environment steps (the env's spec, else dm_control's 1000)."""
    spec = getattr(env, "spec", None)
    n = getattr(spec, "max_episode_steps", None) if spec is not None else None
    return int(n) if n else 1000


def env_snapshot(env: gym.Env) -> dict[str, Tensor] | None:
    """The env's exact (float64) simulator state as tensors, if it offers one (``get_snapshot``), else None."""
    get = getattr(env.unwrapped, "get_snapshot", None)
    return None if get is None else {k: torch.as_tensor(v) for k, v in get().items()}


def restore_env_snapshot(env: gym.Env, snapshot: dict[str, Tensor] | None) -> None:
    """Put an :func:`env_snapshot` back (the float32 observation an episode is restored from rounds it)."""
    if snapshot is not None and hasattr(env.unwrapped, "set_snapshot"):
        env.unwrapped.set_snapshot({k: v.numpy() for k, v in snapshot.items()})


class EnvLink:
    """The env that training last left as it was, and whether it still is.

    ``learn`` continues the running episode as it is only in that env, and only if nothing has used it
    since (an evaluation in it, or a checkpoint loaded into a new agent, marks it stale); otherwise the
    saved episode is put back into the env first.
    """

    def __init__(self) -> None:
        self._ref: weakref.ref | None = None
        self.stale = False  # the env must be restored before training continues in it

    def is_current(self, env: gym.Env) -> bool:
        """Whether ``env`` is the env training left, untouched since."""
        return self._ref is not None and self._ref() is env and not self.stale

    def bind(self, env: gym.Env) -> None:
        """Training continues in ``env`` as it is now."""
        self._ref, self.stale = weakref.ref(env), False

    def lend(self, env: gym.Env) -> None:
        """``env`` is used for something else (an evaluation): restore the episode before training in it."""
        if self._ref is not None and self._ref() is env:
            self.stale = True


def evaluate(env: gym.Env, policy: Policy, n_episodes: int, seed: int, *, max_steps: int,
             action_repeat: int = 1, link: EnvLink | None = None) -> list[float]:
    """Returns of ``n_episodes`` full episodes of ``policy`` (env reset seeds seed, seed+1, ...).

    Each action is held for ``action_repeat`` env steps; an episode ends when the env terminates or
    truncates, or after ``max_steps`` env steps. ``link``: the agent's :class:`EnvLink`, told that ``env``
    is used (so that a later ``learn`` in it restores its training episode first).
    """
    if n_episodes < 1:
        raise ValueError(f"n_episodes must be >= 1, got {n_episodes}")
    if link is not None:
        link.lend(env)
    returns = []
    for i in range(n_episodes):
        obs, _ = env.reset(seed=int(seed) + i)
        ep_step, ep_return, done, first = 0, 0.0, False, True
        while not done:
            a = policy(obs, first)
            first = False
            for _ in range(action_repeat):
                obs, r, terminated, truncated, _ = env.step(a)
                ep_return += float(r)
                ep_step += 1
                done = terminated or truncated or ep_step >= max_steps
                if done:
                    break
        returns.append(ep_return)
    return returns


class Learner(Protocol):
    """What :meth:`Trainer.learn` asks of an algorithm."""

    n_updates: int  # updates done so far (logged with every row)

    def train_action(self, obs: np.ndarray, first: bool) -> np.ndarray:
        """The action (float32, (A,)) of the training step from ``obs``; ``first``: the episode's first step."""

    def observe(self, obs: np.ndarray, action: np.ndarray, reward: float, next_obs: np.ndarray,
                terminated: bool, first: bool) -> list[dict[str, float]]:
        """Take in one transition (called after the step is counted); the metrics of each update it did."""

    def schedule_now(self) -> dict[str, float]:
        """The algorithm's schedules at the current step (logged after the update metrics)."""


class Trainer:
    """The env loop of an agent acting once per agent step (an action held ``action_repeat`` env steps).

    Owns the step counters, the running episode (its observation, length and return so far) and the env's
    RNG state at the end of the last ``learn``, which is what a checkpoint needs for an exact resume
    (:meth:`counters`, :meth:`episode`, :meth:`load`).
    """

    def __init__(self, env: gym.Env, action_repeat: int, seed: int) -> None:
        self.action_repeat = int(action_repeat)
        self.seed = int(seed)  # seeds the first reset of the first training episode
        self.max_episode_steps = max_episode_steps(env)
        self.obs_shape = tuple(env.observation_space.shape)
        self.env_steps = 0  # environment steps trained (counting action repeat)
        self.agent_steps = 0  # agent steps (one action each): the unit of an algorithm's schedules
        self.episode_index = 0  # training episodes finished
        # Current training episode: obs (None between episodes), env steps into it, return so far.
        self.obs: np.ndarray | None = None
        self.ep_step = 0
        self.ep_return = 0.0
        self.env_rng_state: dict | None = None  # the env's RNG when the last learn stopped
        self.env_snapshot: dict[str, Tensor] | None = None  # exact (float64) simulator state, if the env has one
        self.link = EnvLink()

    def attach(self, env: gym.Env) -> None:
        """Make ``env`` continue the saved episode if it is not the env training last left as it was."""
        if self.link.is_current(env):
            state = env.unwrapped.np_random.bit_generator.state
            if self.env_rng_state is None or state == self.env_rng_state:
                return
        if self.obs is not None:  # mid-episode: start the env at exactly the saved state
            env.reset(options={"state": self.obs})
            restore_env_snapshot(env, self.env_snapshot)
        if self.env_rng_state is not None:
            env.unwrapped.np_random.bit_generator.state = self.env_rng_state
        self.link.bind(env)

    def learn(self, env: gym.Env, n_env_steps: int, learner: Learner,
              log: Callable[[dict], None] | None = None, log_every: int = 0) -> None:
        """Train ``learner`` for ``n_env_steps`` more env steps (whole agent steps: may overshoot by less
        than ``action_repeat``), continuing exactly where the last call (or the loaded checkpoint) stopped.

        ``log`` receives a dict at every episode end and, if ``log_every``, every ``log_every`` agent steps:
        the counters, the episode's return and length (at its end), the mean of each update metric since
        the last row, the learner's schedules and the env steps per second.
        """
        if n_env_steps < 0:
            raise ValueError(f"n_env_steps must be >= 0, got {n_env_steps}")
        self.attach(env)
        target = self.env_steps + int(n_env_steps)
        t_last, steps_last = time.perf_counter(), self.env_steps
        sums: dict[str, float] = {}
        n_sums = 0

        def emit(extra: dict[str, Any]) -> None:
            nonlocal t_last, steps_last, sums, n_sums
            now = time.perf_counter()
            row: dict[str, Any] = {"env_step": self.env_steps, "agent_step": self.agent_steps,
                                   "n_updates": learner.n_updates, **extra}
            row.update({k: v / n_sums for k, v in sums.items()} if n_sums else {})
            row.update(learner.schedule_now())
            row["steps_per_s"] = (self.env_steps - steps_last) / max(now - t_last, 1e-9)
            t_last, steps_last, sums, n_sums = now, self.env_steps, {}, 0
            if log is not None:
                log(row)

        while self.env_steps < target:
            if self.obs is None:  # a new episode; only the very first reset is seeded
                obs, _ = env.reset(seed=self.seed if self.episode_index == 0 else None)
                self.obs = np.asarray(obs, dtype=np.float32)
                self.ep_step, self.ep_return = 0, 0.0
            obs, first = self.obs, self.ep_step == 0
            a = learner.train_action(obs, first)

            reward, terminated, truncated = 0.0, False, False
            for _ in range(self.action_repeat):
                next_obs, r, terminated, truncated, _ = env.step(a)
                reward += float(r)
                self.ep_step += 1
                self.env_steps += 1
                if terminated or truncated or self.ep_step >= self.max_episode_steps:
                    break
            next_obs = np.asarray(next_obs, dtype=np.float32)
            self.ep_return += reward
            self.agent_steps += 1
            for m in learner.observe(obs, a, reward, next_obs, bool(terminated), first):
                for k, v in m.items():
                    sums[k] = sums.get(k, 0.0) + v
                n_sums += 1

            if terminated or truncated or self.ep_step >= self.max_episode_steps:
                self.episode_index += 1
                emit({"episode_return": self.ep_return, "episode_length": self.ep_step})
                self.obs = None
            else:
                self.obs = next_obs
            if log_every and self.agent_steps % log_every == 0:
                emit({})
        self.env_rng_state = env.unwrapped.np_random.bit_generator.state
        self.link.bind(env)
        self.env_snapshot = None if self.obs is None else env_snapshot(env)

    # ----------------------------------------------------------------- checkpoint entries
    def counters(self) -> dict[str, int]:
        """The step counters, for a checkpoint's ``counters`` entry."""
        return {"env_steps": self.env_steps, "agent_steps": self.agent_steps, "episode_index": self.episode_index}

    def episode(self) -> dict[str, Any]:
        """The running episode and the env's RNG, for a checkpoint's ``episode`` entry (tensors, plain data)."""
        return {"obs": None if self.obs is None else torch.as_tensor(self.obs), "ep_step": self.ep_step,
                "ep_return": self.ep_return, "env_rng_state": self.env_rng_state, "env_snapshot": self.env_snapshot}

    def load(self, counters: dict[str, Any], episode: dict[str, Any]) -> None:
        """Restore :meth:`counters` and :meth:`episode`; the next ``learn`` puts the episode back into its env.

        Raises ValueError for values that do not fit together or this env, before anything is restored."""
        from agents.checkpoint import check_bit_generator_state, check_counters

        check_counters({k: counters.get(k) for k in ("env_steps", "agent_steps", "episode_index")},
                       "counters", ("env_steps", "agent_steps", "episode_index"))
        n, k = counters["env_steps"], counters["agent_steps"]
        if not k <= n <= k * self.action_repeat:  # each agent step takes 1 to action_repeat env steps
            raise ValueError(f"entry 'counters': env_steps {n:,} do not fit agent_steps {k:,} at action_repeat "
                             f"{self.action_repeat}")
        obs, ep_step = episode.get("obs"), episode.get("ep_step")
        if obs is not None and (type(obs) is not torch.Tensor or tuple(obs.shape) != self.obs_shape):
            raise ValueError(f"entry 'episode.obs' is {getattr(obs, 'shape', type(obs).__name__)}, expected a "
                             f"tensor of shape {self.obs_shape}")
        if type(ep_step) is not int or not 0 <= ep_step <= min(n, self.max_episode_steps):
            raise ValueError(f"entry 'episode.ep_step' is {ep_step!r}, expected an integer in [0, "
                             f"{min(n, self.max_episode_steps)}]")
        check_bit_generator_state(episode.get("env_rng_state"), "episode.env_rng_state")
        self.env_steps, self.agent_steps = int(counters["env_steps"]), int(counters["agent_steps"])
        self.episode_index = int(counters["episode_index"])
        self.obs = None if episode["obs"] is None else episode["obs"].numpy().astype(np.float32)
        self.ep_step, self.ep_return = int(episode["ep_step"]), float(episode["ep_return"])
        self.env_rng_state = episode["env_rng_state"]
        self.env_snapshot = episode.get("env_snapshot")
        self.link.stale = True
