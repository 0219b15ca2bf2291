"""Where an agent step's time goes: CPU time per aten operator, and per kind of operator.

torch.profiler attributes time to the wrong operators on small CPU ops with shapes recorded (we saw
it inflate elementwise ops 10-40x), so :class:`OpTimes` times each dispatched operator directly instead.
Compiled code cannot run under a dispatch mode (dynamo skips such frames), so :class:`CompiledOpTimes`
reads torch.profiler (shapes not recorded) for compiled variants: the aten operators that inductor leaves
to their library kernels (GEMMs) by kind as above, its own generated kernels as ``compiled kernels``, and
the compiled regions' guards and wrappers as ``compile runtime``.
"""

from __future__ import annotations

import collections
import time

from torch.utils._python_dispatch import TorchDispatchMode

__all__ = ["OpTimes", "CompiledOpTimes", "KINDS"]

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


# torch.profiler events of compiled code that are not aten operators: the generated kernels' graph call
# (its self time is inductor's own kernels) and the runtime around it (guards, wrappers).
_COMPILED_KERNELS = ("## Call CompiledFxGraph",)
_COMPILE_RUNTIME = ("TorchDynamo Cache Lookup", "Torch-Compiled Region", "AOTDispatcher", "Pregraph bytecode",
                    "CompiledFunction")


class CompiledOpTimes:
    """Context that profiles (torch.profiler) and sums self CPU time per aten operator or compiled region."""

    def __enter__(self) -> CompiledOpTimes:
        from torch.profiler import ProfilerActivity, profile

        self._prof = profile(activities=[ProfilerActivity.CPU])
        self._prof.__enter__()
        return self

    def __exit__(self, *exc) -> None:
        self._prof.__exit__(*exc)
        self.ms: dict[str, float] = collections.defaultdict(float)
        self.calls: dict[str, int] = collections.defaultdict(int)
        for ev in self._prof.key_averages():
            name = ev.key.removeprefix("aten::") if ev.key.startswith("aten::") else _region(ev.key)
            if name is None:  # Python-level wrappers (autograd Functions' names, record_function ranges)
                continue
            self.ms[name] += ev.self_cpu_time_total / 1e3
            self.calls[name] += ev.count

    def by_kind(self) -> dict[str, float]:
        """Milliseconds per kind: :func:`kind_of` for aten operators, ``compiled kernels``, ``compile runtime``."""
        out: dict[str, float] = collections.defaultdict(float)
        for op, ms in self.ms.items():
            out[op if op in ("compiled kernels", "compile runtime") else kind_of(op)] += ms
        return dict(out)

    summary = OpTimes.summary


def _region(key: str) -> str | None:
    if key.startswith(_COMPILED_KERNELS):
        return "compiled kernels"
    if key.startswith(_COMPILE_RUNTIME):
        return "compile runtime"
    return None
