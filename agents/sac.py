"""stable-baselines3 SAC behind the agents interface: the model-free third-party baseline.

SB3 owns the training loop (``model.learn`` in chunks with ``reset_num_timesteps=False``, so a chunk
continues the running episode). SB3 draws from the *global* torch / numpy / random RNGs; the adapter keeps
their states as part of the agent and swaps them in for each ``learn`` call and out again afterwards, so
that chunks, other agents and evaluation do not disturb each other and resuming from a checkpoint is exact.
"""

from __future__ import annotations

import dataclasses
import io
import random
import time
import weakref
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
import torch

from agents import runtime
from agents.config import RunConfig, config_from_dict
from agents.tdmpc.agent import _atomic_torch_save, check_spaces, max_episode_steps

CHECKPOINT_FORMAT = 1


@dataclass
class SACConfig(RunConfig):
    """SB3 SAC's hyperparameters (defaults: SB3's own); every field can be overridden by name."""

    action_repeat: int = 1  # SAC acts every environment step (recorded; only 1 is supported)
    learning_rate: float = 3e-4
    buffer_size: int = 1_000_000
    learning_starts: int = 100
    batch_size: int = 256
    tau: float = 0.005
    gamma: float = 0.99
    train_freq: int = 1
    gradient_steps: int = 1
    ent_coef: str = "auto"  # "auto", "auto_0.1" or a number
    target_entropy: str = "auto"
    net_arch: str = "256,256"  # hidden sizes of actor and critics
    log_every: int = 0  # also log every log_every env steps (0: only at episode ends)

    def validate(self) -> None:
        """Raise ValueError for values SB3 cannot run with."""
        super().validate()
        if self.action_repeat != 1:
            raise ValueError(f"action_repeat must be 1 for sac, got {self.action_repeat}")
        for name in ["buffer_size", "batch_size", "train_freq"]:
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        for name in ["learning_starts", "log_every"]:
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        self.hidden_sizes()
        self._number_or_auto("ent_coef")
        self._number_or_auto("target_entropy")

    def hidden_sizes(self) -> list[int]:
        """``net_arch`` as a list of ints."""
        try:
            sizes = [int(x) for x in self.net_arch.split(",") if x.strip()]
        except ValueError:
            sizes = []
        if not sizes or min(sizes) < 1:
            raise ValueError(f"net_arch must be comma-separated positive ints like '256,256', got {self.net_arch!r}")
        return sizes

    def _number_or_auto(self, name: str) -> str | float:
        v = getattr(self, name)
        if v.startswith("auto"):
            return v
        try:
            return float(v)
        except ValueError:
            raise ValueError(f"{name} must be 'auto', 'auto_<init>' or a number, got {v!r}") from None


SAC_PRESETS: dict[str, dict[str, Any]] = {
    "paper": {},
    "cpu": {"net_arch": "128,128", "batch_size": 128, "num_threads": 1},
    "demo": {"net_arch": "128,128", "batch_size": 128, "num_threads": 1},  # presets are shared: as cpu
    "smoke": {"net_arch": "32,32", "batch_size": 32, "learning_starts": 50, "buffer_size": 20_000,
              "num_threads": 1},
}


def _find_wrapper(env: gym.Env, cls: type) -> gym.Env | None:
    e = env
    while True:
        if isinstance(e, cls):
            return e
        if not hasattr(e, "env"):
            return None
        e = e.env


def _global_rng_state() -> dict[str, Any]:
    np_state = np.random.get_state()
    return {
        "torch": torch.get_rng_state(),
        "numpy": {"key": torch.from_numpy(np_state[1].astype(np.int64)), "pos": int(np_state[2]),
                  "has_gauss": int(np_state[3]), "cached_gaussian": float(np_state[4])},
        "random": [list(random.getstate()[1]), random.getstate()[0], random.getstate()[2]],
    }


