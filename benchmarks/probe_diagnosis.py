"""Where a planner's equivariance-probe gap comes from: which CEM selection parted under a group element.

The runner's probe (:mod:`benchmarks.probe`) compares ``pi(rho_S(g) s)`` with ``rho_A(g) pi(s)`` for the
eval-mode planner with one fixed draw of noise. With an equivariant model both plans are the same computation
in exact arithmetic and their candidate values are equal up to float rounding, so a gap means that a discrete
choice of the planner parted: an iteration's elite set (``topk``), or the elite the final draw picks (by its
score, in ``topk`` order). This module replays one evaluation's probe from a checkpoint, records
every CEM iteration's candidate values on both sides of every (state, element) pair, and says where the two
plans parted and how far apart the values were there, against the spacing of the values that decided::

    python -m benchmarks.probe_diagnosis CHECKPOINT --seed SEED [--episodes 5] [--probe-states 4] [--csv OUT]

``CHECKPOINT`` is a run's ``checkpoint.pt`` as saved at an evaluation step (the store replaces it at every
evaluation: copy it then), ``SEED`` the run's seed; the evaluation episodes and probed states are the
runner's (:func:`benchmarks.runner.eval_seed`, :func:`benchmarks.probe.pick_states`), so the gap column
reproduces the run's ``eval.csv``. For the planning agents (tdmpc, tdmpc-aug, eq-tdmpc).
"""

from __future__ import annotations

import argparse
import logging
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
import pandas as pd
import torch

__all__ = ["diagnose", "main", "parting"]

log = logging.getLogger(__name__)


@contextmanager
def recorded_values(agent: Any) -> Iterator[list[torch.Tensor]]:
    """While open, every candidate-value tensor the agent's planner computes is appended to the list
    (one per CEM iteration of each plan, ``(candidates,)``)."""
    values: list[torch.Tensor] = []
    inner: Callable[..., torch.Tensor] = agent._value_fn

    def value_fn(*args: Any, **kwargs: Any) -> torch.Tensor:
        v = inner(*args, **kwargs)
        values.append(v.squeeze(1).detach().clone())
        return v

    agent._value_fn = value_fn
    try:
        yield values
    finally:
        agent._value_fn = inner


def _elites_and_pick(v: torch.Tensor, n_elites: int, temperature: float, u: float) -> tuple[list[int], int]:
    """The planner's elites of values ``v`` (in ``topk`` order) and the candidate its final draw picks with
    uniform ``u`` (the rule of :func:`agents.tdmpc.planner.plan`)."""
    from agents.tdmpc.planner import mppi_score, pick_elite

    elites = torch.topk(v, n_elites).indices
    return elites.tolist(), int(elites[pick_elite(mppi_score(v[elites].unsqueeze(1), temperature).squeeze(1), u)])


def parting(base: list[torch.Tensor], moved: list[torch.Tensor], n_elites: int, temperature: float,
            u: float) -> dict[str, Any]:
    """Compare the per-iteration candidate values of two plans (the untransformed and the transformed one).

    Returns ``parted_at``: ``"elites i"`` for the first iteration whose elite set differs (the next mean and
    std are fitted to another set; the order of one set changes them only by rounding), ``"draw"`` when every
    elite set agrees but the final draw picks another candidate (the elites in another order, or scores far
    enough apart), None when nothing parted; ``value_diff``: max |difference| of the candidate values at
    that iteration (the last one for a draw or nothing); and there ``boundary_gap`` (the spacing of the
    values at the elite boundary: the smallest value difference that swaps an elite) and ``elite_spread``
    (best minus worst elite).
    """
    if len(base) != len(moved) or not base:
        raise ValueError(f"both plans must record the same number of iterations, got {len(base)} and {len(moved)}")
    at, where = None, len(base) - 1
    for i, (vb, vm) in enumerate(zip(base, moved)):
        eb, pb = _elites_and_pick(vb, n_elites, temperature, u)
        em, pm = _elites_and_pick(vm, n_elites, temperature, u)
        if set(eb) != set(em):
            at, where = f"elites {i}", i
            break
        if i == len(base) - 1 and pb != pm:
            at = "draw"
    vb, vm = base[where], moved[where]
    top = torch.sort(vb, descending=True).values
    return {"parted_at": at, "value_diff": float((vm - vb).abs().max()),
            "boundary_gap": float(top[n_elites - 1] - top[n_elites]) if len(top) > n_elites else float("nan"),
            "elite_spread": float(top[0] - top[n_elites - 1])}


