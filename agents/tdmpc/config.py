"""TD-MPC configuration: defaults are the published TD-MPC v1 hyperparameters (Hansen, Wang, Su, ICML 2022).

Step units follow TD-MPC v1: ``seed_steps`` and the two schedules count *agent* steps (one plan, one
action held for ``action_repeat`` environment steps); everything reported (``agent.env_steps``, the
``n_env_steps`` of ``learn``) counts environment steps.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from agents.config import RunConfig


@dataclass
class TDMPCConfig(RunConfig):
    """Every field can be overridden by name (``agents.make("tdmpc", env, batch_size=256)``).

    ``compile``: run the planner's value estimate and the update's loss computations through
    ``torch.compile`` (inductor; on CPU it needs a C++ compiler, which ``make setup`` installs). Results equal
    eager ones to float32 rounding and the random streams are the same. A run compiles a fixed set of graphs
    on first use, once per process: one value graph per planning horizon the schedule reaches
    (``horizon_schedule_init`` .. ``horizon``) and one per update function (targets, TOLD losses, policy
    loss). At preset ``cpu`` that costs minutes of CPU time and makes each agent step cheaper afterwards
    (the compiled agent-step table of benchmarks/speed/README.md has both), so turn it on for long runs (a 100k-step run) and
    leave it off for short ones, tests and debugging. With the escnn backend eq-tdmpc stays eager (escnn's
    modules do not trace without graph breaks) and logs that.
    """

    PRESET_FAMILY: ClassVar[str] = "tdmpc"  # its presets: agents.presets' "tdmpc" overrides

    # environment interaction
    action_repeat: int = 4  # env steps each planned action is held for (one agent step)
    seed_steps: int = 5000  # agent steps of uniform random actions before planning
    seed_updates: int = -1  # updates done at once when seeding ends; -1: seed_steps (TD-MPC v1)
    discount: float = 0.99  # discount factor gamma of the TD targets and the planner's returns
    # planning (MPPI-weighted CEM)
    iterations: int = 6  # CEM iterations per plan
    num_samples: int = 512  # action sequences sampled from the planner's Gaussian per iteration
    num_elites: int = 64  # best candidates the planner's next mean and std are fitted to
    mixture_coef: float = 0.05  # fraction of num_samples drawn from the policy prior
    min_std: float = 0.05  # std of the policy prior's noise
    max_std: float = 2.0  # initial (and largest) std of the sampling distribution
    temperature: float = 0.5  # MPPI temperature of the elites' weights exp(temperature * (value - max))
    momentum: float = 0.1  # weight of the previous iteration's mean in the planner's new mean
    std_schedule_init: float = 0.5  # std floor: linear(init -> min_std) over std_schedule_steps
    std_schedule_steps: int = 25000  # agent steps of the std floor's schedule
    horizon_schedule_init: int = 1  # planning horizon: linear(init -> horizon) over horizon_schedule_steps
    horizon_schedule_steps: int = 25000  # agent steps of the horizon's schedule
    noise_clip: float = 0.3  # clip of the policy prior's noise (TruncatedNormal.sample(clip=0.3))
    # learning
    horizon: int = 5  # planning horizon and length of the latent rollout of each update
    batch_size: int = 512  # sequences per update
    max_buffer_size: int = 1_000_000  # transitions the replay buffer holds (oldest dropped first)
    lr: float = 1e-3  # Adam learning rate of the model and of the policy
    grad_clip_norm: float = 10.0  # max gradient norm of the model and of the policy updates
    consistency_coef: float = 2.0  # weight of the latent consistency loss
    reward_coef: float = 0.5  # weight of the reward loss
    value_coef: float = 0.1  # weight of the TD (value) loss
    rho: float = 0.5  # temporal weight rho^t of the losses at rollout step t
    per_alpha: float = 0.6  # prioritized replay: priority exponent
    per_beta: float = 0.4  # prioritized replay: importance-weight exponent
    per_eps: float = 1e-6  # prioritized replay: added to every priority
    augment: str = ""  # replay augmentation by a group of the env's symmetry ("auto": its default); "" off
    update_freq: int = 2  # EMA of the target every update_freq updates
    tau: float = 0.01  # EMA rate of the target network
    # architecture
    enc_dim: int = 256  # hidden width of the encoder
    mlp_dim: int = 512  # hidden width of dynamics, reward, Q and policy networks
    latent_dim: int = 50  # size of the latent state z
    # logging
    log_every: int = 0  # also log every log_every agent steps (0: only at episode ends)
    # speed
    compile: bool = False  # torch.compile the value estimate and the update's losses (see the class doc)

    def validate(self) -> None:
        """Raise ValueError for values the algorithm cannot run with."""
        super().validate()
        positive = ["action_repeat", "iterations", "num_samples", "num_elites", "horizon", "batch_size",
                    "max_buffer_size", "enc_dim", "mlp_dim", "latent_dim", "update_freq",
                    "horizon_schedule_init"]
        for name in positive:
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.num_elites > self.num_samples + int(self.mixture_coef * self.num_samples):
            raise ValueError(f"num_elites ({self.num_elites}) must be <= the number of candidates "
                             f"num_samples + mixture_coef*num_samples")
        for name in ["seed_steps", "log_every", "std_schedule_steps", "horizon_schedule_steps"]:
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        for name in ["discount", "rho", "tau", "mixture_coef", "momentum"]:
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        if self.max_buffer_size < 2 * self.horizon:
            raise ValueError(f"max_buffer_size ({self.max_buffer_size}) must be >= 2*horizon "
                             f"({2 * self.horizon}, from horizon={self.horizon})")
        if not isinstance(self.augment, str):
            raise ValueError(f"augment must be a group name, 'auto' or '' (off), got {self.augment!r}")
        if not 0.0 < self.min_std <= self.max_std:
            raise ValueError(f"need 0 < min_std <= max_std, got {self.min_std}, {self.max_std}")
        if self.compile:
            from agents.tdmpc.compiled import compile_support

            reason = compile_support()
            if reason:
                raise ValueError(reason)
