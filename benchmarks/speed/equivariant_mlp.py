"""Train and forward step of an equivariant MLP against the plain MLP of the same size, in one process.

    python -m benchmarks.speed.equivariant_mlp                          # D4, D8, O, I; both backends
    python -m benchmarks.speed.equivariant_mlp --groups O,I --backends fourier --threads 1 --rounds 8

The plain MLP is TD-MPC's shape, ``53 -> W -> W -> 50`` (``W = --width``, 512 by default). The equivariant
MLP of group G has the same parameter budget: ``round(W / sqrt|G|)`` regular fields per hidden layer, a
latent output of ``round(50 / sqrt|G|)`` regular fields, and a 53-dimensional input of vector fields and
scalars. A train step is forward + backward + Adam, a forward step runs under ``no_grad`` (escnn's then uses
its cached dense matrices, its fastest inference). Every variant of a table is timed in interleaved rounds
and keeps its fastest round (the least disturbed by other processes on the machine), measured with the CPU
time of this thread when torch runs one thread (robust to other processes) and wall time otherwise; the
table gives each as a ratio to the plain MLP's step in the same process.

It measures under the CPU settings of a ``gmdp-bench`` worker, applied once for the whole process
(``agents.runtime.configure(threads=--threads)``: denormals flushed to zero, freed memory kept), and prints
them above the table.
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import re
import time
from collections.abc import Callable, Sequence
from typing import Any

import torch
from torch import nn

BACKENDS = ("fourier", "escnn")
N_IN, N_OUT = 53, 50  # TD-MPC's sizes: the input (vectors, then scalars) and the latent output


def check_args(groups: Sequence[str], backends: Sequence[str], batch: int, rounds: int, width: int) -> None:
    """Raise a one-line ``ValueError`` naming what is wrong with the arguments of :func:`measure`."""
    bad = [g for g in groups if not (g in ("O", "I", "Oh", "Ih") or re.fullmatch(r"D[1-9][0-9]*", g))]
    if bad or not groups:
        raise ValueError(f"unknown group(s) {bad}; allowed: D<N>, O, I, Oh, Ih (at least one)")
    unknown = [b for b in backends if b not in BACKENDS]
    if unknown or not backends:
        raise ValueError(f"unknown backend(s) {unknown}; allowed: {', '.join(BACKENDS)} (at least one)")
    if batch < 1 or rounds < 1 or width < 1:
        raise ValueError(f"batch, rounds and width must be >= 1, got batch={batch}, rounds={rounds}, width={width}")


def _networks(name: str, width: int, backends: Sequence[str]) -> tuple[dict[str, nn.Module], dict[str, Any]]:
    """The equivariant MLP of group ``name`` for every backend, and the sizes it was built with."""
    from agents.equivariant import irreps
    from agents.equivariant.mlp import build_equivariant_mlp
    from gmdp_envs.symmetry import GeometricSymmetry

    dim = 2 if name.startswith("D") else 3
    n_vec = 26 if dim == 2 else 17  # vector fields, then scalars up to N_IN inputs
    spec = [(f"v{i}", "vector") for i in range(n_vec)] + [(f"s{i}", "scalar") for i in range(N_IN - n_vec * dim)]
    sym = GeometricSymmetry.from_spec(dim, f"O({dim})", spec, [("a", "vector")])
    order = sym.group(name).order
    c, c_lat = round(width / math.sqrt(order)), max(1, round(N_OUT / math.sqrt(order)))
    nets: dict[str, nn.Module] = {}
    for backend in backends:
        if backend == "fourier":
            group, obs, _ = irreps.from_symmetry(sym, name)
        else:
            group, obs_type, _ = sym.to_escnn(name)
            obs = list(obs_type.representations)
        nets[backend] = build_equivariant_mlp(backend, group, obs, [c, c], [group.regular_representation] * c_lat)
    return nets, {"order": order, "fields": c, "latent": c_lat * order}


def _train_step(net: nn.Module, x: torch.Tensor) -> Callable[[], None]:
    opt = torch.optim.Adam(net.parameters(), 1e-3)

    def step() -> None:
        opt.zero_grad(set_to_none=True)
        net(x).square().mean().backward()
        opt.step()
    return step


def _forward_step(net: nn.Module, x: torch.Tensor) -> Callable[[], None]:
    def step() -> None:
        with torch.no_grad():
            net(x)
    return step


def _fastest(fns: dict[str, Callable[[], None]], rounds: int, clock: Callable[[], float]) -> dict[str, float]:
    """Seconds of each function's fastest call over ``rounds`` interleaved rounds (after two warm-up calls)."""
    best = {k: math.inf for k in fns}
    for f in fns.values():
        f()
        f()
    for _ in range(rounds):
        for k, f in fns.items():
            t = clock()
            f()
            best[k] = min(best[k], clock() - t)
    return best


