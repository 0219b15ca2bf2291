"""Agents for Geometric MDPs behind one interface: ``make``, ``load``, ``learn``, ``act``, ``evaluate``, ``save``.

>>> import gymnasium as gym, gmdp_envs, agents
>>> env = gym.make("GMDP/PointMass2D-v0")
>>> agent = agents.make("tdmpc", env, preset="cpu", seed=0, batch_size=128)
>>> agent.learn(env, 10_000)            # 10k environment steps (counting action repeat)
>>> agent.save("ckpt.pt"); agent = agents.load("ckpt.pt", env)   # or agents.load("ckpt.pt") to act / evaluate

Agent classes are imported lazily so that ``import agents`` stays cheap (no torch, escnn or SB3 import).
Every agent satisfies :class:`agents.interface.Agent` (a Protocol); every agent class provides
``config_class`` (a dataclass naming its ``PRESET_FAMILY`` in :mod:`agents.presets`), ``__init__(env, config)``,
``_from_checkpoint(ckpt, env)``, and the layout of its checkpoint: ``CHECKPOINT_FORMAT`` (an int, bumped
when the layout changes) and ``CHECKPOINT_ENTRIES`` (entry -> type).

Nothing here changes process-wide state (threads, denormals, the allocator): a training program opts in
to those with :func:`agents.runtime.configure`. Library messages go to :mod:`logging` (quiet by default).
"""

from __future__ import annotations

import importlib
from pathlib import Path
from typing import Any, Callable

import gymnasium as gym

from agents import presets
from agents.config import field_names
from agents.interface import Agent
from agents.presets import DEFAULT_PRESET

ALGOS: tuple[str, ...] = ("tdmpc", "eq-tdmpc", "sac", "tdmpc-aug", "sac-aug")
#: The preset names, in order (their records: :mod:`agents.presets`). ``DEFAULT_PRESET`` (``cpu``, sized
#: for a 2-core CPU) is what ``make`` and ``gmdp-bench run`` use unless told otherwise; ``paper`` holds the
#: published hyperparameters, the defaults of each config dataclass.
PRESETS: tuple[str, ...] = tuple(presets.PRESETS)

# name -> "module:Class"; imported only when used.
_REGISTRY: dict[str, str] = {
    "tdmpc": "agents.tdmpc.agent:TDMPC",
    "eq-tdmpc": "agents.equivariant.agent:EqTDMPC",
    "sac": "agents.sac:SAC",
}
# Variants: another algorithm with the config field that takes its group switched on ("auto" unless given).
_VARIANTS: dict[str, str] = {"tdmpc-aug": "tdmpc", "sac-aug": "sac"}
# The config field a group goes to (``NAME:GROUP`` on the command line).
_GROUP_FIELDS: dict[str, str] = {"eq-tdmpc": "group", "tdmpc-aug": "augment", "sac-aug": "augment"}
# Those that also take a continuous group (O3, SO3, O2, SO2): replay augmentation stacks every element of
# a finite group, so only eq-tdmpc (its vector backend) does.
_CONTINUOUS_GROUP_ALGOS: frozenset[str] = frozenset({"eq-tdmpc"})


# What restoring a checkpoint's entries raises when they do not fit the agent, the env or each other (torch's
# load_state_dict and RNG setters raise RuntimeError, the agents' own checks ValueError).
_RESTORE_ERRORS = (KeyError, IndexError, TypeError, ValueError, RuntimeError)


def _check_algo(name: str) -> None:
    if name not in ALGOS:
        raise ValueError(f"unknown algo {name!r}; allowed: {', '.join(ALGOS)}")


def agent_class(name: str) -> type:
    """The agent class registered under ``name`` (imports its module); a variant's is its algorithm's."""
    _check_algo(name)
    module, cls = _REGISTRY[_VARIANTS.get(name, name)].split(":")
    return getattr(importlib.import_module(module), cls)


def group_field(name: str) -> str | None:
    """The config field that takes the group of algo ``name`` (``eq-tdmpc``: group; ``*-aug``: augment), or None."""
    _check_algo(name)
    return _GROUP_FIELDS.get(name)


def takes_continuous_group(name: str) -> bool:
    """Whether algo ``name`` takes a continuous group (``eq-tdmpc``) besides the finite ones."""
    _check_algo(name)
    return name in _CONTINUOUS_GROUP_ALGOS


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


