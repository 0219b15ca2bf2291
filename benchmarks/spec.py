"""Parse and validate a sweep: algorithms (``eq-tdmpc:O``), envs, seeds, presets and ``--set`` overrides.

Everything here is checked before anything is written, so bad input costs nothing but one error line.

Rule for ``--set key=value`` (repeatable): the override goes to every selected algorithm whose config has
``key`` (``agents.config_fields``); algorithms without it run without it (and their run ids do not change).
A key that no selected algorithm has is an error. The value is converted to the field's declared type
by the agents package (int, float, bool, str, optional); a value that does not convert, e.g. a
non-numeric value for a float, or one the config rejects (a negative batch size), is an error. ``group``,
``augment``, ``seed`` and ``preset`` are not settable this way: use ``--algos eq-tdmpc:O`` / ``tdmpc-aug:O``,
``--seeds`` / ``--seed-list`` and ``--preset``.
"""

from __future__ import annotations

import importlib
import logging
import math
import os
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any, Mapping, Sequence

from benchmarks.run_naming import algo_label, run_id, variant_name

logger = logging.getLogger(__name__)

# Keys with their own flag; --set must not shadow them (the run id and the agent's seed would disagree).
RESERVED_KEYS = ("group", "augment", "seed", "preset")


class SpecError(ValueError):
    """Invalid sweep input; the message is one line meant for the user."""


@dataclass(frozen=True)
class AlgoSpec:
    """One ``--algos`` entry: algorithm name and optional symmetry group (``eq-tdmpc:O``, ``tdmpc-aug:O``)."""

    name: str
    group: str | None = None

    @property
    def text(self) -> str:
        """The entry as typed on the command line."""
        return f"{self.name}:{self.group}" if self.group else self.name


@dataclass(frozen=True)
class RunSpec:
    """Everything that defines one run of a sweep (picklable; sent to worker processes)."""

    algo: str
    group: str | None
    env: str
    seed: int
    preset: str
    overrides: Mapping[str, Any] = field(default_factory=dict)  # --set values this algo has (no group)
    steps: int = 2_000
    eval_every: int = 200
    eval_episodes: int = 1
    threads: int = 1  # torch threads of the run's worker (agents.runtime.configure), also its Ray num_cpus
    probe_states: int = 4  # states of each evaluation the equivariance probe uses (0: no probe)

    @property
    def label(self) -> str:
        """Algorithm variant name used in tables and plots."""
        return algo_label(self.algo, self.group, self.overrides)

    @property
    def run_id(self) -> str:
        """Folder name of the run (see :func:`benchmarks.run_naming.run_id`)."""
        return run_id(variant_name(self.algo, self.group), self.env, self.seed, self.preset, self.overrides)

    def agent_overrides(self) -> dict[str, Any]:
        """Keyword overrides for ``agents.make`` (the group goes to the algorithm's group field)."""
        ov = dict(self.overrides)
        if self.group is not None:
            ov[group_field(self.algo)] = self.group
        return ov


# --------------------------------------------------------------------------- registries (lazy imports)
def _agents():
    """Import ``agents`` lazily: it pulls in torch, which ``status``/``report`` do not need."""
    import agents

    return agents


def algo_names() -> tuple[str, ...]:
    """Algorithms known to ``agents.make``."""
    return tuple(_agents().ALGOS)


def preset_names() -> tuple[str, ...]:
    """Presets known to ``agents.make``."""
    return tuple(_agents().PRESETS)


def preset_record(name: str) -> Any:
    """The record of preset ``name`` (:mod:`agents.presets`): a run's default steps, eval cadence and
    episodes come from it (``--steps``, ``--eval-every``, ``--eval-episodes`` override them)."""
    from agents import presets

    try:
        return presets.get(name)
    except ValueError as e:
        raise SpecError(str(e)) from None


def group_field(algo: str) -> str | None:
    """The config field that takes ``algo``'s group (``eq-tdmpc``: group, ``*-aug``: augment), or None."""
    return _agents().group_field(algo)


@lru_cache(maxsize=None)
def config_fields(algo: str) -> tuple[str, ...]:
    """Config field names of ``algo`` (a SpecError if the algorithm's module cannot be imported)."""
    try:
        return tuple(_agents().config_fields(algo))
    except ImportError as e:
        raise SpecError(f"algorithm {algo!r} is not available here: {e}") from None