def diagnose(agent: Any, env: Any, seed: int, *, episodes: int = 5, probe_states: int = 4) -> pd.DataFrame:
    """One row per (probed state, group element) of the evaluation at ``agent.env_steps``: the probe's
    ``gap`` and :func:`parting`'s columns. ``env``: an env of the agent's task (it is evaluated in)."""
    import agents
    from agents.group_choice import default_group
    from benchmarks.probe import VisitedStates, pick_states
    from benchmarks.runner import eval_seed
    from gmdp_envs import probed_elements

    step = agent.env_steps
    visited = VisitedStates(env)
    agent.evaluate(visited, episodes, seed=eval_seed(seed, step))
    states = pick_states(visited.states, probe_states)
    sym = env.unwrapped.symmetry
    field = agents.group_field(agents.algo_name(type(agent)))  # the group the runner's probe uses
    # The runner's probe's elements: all of a finite group, or its Haar-random draw of a continuous one.
    mats = probed_elements(sym, (getattr(agent.config, field) if field else "") or default_group(sym))
    probe_seed = eval_seed(seed, step)
    policy = agent.probe_policy(probe_seed)
    u = float(agent._probe_noise(probe_seed).elite_u)  # the draw probe_policy makes from the same seed
    c = agent.config
    rows = []
    for j, obs in enumerate(states):
        with recorded_values(agent) as values:
            a = np.asarray(policy(obs, np.eye(mats.act_dim)), dtype=np.float64)
        base = list(values)
        for k in range(mats.order):
            moved_obs = (mats.rho_obs[k] @ obs.astype(np.float64)).astype(states.dtype)
            with recorded_values(agent) as values:
                b = np.asarray(policy(moved_obs, mats.rho_act[k].copy()), dtype=np.float64)
            gap = float(np.linalg.norm(b - mats.rho_act[k] @ a))
            rows.append({"env_step": step, "group": mats.name, "state": j, "element": k, "gap": gap,
                         **parting(base, list(values), c.num_elites, c.temperature, u)})
    return pd.DataFrame(rows)


def summary(d: pd.DataFrame) -> pd.DataFrame:
    """Per probed state: pairs, pairs with a gap above 1e-3, the largest gap, where those pairs parted
    (counts), and medians of the value difference, boundary gap and elite spread, over the pairs with a gap
    (at the iteration where they parted) or, at a state without any, over all its pairs."""
    out = []
    for state, g in d.groupby("state"):
        bad = g[g.gap > 1e-3]
        over = bad if len(bad) else g
        parted = ", ".join(f"{k}: {n}" for k, n in bad.parted_at.value_counts().sort_index().items())
        out.append({"state": state, "pairs": len(g), "gaps > 1e-3": len(bad), "max gap": g.gap.max(),
                    "parted at": parted or "-", "value diff": over.value_diff.median(),
                    "boundary gap": over.boundary_gap.median(), "elite spread": over.elite_spread.median()})
    return pd.DataFrame(out)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.probe_diagnosis", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoint", help="a run's checkpoint.pt, saved at an evaluation step")
    p.add_argument("--seed", type=int, required=True, help="the run's seed (evaluation and probe seeds derive from it)")
    p.add_argument("--episodes", type=int, default=5, help="evaluation episodes of the run (default 5)")
    p.add_argument("--probe-states", type=int, default=4, help="states the run's probe used (default 4)")
    p.add_argument("--threads", type=int, default=1, help="torch threads, as the run had (default 1)")
    p.add_argument("--csv", help="also write every (state, element) row to this CSV file")
    a = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")

    import gymnasium as gym

    import agents
    import gmdp_envs  # noqa: F401  (registers the envs a checkpoint names)
    from agents import runtime
    from agents.checkpoint import CheckpointError, read

    runtime.configure(a.threads)  # the settings of the run's worker: the same floats as its probe
    try:
        agent = agents.load(a.checkpoint)
        env_id = (read(a.checkpoint).get("env") or {}).get("id")
    except (FileNotFoundError, CheckpointError) as e:
        p.error(str(e))
    if not hasattr(agent, "probe_policy") or not hasattr(agent, "_value_fn"):
        p.error(f"{a.checkpoint}: a {type(agent).__name__} does not plan; allowed: tdmpc, tdmpc-aug, eq-tdmpc")
    log.info("evaluating %s at env step %d (%d episodes), then probing", a.checkpoint, agent.env_steps, a.episodes)
    d = diagnose(agent, gym.make(env_id), a.seed, episodes=a.episodes, probe_states=a.probe_states)
    log.info("probe gap: mean %.3g, max %.3g over %d pairs (group %s)\n%s", d.gap.mean(), d.gap.max(), len(d),
             d.group.iloc[0], summary(d).to_string(index=False, float_format=lambda x: f"{x:.2g}"))
    if a.csv:
        from agents.atomic import atomic_write

        atomic_write(a.csv, lambda f: f.write(d.to_csv(index=False).encode()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