def _set_global_rng_state(state: dict[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    n = state["numpy"]
    np.random.set_state(("MT19937", n["key"].numpy().astype(np.uint32), n["pos"], n["has_gauss"],
                         n["cached_gaussian"]))
    r = state["random"]
    random.setstate((r[1], tuple(r[0]), r[2]))


class SAC:
    """SB3 SAC with ``learn`` / ``act`` / ``evaluate`` / ``save`` / ``agents.load``."""

    config_class: ClassVar[type] = SACConfig
    PRESETS: ClassVar[dict[str, dict[str, Any]]] = SAC_PRESETS

    def __init__(self, env: gym.Env, config: SACConfig, _build: bool = True) -> None:
        if not isinstance(config, SACConfig):
            raise ValueError(f"config must be a SACConfig, got {type(config).__name__}")
        config.validate()
        self.config = config
        runtime.configure(config.num_threads)
        self.obs_dim, self.act_dim = check_spaces(env)
        self._max_episode_steps = max_episode_steps(env)
        self._env_ref: Any = None
        self._needs_restore = False
        self._episode: dict[str, Any] = {"obs": None, "rewards": [], "env_rng_state": None}
        self.model: Any = None
        caller = _global_rng_state()
        try:
            if _build:
                self.model = self._new_model(env)
            self._rng = _global_rng_state()  # the model's RNG stream (SB3 seeded the globals)
        finally:
            _set_global_rng_state(caller)
        if _build:
            self._env_ref = weakref.ref(env)

    def _new_model(self, env: gym.Env) -> Any:
        from stable_baselines3 import SAC as SB3SAC

        c = self.config
        return SB3SAC(
            "MlpPolicy", env, learning_rate=c.learning_rate, buffer_size=c.buffer_size,
            learning_starts=c.learning_starts, batch_size=c.batch_size, tau=c.tau, gamma=c.gamma,
            train_freq=c.train_freq, gradient_steps=c.gradient_steps, ent_coef=c._number_or_auto("ent_coef"),
            target_entropy=c._number_or_auto("target_entropy"),
            policy_kwargs={"net_arch": c.hidden_sizes()}, seed=c.seed, device=c.device, verbose=0,
        )

    @property
    def env_steps(self) -> int:
        """Environment steps trained so far."""
        return int(self.model.num_timesteps)

    def _vec_inner(self) -> gym.Env:
        return self.model.get_env().envs[0]  # Monitor(TimeLimit(...(env)))

    def _attach(self, env: gym.Env) -> None:
        """Point SB3 at ``env`` and, if it is not the env training left, restore the running episode."""
        same = self._env_ref is not None and self._env_ref() is env
        if same and not self._needs_restore:
            return
        from stable_baselines3.common.monitor import Monitor

        self.model.set_env(env, force_reset=False)
        inner = self._vec_inner()
        ep = self._episode
        if ep["obs"] is not None:
            inner.reset(options={"state": ep["obs"].numpy()})
            limit = _find_wrapper(inner, gym.wrappers.TimeLimit)
            if limit is not None:
                limit._elapsed_steps = len(ep["rewards"])  # so that truncation comes at the same step
            mon = _find_wrapper(inner, Monitor)
            if mon is not None:
                mon.rewards = list(ep["rewards"])
            self.model._last_obs = ep["obs"].numpy()[None].astype(np.float32)
        else:
            self.model._last_obs = None  # SB3 resets at the start of the next learn
        if ep["env_rng_state"] is not None:
            env.unwrapped.np_random.bit_generator.state = ep["env_rng_state"]
        self._env_ref = weakref.ref(env)
        self._needs_restore = False

    def learn(self, env: gym.Env, n_env_steps: int, log: Callable[[dict], None] | None = None) -> None:
        """Train for ``n_env_steps`` more environment steps, continuing the running episode."""
        if n_env_steps < 0:
            raise ValueError(f"n_env_steps must be >= 0, got {n_env_steps}")
        if n_env_steps == 0:
            return
        from stable_baselines3.common.callbacks import BaseCallback
        from stable_baselines3.common.monitor import Monitor

        agent = self
        t0 = [time.perf_counter(), self.env_steps]

        class _Log(BaseCallback):
            def _row(self, extra: dict[str, Any]) -> None:
                now = time.perf_counter()
                row = {"env_step": agent.model.num_timesteps, **extra}
                row.update({k.split("/")[-1]: float(v) for k, v in agent.model.logger.name_to_value.items()
                            if k.startswith("train/")})
                row["steps_per_s"] = (agent.model.num_timesteps - t0[1]) / max(now - t0[0], 1e-9)
                t0[0], t0[1] = now, agent.model.num_timesteps
                if log is not None:
                    log(row)

            def _on_step(self) -> bool:
                for info in self.locals.get("infos", []):
                    if "episode" in info:
                        self._row({"episode_return": float(info["episode"]["r"]),
                                   "episode_length": int(info["episode"]["l"])})
                every = agent.config.log_every
                if every and agent.model.num_timesteps % every == 0:
                    self._row({})
                return True

        from stable_baselines3.common.logger import Logger

        # SB3's default logger makes a tempdir/SB3-<time> folder even when it writes nothing; this one has
        # no outputs (the callback above reads its values).
        self.model.set_logger(Logger(folder=None, output_formats=[]))
        caller = _global_rng_state()
        _set_global_rng_state(self._rng)
        try:
            self._attach(env)
            self.model.learn(total_timesteps=int(n_env_steps), callback=_Log(), reset_num_timesteps=False,
                             progress_bar=False)
            self._rng = _global_rng_state()
        finally:
            _set_global_rng_state(caller)
        # Remember the running episode (for save and for restoring into another env).
        inner = self._vec_inner()
        mon = _find_wrapper(inner, Monitor)
        last = self.model._last_obs
        self._episode = {
            "obs": None if last is None else torch.as_tensor(np.asarray(last[0], dtype=np.float32)),
            "rewards": [] if mon is None else [float(r) for r in mon.rewards],
            "env_rng_state": env.unwrapped.np_random.bit_generator.state,
        }

    def act(self, obs: Any, eval_mode: bool = True, first_step: bool = False) -> np.ndarray:
        """The policy's action: its mean in eval mode, else a sample (from the caller's global RNG)."""
        a, _ = self.model.predict(np.asarray(obs, dtype=np.float32), deterministic=eval_mode)
        return np.asarray(a, dtype=np.float32)

    def evaluate(self, env: gym.Env, n_episodes: int, seed: int) -> list[float]:
        """Returns of ``n_episodes`` full episodes with the deterministic policy (env seeds seed, seed+1, ...)."""
        if n_episodes < 1:
            raise ValueError(f"n_episodes must be >= 1, got {n_episodes}")
        if self._env_ref is not None and self._env_ref() is env:
            self._needs_restore = True
        returns = []
        for i in range(n_episodes):
            obs, _ = env.reset(seed=int(seed) + i)
            ret, steps, done = 0.0, 0, False
            while not done:
                obs, r, terminated, truncated, _ = env.step(self.act(obs, eval_mode=True))
                ret += float(r)
                steps += 1
                done = terminated or truncated or steps >= self._max_episode_steps
            returns.append(ret)
        return returns

    def param_counts(self) -> dict[str, int]:
        """Trainable parameters of the actor and the twin critic (targets excluded), and their total."""
        pol = self.model.policy
        counts = {"actor": sum(p.numel() for p in pol.actor.parameters()),
                  "critic": sum(p.numel() for p in pol.critic.parameters())}
        counts["total"] = counts["actor"] + counts["critic"]
        return counts

    def save(self, path: str | Path) -> None:
        """Save model, optimizers, replay buffer, running episode and RNG states atomically."""
        import agents

        model_io, buffer_io = io.BytesIO(), io.BytesIO()
        self.model.save(model_io)
        self.model.save_replay_buffer(buffer_io)
        as_tensor = (lambda b: torch.frombuffer(bytearray(b.getvalue()), dtype=torch.uint8))
        space_rng = self.model.action_space.np_random.bit_generator.state
        _atomic_torch_save({
            "algo": agents.algo_name(type(self)), "format": CHECKPOINT_FORMAT,
            "config": dataclasses.asdict(self.config), "sb3_model": as_tensor(model_io),
            "sb3_replay_buffer": as_tensor(buffer_io), "episode": self._episode, "rng": self._rng,
            "action_space_rng": space_rng,
        }, path)

    @classmethod
    def _from_checkpoint(cls, ckpt: dict[str, Any], env: gym.Env) -> SAC:
        """Rebuild an agent from a checkpoint dict (used by ``agents.load``)."""
        from stable_baselines3 import SAC as SB3SAC

        if ckpt.get("format") != CHECKPOINT_FORMAT:
            raise ValueError(f"checkpoint format {ckpt.get('format')!r} is not {CHECKPOINT_FORMAT}")
        agent = cls(env, config_from_dict(SACConfig, ckpt["config"]), _build=False)
        caller = _global_rng_state()
        try:
            model = SB3SAC.load(io.BytesIO(ckpt["sb3_model"].numpy().tobytes()), env=env,
                                device=agent.config.device, force_reset=False)
            model.load_replay_buffer(io.BytesIO(ckpt["sb3_replay_buffer"].numpy().tobytes()))
        finally:
            _set_global_rng_state(caller)
        model.action_space.np_random.bit_generator.state = ckpt["action_space_rng"]
        agent.model = model
        agent._episode = ckpt["episode"]
        agent._rng = ckpt["rng"]
        agent._needs_restore = True
        agent._env_ref = weakref.ref(env)
        return agent

    def __repr__(self) -> str:
        return f"SAC(preset={self.config.preset!r}, env_steps={self.env_steps})"