def env_ids() -> tuple[str, ...]:
    """The suite's registered fixed env ids."""
    import gmdp_envs

    return tuple(gmdp_envs.ENV_IDS)


def ensure_env_registered(env_id: str) -> None:
    """Import the module of a ``module:EnvId`` id (Gymnasium's convention) and ``gmdp_envs``."""
    import gmdp_envs  # noqa: F401  (registers the suite)

    if ":" in env_id:
        mod = env_id.split(":", 1)[0]
        try:
            importlib.import_module(mod)
        except ImportError as e:
            raise SpecError(f"unknown env {env_id!r}: cannot import module {mod!r} ({e})") from None


def _registered_id(env_id: str) -> str:
    return env_id.split(":", 1)[1] if ":" in env_id else env_id


@lru_cache(maxsize=None)
def env_info(env_id: str) -> dict[str, Any]:
    """Dims, exact group and available groups of an env (builds it once; cached)."""
    import gymnasium as gym

    ensure_env_registered(env_id)
    if _registered_id(env_id) not in gym.registry:
        raise SpecError(f"unknown env {env_id!r}; known: {', '.join(env_ids())}")
    env = gym.make(env_id)
    try:
        info: dict[str, Any] = {
            "id": env_id,
            "obs_dim": int(env.observation_space.shape[0]),
            "act_dim": int(env.action_space.shape[0]),
            "max_episode_steps": env.spec.max_episode_steps if env.spec else None,
        }
        sym = getattr(env.unwrapped, "symmetry", None)
        if sym is not None:
            info.update(dim=int(sym.dim), exact_group=str(sym.exact_group),
                        available_groups=tuple(sym.available_groups()),
                        exact_groups=tuple(sym.exact_groups()),
                        continuous_groups=tuple(getattr(sym, "continuous_groups", list)()))
        else:
            info.update(dim=None, exact_group=None, available_groups=(), exact_groups=(), continuous_groups=())
        return info
    finally:
        env.close()


# --------------------------------------------------------------------------- parsing
def _algos_with_groups() -> list[str]:
    out = []
    for a in algo_names():
        try:
            if group_field(a) is not None and config_fields(a):  # config_fields: its module imports
                out.append(a)
        except SpecError:  # an algorithm whose module does not import: not one to suggest
            pass
    return out


def _split_list(text: str, what: str) -> list[str]:
    items = [t.strip() for t in text.split(",")]
    if not text.strip() or any(not t for t in items):
        raise SpecError(f"empty entry in {what} {text!r}; give a comma-separated list")
    return items


def parse_algos(text: str) -> list[AlgoSpec]:
    """Parse ``--algos`` (``tdmpc,eq-tdmpc:O,eq-tdmpc:I``); checks names and which algos take a group."""
    known = algo_names()
    out: list[AlgoSpec] = []
    for item in _split_list(text, "--algos"):
        name, _, group = item.partition(":")
        if name not in known:
            raise SpecError(f"unknown algorithm {name!r}; allowed: {', '.join(known)}")
        if group and group_field(name) is None:
            raise SpecError(f"algorithm {name!r} takes no symmetry group (got {item!r}); "
                            f"groups go with: {', '.join(_algos_with_groups()) or 'none installed'}")
        if ":" in item and not group:
            raise SpecError(f"empty group in {item!r}; write e.g. {name}:O")
        spec = AlgoSpec(name, group or None)
        if spec in out:
            raise SpecError(f"algorithm {item!r} listed twice in --algos")
        out.append(spec)
    return out


def parse_envs(text: str) -> list[str]:
    """Parse ``--envs``: comma list of registered env ids (``module:Id`` imports ``module`` first)."""
    envs = _split_list(text, "--envs")
    for e in envs:
        env_info(e)  # raises SpecError for an unknown id
    if len(set(envs)) != len(envs):
        raise SpecError(f"an env is listed twice in --envs {text!r}")
    return envs


