"""The TD-MPC agent (Hansen, Wang, Su, ICML 2022, v1): planning, the TOLD update, its checkpoint.

The env loop, evaluation and exact-resume bookkeeping are :mod:`agents.trainer`'s (``self.trainer``);
this class supplies the trainer's hooks (the action of a training step, what a transition triggers).

Subclasses (the equivariant agent) override only:

- ``_build_components()`` -> dict of the six TOLD components (see ``agents.tdmpc.networks``);
- ``_build_action_geometry()`` -> the ``ActionGeometry`` used by the policy and the planner;
- optionally ``_act_transforms()`` -> (K, A, A) matrices with which every planning candidate is also
  evaluated (g-augmentation), or None.

All randomness is drawn from torch Generators owned by the agent: ``_gen`` (training: seed actions,
replay sampling and its augmentation, the policy noise of the update, planning noise) and ``_act_gen``
(calls of ``act`` from outside, so that they never disturb training). ``evaluate`` uses a generator made
from its ``seed``, ``probe_policy`` another one.
"""

from __future__ import annotations

import copy
import dataclasses
import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from agents import checkpoint, trainer
from agents.config import config_from_dict
from agents.group_choice import AUGMENT_CONSEQUENCE, require_symmetry, resolve_group
from agents.params import param_counts
from agents.tdmpc.action_space import ActionGeometry, BoxGeometry
from agents.tdmpc.buffer import EpisodeReplayBuffer
from agents.tdmpc.compiled import CompiledFn
from agents.tdmpc.config import TDMPCConfig
from agents.tdmpc.networks import COMPONENTS, TOLD, build_components
from agents.tdmpc.planner import PlanNoise, estimate_value, linear_schedule, num_pi_trajs, plan

CHECKPOINT_FORMAT = 1
logger = logging.getLogger(__name__)


