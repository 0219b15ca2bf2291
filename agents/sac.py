"""stable-baselines3 SAC behind the agents interface: the model-free third-party baseline.

SB3 owns the training loop (``model.learn`` in chunks with ``reset_num_timesteps=False``, so a chunk
continues the running episode). SB3 draws from the *global* torch / numpy / random RNGs; the adapter keeps
their states as part of the agent and swaps them in for each ``learn`` call and out again afterwards, so
that chunks, other agents and evaluation do not disturb each other and resuming from a checkpoint is exact.
"""

from __future__ import annotations

import dataclasses
import random
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
import torch

from agents import checkpoint, trainer
from agents.config import RunConfig, config_from_dict
from agents.params import param_counts

CHECKPOINT_FORMAT = 2  # 1: SB3's model zip and replay-buffer pickle (refused: reading them runs pickle)
#: The private attributes of stable-baselines3's SAC and of Gymnasium's TimeLimit that this adapter sets to
#: continue a saved or moved episode exactly: neither library offers a public way. pyproject pins both to
#: the tested range; tests/agents/test_pinned_internals.py fails naming any of them that changes.
SB3_INTERNALS = ("_last_obs", "_n_updates", "_episode_num")
GYMNASIUM_INTERNALS = ("TimeLimit._elapsed_steps",)
# The arrays of SB3's ReplayBuffer (and of its subclasses); the first len(buffer) rows are saved.
_BUFFER_ARRAYS = ("observations", "next_observations", "actions", "rewards", "dones", "timeouts")


@dataclass
class SACConfig(RunConfig):
    """SB3 SAC's hyperparameters (defaults: SB3's own); every field can be overridden by name."""

    PRESET_FAMILY: ClassVar[str] = "sac"  # its presets: agents.presets' "sac" overrides

    action_repeat: int = 1  # SAC acts every environment step (recorded; only 1 is supported)
    learning_rate: float = 3e-4  # Adam learning rate of actor, critics and entropy coefficient
    buffer_size: int = 1_000_000  # transitions the replay buffer holds
    learning_starts: int = 100  # env steps of uniform random actions before learning starts
    batch_size: int = 256  # transitions per gradient step
    tau: float = 0.005  # soft (Polyak) update rate of the target critics
    gamma: float = 0.99  # discount factor
    train_freq: int = 1  # env steps between training rounds
    gradient_steps: int = 1  # gradient steps per training round
    ent_coef: str = "auto"  # entropy coefficient: "auto" (learned), "auto_0.1" (learned, from 0.1) or a number
    target_entropy: str = "auto"  # entropy target of the learned coefficient: "auto" (-act_dim) or a number
    net_arch: str = "256,256"  # hidden sizes of actor and critics
    log_every: int = 0  # also log every log_every env steps (0: only at episode ends)
    augment: str = ""  # replay augmentation by a group of the env's symmetry ("auto": its default); "" off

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


def _buffer_state(buf: Any) -> dict[str, Any]:
    """An SB3 replay buffer's filled rows and position, as tensors and plain data."""
    n = buf.size()
    state: dict[str, Any] = {"pos": int(buf.pos), "full": bool(buf.full)}
    for name in _BUFFER_ARRAYS:
        state[name] = torch.from_numpy(np.array(getattr(buf, name)[:n]))
    return state


def _load_buffer_state(buf: Any, state: dict[str, Any]) -> None:
    """Fill an empty SB3 replay buffer of the same config from :func:`_buffer_state`, checking every array."""
    _check_names("replay_buffer", state, ["pos", "full", *_BUFFER_ARRAYS])
    pos, full = state["pos"], state["full"]
    if type(pos) is not int or type(full) is not bool or not 0 <= pos < buf.buffer_size:
        raise ValueError(f"entry 'replay_buffer': pos={pos!r}, full={full!r} do not fit a buffer of "
                         f"{buf.buffer_size} rows")
    n = buf.buffer_size if full else pos
    for name in _BUFFER_ARRAYS:
        target, saved = getattr(buf, name), state[name]
        want = (n, *target.shape[1:])
        if type(saved) is not torch.Tensor or tuple(saved.shape) != want or saved.numpy().dtype != target.dtype:
            got = (f"{saved.dtype} {tuple(saved.shape)}" if type(saved) is torch.Tensor
                   else type(saved).__name__)
            raise ValueError(f"entry 'replay_buffer.{name}' is {got}, expected {target.dtype} {want}")
        target[:n] = saved.numpy()
    buf.pos, buf.full = pos, full


def _check_names(entry: str, got: Any, expected: Any) -> None:
    """Raise ValueError unless the checkpoint entry ``got`` is a dict with exactly the keys ``expected``."""
    if not isinstance(got, dict) or set(got) != set(expected):
        have = sorted(map(str, got)) if isinstance(got, dict) else type(got).__name__
        raise ValueError(f"entry '{entry}' holds {have}, expected {sorted(expected)}")


