"""A short, fixed measurement of the machine a run ran on, so that run times from different machines compare.

Every attempt of a run measures it before it builds its agent (``history[i]["calibration"]`` in
``run.json``, and the run's ``calibration``) and again after each checkpoint
(``history[i]["checkpoint_calibrations"]``), so that load which comes or goes during a run is seen. The
report divides a run's times by the mean of all these (:func:`benchmarks.store.calibration_seconds`): the
normalized time counts how many calibration workloads would fit in it, on whatever machine.
:func:`spread` (``python -m benchmarks.calibration STORE``) shows how far that brings together the times
of seeds that did the same work.

The workload is what a TD-MPC step is made of: small float32 MLP forwards and backwards (matrix products,
ELU, LayerNorm) through torch on the run's own threads, at the batch and width of preset ``cpu``. The
``seconds`` recorded are the fastest of ``repeats`` timed rounds, so another process sharing the core for a
moment does not count. It uses its own generator: the run's RNG streams are untouched.
"""

from __future__ import annotations

import argparse
import time
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import pandas as pd

#: Name and version of the workload; change the version whenever the workload changes (times of two
#: versions do not compare).
WORKLOAD = "told-mlp"
VERSION = 1
_BATCH, _IN, _WIDTH, _OUT = 256, 64, 256, 64
_ITERS = 40  # forward + backward passes per timed round (about 0.1 s on a 2026 x86 core)


def measure(repeats: int = 5) -> dict[str, Any]:
    """Time the fixed workload; ``{"workload", "version", "seconds", "rounds", "threads"}`` where ``seconds``
    is the fastest round of ``_ITERS`` MLP forward and backward passes."""
    import torch
    import torch.nn.functional as F

    # Plain tensors from a generator of its own: building nn modules would draw from torch's global RNG.
    gen = torch.Generator().manual_seed(0)
    shapes = [(_WIDTH, _IN), (_WIDTH,), (_WIDTH, _WIDTH), (_WIDTH,), (_OUT, _WIDTH), (_OUT,)]
    w1, b1, w2, b2, w3, b3 = [(torch.randn(s, generator=gen) * 0.05).requires_grad_() for s in shapes]
    params = (w1, b1, w2, b2, w3, b3)

    def loss() -> torch.Tensor:
        h = F.elu(F.layer_norm(F.linear(x, w1, b1), (_WIDTH,)))
        h = F.elu(F.linear(h, w2, b2))
        return F.linear(h, w3, b3).square().mean()

    x = torch.randn(_BATCH, _IN, generator=gen)
    rounds = []
    for _ in range(repeats + 1):  # the first round warms the allocator and kernels up and is not counted
        t0 = time.perf_counter()
        for _ in range(_ITERS):
            torch.autograd.grad(loss(), params)
        rounds.append(time.perf_counter() - t0)
    return {"workload": WORKLOAD, "version": VERSION, "seconds": min(rounds[1:]), "rounds": repeats,
            "threads": torch.get_num_threads()}


def spread(runs: pd.DataFrame) -> pd.DataFrame:
    """How far normalization brings together the times of runs that did the same work.

    ``runs``: :func:`benchmarks.store.load_runs`' frame. Finished runs with a calibration are grouped by what
    fixes their work (label, env, preset, target steps); seeds of one group run the same networks for the
    same number of steps, so their times differ by the machine and its load, not by the work. Per group of
    two or more: the calibration seconds' range, and the max / min ratio of the raw times and of the
    normalized times (time / calibration). Normalization helps a group where its ratio is the smaller.
    """
    import pandas as pd

    done = runs[(runs["status"] == "done") & runs["wall_s"].notna() & runs["calibration_s"].notna()]
    rows = []
    for (label, env, preset, steps), g in done.groupby(["label", "env", "preset", "target_steps"], sort=True):
        if len(g) < 2:
            continue
        raw = g["wall_s"].astype("float64")
        norm = raw / g["calibration_s"].astype("float64")
        rows.append({"label": label, "env": env, "preset": preset, "steps": int(steps), "runs": len(g),
                     "calibration_s": f"{g['calibration_s'].min():.3f}-{g['calibration_s'].max():.3f}",
                     "raw_s": f"{raw.min():.0f}-{raw.max():.0f}",
                     "raw_ratio": raw.max() / raw.min(), "normalized_ratio": norm.max() / norm.min()})
    return pd.DataFrame(rows, columns=["label", "env", "preset", "steps", "runs", "calibration_s", "raw_s",
                                       "raw_ratio", "normalized_ratio"])


def build_parser() -> argparse.ArgumentParser:
    """The parser of ``python -m benchmarks.calibration``."""
    ap = argparse.ArgumentParser(prog="python -m benchmarks.calibration",
                                 description="How far the calibration normalizes the times of the runs of a "
                                             "results store that did the same work (max / min over seeds).")
    ap.add_argument("stores", nargs="+", metavar="STORE", help="a gmdp-bench results folder")
    return ap


def main(argv: list[str] | None = None) -> int:
    """``python -m benchmarks.calibration STORE [STORE ...]``: print :func:`spread` of the stores' runs together
    (the same run rerun into another store on another machine counts as one more seed) as a markdown table."""
    import pandas as pd

    from benchmarks.store import StoreMismatch, existing_store, load_runs

    ap = build_parser()
    args = ap.parse_args(argv)
    try:
        frames = [load_runs(existing_store(s)) for s in args.stores]
    except StoreMismatch as e:
        ap.error(str(e))  # one line and exit status 2, as gmdp-bench's own errors
    frames = [f for f in frames if len(f)]
    table = spread(pd.concat(frames, ignore_index=True)) if frames else pd.DataFrame()
    if table.empty:
        print(f"{' '.join(args.stores)}: no two finished, calibrated runs did the same work")
        return 0
    print("| algorithm | env | preset | steps | runs | calibration s | raw time s | raw max/min | "
          "normalized max/min |\n|---|---|---|---|---|---|---|---|---|")
    for r in table.itertuples():
        print(f"| {r.label} | {r.env} | {r.preset} | {r.steps:,} | {r.runs} | {r.calibration_s} | {r.raw_s} | "
              f"{r.raw_ratio:.2f} | {r.normalized_ratio:.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