def parse_seeds(n_seeds: int | None, seed_list: str | None) -> list[int]:
    """Seeds ``0..n-1`` from ``--seeds n`` or the explicit ``--seed-list 0,3,7`` (exactly one of them)."""
    if n_seeds is not None and seed_list is not None:
        raise SpecError("give either --seeds N or --seed-list, not both")
    if seed_list is not None:
        try:
            seeds = [int(s) for s in _split_list(seed_list, "--seed-list")]
        except ValueError:
            raise SpecError(f"--seed-list must be comma-separated integers, got {seed_list!r}") from None
        if any(s < 0 for s in seeds) or len(set(seeds)) != len(seeds):
            raise SpecError(f"--seed-list must hold distinct non-negative integers, got {seed_list!r}")
        return seeds
    n = 1 if n_seeds is None else n_seeds
    if n < 1:
        raise SpecError(f"--seeds must be >= 1, got {n}")
    return list(range(n))


def parse_set_items(items: Sequence[str]) -> dict[str, str]:
    """``["lr=3e-4", "batch_size=256"]`` -> raw strings by key (typed later, per algorithm)."""
    out: dict[str, str] = {}
    for item in items:
        key, eq, value = item.partition("=")
        key = key.strip()
        if not eq or not key or not key.isidentifier():
            raise SpecError(f"--set expects key=value with a config field name as key, got {item!r}")
        if key in RESERVED_KEYS:
            flag = {"group": "--algos eq-tdmpc:<group>", "augment": "--algos tdmpc-aug:<group> or sac-aug:<group>",
                    "seed": "--seeds/--seed-list", "preset": "--preset"}[key]
            raise SpecError(f"--set {key}=... is not allowed; use {flag}")
        if key in out:
            raise SpecError(f"--set {key} given twice")
        out[key] = value.strip()
    return out


def _resolve(algo: AlgoSpec, preset: str, overrides: Mapping[str, Any]) -> Any:
    """The config ``agents.make`` would build the agent from (the agents package coerces and checks types)."""
    ov = dict(overrides)
    if algo.group is not None:
        ov[group_field(algo.name)] = algo.group
    return _agents().make_config(algo.name, preset, **ov)


def type_overrides(algos: Sequence[AlgoSpec], raw: Mapping[str, str],
                   preset: str) -> dict[AlgoSpec, dict[str, Any]]:
    """Typed overrides per algorithm, following the module's ``--set`` rule.

    The agents package owns the config types: each value is converted (and the resulting config
    validated) by resolving the algorithm's config dataclass, which builds no networks.
    """
    used: set[str] = set()
    out: dict[AlgoSpec, dict[str, Any]] = {}
    for a in algos:
        fields = set(config_fields(a.name))
        mine = {k: v for k, v in raw.items() if k in fields}
        used.update(mine)
        try:
            cfg = _resolve(a, preset, mine)
        except ValueError as e:
            raise SpecError(f"{a.text}: {str(e).splitlines()[0]}") from None
        out[a] = {k: getattr(cfg, k) for k in mine}
    unknown = [k for k in raw if k not in used]
    if unknown:
        valid = sorted(set().union(*(config_fields(a.name) for a in algos)) - set(RESERVED_KEYS))
        raise SpecError(f"unknown --set key {unknown[0]!r} for {', '.join(a.text for a in algos)}; "
                        f"valid keys: {', '.join(valid)}")
    return out


