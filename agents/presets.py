"""The presets: one record per name, the one place each of their facts is written.

A record holds what an agent's config takes from the preset (overrides of the published defaults, per
config family) and the protocol of a run at that preset: its default length, evaluation cadence and
episodes. The agents resolve their configs from it (:func:`agents.config.resolve_config`), ``gmdp-bench``
takes its run defaults from it, ``make demo`` runs preset ``demo`` with those defaults, and the tests check
the docs' numbers against it. Plain data: importing this module imports nothing heavy.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, Mapping

__all__ = ["Preset", "PRESETS", "DEFAULT_PRESET", "FAMILIES", "get"]

#: The config families a record has overrides for: ``tdmpc`` (TDMPCConfig, and EqTDMPCConfig, whose
#: equivariance options keep their defaults at every preset) and ``sac`` (SACConfig). A config class names
#: its family in its ``PRESET_FAMILY``.
FAMILIES: tuple[str, ...] = ("tdmpc", "sac")


@dataclass(frozen=True)
class Preset:
    """One preset (``agents.presets.get("demo")``)."""

    name: str  # the name ``agents.make(..., preset=)`` and ``gmdp-bench run --preset`` take
    about: str  # what the preset is for, in one line
    agents: Mapping[str, Mapping[str, Any]]  # config family (FAMILIES) -> overrides of its published defaults
    steps: int  # env steps of a gmdp-bench run without --steps
    evals: int  # evaluations per run without --eval-every: one every ceil(steps / evals) env steps
    eval_episodes: int  # episodes per evaluation without --eval-episodes

    def __post_init__(self) -> None:
        if set(self.agents) != set(FAMILIES):
            raise ValueError(f"preset {self.name!r} has overrides for {sorted(self.agents)}, needs {list(FAMILIES)}")
        # Read-only: a caller cannot change a preset for everyone else in the process.
        object.__setattr__(self, "agents", MappingProxyType({k: MappingProxyType(dict(v))
                                                             for k, v in self.agents.items()}))

    def overrides(self, family: str) -> dict[str, Any]:
        """The config overrides of ``family`` (``"tdmpc"``, ``"sac"``), as a new dict."""
        if family not in self.agents:
            raise ValueError(f"unknown config family {family!r}; allowed: {', '.join(FAMILIES)}")
        return dict(self.agents[family])

    def eval_every(self, steps: int | None = None) -> int:
        """Env steps between evaluations of a run of ``steps`` (default: the preset's) without --eval-every."""
        return -(-(self.steps if steps is None else steps) // self.evals)


# SAC has no demo-sized network of its own: at demo it runs as at cpu.
_SAC_CPU = {"net_arch": "128,128", "batch_size": 128}

_RECORDS = (
    Preset("paper", "the published hyperparameters (each config dataclass's defaults)",
           {"tdmpc": {}, "sac": {}}, steps=500_000, evals=10, eval_episodes=10),
    # One agent step (plan + one update) stays near 50 ms on 2 CPU cores with one torch thread
    # (benchmarks/speed/agent_step.py measures it; threads are the process's: agents.runtime).
    Preset("cpu", "sized for a 2-core CPU: the default of agents.make and gmdp-bench run",
           {"tdmpc": {"enc_dim": 128, "mlp_dim": 128, "num_samples": 256, "num_elites": 32, "iterations": 4,
                      "batch_size": 128},
            "sac": _SAC_CPU},
           steps=100_000, evals=10, eval_episodes=5),
    # `make demo`: learns GMDP/Reacher-easy-v0 within its steps, in minutes on 2 cores. Small networks (64
    # wide: 32-wide tdmpc does not learn one of the two demo seeds within 18k env steps); 1,500 agent steps (6k
    # env steps at action repeat 4) of random actions (they reach the target for each of the 8 seeds checked;
    # on the point masses most seeds never do), then 1,500 updates on them at once; the horizon and noise
    # schedules run over the first 2,500 agent steps (10k env steps).
    Preset("demo", "make demo: learns GMDP/Reacher-easy-v0 in minutes on 2 cores",
           {"tdmpc": {"enc_dim": 64, "mlp_dim": 64, "latent_dim": 16, "num_samples": 64, "num_elites": 8,
                      "iterations": 3, "batch_size": 64, "seed_steps": 1500, "seed_updates": 1500,
                      "std_schedule_steps": 2500, "horizon_schedule_steps": 2500, "max_buffer_size": 100_000},
            "sac": _SAC_CPU},
           steps=15_000, evals=5, eval_episodes=2),
    # Tiny: tests and smoke sweeps (a 2000-env-step run takes seconds).
    Preset("smoke", "tiny: tests and smoke sweeps (a run takes seconds)",
           {"tdmpc": {"enc_dim": 32, "mlp_dim": 32, "latent_dim": 16, "num_samples": 32, "num_elites": 8,
                      "iterations": 2, "batch_size": 32, "seed_steps": 100, "seed_updates": 20,
                      "std_schedule_steps": 500, "horizon_schedule_steps": 500, "max_buffer_size": 100_000},
            "sac": {"net_arch": "32,32", "batch_size": 32, "learning_starts": 50, "buffer_size": 20_000}},
           steps=2_000, evals=10, eval_episodes=1),
)

#: Every preset by name, in the order the docs and ``gmdp-bench list`` show them.
PRESETS: Mapping[str, Preset] = MappingProxyType({p.name: p for p in _RECORDS})
#: The preset ``agents.make`` and ``gmdp-bench run`` use unless told otherwise.
DEFAULT_PRESET = "cpu"


def get(name: str) -> Preset:
    """The record of preset ``name``; a one-line ValueError naming the presets otherwise."""
    try:
        return PRESETS[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown preset {name!r}; allowed: {', '.join(PRESETS)}") from None