def measure(groups: Sequence[str], backends: Sequence[str] = BACKENDS, batch: int = 512, rounds: int = 8,
            width: int = 512) -> list[dict[str, Any]]:
    """One row per group: sizes, parameter counts, the plain MLP's step times and every backend's ratios.

    Keys: ``group``, ``order``, ``fields`` (regular fields per hidden layer), ``latent`` (output size),
    ``plain_params``, ``plain_train_ms``, ``plain_fwd_ms`` and per backend ``{b}_params``, ``{b}_train_x``,
    ``{b}_fwd_x`` (its step time over the plain MLP's).
    """
    check_args(groups, backends, batch, rounds, width)
    clock = time.thread_time if torch.get_num_threads() == 1 else time.perf_counter
    plain = nn.Sequential(nn.Linear(N_IN, width), nn.ELU(), nn.Linear(width, width), nn.ELU(),
                          nn.Linear(width, N_OUT))
    x = torch.randn(batch, N_IN)
    rows = []
    for name in groups:
        nets, sizes = _networks(name, width, backends)
        train = _fastest({"plain": _train_step(plain, x), **{k: _train_step(n, x) for k, n in nets.items()}},
                         rounds, clock)
        for n in nets.values():
            n.eval()
        fwd = _fastest({"plain": _forward_step(plain, x), **{k: _forward_step(n, x) for k, n in nets.items()}},
                       rounds, clock)
        row: dict[str, Any] = {"group": name, **sizes, "plain_params": sum(p.numel() for p in plain.parameters()),
                               "plain_train_ms": 1e3 * train["plain"], "plain_fwd_ms": 1e3 * fwd["plain"]}
        for k, n in nets.items():
            row[f"{k}_params"] = sum(p.numel() for p in n.parameters())
            row[f"{k}_train_x"] = train[k] / train["plain"]
            row[f"{k}_fwd_x"] = fwd[k] / fwd["plain"]
        rows.append(row)
    return rows


def format_table(rows: list[dict[str, Any]], backends: Sequence[str]) -> str:
    """Markdown table of the rows of :func:`measure`: sizes, parameter counts, ratios to the plain MLP."""
    head = ("| G | \\|G\\| | fields | latent | params (plain) | "
            + " | ".join(f"{b} train / plain | {b} fwd / plain" for b in backends) + " |")
    lines = [head, "|" + "---|" * (5 + 2 * len(backends))]
    for r in rows:
        cells = " | ".join(f"{r[f'{b}_train_x']:.2f}x | {r[f'{b}_fwd_x']:.2f}x" for b in backends)
        lines.append(f"| {r['group']} | {r['order']} | {r['fields']} | {r['latent']} | "
                     f"{r[f'{backends[0]}_params']} ({r['plain_params']}) | {cells} |")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> list[dict[str, Any]]:
    """Measure the requested groups and print the table; returns the rows."""
    p = argparse.ArgumentParser(description="Equivariant MLP train and forward step vs the plain MLP of the "
                                            "same size")
    p.add_argument("--groups", default="D4,D8,O,I", help="comma list of D<N>, O, I, Oh, Ih (default D4,D8,O,I)")
    p.add_argument("--backends", default=",".join(BACKENDS), help="comma list of fourier, escnn (default both)")
    p.add_argument("--batch", type=int, default=512, help="batch size (default 512)")
    p.add_argument("--rounds", type=int, default=8, help="timed rounds, fastest kept (default 8)")
    p.add_argument("--width", type=int, default=512, help="hidden width W of the plain MLP (default 512)")
    p.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    args = p.parse_args(argv)
    groups = [g.strip() for g in args.groups.split(",") if g.strip()]
    backends = [b.strip() for b in args.backends.split(",") if b.strip()]
    try:
        check_args(groups, backends, args.batch, args.rounds, args.width)
    except ValueError as e:
        p.error(str(e))
    if args.threads < 1:
        p.error(f"--threads must be >= 1, got {args.threads}")
    if "escnn" in backends and importlib.util.find_spec("escnn") is None:
        from agents.equivariant.escnn_mlp import ESCNN_MISSING

        p.error(ESCNN_MISSING)
    from agents import runtime

    settings = runtime.configure(threads=args.threads)  # a gmdp-bench worker's settings
    torch.manual_seed(0)
    rows = measure(groups, backends, args.batch, args.rounds, args.width)
    clock = "CPU time of this thread" if args.threads == 1 else "wall time"
    print(f"torch {torch.__version__}; runtime settings {settings} (agents.runtime.configure, as in gmdp-bench "
          f"workers); batch {args.batch}, width {args.width}, fastest of {args.rounds} rounds ({clock}); "
          f"plain train {rows[0]['plain_train_ms']:.1f} ms, fwd {rows[0]['plain_fwd_ms']:.1f} ms")
    print(format_table(rows, backends))
    return rows


if __name__ == "__main__":
    main()