class SAC:
    """SB3 SAC with ``learn`` / ``act`` / ``evaluate`` / ``save`` / ``agents.load``."""

    config_class: ClassVar[type] = SACConfig
    CHECKPOINT_FORMAT: ClassVar[int] = CHECKPOINT_FORMAT
    # The entries of a checkpoint (see ``save``) and their types, checked before any of them is used.
    CHECKPOINT_ENTRIES: ClassVar[dict[str, Any]] = {
        "algo": str, "format": int, "config": dict, "sb3_state_dicts": dict, "sb3_tensors": dict,
        "counters": dict, "replay_buffer": dict, "episode": dict, "rng": dict, "action_space_rng": dict,
    }
    # Entries a checkpoint may lack (written since they were added): the env to make for agents.load(path).
    CHECKPOINT_OPTIONAL: ClassVar[dict[str, Any]] = {"env": dict}

    def __init__(self, env: gym.Env, config: SACConfig) -> None:
        if not isinstance(config, SACConfig):
            raise ValueError(f"config must be a SACConfig, got {type(config).__name__}")
        config.validate()
        self.config = dataclasses.replace(config)  # the agent's own: resolving "auto" never changes the caller's
        self.obs_dim, self.act_dim = trainer.check_spaces(env)
        self._max_episode_steps = trainer.max_episode_steps(env)
        self._env_entry = checkpoint.env_entry(env)  # how agents.load(path) makes this env again
        self._link = trainer.EnvLink()  # the env SB3 trains in, as training left it
        self._episode: dict[str, Any] = {"obs": None, "rewards": [], "env_rng_state": None, "env_snapshot": None}
        caller = _global_rng_state()
        try:
            self.model = self._new_model(env)
            self._rng = _global_rng_state()  # the model's RNG stream (SB3 seeded the globals)
        finally:
            _set_global_rng_state(caller)
        self._link.bind(env)

    def _new_model(self, env: gym.Env) -> Any:
        from stable_baselines3 import SAC as SB3SAC

        c = self.config
        model = SB3SAC(
            "MlpPolicy", env, learning_rate=c.learning_rate, buffer_size=c.buffer_size,
            learning_starts=c.learning_starts, batch_size=c.batch_size, tau=c.tau, gamma=c.gamma,
            train_freq=c.train_freq, gradient_steps=c.gradient_steps, ent_coef=c._number_or_auto("ent_coef"),
            target_entropy=c._number_or_auto("target_entropy"),
            policy_kwargs={"net_arch": c.hidden_sizes()}, seed=c.seed, device=c.device, verbose=0,
            **self._replay_buffer_args(env),
        )
        if c.augment:  # as the buffer resolved it ("auto" -> a name)
            self.config = dataclasses.replace(c, augment=model.replay_buffer.group)
        return model

    def _replay_buffer_args(self, env: gym.Env) -> dict[str, Any]:
        """SB3's replay buffer arguments: the augmenting buffer with ``config.augment``, else SB3's default."""
        c = self.config
        if not c.augment:
            return {}
        from agents.augmented_replay import AugmentedReplayBuffer
        from agents.group_choice import require_symmetry

        sym = require_symmetry(getattr(env.unwrapped, "symmetry", None), self.obs_dim, self.act_dim,
                               f"augment={c.augment!r}")
        return {"replay_buffer_class": AugmentedReplayBuffer,
                "replay_buffer_kwargs": {"symmetry": sym, "group": c.augment}}

    @property
    def env_steps(self) -> int:
        """Environment steps trained so far."""
        return int(self.model.num_timesteps)

    def _vec_inner(self) -> gym.Env:
        return self.model.get_env().envs[0]  # Monitor(TimeLimit(...(env)))

    def _attach(self, env: gym.Env) -> None:
        """Point SB3 at ``env`` and, if it is not the env training left, restore the running episode."""
        if self._link.is_current(env):
            return
        from stable_baselines3.common.monitor import Monitor

        self.model.set_env(env, force_reset=False)
        inner = self._vec_inner()
        ep = self._episode
        if ep["obs"] is not None:
            inner.reset(options={"state": ep["obs"].numpy()})
            trainer.restore_env_snapshot(inner, ep["env_snapshot"])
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
        self._link.bind(env)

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
            "env_snapshot": None if last is None else trainer.env_snapshot(env),  # exact resume: obs is float32
        }

    def act(self, obs: Any, eval_mode: bool = True, first_step: bool = False) -> np.ndarray:
        """The policy's action: its mean in eval mode, else a sample (from the caller's global RNG)."""
        a, _ = self.model.predict(np.asarray(obs, dtype=np.float32), deterministic=eval_mode)
        return np.asarray(a, dtype=np.float32)

    def probe_policy(self, seed: int) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
        """The deterministic policy (its mean action) as ``policy(obs, rho_act)`` for
        ``gmdp_envs.policy_equivariance(noise_frame=True)``; it has no noise, so ``rho_act`` and ``seed``
        are unused, and it draws from no RNG."""
        return lambda obs, rho_act: self.act(obs, eval_mode=True)

    def evaluate(self, env: gym.Env, n_episodes: int, seed: int) -> list[float]:
        """Returns of ``n_episodes`` full episodes with the deterministic policy (env seeds seed, seed+1, ...)."""
        return trainer.evaluate(env, lambda obs, first: self.act(obs, eval_mode=True), n_episodes, seed,
                                max_steps=self._max_episode_steps, link=self._link)

    def param_counts(self) -> dict[str, int]:
        """Trainable parameters of the actor and the twin critic (targets excluded), and their total."""
        return param_counts({"actor": self.model.policy.actor, "critic": self.model.policy.critic})

    def save(self, path: str | Path) -> None:
        """Save networks, optimizers, entropy coefficient, counters, replay buffer, running episode and RNG
        states atomically, as tensors and plain data (loading rebuilds the SB3 model and fills them in)."""
        import agents

        from stable_baselines3.common.save_util import recursive_getattr

        m = self.model
        variables = self._entropy_tensors()
        checkpoint.write({
            "algo": agents.algo_name(type(self)), "format": CHECKPOINT_FORMAT,
            "config": dataclasses.asdict(self.config),
            "sb3_state_dicts": m.get_parameters(),
            "sb3_tensors": {name: recursive_getattr(m, name).detach().clone() for name in variables},
            "counters": {"num_timesteps": int(m.num_timesteps), "n_updates": int(m._n_updates),
                         "episode_num": int(m._episode_num)},
            "replay_buffer": _buffer_state(m.replay_buffer),
            "episode": self._episode, "rng": self._rng,
            "action_space_rng": m.action_space.np_random.bit_generator.state,
            "env": self._env_entry,
        }, path)

    def _entropy_tensors(self) -> tuple[str, ...]:
        """The model's entropy-coefficient tensor, which no state dict holds: ``log_ent_coef`` when it is
        learned (``ent_coef="auto..."``), else the fixed ``ent_coef_tensor`` (SB3 SAC's public attributes)."""
        return ("log_ent_coef",) if self.model.ent_coef_optimizer is not None else ("ent_coef_tensor",)

    @classmethod
    def _from_checkpoint(cls, ckpt: dict[str, Any], env: gym.Env) -> SAC:
        """Rebuild an agent from a checkpoint dict whose layout ``agents.load`` has checked: a new SB3 model
        from the config and ``env``, filled in with the saved tensors (no SB3 zip or pickle is read)."""
        from stable_baselines3.common.save_util import recursive_getattr

        agent = cls(env, config_from_dict(SACConfig, ckpt["config"]))
        m = agent.model
        names, variables = list(m.get_parameters()), agent._entropy_tensors()
        _check_names("sb3_state_dicts", ckpt["sb3_state_dicts"], names)
        _check_names("sb3_tensors", ckpt["sb3_tensors"], variables)
        m.set_parameters(ckpt["sb3_state_dicts"], exact_match=True, device=m.device)
        with torch.no_grad():
            for name in variables:
                target, saved = recursive_getattr(m, name), ckpt["sb3_tensors"][name]
                if saved.shape != target.shape:
                    raise ValueError(f"entry 'sb3_tensors.{name}' has shape {tuple(saved.shape)}, "
                                     f"expected {tuple(target.shape)}")
                target.copy_(saved)  # in place: the entropy optimizer holds this very tensor
        cnt = checkpoint.check_counters(ckpt["counters"], "counters", ("num_timesteps", "n_updates", "episode_num"))
        m.num_timesteps, m._n_updates = int(cnt["num_timesteps"]), int(cnt["n_updates"])
        m._episode_num = int(cnt["episode_num"])
        _load_buffer_state(m.replay_buffer, ckpt["replay_buffer"])
        buf = m.replay_buffer  # one transition per timestep (one env): the buffer's rows follow the counter
        if buf.pos != m.num_timesteps % buf.buffer_size or buf.full != (m.num_timesteps >= buf.buffer_size):
            raise ValueError(f"entry 'replay_buffer': pos={buf.pos}, full={buf.full} do not fit num_timesteps "
                             f"{m.num_timesteps:,} in a buffer of {buf.buffer_size:,} rows")
        checkpoint.check_bit_generator_state(ckpt["action_space_rng"], "action_space_rng")
        m.action_space.np_random.bit_generator.state = ckpt["action_space_rng"]
        _check_names("episode", ckpt["episode"], agent._episode)
        ep = ckpt["episode"]
        checkpoint.check_bit_generator_state(ep["env_rng_state"], "episode.env_rng_state")
        if ep["obs"] is not None and (type(ep["obs"]) is not torch.Tensor or tuple(ep["obs"].shape) != (agent.obs_dim,)):
            raise ValueError(f"entry 'episode.obs' is {getattr(ep['obs'], 'shape', type(ep['obs']).__name__)}, "
                             f"expected a tensor of shape ({agent.obs_dim},)")
        caller = _global_rng_state()
        try:
            _set_global_rng_state(ckpt["rng"])  # a damaged RNG state fails here, not in a later learn()
        finally:
            _set_global_rng_state(caller)
        agent._episode = ckpt["episode"]
        agent._rng = ckpt["rng"]
        agent._link.stale = True  # the next learn() restores the saved episode into its env
        return agent

    def __repr__(self) -> str:
        return f"SAC(preset={self.config.preset!r}, env_steps={self.env_steps})"
