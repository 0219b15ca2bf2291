"""The score of an episode return: the return over the maximum the env declares, else the raw return.

An env declares its largest per-step reward as ``env.unwrapped.reward_range`` (Gym's ``(low, high)``
convention); with its time limit that bounds the episode return. Every GMDP task's rewards lie in [0, 1]
over 1000 steps, so its score is return / 1000; an env that declares no finite bound is scored by its raw
return, and tables and figures say so.
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import Any

__all__ = ["max_return", "max_return_of", "score_unit", "RAW"]

#: The unit of the scores of an env that declares no maximum return.
RAW = "raw return"


def max_return(env: Any) -> float | None:
    """The largest episode return ``env`` declares: ``reward_range[1]`` times its time limit, or None."""
    reward_range = getattr(env.unwrapped, "reward_range", None)
    limit = getattr(getattr(env, "spec", None), "max_episode_steps", None)
    if reward_range is None or not limit:
        return None
    high = float(reward_range[1])
    return high * int(limit) if math.isfinite(high) and high > 0 else None


@lru_cache(maxsize=None)
def max_return_of(env_id: str) -> float | None:
    """:func:`max_return` of the env ``env_id`` (for runs recorded before run.json held it); None where the
    env cannot be made here."""
    import gymnasium as gym

    import gmdp_envs  # noqa: F401  (registers the suite; gym.make imports the module of a module:EnvId id)

    try:
        env = gym.make(env_id)
    except Exception:  # not installed here, or gone: its returns stay raw
        return None
    try:
        return max_return(env)
    finally:
        env.close()


def score_unit(max_ret: float | None) -> str:
    """How scores of an env with maximum return ``max_ret`` are made: ``"return / 1000"`` or :data:`RAW`."""
    if max_ret is None or not math.isfinite(max_ret):
        return RAW
    return f"return / {max_ret:g}"
