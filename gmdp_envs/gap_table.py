"""``python -m gmdp_envs.gap_table``: the symmetry gaps (:func:`gmdp_envs.symmetry_gap`) of envs as a markdown table.

One row per env (and per value of ``--sweep``) and group: how many of the group's elements are exact, the
largest gap among them (float rounding), and the largest gap among the broken ones.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from typing import Any

from gmdp_envs.task_symmetry import symmetry_gap

__all__ = ["gap_rows", "main"]

HEADER = ("| env | group | exact elements | largest gap of the exact ones (dynamics / reward) "
          "| largest gap of the broken ones (dynamics / reward) |\n|---|---|---|---|---|")


def gap_rows(env_id: str, groups: Sequence[str], kwargs: dict[str, Any] | None = None, **gap_kwargs: Any) -> list[str]:
    """Markdown rows (see :func:`main`) of the gaps of ``groups`` on ``gym.make(env_id, **kwargs)``."""
    import gymnasium as gym  # noqa: PLC0415 - only the command line makes envs by id

    env = gym.make(env_id, **(kwargs or {}))
    try:
        rows = []
        label = env_id + "".join(f" {k}={v}" for k, v in (kwargs or {}).items())
        for name in groups:
            gap = symmetry_gap(env, name, **gap_kwargs)
            n_exact = int(gap.exact.sum())
            ex_d, ex_r = gap.worst(True)
            br_d, br_r = gap.worst(False)
            broken = "-" if n_exact == len(gap.exact) else f"{br_d:.2g} / {br_r:.2g}"
            rows.append(f"| {label} | {name} | {n_exact} of {len(gap.exact)} | {ex_d:.1e} / {ex_r:.1e} | {broken} |")
        return rows
    finally:
        env.close()


def build_parser() -> argparse.ArgumentParser:
    """The command line of ``python -m gmdp_envs.gap_table``."""
    parser = argparse.ArgumentParser(prog="python -m gmdp_envs.gap_table", description=main.__doc__)
    parser.add_argument("env_ids", nargs="+", help="registered GMDP ids")
    parser.add_argument("--groups", required=True, help="comma-separated finite groups, e.g. Oh,C8v")
    parser.add_argument("--kwargs", default="{}", help="JSON gym.make kwargs for every id, e.g. '{\"max_force\": 6}'")
    parser.add_argument("--sweep", default=None,
                        help="NAME=V1,V2,...: one row per value of the gym.make kwarg NAME, e.g. gravity=0,1,9.81")
    parser.add_argument("--n-states", type=int, default=8, help="start states drawn from each env's initial states")
    parser.add_argument("--states", default=None,
                        help="JSON list of start states to use instead (every env's observation size)")
    parser.add_argument("--horizon", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    return parser


def main(argv: Sequence[str] | None = None) -> None:
    """Print the symmetry gaps of envs as one markdown table."""
    parser = build_parser()
    args = parser.parse_args(argv)
    import gmdp_envs  # noqa: F401, PLC0415 - registers the ids

    try:
        fixed = json.loads(args.kwargs)
    except json.JSONDecodeError as e:
        parser.error(f"--kwargs is not JSON: {e}")
    if not isinstance(fixed, dict):
        parser.error("--kwargs must be a JSON object")
    states = None
    if args.states is not None:
        try:
            states = json.loads(args.states)
        except json.JSONDecodeError as e:
            parser.error(f"--states is not JSON: {e}")
    variants = [fixed]
    if args.sweep:
        name, sep, values = args.sweep.partition("=")
        if not sep or not values:
            parser.error(f"--sweep must be NAME=V1,V2,..., got {args.sweep!r}")
        try:
            variants = [{**fixed, name: float(v)} for v in values.split(",")]
        except ValueError:
            parser.error(f"--sweep values must be numbers, got {values!r}")
    import gymnasium as gym  # noqa: PLC0415

    rows = []
    for env_id in args.env_ids:
        for kw in variants:
            try:
                rows += gap_rows(env_id, args.groups.split(","), kw, n_states=args.n_states, horizon=args.horizon,
                                 seed=args.seed, states=states)
            except (ValueError, TypeError, gym.error.Error) as e:  # bad ids, kwargs, groups: one line
                parser.error(f"{env_id} {kw}: {e}")
    print(HEADER)
    print("\n".join(rows))


if __name__ == "__main__":
    main()
