"""gmdp-bench: benchmark sweeps of the agents on the gmdp envs, a results store, rliable plots.

>>> import benchmarks
>>> df = benchmarks.load("runs")       # one row per eval episode: algo, env, seed, env_step, return, score
>>> runs = benchmarks.load_runs("runs")  # one row per run: status, steps, timings, parameter count

The command line is ``gmdp-bench`` (:mod:`benchmarks.cli`).
"""

from benchmarks.store import load, load_runs

__all__ = ["load", "load_runs"]
