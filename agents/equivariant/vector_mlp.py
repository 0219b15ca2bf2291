"""The ``vector`` backend: MLPs on scalar and vector channels, exactly equivariant to O(d) or SO(d).

Features of a layer are channels of three kinds: scalars ``s`` (B, S), pseudoscalars ``p`` (B, P; only
under O(2), where the Reacher's angles and torques are pseudoscalars) and vectors ``v`` (B, d, V;
coordinate-major, so that mixing channels is one matmul). One hidden layer (:class:`GatedLayer`):

1. mixes the vector channels linearly, ``H = W_v v`` (M channels; under SO(2) also ``+ W_J J v``, J the
   quarter turn, which commutes with rotations only);
2. makes invariants from them: the norms ``|H_k|`` (so the first layer turns vector inputs into scalars),
   and in 2D the signed areas ``c_k = <H_k, J H_{k+1}>`` (pseudoscalars under O(2), scalars under SO(2));
3. scalars ``s' = ELU(W_s [s, |H|, c or p'^2] + b)`` (or LayerNorm + Tanh, TD-MPC's Q trunk); under O(2)
   pseudoscalars ``p' = (W_p [p, c]) * sigmoid(gate(s'))``, whose squares feed the scalars;
4. vectors ``v' = H * sigmoid(gate(s'))``, plus under SO(3) a gated cross product ``H x H_{k+1}`` and
   under O(2) ``(W p') * J H`` (a pseudoscalar times a pseudovector is a vector).

Every operation is built from inner products, norms, cross products (SO(3)) and J (SO(2), or paired with
a pseudoscalar under O(2)), so each layer commutes with every element of the group. The last layer is
linear (per kind, a bias on scalars only). O(d)-equivariant maps of vectors are sums of invariant functions
times the input vectors (Villar et al. 2021), which such a network represents with the norms of learned
mixtures supplying the inner products (as GVP, Jing et al. 2021, does).

Flat tensors (observations, actions, latents) map to channels through a :class:`Layout`: each field is a
scalar, pseudoscalar, vector or pseudovector; under SO(d) pseudo kinds are their plain kinds; under O(2) a
pseudovector ``a`` enters as the vector ``J a``; under O(3) pseudo kinds are refused (no GMDP task has
them, and O(3)'s parity would need its own channels).

Why hand-written rather than e3nn: see the performance page (benchmarks/speed/README.md); e3nn has no O(2).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .mlp_base import LAYER_NORM_EPS

__all__ = ["Layout", "Width", "GatedLayer", "VectorMLP", "VectorPair", "Splitter", "vector_mlp_param_count"]

_NORM_EPS = 1e-8  # inside the square root of a norm: finite gradients at 0


@dataclass(frozen=True)
class Layout:
    """Where the scalar, pseudoscalar and vector channels sit in a flat tensor, for O(dim) or SO(dim).

    Attributes:
        dim: 2 or 3.
        proper: SO(dim) (pseudo kinds count as plain ones).
        s_idx, p_idx: flat indices of the scalar / pseudoscalar channels.
        v_idx: (dim, V) flat indices of the vector channels' coordinates.
        v_sign: (dim, V) signs applied after gathering (a 2D pseudovector enters as J a = (-a_y, a_x)).
        size: length of the flat tensor.
    """

    dim: int
    proper: bool
    s_idx: tuple[int, ...]
    p_idx: tuple[int, ...]
    v_idx: tuple[tuple[int, ...], ...]
    v_sign: tuple[tuple[float, ...], ...]
    size: int

    @property
    def n_s(self) -> int:
        return len(self.s_idx)

    @property
    def n_p(self) -> int:
        return len(self.p_idx)

    @property
    def n_v(self) -> int:
        return len(self.v_idx[0]) if self.v_idx else 0

    @staticmethod
    def of_fields(fields: Sequence, dim: int, proper: bool, offset: int = 0) -> Layout:
        """The layout of a flat vector made of ``fields`` (objects with ``kind``, ``start``, ``stop``)."""
        s, p, v, sign = [], [], [], []
        for f in fields:
            kind = f.kind
            if proper:
                kind = {"pseudoscalar": "scalar", "pseudovector": "vector"}.get(kind, kind)
            elif dim == 3 and kind.startswith("pseudo"):
                raise ValueError(f"field {f.name!r} is a {kind}: the vector backend supports pseudo kinds under "
                                 "O(3) nowhere (use SO3, or a finite group)")
            start = f.start + offset
            if kind == "scalar":
                s.append(start)
            elif kind == "pseudoscalar":
                p.append(start)
            elif kind == "vector":
                v.append(tuple(range(start, start + dim)))
                sign.append((1.0,) * dim)
            else:  # a 2D pseudovector under O(2): J a = (-a_y, a_x) is a vector
                v.append((start + 1, start))
                sign.append((-1.0, 1.0))
        size = max(f.stop for f in fields) + offset
        return Layout(dim, proper, tuple(s), tuple(p), _transpose(v, dim), _transpose(sign, dim), size)

    @staticmethod
    def latent(dim: int, proper: bool, n_s: int, n_p: int, n_v: int) -> Layout:
        """The latent: ``n_s`` scalars, ``n_p`` pseudoscalars, then ``n_v`` vectors coordinate-major."""
        base = n_s + n_p
        v = [tuple(base + i * n_v + k for i in range(dim)) for k in range(n_v)]
        return Layout(dim, proper, tuple(range(n_s)), tuple(range(n_s, base)), _transpose(v, dim),
                      _transpose([(1.0,) * dim] * n_v, dim), base + dim * n_v)

    def concat(self, other: Layout) -> Layout:
        """The layout of ``torch.cat([x, y], -1)`` for ``x`` laid out as self and ``y`` as ``other``."""
        o = self.size
        v = tuple(a + tuple(i + o for i in b) for a, b in zip(self.v_idx, other.v_idx)) if other.n_v else self.v_idx
        if not self.n_v:
            v = tuple(tuple(i + o for i in b) for b in other.v_idx)
        sign = (tuple(a + b for a, b in zip(self.v_sign, other.v_sign)) if self.n_v and other.n_v
                else (self.v_sign or other.v_sign))
        return Layout(self.dim, self.proper, self.s_idx + tuple(i + o for i in other.s_idx),
                      self.p_idx + tuple(i + o for i in other.p_idx), v, sign, o + other.size)

    def rho(self, g: Tensor) -> Tensor:
        """(size, size) matrix of the orthogonal ``g`` (dim, dim) on the flat tensor."""
        out = torch.zeros(self.size, self.size, dtype=g.dtype)
        det = torch.linalg.det(g).sign()
        for i in self.s_idx:
            out[i, i] = 1.0
        for i in self.p_idx:
            out[i, i] = 1.0 if self.proper else det
        idx = torch.tensor(self.v_idx).reshape(self.dim, -1)
        sgn = torch.tensor(self.v_sign, dtype=g.dtype).reshape(self.dim, -1)
        for k in range(self.n_v):
            # channel k is sgn * x[idx]; it transforms by g, so x[idx] transforms by diag(sgn) g diag(sgn)
            block = sgn[:, k, None] * g * sgn[None, :, k]
            out[idx[:, k, None], idx[None, :, k]] = block
        return out


def _transpose(rows: list[tuple], dim: int) -> tuple[tuple, ...]:
    return tuple(tuple(r[i] for r in rows) for i in range(dim)) if rows else ()


@dataclass(frozen=True)
class Width:
    """Channels of a hidden layer: ``s`` scalars, ``p`` pseudoscalars, ``v`` mixed vector channels;
    ``vectors_out``/``pseudo_out``: whether the layer outputs them (an invariant head's hidden layers only
    use them to make scalars)."""

    s: int
    p: int
    v: int
    vectors_out: bool = True
    pseudo_out: bool = True


def _shapes(dim: int, proper: bool, n_s: int, n_p: int, n_v: int, w: Width) -> dict[str, tuple[int, ...]]:
    """Parameter shapes of a :class:`GatedLayer` from ``(n_s, n_p, n_v)`` input channels to ``w``."""
    so2, so3, o2 = proper and dim == 2, proper and dim == 3, (not proper) and dim == 2
    m = w.v if n_v else 0
    pm = w.p if o2 and n_p + m else 0
    shapes: dict[str, tuple[int, ...]] = {}
    if m:
        shapes["w_v"] = (m, n_v)
        if so2:
            shapes["w_j"] = (m, n_v)
    if pm:
        shapes["w_p"] = (pm, n_p + (m if m else 0))
    n_scal = n_s + m + (m if so2 and m else 0) + pm
    shapes["w_s"] = (w.s, n_scal)
    shapes["b_s"] = (w.s,)
    n_gate = (m if w.vectors_out else 0) * (2 if so3 else 1) + (pm if w.pseudo_out else 0)
    if n_gate:
        shapes["w_g"] = (n_gate, w.s)
        shapes["b_g"] = (n_gate,)
    if o2 and m and pm and w.vectors_out and w.pseudo_out:
        shapes["w_pv"] = (m, pm)
    return shapes


def _out_counts(shapes: dict[str, tuple[int, ...]], w: Width) -> tuple[int, int, int]:
    """(scalars, pseudoscalars, vectors) a :class:`GatedLayer` with these parameter shapes outputs."""
    p = shapes["w_p"][0] if "w_p" in shapes and w.pseudo_out else 0
    return w.s, p, (shapes["w_v"][0] if "w_v" in shapes and w.vectors_out else 0)


def _init(module: nn.Module) -> None:
    """TD-MPC's init for a module's own parameters: orthogonal weights, zero biases."""
    with torch.no_grad():
        for p in module.parameters(recurse=False):
            if p.ndim == 2:
                nn.init.orthogonal_(p)
            else:
                nn.init.zeros_(p)


def _norm(x: Tensor) -> Tensor:
    """(B, d, C) -> (B, C) norms (dim 1: coordinates). Not torch.linalg.vector_norm: many times slower here."""
    return (x * x).sum(1).add(_NORM_EPS).sqrt()


def _quarter_turn(x: Tensor) -> Tensor:
    """J x = (-x_y, x_x) for (B, 2, C) channels."""
    return torch.stack([-x[:, 1], x[:, 0]], dim=1)


class GatedLayer(nn.Module):
    """One hidden layer (see the module docstring): ``(s, p, v)`` in, ``(s', p', v')`` out."""

    def __init__(self, dim: int, proper: bool, n_in: tuple[int, int, int], width: Width,
                 layer_norm_tanh: bool = False) -> None:
        super().__init__()
        self.dim, self.proper, self.width = dim, proper, width
        self.so2, self.so3, self.o2 = proper and dim == 2, proper and dim == 3, (not proper) and dim == 2
        self.shapes = _shapes(dim, proper, *n_in, width)
        for name, shape in self.shapes.items():
            self.register_parameter(name, nn.Parameter(torch.empty(shape)))
        self.n_out = _out_counts(self.shapes, width)
        self.m = self.shapes["w_v"][0] if "w_v" in self.shapes else 0
        self.pm = self.shapes["w_p"][0] if "w_p" in self.shapes else 0
        self.ln = nn.LayerNorm(width.s, eps=LAYER_NORM_EPS) if layer_norm_tanh else None
        _init(self)

    def forward(self, s: Tensor, p: Tensor, v: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        scal = [s]
        h = None
        if self.m:
            h = F.linear(v, self.w_v)  # (B, d, M)
            if self.so2:
                h = h + F.linear(_quarter_turn(v), self.w_j)
            scal.append(_norm(h))
            if self.dim == 2:
                c = (h * _quarter_turn(h.roll(1, dims=2))).sum(1)  # signed areas (B, M)
        pre_p = None
        if self.pm:
            pre_p = F.linear(torch.cat([p, c], 1) if self.m else p, self.w_p)
            scal.append(pre_p * pre_p)
        elif self.so2 and self.m:
            scal.append(c)
        pre = F.linear(torch.cat(scal, 1), self.w_s, self.b_s)
        s_out = torch.tanh(self.ln(pre)) if self.ln is not None else F.elu(pre)
        p_out, v_out = s.new_zeros(s.shape[0], 0), s.new_zeros(s.shape[0], self.dim, 0)
        if "w_g" in self.shapes:
            gates = torch.sigmoid(F.linear(s_out, self.w_g, self.b_g))
            i = 0
            if self.width.vectors_out and self.m:
                v_out = h * gates[:, None, : self.m]
                i = self.m
                if self.so3:
                    v_out = v_out + torch.cross(h, h.roll(1, dims=2), dim=1) * (2 * gates[:, None, i : i + self.m] - 1)
                    i += self.m
            if self.width.pseudo_out and self.pm:
                p_out = pre_p * gates[:, i : i + self.pm]
                if "w_pv" in self.shapes:
                    v_out = v_out + _quarter_turn(h) * F.linear(p_out, self.w_pv)[:, None, :]
        return s_out, p_out, v_out


class VectorMLP(nn.Module):
    """An equivariant MLP from one :class:`Layout` to another: :class:`GatedLayer` s, then a linear layer.

    Args:
        in_layout, out_layout: the flat input and output (same ``dim`` and ``proper``).
        hidden: the :class:`Width` of each hidden layer (at least one).
        first_layer_norm_tanh: LayerNorm + Tanh on the first layer's scalars instead of ELU (TD-MPC's Q trunk).
    """

    def __init__(self, in_layout: Layout, hidden: Sequence[Width], out_layout: Layout,
                 first_layer_norm_tanh: bool = False) -> None:
        super().__init__()
        if not hidden:
            raise ValueError("VectorMLP needs at least one hidden layer")
        if (in_layout.dim, in_layout.proper) != (out_layout.dim, out_layout.proper):
            raise ValueError("in_layout and out_layout must be for the same group")
        self.dim, self.proper = in_layout.dim, in_layout.proper
        self.in_layout, self.out_layout = in_layout, out_layout
        self.in_size, self.out_size = in_layout.size, out_layout.size
        layers, n = [], (in_layout.n_s, in_layout.n_p, in_layout.n_v)
        for i, w in enumerate(hidden):
            layer = GatedLayer(self.dim, self.proper, n, w, layer_norm_tanh=first_layer_norm_tanh and i == 0)
            layers.append(layer)
            n = layer.n_out
        self.hidden = nn.ModuleList(layers)
        self.last = _LinearOut(self.dim, self.proper, n, out_layout)
        self.split = Splitter(in_layout)

    def forward(self, x: Tensor) -> Tensor:
        """(B, in_size) -> (B, out_size)."""
        if x.shape[-1] != self.in_size:
            raise ValueError(f"expected inputs with last dimension {self.in_size}, got {tuple(x.shape)}")
        return self.forward_channels(*self.split(x))

    def forward_channels(self, s: Tensor, p: Tensor, v: Tensor) -> Tensor:
        """The network on input channels ``s`` (B, S), ``p`` (B, P), ``v`` (B, dim, V): (B, out_size)."""
        for layer in self.hidden:
            s, p, v = layer(s, p, v)
        return self.last(s, p, v)

    def extra_repr(self) -> str:
        return f"dim={self.dim}, proper={self.proper}, in={self.in_size}, out={self.out_size}"


class Splitter(nn.Module):
    """A flat tensor laid out as ``layout`` -> its channels ``(s, p, v)``: views where the layout is a latent's
    (:meth:`Layout.latent`), else gathers."""

    def __init__(self, layout: Layout) -> None:
        super().__init__()
        self.dim, self.n_s, self.n_p, self.n_v = layout.dim, layout.n_s, layout.n_p, layout.n_v
        self.contiguous = layout == Layout.latent(layout.dim, layout.proper, layout.n_s, layout.n_p, layout.n_v)
        for name, idx in (("_s_idx", layout.s_idx), ("_p_idx", layout.p_idx)):
            self.register_buffer(name, torch.tensor(idx, dtype=torch.long), persistent=False)
        self.register_buffer("_v_idx", torch.tensor(layout.v_idx, dtype=torch.long).reshape(self.dim, -1),
                             persistent=False)
        self.register_buffer("_v_sign", torch.tensor(layout.v_sign).reshape(self.dim, -1), persistent=False)

    def forward(self, x: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        if self.contiguous:
            base = self.n_s + self.n_p
            return x[:, : self.n_s], x[:, self.n_s : base], x[:, base:].reshape(x.shape[0], self.dim, self.n_v)
        return x[:, self._s_idx], x[:, self._p_idx], x[:, self._v_idx] * self._v_sign


class VectorPair(nn.Module):
    """A :class:`VectorMLP` on ``concat(z, a)`` called as ``forward(z, a)``, without concatenating the flat
    tensors: each is split into channels (the latent by views), then the channels are joined."""

    def __init__(self, net: VectorMLP, z_layout: Layout, a_layout: Layout) -> None:
        super().__init__()
        if net.in_layout != z_layout.concat(a_layout):
            raise ValueError("net must take concat(z, a) laid out as z_layout.concat(a_layout)")
        self.net, self.split_z, self.split_a = net, Splitter(z_layout), Splitter(a_layout)

    def forward(self, z: Tensor, a: Tensor) -> Tensor:
        (sz, pz, vz), (sa, pa, va) = self.split_z(z), self.split_a(a)
        return self.net.forward_channels(torch.cat([sz, sa], 1), torch.cat([pz, pa], 1), torch.cat([vz, va], 2))


class _LinearOut(nn.Module):
    """The last layer: linear per kind (bias on scalars only), scattered into the output layout."""

    def __init__(self, dim: int, proper: bool, n_in: tuple[int, int, int], out: Layout) -> None:
        super().__init__()
        self.dim, self.so2 = dim, proper and dim == 2
        self.shapes = _last_shapes(dim, proper, n_in, out)
        for name, shape in self.shapes.items():
            self.register_parameter(name, nn.Parameter(torch.empty(shape)))
        _init(self)
        order = list(out.s_idx) + list(out.p_idx) + [i for row in out.v_idx for i in row]
        perm = torch.empty(out.size, dtype=torch.long)
        perm[torch.tensor(order, dtype=torch.long)] = torch.arange(out.size)
        self.register_buffer("_perm", perm, persistent=False)
        self.permute = not torch.equal(perm, torch.arange(out.size))  # a latent output is in order
        self.signed = any(x != 1.0 for row in out.v_sign for x in row)
        # A 2D pseudovector output a = -J v: gather (v_y, v_x) with signs (1, -1) = v_sign of its input.
        self.register_buffer("_v_sign", torch.tensor(out.v_sign).reshape(-1) if out.n_v else torch.zeros(0),
                             persistent=False)
        self.n_out = (out.n_s, out.n_p, out.n_v)

    def forward(self, s: Tensor, p: Tensor, v: Tensor) -> Tensor:
        parts = []
        if "w_s" in self.shapes:
            parts.append(F.linear(s, self.w_s, self.b_s))
        if "w_p" in self.shapes:
            parts.append(F.linear(p, self.w_p))
        if "w_v" in self.shapes:
            out_v = F.linear(v, self.w_v)
            if self.so2:
                out_v = out_v + F.linear(_quarter_turn(v), self.w_j)
            out_v = out_v.reshape(v.shape[0], -1)
            parts.append(out_v * self._v_sign if self.signed else out_v)
        out = torch.cat(parts, 1) if len(parts) > 1 else parts[0]
        return out[:, self._perm] if self.permute else out


def _last_shapes(dim: int, proper: bool, n_in: tuple[int, int, int], out: Layout) -> dict[str, tuple[int, ...]]:
    n_s, n_p, n_v = n_in
    if (out.n_p and not n_p) or (out.n_v and not n_v):
        raise ValueError(f"the last hidden layer has no channels for the output's pseudoscalars / vectors "
                         f"(hidden {n_in}, output {(out.n_s, out.n_p, out.n_v)})")
    shapes: dict[str, tuple[int, ...]] = {}
    if out.n_s:
        shapes["w_s"], shapes["b_s"] = (out.n_s, n_s), (out.n_s,)
    if out.n_p:
        shapes["w_p"] = (out.n_p, n_p)
    if out.n_v:
        shapes["w_v"] = (out.n_v, n_v)
        if proper and dim == 2:
            shapes["w_j"] = (out.n_v, n_v)
    return shapes


def vector_mlp_param_count(in_layout: Layout, hidden: Sequence[Width], out_layout: Layout,
                           first_layer_norm_tanh: bool = False) -> int:
    """Exact parameter count of ``VectorMLP(in_layout, hidden, out_layout, ...)`` without building it."""
    dim, proper = in_layout.dim, in_layout.proper
    total, n = 0, (in_layout.n_s, in_layout.n_p, in_layout.n_v)
    for i, w in enumerate(hidden):
        shapes = _shapes(dim, proper, *n, w)
        total += sum(_numel(s) for s in shapes.values())
        if first_layer_norm_tanh and i == 0:
            total += 2 * w.s
        n = _out_counts(shapes, w)
    return total + sum(_numel(s) for s in _last_shapes(dim, proper, n, out_layout).values())


def _numel(shape: tuple[int, ...]) -> int:
    out = 1
    for x in shape:
        out *= x
    return out
