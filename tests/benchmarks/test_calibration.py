"""The machine calibration every attempt of a run records (benchmarks.calibration)."""

from __future__ import annotations

import torch

from benchmarks import calibration


def test_measure_times_the_fixed_workload_and_touches_no_global_state() -> None:
    rng, threads = torch.random.get_rng_state(), torch.get_num_threads()
    m = calibration.measure(repeats=2)
    assert (m["workload"], m["version"], m["rounds"]) == (calibration.WORKLOAD, calibration.VERSION, 2)
    assert 0 < m["seconds"] < 60 and m["threads"] == threads
    # the run's RNG streams and thread count are as they were (control: a draw does change the state)
    assert torch.equal(torch.random.get_rng_state(), rng) and torch.get_num_threads() == threads
    torch.rand(1)
    assert not torch.equal(torch.random.get_rng_state(), rng)
