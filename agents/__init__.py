"""Agents for Geometric MDPs behind one interface: ``make``, ``load``, ``learn``, ``act``, ``evaluate``, ``save``.

>>> import gymnasium as gym, gmdp_envs, agents
>>> env = gym.make("GMDP/PointMass2D-v0")
>>> agent = agents.make("tdmpc", env, preset="cpu", seed=0, batch_size=128)
>>> agent.learn(env, 10_000)            # 10k environment steps (counting action repeat)
>>> agent.save("ckpt.pt"); agent = agents.load("ckpt.pt", env)

Agent classes are imported lazily so that ``import agents`` stays cheap (no escnn / SB3 import).
Every agent class provides ``config_class`` (a dataclass), ``PRESETS`` (preset name -> override dict),
``__init__(env, config)`` and ``_from_checkpoint(ckpt, env)``.
"""

from __future__ import annotations

import importlib
from pathlib import Path
from typing import Any

import gymnasium as gym

from agents.config import field_names

ALGOS: tuple[str, ...] = ("tdmpc", "eq-tdmpc", "sac")
PRESETS: tuple[str, ...] = ("paper", "cpu", "demo", "smoke")

# name -> "module:Class"; imported only when used.
_REGISTRY: dict[str, str] = {
    "tdmpc": "agents.tdmpc.agent:TDMPC",
    "eq-tdmpc": "agents.equivariant.agent:EqTDMPC",
    "sac": "agents.sac:SAC",
}


def agent_class(name: str) -> type:
    """The agent class registered under ``name`` (imports its module)."""
    if name not in _REGISTRY:
        raise ValueError(f"unknown algo {name!r}; allowed: {', '.join(ALGOS)}")
    module, cls = _REGISTRY[name].split(":")
    return getattr(importlib.import_module(module), cls)


def algo_name(cls: type) -> str:
    """The registered name of an agent class (exact class match, so subclasses keep their own name)."""
    qual = f"{cls.__module__}:{cls.__name__}"
    for name, target in _REGISTRY.items():
        if target == qual:
            return name
    raise ValueError(f"agent class {qual} is not registered; registered: {', '.join(_REGISTRY.values())}")


def config_fields(name: str) -> list[str]:
    """Names of every config field of agent ``name`` (all of them can be overridden)."""
    return field_names(agent_class(name).config_class)


def make(name: str, env: gym.Env, preset: str = "cpu", seed: int = 0, **overrides: Any) -> Any:
    """Create agent ``name`` for ``env`` with ``preset`` and per-field ``overrides`` (strings are coerced).

    Raises ValueError for an unknown algo, preset or override name (listing the allowed ones).
    """
    from agents.config import resolve_config

    cls = agent_class(name)
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; allowed: {', '.join(PRESETS)}")
    if "seed" in overrides:
        raise ValueError("pass seed as make(..., seed=...), not as an override")
    config = resolve_config(cls.config_class, cls.PRESETS, preset, {**overrides, "seed": seed})
    return cls(env, config)


def load(path: str | Path, env: gym.Env) -> Any:
    """Load an agent saved with ``agent.save(path)``; training continues exactly where it stopped."""
    import torch

    ckpt = torch.load(Path(path), map_location="cpu", weights_only=True)
    if not isinstance(ckpt, dict) or "algo" not in ckpt:
        raise ValueError(f"{path}: not an agent checkpoint (no 'algo' entry)")
    return agent_class(ckpt["algo"])._from_checkpoint(ckpt, env)


__all__ = ["ALGOS", "PRESETS", "make", "load", "config_fields", "agent_class", "algo_name"]