class TDMPC:
    """TD-MPC behind :class:`agents.interface.Agent` (learn / act / evaluate / save, ``agents.load``); its env
    loop is ``self.trainer`` (:class:`agents.trainer.Trainer`), driven through the ``Learner`` hooks below."""

    config_class: ClassVar[type] = TDMPCConfig
    CHECKPOINT_FORMAT: ClassVar[int] = CHECKPOINT_FORMAT
    # The entries of a checkpoint (see ``_state``) and their types, checked before any of them is used.
    CHECKPOINT_ENTRIES: ClassVar[dict[str, Any]] = {
        "algo": str, "format": int, "config": dict, "env_id": (str, type(None)), "model": dict,
        "model_target": dict, "optim": dict, "pi_optim": dict, "buffer": dict, "counters": dict,
        "episode": dict, "rng": dict,
    }
    # Entries a checkpoint may lack (written since they were added): the env to make for agents.load(path).
    CHECKPOINT_OPTIONAL: ClassVar[dict[str, Any]] = {"env": dict}

    def __init__(self, env: gym.Env, config: TDMPCConfig) -> None:
        if not isinstance(config, self.config_class):
            raise ValueError(f"config must be a {self.config_class.__name__}, got {type(config).__name__}")
        config.validate()
        self.config = dataclasses.replace(config)  # the agent's own: resolving "auto" never changes the caller's
        self.device = torch.device(config.device)
        self.obs_dim, self.act_dim = trainer.check_spaces(env)
        self.env_spec_id = getattr(getattr(env, "spec", None), "id", None)
        self._env_entry = checkpoint.env_entry(env)  # how agents.load(path) makes this env again
        self.symmetry = getattr(env.unwrapped, "symmetry", None)

        # Initialize the networks from the seed without touching torch's global RNG for the caller.
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(config.seed)
            self.geometry = self._build_action_geometry()
            self.model = TOLD(self._build_components(), self.geometry).to(self.device)
        self.model_target = copy.deepcopy(self.model)
        self.model_target.requires_grad_(False)
        self.model.eval()
        self.model_target.eval()
        # foreach: one multi-tensor kernel per step instead of a Python loop over parameters (same math).
        self.optim = torch.optim.Adam(self.model.parameters(), lr=config.lr, foreach=True)
        self.pi_optim = torch.optim.Adam(self.model.components["pi"].parameters(), lr=config.lr, foreach=True)
        self.buffer = EpisodeReplayBuffer(self.obs_dim, self.act_dim, config.horizon, config.max_buffer_size,
                                          config.per_alpha, config.per_beta, config.per_eps,
                                          augment=self._augmentation())

        seeds = np.random.SeedSequence(config.seed).generate_state(2, dtype=np.uint64)
        self._gen = torch.Generator().manual_seed(int(seeds[0]))
        self._act_gen = torch.Generator().manual_seed(int(seeds[1]))

        self.trainer = trainer.Trainer(env, config.action_repeat, config.seed)  # env loop, counters, episode
        self.n_updates = 0
        self._prev_mean: torch.Tensor | None = None  # the planner's warm start in the training episode
        self._act_prev_mean: torch.Tensor | None = None  # ... and in calls of act
        self._last_metrics: dict[str, float] = {}

        # The hot paths: the eager functions, or (compile=True) the same functions under torch.compile.
        self._value_fn: Callable[..., Tensor] = estimate_value
        self._targets_fn, self._losses_fn, self._pi_loss_fn = self._targets, self._told_losses, self._pi_loss
        self.compiled: dict[str, CompiledFn] = {}
        if config.compile:
            self._compile()

    def _augmentation(self) -> Any:
        """The group matrices replay sequences are augmented with (``config.augment``), or None.

        Resolves the group (``"auto"``, the inexact-group warning) and records the resolved name in the
        agent's config.
        """
        c = self.config
        if not c.augment:
            return None
        sym = require_symmetry(self.symmetry, self.obs_dim, self.act_dim, f"augment={c.augment!r}")
        self.config = dataclasses.replace(c, augment=resolve_group(sym, c.augment, consequence=AUGMENT_CONSEQUENCE))
        return sym.group_matrices(self.config.augment)

    # ----------------------------------------------------------------- seams for the equivariant agent
    def _build_components(self) -> dict[str, nn.Module]:
        """The six TOLD components (plain MLPs here), built from ``self.config``."""
        c = self.config
        return build_components(self.obs_dim, self.act_dim, c.enc_dim, c.mlp_dim, c.latent_dim)

    def _build_action_geometry(self) -> ActionGeometry:
        """TD-MPC's per-coordinate action geometry."""
        return BoxGeometry(self.act_dim)

    def _act_transforms(self) -> torch.Tensor | None:
        """Matrices (K, A, A) with which every planning candidate is also evaluated; None: no augmentation."""
        return None

    def _compile_unsupported(self) -> str | None:
        """Why this agent's networks cannot be compiled (it then runs eager), or None."""
        return None

    # ----------------------------------------------------------------- torch.compile (config.compile)
    def _compile(self) -> None:
        """Route the hot paths through torch.compile (see agents/tdmpc/compiled.py), or log why not."""
        reason = self._compile_unsupported()
        if reason:
            logger.warning("compile=True: %s; running eager", reason)
            return
        c = self.config
        self.compiled = {
            # one graph per planning horizon (any of 1..horizon; a run uses horizon_schedule_init..horizon)
            "value": CompiledFn(estimate_value.__wrapped__, "value", max_graphs=c.horizon),
            "targets": CompiledFn(self._targets, "targets", max_graphs=1),
            "losses": CompiledFn(self._told_losses, "losses", max_graphs=1),
            "pi_loss": CompiledFn(self._pi_loss, "pi_loss", max_graphs=1),
        }
        self._value_fn = self.compiled["value"]
        self._targets_fn, self._losses_fn = self.compiled["targets"], self.compiled["losses"]
        self._pi_loss_fn = self.compiled["pi_loss"]

    def compile_stats(self) -> dict[str, dict[str, float]]:
        """Graphs compiled so far and the wall time of the calls that compiled them, per hot path and in total.

        ``{"value": {"graphs": 5, "seconds": 181.2}, ..., "total": {...}}``; empty when not compiled.
        """
        if not self.compiled:
            return {}
        out = {k: {"graphs": len(f.graphs), "seconds": f.seconds} for k, f in self.compiled.items()}
        out["total"] = {"graphs": sum(v["graphs"] for v in out.values()), "seconds": sum(v["seconds"] for v in out.values())}
        return out

    # ----------------------------------------------------------------- schedules and planning
    def horizon_now(self) -> int:
        """Planning horizon at the current agent step (TD-MPC's horizon schedule)."""
        c = self.config
        return int(min(c.horizon, linear_schedule(c.horizon_schedule_init, c.horizon, c.horizon_schedule_steps,
                                                  self.agent_steps)))

    def std_floor_now(self) -> float:
        """Lower clamp of the planner's std at the current agent step (TD-MPC's std schedule)."""
        c = self.config
        return linear_schedule(c.std_schedule_init, c.min_std, c.std_schedule_steps, self.agent_steps)

    def _obs_tensor(self, obs: Any) -> torch.Tensor:
        return torch.as_tensor(np.asarray(obs, dtype=np.float32), device=self.device)

    def _draw_noise(self, gen: torch.Generator, horizon: int | None = None) -> PlanNoise:
        """The noise of one plan at ``horizon`` (default: the schedule's current one), drawn from ``gen``."""
        c = self.config
        return PlanNoise.draw(c.iterations, horizon or self.horizon_now(), c.num_samples,
                              num_pi_trajs(c.mixture_coef, c.num_samples), self.act_dim, gen)

    def _plan(self, obs: Any, eval_mode: bool, prev_mean: torch.Tensor | None,
              gen: torch.Generator | PlanNoise, horizon: int | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """One call of the planner with noise drawn from ``gen`` (or given): (action on CPU, new mean).

        ``horizon``: plan this far instead of the schedule's current horizon (benchmarks compile every one).
        """
        c = self.config
        H, P = horizon or self.horizon_now(), num_pi_trajs(c.mixture_coef, c.num_samples)
        transforms = self._act_transforms()
        noise = self._draw_noise(gen, H) if isinstance(gen, torch.Generator) else gen
        if self.device.type != "cpu":
            noise = PlanNoise(*(t.to(self.device) for t in dataclasses.astuple(noise)))
        result = plan(
            self.model, self._obs_tensor(obs), noise, horizon=H, std_floor=self.std_floor_now(),
            iterations=c.iterations, num_samples=c.num_samples, num_elites=c.num_elites, num_pi=P,
            temperature=c.temperature, momentum=c.momentum, min_std=c.min_std, max_std=c.max_std,
            discount=c.discount, noise_clip=c.noise_clip, prev_mean=prev_mean, eval_mode=eval_mode,
            act_transforms=transforms, value_fn=self._value_fn,
        )
        return result.action.cpu(), result.mean

    def act(self, obs: Any, eval_mode: bool = True, first_step: bool = False) -> np.ndarray:
        """Plan an action for ``obs`` (uniform random while seeding, if not eval_mode).

        Uses its own generator and warm-start mean, so calling it never changes training.
        ``first_step=True`` starts a new episode (no warm start).
        """
        if not eval_mode and self.agent_steps < self.config.seed_steps:
            return (torch.rand(self.act_dim, generator=self._act_gen) * 2 - 1).numpy()
        a, self._act_prev_mean = self._plan(obs, eval_mode, None if first_step else self._act_prev_mean,
                                            self._act_gen)
        return a.numpy()

    def probe_policy(self, seed: int) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
        """The eval-mode planner with its randomness fixed, for ``gmdp_envs.policy_equivariance(noise_frame=True)``.

        ``policy(obs, rho_act)`` plans from ``obs`` (no warm start) with one draw of planning noise made from
        ``seed``, every action-shaped entry mapped by ``rho_act`` (A, A). It draws nothing from the agent's
        generators and changes none of its state: probing changes neither training nor evaluation.
        """
        noise = self._probe_noise(seed)

        def policy(obs: np.ndarray, rho_act: np.ndarray) -> np.ndarray:
            rho = torch.tensor(np.asarray(rho_act, dtype=np.float32))
            return self._plan(obs, True, None, noise.map_actions(rho))[0].numpy()

        return policy

    def _probe_noise(self, seed: int) -> PlanNoise:
        """The one draw of planning noise that :meth:`probe_policy` makes from ``seed`` (own generator)."""
        gen = torch.Generator().manual_seed(int(np.random.SeedSequence([int(seed), 2]).generate_state(1)[0]))
        return self._draw_noise(gen)

    # ----------------------------------------------------------------- the TD-MPC update
    @torch.no_grad()
    def _td_target(self, next_obs: torch.Tensor, reward: torch.Tensor, terminated: torch.Tensor,
                   pi_noise: torch.Tensor) -> torch.Tensor:
        """r + gamma * min(Q1', Q2')(z', pi(z')) with the online encoder and policy, target Qs."""
        c = self.config
        next_z = self.model.h(next_obs)
        a = self.model.pi(next_z, c.min_std, pi_noise, c.noise_clip)
        q1, q2 = self.model_target.Q(next_z, a)
        return reward + c.discount * (1.0 - terminated) * torch.min(q1, q2)

    def update(self) -> dict[str, float]:
        """One TD-MPC update: TOLD losses over a horizon-H latent rollout (rho^t weighted), then pi, then EMA.

        Only the latent rollout z_{t+1} = d(z_t, a_t) is sequential; the reward and Q heads and all targets
        are evaluated for every t in one batched call each (the same values as TD-MPC's per-t loop, with
        fewer, larger matmuls).
        """
        c = self.config
        H, B, A = c.horizon, c.batch_size, self.act_dim
        batch = self.buffer.sample(B, self._gen)
        dev = self.device
        obs, a, r = batch["obs"].to(dev), batch["action"].to(dev), batch["reward"].to(dev)  # a: (H,B,A) r: (H,B,1)
        next_obs, terminated = batch["next_obs"].to(dev), batch["terminated"].to(dev)
        weights = batch["weights"].to(dev)
        td_noise = torch.randn(H, B, A, generator=self._gen).to(dev)
        pi_noise = torch.randn(H + 1, B, A, generator=self._gen).to(dev)

        next_z, td_target = self._targets_fn(next_obs, r, terminated, td_noise)
        self.optim.zero_grad(set_to_none=True)
        self.model.train()
        losses = self._losses_fn(obs, a, r, next_z, td_target, weights)
        (losses["weighted_loss"] / H).backward()  # TD-MPC scales the gradient by 1/H (a hook on the loss)
        grad_norm = torch.nn.utils.clip_grad_norm_(self.model.parameters(), c.grad_clip_norm)
        self.optim.step()
        self.buffer.update_priorities(batch["idxs"], losses["priority_loss"].clamp(max=1e4).detach())

        pi_loss = self._update_pi(torch.stack([z.detach() for z in losses["zs"]]), pi_noise)
        self.n_updates += 1
        if self.n_updates % c.update_freq == 0:
            self._ema_update()
        self.model.eval()
        return {
            "consistency_loss": losses["consistency_loss"].detach().mean().item(),
            "reward_loss": losses["reward_loss"].detach().mean().item(),
            "value_loss": losses["value_loss"].detach().mean().item(),
            "pi_loss": pi_loss,
            "total_loss": losses["total_loss"].detach().mean().item(),
            "weighted_loss": losses["weighted_loss"].detach().item(),
            "grad_norm": float(grad_norm),
        }

    def _targets(self, next_obs: Tensor, reward: Tensor, terminated: Tensor, td_noise: Tensor) -> tuple[Tensor, Tensor]:
        """The target encoder's latents (consistency) and the TD targets, for all t at once: (H, B, latent), (H, B, 1)."""
        H, B, A = td_noise.shape
        with torch.no_grad():
            flat_next_obs = next_obs.reshape(H * B, -1)
            next_z = self.model_target.h(flat_next_obs).reshape(H, B, -1)
            td_target = self._td_target(flat_next_obs, reward.reshape(H * B, 1), terminated.reshape(H * B, 1),
                                        td_noise.reshape(H * B, A)).reshape(H, B, 1)
        return next_z, td_target

    def _told_losses(self, obs: Tensor, a: Tensor, r: Tensor, next_z: Tensor, td_target: Tensor,
                     weights: Tensor) -> dict[str, Any]:
        """TOLD's losses over the latent rollout from ``obs`` (B, obs_dim) under actions ``a`` (H, B, A).

        Per sample (B, 1): ``consistency_loss``, ``reward_loss``, ``value_loss``, ``priority_loss`` (the
        new PER priorities) and ``total_loss``; ``weighted_loss`` (a scalar, importance-weighted); ``zs``,
        the latents z_0 .. z_H of the rollout.
        """
        c = self.config
        H, B, A = a.shape
        z = self.model.h(obs)
        zs = [z]  # z_0 .. z_H of the latent rollout
        for t in range(H):
            zs.append(self.model.components["dynamics"](zs[-1], a[t]))
        z_pred = torch.stack(zs[:-1]).reshape(H * B, -1)  # z_t, t < H: inputs of R and Q
        flat_a = a.reshape(H * B, A)
        reward_pred = self.model.components["reward"](z_pred, flat_a).reshape(H, B, 1)
        Q1, Q2 = (q.reshape(H, B, 1) for q in self.model.Q(z_pred, flat_a))

        rho = (c.rho ** torch.arange(H, dtype=torch.float32, device=obs.device)).reshape(H, 1, 1)
        consistency_loss = (rho * F.mse_loss(torch.stack(zs[1:]), next_z, reduction="none").mean(2, keepdim=True)).sum(0)
        reward_loss = (rho * F.mse_loss(reward_pred, r, reduction="none")).sum(0)  # (B, 1)
        value_loss = (rho * (F.mse_loss(Q1, td_target, reduction="none")
                             + F.mse_loss(Q2, td_target, reduction="none"))).sum(0)
        priority_loss = (rho * (F.l1_loss(Q1, td_target, reduction="none")
                                + F.l1_loss(Q2, td_target, reduction="none"))).sum(0)
        total_loss = (c.consistency_coef * consistency_loss.clamp(max=1e4)
                      + c.reward_coef * reward_loss.clamp(max=1e4)
                      + c.value_coef * value_loss.clamp(max=1e4))
        weighted_loss = (total_loss.squeeze(1) * weights).mean()
        return {"consistency_loss": consistency_loss, "reward_loss": reward_loss, "value_loss": value_loss,
                "priority_loss": priority_loss, "total_loss": total_loss, "weighted_loss": weighted_loss, "zs": zs}

    def _update_pi(self, zs: torch.Tensor, noise: torch.Tensor) -> float:
        """Policy update: maximize sum_t rho^t min Q(z_t, pi(z_t)) over the (detached) rollout, Q grads off.

        ``zs``: (H+1, B, latent) latents; ``noise``: (H+1, B, A) standard normal for the policy's sample.
        """
        c = self.config
        self.pi_optim.zero_grad(set_to_none=True)
        self.model.track_q_grad(False)
        pi_loss = self._pi_loss_fn(zs, noise)
        pi_loss.backward()
        torch.nn.utils.clip_grad_norm_(self.model.components["pi"].parameters(), c.grad_clip_norm)
        self.pi_optim.step()
        self.model.track_q_grad(True)
        return pi_loss.detach().item()

    def _pi_loss(self, zs: Tensor, noise: Tensor) -> Tensor:
        """-sum_t rho^t mean_b min Q(z_t, pi(z_t)) (call with the Q heads' gradients off)."""
        c = self.config
        T, B = zs.shape[0], zs.shape[1]
        flat_z = zs.reshape(T * B, -1)
        a = self.model.pi(flat_z, c.min_std, noise.reshape(T * B, -1), c.noise_clip)
        Q = torch.min(*self.model.Q(flat_z, a)).reshape(T, B)
        rho = c.rho ** torch.arange(T, dtype=Q.dtype, device=Q.device)
        return -(Q.mean(1) * rho).sum()

    @torch.no_grad()
    def _ema_update(self) -> None:
        """target <- (1 - tau) target + tau online, then refresh (escnn caches expanded weights in eval mode)."""
        torch._foreach_lerp_(list(self.model_target.parameters()), list(self.model.parameters()), self.config.tau)
        self.model_target.train()
        self.model_target.eval()

    # ----------------------------------------------------------------- the trainer's hooks
    @property
    def env_steps(self) -> int:
        """Environment steps trained so far (counting action repeat)."""
        return self.trainer.env_steps

    @property
    def agent_steps(self) -> int:
        """Agent steps trained so far (one plan each): the unit of ``seed_steps`` and the schedules."""
        return self.trainer.agent_steps

    def train_action(self, obs: np.ndarray, first: bool) -> np.ndarray:
        """The action of a training step: uniform random while seeding, else planned (warm-started in the episode)."""
        if first:
            self._prev_mean = None
        if self.agent_steps < self.config.seed_steps:
            a = torch.rand(self.act_dim, generator=self._gen) * 2 - 1
        else:
            a, self._prev_mean = self._plan(obs, False, None if first else self._prev_mean, self._gen)
        return a.numpy().astype(np.float32)

    def observe(self, obs: np.ndarray, action: np.ndarray, reward: float, next_obs: np.ndarray,
                terminated: bool, first: bool) -> list[dict[str, float]]:
        """Store the transition, then update once (``seed_updates`` times when seeding has just ended)."""
        c = self.config
        self.buffer.add(obs, action, reward, next_obs, terminated, first)
        if self.agent_steps < c.seed_steps or not self.buffer.can_sample():
            return []
        n = 1
        if self.agent_steps == c.seed_steps and c.seed_steps > 0:  # TD-MPC v1 pretrains once seeded
            n = c.seed_steps if c.seed_updates < 0 else max(c.seed_updates, 1)
        metrics = []
        for _ in range(n):
            self._last_metrics = self.update()
            metrics.append(self._last_metrics)
        return metrics

    def schedule_now(self) -> dict[str, float]:
        """The planning horizon and the planner's std floor at the current agent step."""
        return {"horizon": self.horizon_now(), "std_floor": self.std_floor_now()}

    def learn(self, env: gym.Env, n_env_steps: int, log: Callable[[dict], None] | None = None) -> None:
        """Train for ``n_env_steps`` more environment steps (whole agent steps: may overshoot by < action_repeat).

        Continues exactly where the last call (or the loaded checkpoint) stopped, also mid-episode.
        ``log`` receives a dict at every episode end and every ``log_every`` agent steps.
        """
        self.trainer.learn(env, n_env_steps, self, log, self.config.log_every)

    def evaluate(self, env: gym.Env, n_episodes: int, seed: int) -> list[float]:
        """Returns of ``n_episodes`` full episodes planned in eval mode (env reset seeds seed, seed+1, ...).

        Uses a generator made from ``seed`` and its own warm-start mean: training is not affected (if
        ``env`` is the training env, the next ``learn`` restores its episode first).
        """
        gen = torch.Generator().manual_seed(int(np.random.SeedSequence([int(seed), 1]).generate_state(1)[0]))
        prev_mean: torch.Tensor | None = None

        def policy(obs: np.ndarray, first: bool) -> np.ndarray:
            nonlocal prev_mean
            a, prev_mean = self._plan(obs, True, None if first else prev_mean, gen)
            return a.numpy().astype(np.float32)

        return trainer.evaluate(env, policy, n_episodes, seed, max_steps=self.trainer.max_episode_steps,
                                action_repeat=self.config.action_repeat, link=self.trainer.link)

    # ----------------------------------------------------------------- bookkeeping, save / load
    def param_counts(self) -> dict[str, int]:
        """Trainable parameters per TOLD component, and their total."""
        return param_counts({k: self.model.components[k] for k in COMPONENTS})

    def _state(self) -> dict[str, Any]:
        import agents

        return {
            "algo": agents.algo_name(type(self)),
            "format": CHECKPOINT_FORMAT,
            "config": dataclasses.asdict(self.config),
            "env_id": self.env_spec_id,
            "env": self._env_entry,
            "model": self.model.state_dict(),
            "model_target": self.model_target.state_dict(),
            "optim": self.optim.state_dict(),
            "pi_optim": self.pi_optim.state_dict(),
            "buffer": self.buffer.state_dict(),
            "counters": {**self.trainer.counters(), "n_updates": self.n_updates},
            "episode": {**self.trainer.episode(), "prev_mean": self._prev_mean,
                        "act_prev_mean": self._act_prev_mean},
            "rng": {"train": self._gen.get_state(), "act": self._act_gen.get_state()},
        }

    def save(self, path: str | Path) -> None:
        """Save the complete training state atomically (tensors and plain data only)."""
        checkpoint.write(self._state(), path)

    def _load_state(self, ckpt: dict[str, Any]) -> None:
        """Fill in a checkpoint whose layout ``agents.load`` has checked."""
        self.model.load_state_dict(ckpt["model"])
        self.model_target.load_state_dict(ckpt["model_target"])
        self.model_target.train()
        self.model_target.eval()
        self.model.eval()
        self.optim.load_state_dict(ckpt["optim"])
        self.pi_optim.load_state_dict(ckpt["pi_optim"])
        self.buffer.load_state_dict(ckpt["buffer"])
        ep = ckpt["episode"]
        self.trainer.load(ckpt["counters"], ep)  # the next learn() restores the env's episode and RNG
        n_updates = ckpt["counters"].get("n_updates")
        if type(n_updates) is not int or n_updates < 0:
            raise ValueError(f"entry 'counters.n_updates' is {n_updates!r}, expected an integer >= 0")
        self.n_updates = n_updates
        for key in ("prev_mean", "act_prev_mean"):  # the planner's warm start: (horizon, act_dim)
            m = ep.get(key)
            if m is not None and (type(m) is not torch.Tensor or m.ndim != 2 or m.shape[1] != self.act_dim):
                raise ValueError(f"entry 'episode.{key}' is {getattr(m, 'shape', type(m).__name__)}, expected "
                                 f"a tensor of shape (horizon, {self.act_dim})")
        to_dev = (lambda t: None if t is None else t.to(self.device))
        self._prev_mean, self._act_prev_mean = to_dev(ep["prev_mean"]), to_dev(ep["act_prev_mean"])
        self._gen.set_state(ckpt["rng"]["train"])
        self._act_gen.set_state(ckpt["rng"]["act"])

    @classmethod
    def _from_checkpoint(cls, ckpt: dict[str, Any], env: gym.Env) -> TDMPC:
        """Rebuild an agent from a checkpoint dict (used by ``agents.load``)."""
        agent = cls(env, config_from_dict(cls.config_class, ckpt["config"]))
        agent._load_state(ckpt)
        return agent

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(preset={self.config.preset!r}, env_steps={self.env_steps}, "
                f"params={self.param_counts()['total']})")

