"""A short, fixed measurement of the machine a run ran on, so that run times from different machines compare.

Every attempt of a run measures it before it builds its agent (``history[i]["calibration"]`` in
``run.json``, and the run's ``calibration``) and again after each checkpoint
(``history[i]["checkpoint_calibrations"]``), so that load which comes or goes during a run is seen. The
report divides a run's times by the mean of all these (:func:`benchmarks.store.calibration_seconds`): the
normalized time counts how many calibration workloads would fit in it, on whatever machine.
How far that brings together the times of seeds that did the same work: :mod:`benchmarks.calibration_spread`.

The workload is what a TD-MPC step is made of: small float32 MLP forwards and backwards (matrix products,
ELU, LayerNorm) through torch on the run's own threads, at the batch and width of preset ``cpu``. The
``seconds`` recorded are the fastest of ``repeats`` timed rounds, so another process sharing the core for a
moment does not count. It uses its own generator: the run's RNG streams are untouched.
"""

from __future__ import annotations

import time
from typing import Any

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
