"""Where an agent step's time goes: CPU time per aten operator, and per kind of operator.

torch.profiler attributes time to the wrong operators on small CPU ops with shapes recorded (we saw
it inflate elementwise ops 10-40x), so this times each dispatched operator directly instead.
"""

from __future__ import annotations

import collections
import time

from torch.utils._python_dispatch import TorchDispatchMode

__all__ = ["OpTimes", "KINDS"]

# aten operator names (overload packets, trailing ``_`` of in-place variants ignored) per kind.
KINDS = {
    "matmul": ("mm", "bmm", "addmm", "baddbmm", "matmul", "linear", "addmv", "mv"),
    "activation": ("elu", "elu_backward", "exp", "clamp", "clamp_max", "clamp_min", "maximum", "tanh",
                   "tanh_backward", "relu", "threshold_backward", "sigmoid", "softplus"),
    # Free (metadata-only) ops: their time is dispatch overhead.
    "view": ("view", "_unsafe_view", "reshape", "slice", "select", "t", "transpose", "expand", "unsqueeze",
             "squeeze", "as_strided", "permute", "split", "split_with_sizes", "unbind", "alias", "detach",
             "new_empty", "empty", "empty_like", "empty_strided"),
    "copy": ("cat", "clone", "copy_", "contiguous", "_to_copy", "stack", "index", "gather"),
    "reduction": ("sum", "mean", "var", "std", "norm", "max", "min", "amax", "argmax", "topk", "native_layer_norm",
                  "native_batch_norm"),
}


def kind_of(op: str) -> str:
    """A key of :data:`KINDS`, or ``elementwise`` (everything else)."""
    for kind, names in KINDS.items():
        if op in names or op.rstrip("_") in names:
            return kind
    return "elementwise"


class OpTimes(TorchDispatchMode):
    """Context that accumulates the CPU time (this thread) and call count of every aten operator."""

    def __init__(self) -> None:
        super().__init__()
        self.ms: dict[str, float] = collections.defaultdict(float)
        self.calls: dict[str, int] = collections.defaultdict(int)

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        t = time.thread_time()
        out = func(*args, **(kwargs or {}))
        name = func.overloadpacket.__name__
        self.ms[name] += 1e3 * (time.thread_time() - t)
        self.calls[name] += 1
        return out

    def by_kind(self) -> dict[str, float]:
        """Milliseconds per kind of operator (:func:`kind_of`), views and other free ops included."""
        out: dict[str, float] = collections.defaultdict(float)
        for op, ms in self.ms.items():
            out[kind_of(op)] += ms
        return dict(out)

    def summary(self, top: int = 5) -> str:
        """One line: total, per kind, and the ``top`` most expensive operators."""
        total = sum(self.ms.values())
        kinds = ", ".join(f"{k} {v:.0f}" for k, v in sorted(self.by_kind().items(), key=lambda kv: -kv[1]))
        ops = ", ".join(f"{op} {ms:.0f} ({self.calls[op]})"
                        for op, ms in sorted(self.ms.items(), key=lambda kv: -kv[1])[:top])
        return f"total {total:.0f} ms: {kinds}; top ops (calls): {ops}"
