"""e3nn against the hand-written ``vector`` backend for eq-tdmpc:O3: agent-step cost and a short learning pilot.

    python -m benchmarks.speed.continuous_layers --preset cpu --steps 5 --warmup 1
    python -m benchmarks.speed.continuous_layers --pilot 4000 --preset smoke --seeds 100,101

The e3nn variant has the ``vector`` backend's architecture and widths, built from e3nn's modules: per
hidden layer an ``o3.Linear`` mixing the ``1o`` channels, ``o3.Norm`` for their invariants, an
``o3.Linear`` on the scalars and an ``nn.Gate`` (ELU on the scalars, sigmoid gates on the vectors); the last
layer is an ``o3.Linear``. It is swapped into a built ``eq-tdmpc:O3`` agent (same config, same planner and
update), so that the two differ only in the layers' implementation. The timing interleaves tdmpc and both
variants in rounds in one process (ratios to tdmpc's step in the same round, as
``benchmarks.speed.agent_step``); the pilot trains each variant from the same seeds (not the evaluation
seeds 0-4 of the reference results) and evaluates it. e3nn is optional here: without it the e3nn rows
report it unavailable.
"""

from __future__ import annotations

import argparse
import copy
import statistics
import sys
import time
from typing import Any

import gymnasium as gym
import torch
from torch import nn

ENV = "GMDP/PointMass3D-1ball-v0"