def _round_to_action_repeat(every: int, algos: Sequence[AlgoSpec], typed: Mapping[AlgoSpec, Mapping[str, Any]],
                            preset: str, given: bool) -> int:
    """``every`` rounded up to a multiple of every selected algorithm's action repeat (with a note).

    An agent learns whole agent steps of ``action_repeat`` env steps, so an eval interval that is not a
    multiple of it would put the evaluations at uneven env steps.
    """
    repeats = {a.text: int(getattr(_resolve(a, preset, typed[a]), "action_repeat", 1)) for a in algos}
    unit = math.lcm(*repeats.values())
    rounded = -(-every // unit) * unit
    if rounded != every:
        which = ", ".join(f"{k} {v}" for k, v in repeats.items() if v > 1)
        what = f"--eval-every {every:,}" if given else f"the preset's default eval interval ({every:,})"
        logger.warning("note: %s is not a multiple of the action repeat (%s): evaluating every %s env steps",
                       what, which, f"{rounded:,}")
    return rounded


def check_groups(algos: Sequence[AlgoSpec], envs: Sequence[str]) -> None:
    """Every group must be available for every env of the sweep (2D groups for 2D tasks, etc.)."""
    for a in algos:
        if a.group is None:
            continue
        continuous = _agents().takes_continuous_group(a.name)
        for e in envs:
            info = env_info(e)
            if info["dim"] is None:
                raise SpecError(f"env {e!r} exposes no symmetry, so {a.text!r} cannot run on it")
            if a.group in info["continuous_groups"] and not continuous:
                raise SpecError(f"{a.text!r}: {a.name} needs a finite group ({a.group} is continuous, and replay "
                                f"augmentation stacks every element); finite groups for {e}: "
                                f"{', '.join(info['available_groups'])}")
            allowed = info["available_groups"] + (info["continuous_groups"] if continuous else ())
            if a.group not in allowed:
                raise SpecError(f"unknown group {a.group!r} for {e} (dim {info['dim']}); "
                                f"allowed: {', '.join(allowed)}")


def _creatable(path: str | os.PathLike[str], p: Path) -> None:
    """The nearest existing folder above ``p`` is a directory this process may write into."""
    probe = p.parent
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir():
        raise SpecError(f"--out {str(path)!r} cannot be created: {str(probe)!r} is not a directory")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise SpecError(f"--out {str(path)!r} is not writable ({str(probe)!r} denies writing)")


def _given(path: str | os.PathLike[str]) -> Path:
    if not str(path).strip():  # Path("") is the current directory
        raise SpecError("--out is empty; give a path")
    return Path(path).expanduser().absolute()


def check_out_dir(path: str | os.PathLike[str]) -> Path:
    """``--out`` must be a directory or creatable as one, and writable; nothing is created here."""
    p = _given(path)
    if p.exists():
        if not p.is_dir():
            raise SpecError(f"--out {str(path)!r} exists and is not a directory")
        if not os.access(p, os.W_OK | os.X_OK):
            raise SpecError(f"--out {str(path)!r} is not writable ({str(p)!r} denies writing)")
    else:
        _creatable(path, p)
    return p


def check_out_file(path: str | os.PathLike[str]) -> Path:
    """``--out`` of a file: not a directory, and writable or creatable; nothing is created here."""
    p = _given(path)
    if p.is_dir():
        raise SpecError(f"--out {str(path)!r} is a directory; give a file name, e.g. {str(Path(path) / 'report.md')!r}")
    if p.exists():
        if not os.access(p, os.W_OK) or not os.access(p.parent, os.W_OK | os.X_OK):
            raise SpecError(f"--out {str(path)!r} is not writable")
    else:
        _creatable(path, p)
    return p


def build_sweep(algos: str, envs: str, n_seeds: int | None = None, seed_list: str | None = None,
                preset: str | None = None, steps: int | None = None, eval_every: int | None = None,
                eval_episodes: int | None = None, sets: Sequence[str] = (), threads: int = 1,
                probe_states: int = 4) -> list[RunSpec]:
    """Validate every input and return the sweep's runs (cross product algo x env x seed); ``preset`` None
    is ``agents.DEFAULT_PRESET``."""
    preset = _agents().DEFAULT_PRESET if preset is None else preset
    record = preset_record(preset)
    algo_specs = parse_algos(algos)
    env_list = parse_envs(envs)
    seeds = parse_seeds(n_seeds, seed_list)
    check_groups(algo_specs, env_list)
    raw = parse_set_items(sets)
    typed = type_overrides(algo_specs, raw, preset)
    n_steps = record.steps if steps is None else steps
    if n_steps < 1:
        raise SpecError(f"--steps must be >= 1, got {n_steps}")
    every = record.eval_every(n_steps) if eval_every is None else eval_every
    if every < 1:
        raise SpecError(f"--eval-every must be >= 1, got {every}")
    every = _round_to_action_repeat(every, algo_specs, typed, preset, given=eval_every is not None)
    n_eps = record.eval_episodes if eval_episodes is None else eval_episodes
    if n_eps < 1:
        raise SpecError(f"--eval-episodes must be >= 1, got {n_eps}")
    if threads < 1:
        raise SpecError(f"--threads must be >= 1, got {threads}")
    if probe_states < 0:
        raise SpecError(f"--probe-states must be >= 0, got {probe_states}")
    return [RunSpec(a.name, a.group, e, s, preset, typed[a], n_steps, every, n_eps, threads, probe_states)
            for a in algo_specs for e in env_list for s in seeds]