def make(name: str, env: gym.Env, preset: str = DEFAULT_PRESET, seed: int = 0, **overrides: Any) -> Agent:
    """Create agent ``name`` for ``env`` with ``preset`` (default :data:`DEFAULT_PRESET`) and per-field
    ``overrides`` (strings are coerced): :func:`make_config`, then the agent class on that config.

    ``tdmpc-aug`` and ``sac-aug`` are ``tdmpc`` and ``sac`` with replay augmentation: ``augment=<group>``,
    ``"auto"`` unless given (the saved agent is a ``tdmpc`` / ``sac`` with that field set).

    Raises ValueError for an unknown algo, preset or override name (listing the allowed ones).
    """
    return agent_class(name)(env, make_config(name, preset, seed, **overrides))


def make_config(name: str, preset: str = DEFAULT_PRESET, seed: int = 0, **overrides: Any) -> Any:
    """The validated config :func:`make` builds agent ``name`` from, without building anything (no env,
    no networks): the config dataclass's defaults, then ``preset``, then ``overrides`` (coerced). The one
    config resolver of the package; ``gmdp-bench`` checks a sweep's ``--set`` values with it.

    Raises ValueError for an unknown algo, preset or override name, or a value the config rejects.
    """
    from agents.config import resolve_config

    cls = agent_class(name)
    presets.get(preset)  # an unknown preset is named before the overrides are looked at
    if "seed" in overrides:
        raise ValueError("pass seed as make(..., seed=...), not as an override")
    if name in _VARIANTS:
        key = _GROUP_FIELDS[name]
        overrides = {**overrides, key: overrides.get(key, "auto")}
        if not overrides[key]:
            raise ValueError(f"{name} needs a group: give {key}=<group> or leave it out for 'auto'")
    config = resolve_config(cls.config_class, preset, {**overrides, "seed": seed})
    config.validate()
    return config


def load(path: str | Path, env: gym.Env | None = None, device: str | None = None, *,
         check: Callable[[dict[str, Any], Any], None] | None = None) -> Agent:
    """Load an agent saved with ``agent.save(path)``, with its complete training state.

    ``env``: the env to build the agent for; its next ``learn(env, ...)`` continues the saved episode in it
    exactly where training stopped. Without one (for acting and evaluation: ``evaluate`` takes its own env),
    the env the agent was saved with is made by its registered id and ``gym.make`` kwargs to read its spaces
    and symmetry, then closed; its id must be registered in this process (``import gmdp_envs`` for GMDP).
    ``device``: where the networks go (``"cpu"``, ``"cuda:0"``); None: the saved config's device.
    ``check``: called with the checked entries and the config they restore, before anything is built, to
    refuse a valid checkpoint that is not the one wanted (``gmdp-bench``: one of another run) with a
    CheckpointError.

    Loading runs no code from the file (see ``agents.checkpoint``). Raises FileNotFoundError for a missing
    file and ``agents.checkpoint.CheckpointError`` (a ValueError, one line naming the file) for a file that
    is unreadable, holds anything but tensors and plain data, non-finite numbers or tensors that are not
    dense, is not a checkpoint of the current layout, holds entries that do not fit its config and env
    (counters, buffer shapes, RNG states), or (without ``env``) names an env that cannot be made here.
    """
    from agents.checkpoint import CheckpointError, check_layout, make_saved_env, read

    ckpt = read(path)
    algo = ckpt.get("algo")
    if not isinstance(algo, str) or algo not in _REGISTRY:
        raise CheckpointError(f"{path}: not an agent checkpoint (its 'algo' entry is {algo!r}; "
                              f"allowed: {', '.join(ALGOS)})")
    cls = agent_class(algo)
    check_layout(ckpt, path, algo, cls.CHECKPOINT_FORMAT, cls.CHECKPOINT_ENTRIES,
                 getattr(cls, "CHECKPOINT_OPTIONAL", None))
    if device is not None:
        ckpt["config"] = {**ckpt["config"], "device": str(device)}  # checked with the rest of the config
    made = env is None
    if made:
        env = make_saved_env(ckpt, path)
    try:
        if check is not None:
            from agents.config import config_from_dict

            check(ckpt, config_from_dict(cls.config_class, ckpt["config"]))
        return cls._from_checkpoint(ckpt, env)
    except CheckpointError:
        raise
    # Entries of the right kinds that do not fit together (or the env): what restoring them raises. Any
    # other exception (escnn not installed, a bug) is not about the file and goes through as it is.
    except _RESTORE_ERRORS as e:
        what = " ".join(str(e).split())[:300]
        raise CheckpointError(f"{path}: cannot restore the {algo} agent from it ({type(e).__name__}: "
                              f"{what})") from e
    finally:
        if made:
            env.close()


__all__ = ["Agent", "ALGOS", "PRESETS", "DEFAULT_PRESET", "make", "make_config", "load", "config_fields",
           "agent_class", "algo_name", "group_field", "takes_continuous_group"]