class _E3nnMLP(nn.Module):
    """The vector backend's MLP (scalars ``0e``, vectors ``1o``) from e3nn modules; flat layouts as the agent's."""

    def __init__(self, in_layout: Any, widths: list[Any], out_layout: Any, layer_norm_tanh: bool) -> None:
        from e3nn import nn as enn
        from e3nn import o3

        super().__init__()
        self.in_layout, self.out_layout = in_layout, out_layout
        n_s, n_v = in_layout.n_s, in_layout.n_v
        self.mix, self.norm, self.scal, self.gate, self.ln = (nn.ModuleList() for _ in range(5))
        self.sizes = []
        for i, w in enumerate(widths):
            m = w.v if n_v else 0
            v_out = m if w.vectors_out else 0
            self.mix.append(o3.Linear(f"{n_v}x1o", f"{m}x1o") if m else nn.Identity())
            self.norm.append(o3.Norm(f"{m}x1o") if m else nn.Identity())
            self.scal.append(o3.Linear(f"{n_s + m}x0e", f"{w.s + v_out}x0e", biases=True))
            act = torch.tanh if layer_norm_tanh and i == 0 else nn.functional.elu
            self.gate.append(enn.Gate(f"{w.s}x0e", [act], f"{v_out}x0e", [torch.sigmoid], f"{v_out}x1o") if v_out
                             else enn.Activation(f"{w.s}x0e", [act]))
            self.ln.append(nn.LayerNorm(w.s) if layer_norm_tanh and i == 0 else nn.Identity())
            self.sizes.append((w.s, m, v_out))
            n_s, n_v = w.s, v_out
        irreps_out = " + ".join(x for x in (f"{out_layout.n_s}x0e" if out_layout.n_s else "",
                                            f"{out_layout.n_v}x1o" if out_layout.n_v else "") if x)
        self.last = o3.Linear(f"{n_s}x0e + {n_v}x1o" if n_v else f"{n_s}x0e", irreps_out, biases=True)
        self.register_buffer("s_idx", torch.tensor(in_layout.s_idx, dtype=torch.long), persistent=False)
        self.register_buffer("v_idx", torch.tensor(in_layout.v_idx, dtype=torch.long).reshape(3, -1).T.reshape(-1),
                             persistent=False)
        order = list(out_layout.s_idx) + [i for k in range(out_layout.n_v) for i in
                                          (out_layout.v_idx[0][k], out_layout.v_idx[1][k], out_layout.v_idx[2][k])]
        perm = torch.empty(out_layout.size, dtype=torch.long)
        perm[torch.tensor(order)] = torch.arange(out_layout.size)
        self.register_buffer("perm", perm, persistent=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        s, v = x[:, self.s_idx], x[:, self.v_idx]  # v: channel-major (x, y, z) per channel, e3nn's layout
        for mix, norm, scal, gate, ln, (n_s, m, v_out) in zip(self.mix, self.norm, self.scal, self.gate, self.ln,
                                                             self.sizes):
            h = mix(v) if m else v[:, :0]
            pre = scal(torch.cat([s, norm(h)], 1) if m else s)
            pre = torch.cat([ln(pre[:, :n_s]), pre[:, n_s:]], 1)
            out = gate(torch.cat([pre, h[:, : 3 * v_out]], 1) if v_out else pre)
            s, v = out[:, :n_s], out[:, n_s:]
        return self.last(torch.cat([s, v], 1))[:, self.perm]


def use_e3nn(agent: Any) -> Any:
    """Swap e3nn twins of every component into an eq-tdmpc:O3 agent (new optimizers and target)."""
    from agents.equivariant.continuous import component_layouts, hidden_widths
    from agents.tdmpc.networks import TOLD, ZA

    sp = agent.eq_spaces
    comps = {}
    for key, p in agent.eq_plan.items():
        kind = {"q1": "q", "q2": "q", "reward": "invariant"}.get(key, key)
        rin, rout = component_layouts(kind, sp)
        net = _E3nnMLP(rin, hidden_widths(kind, sp, p["hidden_fields"]), rout, kind == "q")
        if kind in ("invariant", "q"):
            with torch.no_grad():
                for prm in net.last.parameters():
                    prm.zero_()
        comps[key] = ZA(net) if kind in ("dynamics", "invariant", "q") else net
    agent.model = TOLD(comps, agent.geometry)
    agent.model_target = copy.deepcopy(agent.model).requires_grad_(False).eval()
    agent.model.eval()
    agent.optim = torch.optim.Adam(agent.model.parameters(), lr=agent.config.lr, foreach=True)
    agent.pi_optim = torch.optim.Adam(agent.model.components["pi"].parameters(), lr=agent.config.lr, foreach=True)
    return agent


def _variants() -> list[tuple[str, dict[str, Any], bool]]:
    return [("tdmpc", {}, False), ("eq-tdmpc-O3 vector", {"group": "O3"}, False),
            ("eq-tdmpc-O3 e3nn", {"group": "O3"}, True)]


def _make(label: str, overrides: dict[str, Any], e3nn: bool, preset: str, seed: int, env: gym.Env, **kw: Any) -> Any:
    import agents

    algo = "tdmpc" if label == "tdmpc" else "eq-tdmpc"
    agent = agents.make(algo, env, preset=preset, seed=seed, **overrides, **kw)
    return use_e3nn(agent) if e3nn else agent


def timing(preset: str, steps: int, warmup: int) -> list[str]:
    """Markdown rows: plan, update, step and per-round ratio to tdmpc, for tdmpc and both O3 variants."""
    import gmdp_envs  # noqa: F401

    built = []
    for label, ov, e3 in _variants():
        env = gym.make(ENV)
        try:
            cfg = {"horizon_schedule_steps": 0, "std_schedule_steps": 0, "seed_steps": 64, "seed_updates": 1}
            agent = _make(label, ov, e3, preset, 0, env, **cfg)
            agent.learn(env, 64 * agent.config.action_repeat)
            obs, _ = env.reset(seed=1)
            built.append((label, agent, obs, [], []))
        except Exception as e:  # e3nn missing: report and go on
            built.append((label, None, f"{type(e).__name__}: {e}".splitlines()[0][:120], [], []))
    for rnd in range(warmup + steps):
        for label, agent, obs, plans, updates in built:
            if agent is None:
                continue
            t = time.perf_counter()
            agent._plan(obs, False, None, agent._gen)
            t_plan = time.perf_counter() - t
            t = time.perf_counter()
            agent.update()
            if rnd >= warmup:
                plans.append(t_plan)
                updates.append(time.perf_counter() - t - 0.0)
        print(f"round {rnd + 1}/{warmup + steps}", file=sys.stderr, flush=True)
    base = built[0]
    rows = ["| preset | variant | plan ms | update ms | step ms | / tdmpc | per-round range | params |",
            "|---|---|---|---|---|---|---|---|"]
    for label, agent, obs, plans, updates in built:
        if agent is None:
            rows.append(f"| {preset} | {label} | unavailable: {obs} ||||||")
            continue
        ratios = [(p + u) / (bp + bu) for p, u, bp, bu in zip(plans, updates, base[3], base[4])]
        pm, um = 1e3 * statistics.median(plans), 1e3 * statistics.median(updates)
        n = sum(p.numel() for p in agent.model.parameters())
        rows.append(f"| {preset} | {label} | {pm:.1f} | {um:.1f} | {pm + um:.1f} | {statistics.median(ratios):.2f}x "
                    f"| {min(ratios):.2f}-{max(ratios):.2f}x | {n} |")
    return rows


def pilot(preset: str, steps: int, seeds: list[int], eval_episodes: int) -> list[str]:
    """Markdown rows: the mean evaluation return of both O3 variants after ``steps`` env steps, per seed."""
    import gmdp_envs  # noqa: F401

    rows = ["| variant | seed | env steps | eval return (mean of episodes) | wall s |", "|---|---|---|---|---|"]
    for label, ov, e3 in _variants()[1:]:
        for seed in seeds:
            env = gym.make(ENV)
            t = time.perf_counter()
            try:
                agent = _make(label, ov, e3, preset, seed, env)
            except Exception as e:
                rows.append(f"| {label} | {seed} | unavailable: {type(e).__name__}: {e} |||")
                continue
            agent.learn(env, steps)
            ret = agent.evaluate(gym.make(ENV), eval_episodes, seed=10_000 + seed)
            rows.append(f"| {label} | {seed} | {agent.env_steps} | {statistics.mean(ret):.1f} | "
                        f"{time.perf_counter() - t:.0f} |")
            print(rows[-1], file=sys.stderr, flush=True)
    return rows


def build_parser() -> argparse.ArgumentParser:
    """The command-line parser (exposed for the docs' command checks)."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", default="cpu")
    p.add_argument("--steps", type=int, default=5, help="timed rounds")
    p.add_argument("--warmup", type=int, default=1)
    p.add_argument("--pilot", type=int, default=0, help="env steps of the learning pilot (0: timing only)")
    p.add_argument("--seeds", default="100,101", help="pilot seeds (not the evaluation seeds 0-4)")
    p.add_argument("--eval-episodes", type=int, default=2)
    return p


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point."""
    args = build_parser().parse_args(argv)
    from agents import runtime

    runtime.configure(threads=1)
    if args.pilot:
        rows = pilot(args.preset, args.pilot, [int(s) for s in args.seeds.split(",")], args.eval_episodes)
    else:
        rows = timing(args.preset, args.steps, args.warmup)
    print(f"env {ENV}; preset {args.preset}; torch {torch.__version__}")
    print("\n".join(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
