"""``torch.compile`` for an agent's hot paths (config ``compile=True``), with a record of what it compiled.

Each hot path (the planner's value estimate, the update's targets and losses, the policy loss) is compiled
with static shapes and without graph breaks (``dynamic=False, fullgraph=True``): a graph is specialized to
the shapes it was called with, and every new set of shapes compiles one more graph. The shapes of a run
are fixed except for the planning horizon, which TD-MPC's schedule grows from ``horizon_schedule_init``
to ``horizon``, so a run compiles ``horizon - horizon_schedule_init + 1`` value graphs and one graph per
update function (forward and backward), and nothing after that. A recompile beyond that bound is an
error, not a silent fall back to eager (``recompile_limit`` with ``fullgraph``), and each compiled
function keeps its own graphs (``isolate_recompiles``), so agents in one process do not share a budget.

Eager stays the reference: the same Python functions run uncompiled with ``compile=False``.
"""

from __future__ import annotations

import contextlib
import inspect
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import torch

__all__ = ["CompiledFn", "compile_support"]

log = logging.getLogger(__name__)


def compile_support() -> str | None:
    """Why this torch cannot run ``compile=True`` (it needs per-call recompile limits), or None."""
    params = inspect.signature(torch.compile).parameters
    if "isolate_recompiles" not in params or "recompile_limit" not in params:
        return (f"compile=True needs a torch whose torch.compile takes isolate_recompiles and recompile_limit "
                f"(2.13 has them); this is torch {torch.__version__}")
    return None


@dataclass
class CompiledFn:
    """``fn`` under ``torch.compile`` (static shapes, one graph per input shapes, at most ``max_graphs``).

    ``graphs`` maps the tensor arguments' (shape, stride, requires_grad) of every call that compiled a graph
    to that call's wall time in seconds (compilation of the forward and the backward graph, plus one
    execution). Call it like ``fn``.
    """

    fn: Callable[..., Any]
    name: str
    max_graphs: int
    graphs: dict[tuple, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self._compiled = torch.compile(self.fn, dynamic=False, fullgraph=True, recompile_limit=self.max_graphs,
                                       isolate_recompiles=True)

    def __call__(self, *args: Any) -> Any:
        # What the graphs are specialized on: the shapes, strides and autograd state of the tensors.
        key = tuple((tuple(a.shape), a.stride(), a.requires_grad) if isinstance(a, torch.Tensor) else a for a in args)
        if key in self.graphs:
            return self._compiled(*args)
        t = time.perf_counter()
        # The backward graph is compiled now, not at the first backward pass, so that its cost is counted here.
        with _eager_backward_compile():
            out = self._compiled(*args)
        self.graphs[key] = time.perf_counter() - t
        log.info("torch.compile: %s graph %d for shapes %s in %.1f s", self.name, len(self.graphs),
                 [k[0] for k in key if isinstance(k, tuple)], self.graphs[key])
        return out

    @property
    def seconds(self) -> float:
        """Total wall time of the calls that compiled a graph."""
        return sum(self.graphs.values())


def _eager_backward_compile() -> contextlib.AbstractContextManager:
    config = torch._functorch.config
    if hasattr(config, "force_non_lazy_backward_lowering"):
        return config.patch(force_non_lazy_backward_lowering=True)
    return contextlib.nullcontext()
