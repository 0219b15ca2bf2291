"""Config helpers shared by every agent: the one resolver (defaults, preset, overrides), string coercion.

An agent's configuration is one dataclass whose defaults are the published hyperparameters. A preset's
record (:mod:`agents.presets`) holds overrides on top of those defaults for the config's family
(``PRESET_FAMILY``); user overrides come last. The command line passes every value
as a string (``--set key=value``), so values are coerced to the field's declared type.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import re
import types
import typing
from collections.abc import Mapping
from typing import Any, ClassVar, TypeVar

from agents import presets

C = TypeVar("C")

_TRUE = {"1", "true", "yes", "on", "y", "t"}
_FALSE = {"0", "false", "no", "off", "n", "f"}


@dataclasses.dataclass
class RunConfig:
    """The fields every agent's config starts with: the preset that built it, the seed, where torch runs.

    Threads and other process-wide CPU settings are not part of an agent's config: see ``agents.runtime``.
    """

    PRESET_FAMILY: ClassVar[str] = ""  # whose overrides of a preset's record this config takes (agents.presets)

    preset: str = "paper"  # the preset the config was resolved from (the dataclass defaults are paper's)
    seed: int = 0  # seeds the networks' initialization and every random stream of the agent
    device: str = "cpu"  # torch device of the networks: "cpu" or "cuda[:N]"

    def validate(self) -> None:
        """Raise ValueError for a float field that is not finite (``lr=nan``, ``lr=inf``) and for a device torch
        cannot name or this machine does not have."""
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, float) and not math.isfinite(value):
                raise ValueError(f"{f.name} must be a finite number, got {value}")
        if self.device != "cpu" and not re.fullmatch(r"cuda(:\d+)?", self.device):
            raise ValueError(f"device must be 'cpu' or 'cuda[:N]', got {self.device!r}")
        if self.device != "cpu":
            import torch  # only for a cuda device: resolving a cpu config imports nothing

            n = torch.cuda.device_count() if torch.cuda.is_available() else 0
            index = int(self.device.partition(":")[2] or 0)
            if index >= n:
                raise ValueError(f"device {self.device!r} is not available here ({n} CUDA devices); allowed: "
                                 + ", ".join(["cpu", *(f"cuda:{i}" for i in range(n))]))


def field_names(config_cls: type) -> list[str]:
    """Names of all fields of a config dataclass, in declaration order."""
    if not dataclasses.is_dataclass(config_cls):
        raise ValueError(f"{config_cls!r} is not a dataclass")
    return [f.name for f in dataclasses.fields(config_cls)]


def _field_types(config_cls: type) -> dict[str, Any]:
    # get_type_hints resolves the string annotations produced by `from __future__ import annotations`.
    return typing.get_type_hints(config_cls)


def coerce(value: Any, typ: Any, name: str = "value") -> Any:
    """Convert ``value`` (often a string from the CLI) to the annotated type ``typ``.

    Supports bool, int, float, str and ``X | None``. Non-string values are checked and converted
    (an int is accepted for a float field; a float with an integral value for an int field).
    """
    origin = typing.get_origin(typ)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(typ) if a is not type(None)]
        if value is None or (isinstance(value, str) and value.strip().lower() in {"none", "null", ""}):
            return None
        if len(args) == 1:
            return coerce(value, args[0], name)
        for a in args:
            with contextlib.suppress(ValueError):  # try the next member of the union
                return coerce(value, a, name)
        raise ValueError(f"{name}: cannot convert {value!r} to {typ}")
    if typ is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, (int, float)) and value in (0, 1):
            return bool(value)
        if isinstance(value, str) and value.strip().lower() in _TRUE | _FALSE:
            return value.strip().lower() in _TRUE
        raise ValueError(f"{name}: expected a bool (true/false), got {value!r}")
    if typ is int:
        if isinstance(value, bool):
            raise ValueError(f"{name}: expected an int, got bool {value!r}")
        if isinstance(value, int):
            return value
        if isinstance(value, float) and value.is_integer():
            return int(value)
        if isinstance(value, str):
            s = value.strip().replace("_", "")
            try:
                return int(s)
            except ValueError:
                try:
                    f = float(s)  # allow "1e6"
                except ValueError:
                    pass
                else:
                    if f.is_integer():
                        return int(f)
        raise ValueError(f"{name}: expected an int, got {value!r}")
    if typ is float:
        if isinstance(value, bool):
            raise ValueError(f"{name}: expected a float, got bool {value!r}")
        if isinstance(value, (int, float)):
            return float(value)
        if isinstance(value, str):
            try:
                return float(value.strip().replace("_", ""))
            except ValueError:
                pass
        raise ValueError(f"{name}: expected a float, got {value!r}")
    if typ is str:
        if isinstance(value, str):
            return value
        raise ValueError(f"{name}: expected a string, got {value!r}")
    raise ValueError(f"{name}: unsupported config type {typ!r}")


def check_names(config_cls: type, names: Any, what: str = "override") -> None:
    """Raise a one-line ValueError if any of ``names`` is not a field of ``config_cls``."""
    valid = field_names(config_cls)
    unknown = [n for n in names if n not in valid]
    if unknown:
        raise ValueError(
            f"unknown {what} {', '.join(map(repr, unknown))} for {config_cls.__name__}; "
            f"valid names: {', '.join(valid)}"
        )


def resolve_config(config_cls: type[C], preset: str, overrides: Mapping[str, Any] | None = None) -> C:
    """Build ``config_cls`` from its defaults, then preset ``preset``'s overrides for its ``PRESET_FAMILY``,
    then ``overrides`` (coerced). A new config: nothing the caller passed is changed.

    The resolved config records the preset name in its ``preset`` field.
    """
    preset_overrides = presets.get(preset).overrides(config_cls.PRESET_FAMILY)
    overrides = dict(overrides or {})
    check_names(config_cls, overrides)
    hints = _field_types(config_cls)
    values: dict[str, Any] = {}
    for source in (preset_overrides, overrides):
        for k, v in source.items():
            values[k] = coerce(v, hints[k], k)
    values["preset"] = preset
    return config_cls(**values)


# Fields that configs saved by an earlier gmdp hold and this one ignores (num_threads: now agents.runtime).
_RETIRED_FIELDS = ("num_threads",)


def config_from_dict(config_cls: type[C], data: Mapping[str, Any]) -> C:
    """Rebuild a config saved with ``dataclasses.asdict`` (checks names and types; retired fields dropped)."""
    data = {k: v for k, v in data.items() if k not in _RETIRED_FIELDS}
    check_names(config_cls, data, what="config field")
    hints = _field_types(config_cls)
    return config_cls(**{k: coerce(v, hints[k], k) for k, v in data.items()})
