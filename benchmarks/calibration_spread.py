"""How far the calibration (:mod:`benchmarks.calibration`) brings together the times of runs that did the
same work: ``python -m benchmarks.calibration_spread STORE [STORE ...]`` prints it as a markdown table.
"""

from __future__ import annotations

import argparse

import pandas as pd

from benchmarks.store import StoreMismatch, existing_store, load_runs


def spread(runs: pd.DataFrame) -> pd.DataFrame:
    """How far normalization brings together the times of runs that did the same work.

    ``runs``: :func:`benchmarks.store.load_runs`' frame. Finished runs with a calibration are grouped by what
    fixes their work (label, env, preset, target steps); seeds of one group run the same networks for the
    same number of steps, so their times differ by the machine and its load, not by the work. Per group of
    two or more: the calibration seconds' range, and the max / min ratio of the raw times and of the
    normalized times (time / calibration). Normalization helps a group where its ratio is the smaller.
    """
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
    """The parser of ``python -m benchmarks.calibration_spread``."""
    ap = argparse.ArgumentParser(prog="python -m benchmarks.calibration_spread",
                                 description="How far the calibration normalizes the times of the runs of a "
                                             "results store that did the same work (max / min over seeds).")
    ap.add_argument("stores", nargs="+", metavar="STORE", help="a gmdp-bench results folder")
    return ap


def main(argv: list[str] | None = None) -> int:
    """``python -m benchmarks.calibration_spread STORE [STORE ...]``: print :func:`spread` of the stores' runs together
    (the same run rerun into another store on another machine counts as one more seed) as a markdown table."""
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
