"""G-equivariant MLP on regular-representation fields, computed in the irrep (Fourier) basis.

Same function class and parameter count as :class:`agents.equivariant.escnn_mlp.EscnnMLP`
(escnn ``nn.Linear`` layers, regular hidden fields, pointwise ELU), but each linear layer is applied
block-diagonally in the isotypic basis instead of as a dense expanded matrix. By Schur's lemma an
equivariant map between representations made of real-type irreps is, in the irrep basis, one
matrix ``W_rho`` (out copies x in copies of ``rho``) per irrep, acting identically on each of the
``d_rho`` coordinates of the irrep. A layer between ``c_in`` and ``c_out`` regular fields thus costs
``c_in c_out sum(d^3)`` multiply-adds per sample instead of ``c_in c_out |G|^2``, plus two ``|G| x |G|``
changes of basis around the pointwise nonlinearity (which lives in the group basis).

Layout (what makes it fast on CPUs): hidden activations are stored feature-major with the batch
innermost, ``(|G|, c, B)`` in the group basis. The isotypic basis is ordered
``(irrep, m, copy, channel)`` where ``m`` is the coordinate the group acts on, so that

* a change of basis is one GEMM of the ``|G| x |G|`` matrix with a ``(|G|, c B)`` view, and
* each irrep block is a contiguous ``(d, d c, B)`` tensor, multiplied by its weight in one
  ``bmm`` (the weight expanded with stride 0 over ``d``) without transposes.

Groups and representations are :mod:`agents.equivariant.irreps` objects, computed with numpy from
the env's symmetry (no escnn). Inputs and outputs are in their representation's own basis: for a
field the env's layout, for a regular field one entry per group element (escnn's conventions, so the
names below say "escnn basis"). Inputs and outputs that are direct sums
(:func:`agents.equivariant.irreps.directsum`, e.g. ``latent + action``) are
cut into segments where their change of basis is block diagonal; runs of regular fields inside them
(a latent of regular fields) use the cheap ``|G| x |G|`` transforms instead of a dense one.

Three stages have hand-written forward and backward passes (``torch.autograd.Function``), because
composing them from differentiable ops costs extra passes over the widest activations:

* :class:`_IrrepBlocks`: every irrep block's GEMM writes into row ranges of one output buffer, and
  the backward writes its gradients the same way (composed, ``split``/``cat`` copy every activation
  four times);
* :class:`_LayerNormTanh`: TD-MPC's Q-trunk LayerNorm + Tanh over the columns of ``(|G| c, B)``;
* :class:`_ELUInPlace`: ELU as ``max(x, exp(min(x, 0)) - 1)``, ~25% cheaper than torch's kernel.

Under ``torch.func`` transforms (vmap over stacked parameters) the same maps run as composite torch
ops (``_is_plain`` decides); the tests check that both paths agree, gradients included.

Micro-benchmark (plain ``53-512-512-50`` MLP vs the equal-parameter equivariant one, both backends)::

    python -m agents.equivariant.fourier --groups D4,D8,O,I [--threads 1] [--rounds 8]

Per-irrep weights are views into one flat parameter. The group, its irreps and the changes of basis
are built once with numpy at construction; the layers keep the changes of basis as (non-persistent) tensor
buffers and every size as an int, so the forward pass is plain torch and reads no numpy array (what
``torch.compile`` traces). It holds no cached state (so optimizer and EMA updates take effect immediately)
and works under ``torch.func.vmap`` / ``functional_call`` over stacked parameters.

Only groups whose irreps are all of real type are supported (dihedral groups, O, I, Oh, Ih, C1, C2);
groups with complex-type irreps (cyclic C_N for N >= 3, T) raise a ``ValueError`` pointing to the
escnn backend (:mod:`agents.equivariant.irreps` refuses to build them).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from torch.autograd.function import once_differentiable

from agents.equivariant.irreps import IrrepGroup
from agents.equivariant.mlp import tdmpc_init_scale

__all__ = ["FourierLinear", "FourierMLP", "check_fourier_group"]

# An irrep is keyed by its id (a tuple); orders below are always the group's ``irreps()`` order.
IrrepId = tuple


def _irrep_key(irrep_id) -> IrrepId:
    return tuple(irrep_id)


def _group_tables(group: IrrepGroup) -> tuple[list, list[IrrepId], dict[IrrepId, int], object, IrrepId]:
    """(irreps, irrep ids, dims by id, regular representation, trivial id) of ``group``."""
    irreps = group.irreps()
    ids = [_irrep_key(irr.id) for irr in irreps]
    dims = {i: irr.size for i, irr in zip(ids, irreps)}
    return irreps, ids, dims, group.regular_representation, _irrep_key(group.trivial_representation.id)


def check_fourier_group(group) -> None:
    """Raise ``ValueError`` unless ``group`` is an :class:`~agents.equivariant.irreps.IrrepGroup`.

    Such a group is finite with real-type irreps only: :mod:`agents.equivariant.irreps` raises for any
    other group (``irreps.from_symmetry(symmetry, "C8")`` names the escnn backend).
    """
    if not isinstance(group, IrrepGroup):
        raise ValueError(
            f"the fourier backend takes an agents.equivariant.irreps group (irreps.from_symmetry(symmetry, name)), "
            f"got {type(group).__name__} {getattr(group, 'name', '')!r}".rstrip()
        )


class _Segment:
    """A contiguous range ``[start, stop)`` of a layer side's escnn basis, in the isotypic basis.

    Either ``n_fields`` regular fields (``regular``; activations in the ``(|G|, c B)`` group-basis
    layout, changes of basis the ``|G| x |G|`` ones of one field, copies are ``(copy j, channel)``
    pairs, ``d * n_fields`` per irrep) or any other representation given by its irreps and change of
    basis (activations ``(size, B)``). ``counts[rho]`` is the number of copies of irrep ``rho``;
    ``to_iso`` (rows ``(irrep, m, copy)``) maps the escnn basis to the isotypic basis, ``from_iso`` back.
    """

    def __init__(self, group, start: int, irreps_ids: Sequence, cob: np.ndarray, cob_inv: np.ndarray,
                 n_fields: int | None = None) -> None:
        _, order_ids, dims, _, self.trivial = _group_tables(group)
        self.regular = n_fields is not None
        copies: dict[IrrepId, list[int]] = {r: [] for r in order_ids}
        pos = 0
        for irr_id in irreps_ids:
            key = _irrep_key(irr_id)
            if key not in copies:
                raise ValueError(f"irrep {key} is not an irrep of {group.name}")
            copies[key].append(pos)
            pos += dims[key]
        # Isotypic order (irrep, m, copy): row index -> position in the irrep basis.
        order = [p + m for r in order_ids for m in range(dims[r]) for p in copies[r]]
        self.irreps = [r for r in order_ids if copies[r]]
        self.dims = dims
        mult = int(n_fields) if self.regular else 1
        self.n_fields = mult if self.regular else None
        self.counts = {r: len(copies[r]) * mult for r in self.irreps}
        self.rows: dict[IrrepId, np.ndarray] = {}
        offset = 0
        for r in self.irreps:
            n = dims[r] * len(copies[r])
            self.rows[r] = np.arange(offset, offset + n)
            offset += n
        self.to_iso = np.asarray(cob_inv, dtype=np.float64)[order, :]
        self.from_iso = np.asarray(cob, dtype=np.float64)[:, order]
        self.field_size = self.to_iso.shape[1]  # an int, so that forward passes read no numpy array (compile)
        self.start = int(start)
        self.size = pos * mult
        self.stop = self.start + self.size

    def rows_for(self, subset: Sequence[IrrepId]) -> np.ndarray:
        """Isotypic rows (of one field, for regular segments) of the irreps in ``subset``, in order."""
        return np.concatenate([self.rows[r] for r in subset]) if subset else np.zeros(0, dtype=np.int64)

    def to_layout(self, x: torch.Tensor) -> torch.Tensor:
        """``(B, size)`` escnn-basis slice -> the layer input layout (see class doc)."""
        if self.regular:
            order = self.field_size
            # escnn orders regular fields field-major, (B, c, |G|). Swapping only the two outer axes
            # copies contiguous runs of |G| (about twice as fast as a full transpose to (|G|, c, B));
            # the transposed view is then read directly by the first GEMM.
            return x.reshape(x.shape[0], self.n_fields, order).transpose(0, 1).reshape(-1, order).t()
        return x.t()


def _segments(group, spec) -> list[_Segment]:
    """Split a side (a Representation, or an int: that many regular fields) into segments.

    A representation is cut where its change of basis is block diagonal (as ``directsum``
    builds it); runs of blocks equal to the regular representation become regular segments (cheap
    ``|G| x |G|`` transforms, e.g. a latent of regular fields), the rest generic segments.
    """
    _, _, dims, regular, _ = _group_tables(group)
    reg_ids = [_irrep_key(i) for i in regular.irreps]
    if isinstance(spec, (int, np.integer)):
        if spec < 1:
            raise ValueError(f"the number of regular fields must be positive, got {spec}")
        return [_Segment(group, 0, reg_ids, regular.change_of_basis, regular.change_of_basis_inv, int(spec))]
    rep = spec
    if rep.group != group:
        raise ValueError(f"representation {rep.name} is a representation of {rep.group.name}, not {group.name}")
    cob, cob_inv = np.asarray(rep.change_of_basis), np.asarray(rep.change_of_basis_inv)
    ids = [_irrep_key(i) for i in rep.irreps]
    starts = np.cumsum([0] + [dims[i] for i in ids])
    nz = (np.abs(cob) > 1e-12) | (np.abs(cob_inv.T) > 1e-12)
    rows = np.arange(rep.size)
    last = np.maximum.accumulate(np.where(nz.any(1), np.max(np.where(nz, rows[None, :], -1), axis=1), -1))
    first = np.minimum.accumulate(np.min(np.where(nz, rows[None, :], rep.size), axis=1)[::-1])[::-1]
    # p is a block boundary iff no row above p reaches a column >= p and no row below reaches one < p.
    cuts = [0] + [int(p) for p in starts[1:-1] if last[p - 1] < p and first[p] >= p] + [rep.size]
    blocks = []  # (start, stop, irreps, is_regular)
    k = 0
    for a, b in zip(cuts[:-1], cuts[1:]):
        block_ids = []
        while k < len(ids) and starts[k] < b:
            block_ids.append(ids[k])
            k += 1
        is_reg = (b - a == regular.size and block_ids == reg_ids
                  and np.allclose(cob[a:b, a:b], regular.change_of_basis, atol=1e-9))
        blocks.append((a, b, block_ids, is_reg))
    segments: list[_Segment] = []
    i = 0
    while i < len(blocks):
        j = i
        while j + 1 < len(blocks) and blocks[j + 1][3] == blocks[i][3]:
            j += 1
        a, b = blocks[i][0], blocks[j][1]
        if blocks[i][3]:
            segments.append(_Segment(group, a, reg_ids, regular.change_of_basis, regular.change_of_basis_inv,
                                     j - i + 1))
        else:
            seg_ids = [r for blk in blocks[i:j + 1] for r in blk[2]]
            segments.append(_Segment(group, a, seg_ids, cob[a:b, a:b], cob_inv[a:b, a:b]))
        i = j + 1
    return segments


def _is_plain(*tensors) -> bool:
    """Whether the hand-written kernels may run: eager mode, no tensor wrapped by a torch.func transform.

    Under ``torch.compile`` the composite ops are traced instead, so that the compiler sees (and can fuse)
    every pass; the custom Functions' ``out=`` buffers would hide them from it.
    """
    if torch.compiler.is_compiling():
        return False
    wrapped = torch._C._functorch.is_functorch_wrapped_tensor
    return not any(t is not None and wrapped(t) for t in tensors)


@dataclass(frozen=True)
class _BlockLayout:
    """How a :class:`FourierLinear`'s irrep blocks cut its tensors (each cut is one ``split``).

    The flat ``weight`` splits into ``w_sizes`` chunks, ``bias`` into ``bias_sizes`` (one chunk per
    output segment), and the ``(rows, B)`` isotypic matrix of input segment ``i`` / output segment ``o``
    into ``in_splits[i]`` / ``out_splits[o]`` row chunks, one per irrep (a ``(d, n, B)`` block).
    ``blocks``: per weight chunk ``k``, ``(o, i, d, n_out, n_in, k, a, b, first, bias)``: weight chunk ``k``
    (an ``(n_out, n_in)`` matrix) maps row chunk ``a`` of input ``i`` to row chunk ``b`` of output ``o``;
    ``first`` marks the first contribution to that output chunk, ``bias`` that it adds bias chunk ``o``.
    ``fills``: output chunks without any input copy, ``(o, b, bias)``: the bias alone, or zero.
    ``bias_chunks``: ``(o, b)`` of every output chunk that carries a bias (where the backward sums it).
    """

    w_sizes: tuple[int, ...]
    bias_sizes: tuple[int, ...]
    in_splits: tuple[tuple[int, ...], ...]
    out_splits: tuple[tuple[int, ...], ...]
    blocks: tuple[tuple, ...]
    fills: tuple[tuple, ...]
    bias_chunks: tuple[tuple[int, int], ...]

    @staticmethod
    def build(layer: "FourierLinear", dims: dict) -> "_BlockLayout":
        def splits(segments, used_per):
            return tuple(tuple(dims[r] * seg.counts[r] for r in used) for seg, used in zip(segments, used_per))

        blocks, seen = [], set()
        for k, (o, r, i, n_out, n_in) in enumerate(layer._blocks):
            first = (o, r) not in seen
            seen.add((o, r))
            blocks.append((o, i, dims[r], n_out, n_in, k, layer._in_used[i].index(r), layer._out_used[o].index(r),
                           first, r == layer._trivial and first))
        fills = tuple((o, b, r == layer._trivial) for o, used in enumerate(layer._out_used)
                      for b, r in enumerate(used) if (o, r) not in seen)
        bias_chunks = (tuple((blk[0], blk[7]) for blk in blocks if blk[9])
                       + tuple((o, b) for o, b, bias in fills if bias))
        return _BlockLayout(tuple(layer._w_sizes), tuple(layer._bias_sizes), splits(layer.in_segments, layer._in_used),
                            splits(layer.out_segments, layer._out_used), tuple(blocks), fills, bias_chunks)


class _IrrepBlocks(torch.autograd.Function):
    """The irrep-basis stage of :class:`FourierLinear`: every block GEMM writes into one output buffer.

    Forward and backward write each block's result into row chunks of preallocated ``(rows, B)``
    buffers (``out=`` / in-place accumulation), where composing differentiable ops would join the
    outputs with ``cat`` and the gradients of the inputs again with ``cat``: extra copies of every
    activation. :meth:`FourierLinear._blocks_composite` is the same map in plain ops (used under
    ``torch.func`` transforms); the tests check that both agree, gradients included.
    """

    @staticmethod
    def forward(ctx, layout: _BlockLayout, weight: torch.Tensor, bias: torch.Tensor | None,
                *isos: torch.Tensor) -> tuple[torch.Tensor, ...]:
        batch = isos[0].shape[1]
        ws = weight.split(layout.w_sizes) if layout.w_sizes else ()
        bs = bias.split(layout.bias_sizes) if bias is not None else ()
        xs = [x.split(sp) for x, sp in zip(isos, layout.in_splits)]
        outs = [isos[0].new_empty(sum(sp), batch) for sp in layout.out_splits]
        ys = [y.split(sp) for y, sp in zip(outs, layout.out_splits)]
        for o, i, d, n_out, n_in, k, a, b, first, with_bias in layout.blocks:
            w, xb, yb = ws[k].view(n_out, n_in), xs[i][a], ys[o][b]
            if d == 1:  # (n, B) chunks: a plain GEMM, the bias or the sum fused in
                if not first:
                    yb.addmm_(w, xb)
                elif with_bias:
                    torch.addmm(bs[o].view(n_out, 1), w, xb, out=yb)
                else:
                    torch.mm(w, xb, out=yb)
            else:  # one batched GEMM over the d coordinates, the weight expanded with stride 0
                we, xb, yb = w.expand(d, n_out, n_in), xb.view(d, n_in, batch), yb.view(d, n_out, batch)
                if first:
                    torch.bmm(we, xb, out=yb)
                else:
                    yb.baddbmm_(we, xb)
        for o, b, with_bias in layout.fills:
            if with_bias:
                ys[o][b].copy_(bs[o].view(-1, 1).expand(-1, batch))
            else:
                ys[o][b].zero_()
        ctx.layout = layout
        ctx.save_for_backward(weight, *isos)
        return tuple(outs)

    @staticmethod
    @once_differentiable
    def backward(ctx, *grads: torch.Tensor):
        layout = ctx.layout
        weight, *isos = ctx.saved_tensors
        need_w, need_b, need_x = ctx.needs_input_grad[1], ctx.needs_input_grad[2], ctx.needs_input_grad[3:]
        batch = isos[0].shape[1]
        gs = [g.contiguous().split(sp) for g, sp in zip(grads, layout.out_splits)]
        ws = weight.split(layout.w_sizes) if layout.w_sizes else ()
        xs = [x.split(sp) for x, sp in zip(isos, layout.in_splits)]
        gw = torch.empty_like(weight) if need_w else None
        gws = gw.split(layout.w_sizes) if need_w and layout.w_sizes else ()
        gxs = [torch.empty_like(x) if nx else None for x, nx in zip(isos, need_x)]
        gxss = [gx.split(sp) if gx is not None else None for gx, sp in zip(gxs, layout.in_splits)]
        started = set()
        for o, i, d, n_out, n_in, k, a, b, first, with_bias in layout.blocks:
            g = gs[o][b]
            if need_w:  # sum over the d coordinates of g_m x_m^T
                gwb, xb = gws[k].view(n_out, n_in), xs[i][a]
                if d == 1:
                    torch.mm(g, xb.t(), out=gwb)
                else:
                    g3, x3 = g.view(d, n_out, batch), xb.view(d, n_in, batch)
                    torch.mm(g3[0], x3[0].t(), out=gwb)
                    for m in range(1, d):
                        gwb.addmm_(g3[m], x3[m].t())
            if gxss[i] is not None:
                wt, gxb = ws[k].view(n_out, n_in).t(), gxss[i][a]
                if d > 1:
                    wt, g, gxb = wt.expand(d, n_in, n_out), g.view(d, n_out, batch), gxb.view(d, n_in, batch)
                if (i, a) in started:
                    (gxb.addmm_ if d == 1 else gxb.baddbmm_)(wt, g)
                else:
                    (torch.mm if d == 1 else torch.bmm)(wt, g, out=gxb)
                    started.add((i, a))
        gb = None
        if need_b:
            gb = weight.new_zeros(sum(layout.bias_sizes))
            gbs = gb.split(layout.bias_sizes)
            for o, b in layout.bias_chunks:
                torch.sum(gs[o][b], dim=1, out=gbs[o])
        return (None, gw, gb, *gxs)


class _ELUInPlace(torch.autograd.Function):
    """ELU in place, as ``max(x, exp(min(x, 0)) - 1)``.

    The same function as ``F.elu`` (|difference| <= 6e-8 near 0 in float32), ~25% cheaper: ``exp`` costs
    a quarter of the ``expm1`` that torch's ELU kernel evaluates for every entry, and the hidden ELUs are
    the largest cost of an equivariant layer beyond its GEMMs (sqrt|G| times the entries of tdmpc's).
    """

    @staticmethod
    def forward(ctx, x: torch.Tensor) -> torch.Tensor:
        neg = torch.clamp(x, max=0.0).exp_().sub_(1.0)
        torch.maximum(x, neg, out=x)
        ctx.mark_dirty(x)
        ctx.save_for_backward(x)
        return x

    @staticmethod
    @once_differentiable
    def backward(ctx, gy: torch.Tensor) -> torch.Tensor:
        (y,) = ctx.saved_tensors
        return torch.ops.aten.elu_backward(gy, 1.0, 1.0, 1.0, True, y)


def _elu_(h: torch.Tensor) -> torch.Tensor:
    """ELU in place on a fresh activation (``F.elu_`` under torch.func transforms)."""
    return _ELUInPlace.apply(h) if _is_plain(h) else F.elu_(h)


class _LayerNormTanh(torch.autograd.Function):
    """``tanh(LayerNorm(h))`` over the columns of an ``(|G| c, B)`` matrix, per-field affine, fused by hand.

    Statistics over each column (one sample), weight and bias per field (shared over its |G| entries).
    Composed from torch ops, forward and backward take ~17 passes over the activation; this takes 10.
    Column sums are GEMMs with a ones row (one streaming pass, ~2.5x faster than ``sum(0)`` over the
    outer dimension), and the backward is written in ``h`` rather than the normalized ``xhat`` so that
    ``xhat`` is never materialized. ``FourierMLP._layer_norm_tanh`` has the composite version (used
    under ``torch.func`` transforms), and the tests compare both.
    """

    @staticmethod
    def forward(ctx, h: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor, eps: float) -> torch.Tensor:
        n, batch = h.shape
        c = weight.numel()
        shape = (n // c, c, batch)
        ones = h.new_ones(1, n)
        y = torch.mul(h, h)  # h^2 now, the output below (same buffer)
        mean = torch.mm(ones, h).div_(n)[0]
        var = torch.mm(ones, y).div_(n)[0].sub_(mean.square()).clamp_min_(0.0)
        rstd = var.add_(eps).rsqrt_()
        scale = weight[:, None] * rstd
        shift = bias[:, None] - scale * mean
        torch.addcmul(shift, h.view(shape), scale, out=y.view(shape)).tanh_()
        ctx.save_for_backward(h, weight, mean, rstd, y)
        return y

    @staticmethod
    @once_differentiable
    def backward(ctx, gy: torch.Tensor):
        h, weight, mean, rstd, y = ctx.saved_tensors
        n, batch = h.shape
        c = weight.numel()
        g = n // c
        shape = (g, c, batch)
        gz = torch.ops.aten.tanh_backward(gy.contiguous(), y)  # dL/d(pre-tanh)
        ones = h.new_ones(1, g)
        s1 = torch.mm(ones, gz.view(g, c * batch)).view(c, batch)  # per field and sample: sum of gz
        gh = torch.mul(gz, h)
        s2 = torch.mm(ones, gh.view(g, c * batch)).view(c, batch)  # ... of gz * h
        sx = s2.sub_(mean * s1).mul_(rstd)  # ... of gz * xhat
        gw = sx.sum(1) if ctx.needs_input_grad[1] else None
        gb = s1.sum(1) if ctx.needs_input_grad[2] else None
        if not ctx.needs_input_grad[0]:
            return None, gw, gb, None
        # dL/dh = rstd (w gz - mean(w gz) - xhat mean(w gz xhat)), with xhat = (h - mean) rstd.
        a = torch.mv(s1.t(), weight).div_(n)
        b = torch.mv(sx.t(), weight).div_(n)
        const = rstd * (rstd * b * mean - a)
        torch.addcmul(const, gz.view(shape), weight[:, None] * rstd, out=gh.view(shape))
        gh.view(shape).addcmul_(h.view(shape), -(rstd * rstd * b))
        return gh, gw, gb, None


class FourierLinear(nn.Module):
    """G-equivariant linear map, computed in the irrep basis, with escnn ``nn.Linear``'s parameters.

    Args:
        group: an :class:`~agents.equivariant.irreps.IrrepGroup`.
        in_type, out_type: a Representation of ``group`` or an int (that many regular fields).
        bias: learn a bias on the trivial irreps of the output (escnn's convention).

    Parameters: ``weight`` (flat; for every irrep shared by input and output, an ``(n_out, n_in)``
    block per pair of segments, in the isotypic basis) and ``bias`` (one per trivial irrep copy of the
    output), so the count equals that of escnn's ``nn.Linear`` between the same field types.
    Initialization matches escnn's ``generalized_he_init`` (each block entry ~ N(0, 1 / n_in), n_in the
    input copies of that irrep); the bias starts at zero.

    :meth:`forward` maps ``(B, in_size)`` to ``(B, out_size)`` in escnn's bases (regular fields
    field-major); :class:`FourierMLP` calls the layout-level :meth:`apply_iso` between layers.
    """

    def __init__(self, group, in_type, out_type, bias: bool = True) -> None:
        super().__init__()
        check_fourier_group(group)
        self.group = group
        self.in_segments = _segments(group, in_type)
        self.out_segments = _segments(group, out_type)
        self.in_size = sum(s.size for s in self.in_segments)
        self.out_size = sum(s.size for s in self.out_segments)
        dtype = torch.get_default_dtype()
        _, order_ids, dims, _, trivial = _group_tables(group)
        in_irreps = {r for s in self.in_segments for r in s.irreps}
        out_irreps = {r for s in self.out_segments for r in s.irreps}
        has_bias = bool(bias) and trivial in out_irreps
        self._trivial = trivial if has_bias else None
        # Input segments: the irreps that reach the output; split sizes of their isotypic rows.
        self._in_used = [[r for r in s.irreps if r in out_irreps] for s in self.in_segments]
        # Output segments: irreps with weights and/or the bias.
        self._out_used = [[r for r in s.irreps if r in in_irreps or r == self._trivial] for s in self.out_segments]
        total_in = {r: sum(s.counts.get(r, 0) for s in self.in_segments) for r in order_ids}
        # Weight blocks in flat order (out segment, irrep, in segment): (o, r, i, n_out, n_in).
        self._blocks = []
        for o, (so, used_o) in enumerate(zip(self.out_segments, self._out_used)):
            for r in used_o:
                for i, (si, used_i) in enumerate(zip(self.in_segments, self._in_used)):
                    if r in used_i:
                        self._blocks.append((o, r, i, so.counts[r], si.counts[r]))
        self._w_sizes = [a * b for *_, a, b in self._blocks]
        self._init_std = [1.0 / math.sqrt(total_in[r]) for _, r, *_ in self._blocks]
        self._bias_sizes = [s.counts[trivial] if has_bias and trivial in s.counts else 0 for s in self.out_segments]
        self._dims = dims
        # Changes of basis restricted to the irreps that are used: constants, never stale.
        for i, (s, used) in enumerate(zip(self.in_segments, self._in_used)):
            self.register_buffer(f"to_iso_{i}", torch.as_tensor(s.to_iso[s.rows_for(used), :], dtype=dtype),
                                 persistent=False)
        for o, (s, used) in enumerate(zip(self.out_segments, self._out_used)):
            self.register_buffer(f"from_iso_{o}", torch.as_tensor(s.from_iso[:, s.rows_for(used)], dtype=dtype),
                                 persistent=False)
        self._layout = _BlockLayout.build(self, dims)
        self.weight = nn.Parameter(torch.empty(sum(self._w_sizes), dtype=dtype))
        self.bias = nn.Parameter(torch.zeros(sum(self._bias_sizes), dtype=dtype)) if has_bias else None
        self.reset_parameters()

    @property
    def n_params(self) -> int:
        """Number of learnable scalars (equals escnn ``nn.Linear``'s)."""
        return sum(p.numel() for p in self.parameters())

    def init_std(self) -> torch.Tensor:
        """Per-entry std of ``weight`` at initialization: ``1 / sqrt(n_in)`` for an irrep's block, where
        ``n_in`` counts the input copies of that irrep (escnn's ``generalized_he_init`` for real irreps)."""
        parts = [torch.full((n,), s, dtype=self.weight.dtype) for n, s in zip(self._w_sizes, self._init_std)]
        return torch.cat(parts) if parts else torch.zeros(0, dtype=self.weight.dtype)

    @torch.no_grad()
    def reset_parameters(self) -> None:
        """Draw ``weight`` ~ N(0, init_std()^2) (escnn's generalized He init); zero the bias."""
        self.weight.copy_(torch.randn_like(self.weight) * self.init_std().to(self.weight.device))
        if self.bias is not None:
            self.bias.zero_()

    def split_input(self, x: torch.Tensor) -> list[torch.Tensor]:
        """``(B, in_size)`` escnn basis -> per input segment, its layout for :meth:`apply_iso`."""
        if len(self.in_segments) == 1:
            return [self.in_segments[0].to_layout(x)]
        return [s.to_layout(x[:, s.start:s.stop]) for s in self.in_segments]

    @staticmethod
    def join_output(ys: list[torch.Tensor]) -> torch.Tensor:
        """Per output segment results of ``apply_iso(..., escnn_out=True)`` -> ``(B, out_size)``."""
        return ys[0] if len(ys) == 1 else torch.cat(ys, dim=1)

    def apply_iso(self, xs: list[torch.Tensor], batch: int, escnn_out: bool = False) -> list[torch.Tensor]:
        """Apply the layer in the internal layout.

        Args:
            xs: per input segment: regular: ``(|G|, c B)`` in the group basis; other: ``(size, B)`` in
                its escnn basis (any strides).
            batch: B.
            escnn_out: return every output segment as ``(B, size)`` in escnn's basis (the last layer).

        Returns:
            Per output segment: regular: ``(|G|, c B)`` in the group basis (unless ``escnn_out``);
            other: ``(B, size)``.
        """
        isos = [torch.mm(getattr(self, f"to_iso_{i}"), x).reshape(-1, batch) for i, x in enumerate(xs)]
        if _is_plain(self.weight, *isos):
            outs = _IrrepBlocks.apply(self._layout, self.weight, self.bias, *isos)
        else:  # under torch.func transforms (vmap over stacked parameters): the same map in plain ops
            outs = self._blocks_composite(isos, batch)
        ys = []
        for o, (s, out) in enumerate(zip(self.out_segments, outs)):
            mat = getattr(self, f"from_iso_{o}")
            if s.regular and not escnn_out:
                ys.append(torch.mm(mat, out.reshape(mat.shape[1], -1)))
            elif s.regular:
                # (c B, |G|) = out^T Q^T, then swap the outer axes to escnn's field-major (B, c, |G|).
                y = torch.mm(out.reshape(mat.shape[1], -1).t(), mat.t())
                ys.append(y.reshape(s.n_fields, batch, -1).transpose(0, 1).reshape(batch, -1))
            else:
                ys.append(torch.mm(out.t(), mat.t()))
        return ys

    def _blocks_composite(self, isos: list[torch.Tensor], batch: int) -> list[torch.Tensor]:
        """:class:`_IrrepBlocks` in differentiable, vmappable torch ops (split, GEMMs, cat)."""
        blocks = []
        for i, iso in enumerate(isos):
            sizes = self._layout.in_splits[i]
            parts = torch.split(iso, sizes, dim=0) if sizes else ()
            blocks.append({r: p.reshape(self._dims[r], -1, batch) for r, p in zip(self._in_used[i], parts)})
        weights = torch.split(self.weight, self._w_sizes) if self._w_sizes else ()
        biases = torch.split(self.bias, self._bias_sizes) if self.bias is not None else None
        acc: dict[tuple[int, IrrepId], torch.Tensor] = {}
        for (o, r, i, n_out, n_in), w in zip(self._blocks, weights):
            w = w.reshape(n_out, n_in)
            xb, d = blocks[i][r], self._dims[r]
            # Batch-innermost GEMMs, as the Function does: torch.compile lowers matmul(matrix, stack) to a
            # GEMM over transposed copies of the activations instead.
            y = torch.mm(w, xb[0]).unsqueeze(0) if d == 1 else torch.bmm(w.expand(d, n_out, n_in), xb)
            if r == self._trivial and (o, r) not in acc:
                y = y + biases[o].reshape(1, -1, 1)
            acc[(o, r)] = y if (o, r) not in acc else acc[(o, r)] + y
        outs = []
        for o, used in enumerate(self._out_used):
            parts = []
            for r in used:
                if (o, r) not in acc:  # the bias alone (no input copy of the trivial irrep)
                    acc[(o, r)] = biases[o].reshape(1, -1, 1).expand(1, -1, batch)
                parts.append(acc[(o, r)].reshape(-1, batch))
            outs.append(parts[0] if len(parts) == 1 else torch.cat(parts, dim=0))
        return outs

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``(B, in_size) -> (B, out_size)``, both in escnn's bases (regular fields field-major)."""
        if x.dim() != 2 or x.shape[1] != self.in_size:
            raise ValueError(f"FourierLinear expected inputs of shape (B, {self.in_size}), got {tuple(x.shape)}")
        batch = x.shape[0]
        return self.join_output(self.apply_iso(self.split_input(x), batch, escnn_out=True))

    def expanded(self) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Dense ``(matrix (out_size, in_size), bias (out_size,) or None)`` in escnn's bases."""
        eye = torch.eye(self.in_size, dtype=self.weight.dtype, device=self.weight.device)
        zero = torch.zeros(1, self.in_size, dtype=self.weight.dtype, device=self.weight.device)
        b = self.forward(zero)[0]
        return (self.forward(eye) - b).t(), (b if self.bias is not None else None)

    def extra_repr(self) -> str:
        kinds = lambda segs: "+".join(f"{s.n_fields}reg" if s.regular else str(s.size) for s in segs)  # noqa: E731
        return f"in={kinds(self.in_segments)}, out={kinds(self.out_segments)}, bias={self.bias is not None}"


class FourierMLP(nn.Module):
    """Equivariant MLP ``in_repr -> [regular]*h_1 -> ... -> [regular]*h_k -> out_repr`` in the irrep basis.

    Counterpart of :class:`agents.equivariant.escnn_mlp.EscnnMLP`: the same constructor arguments (for an
    :class:`~agents.equivariant.irreps.IrrepGroup` and its representations), function class and parameter count.

    Args:
        group: an :class:`~agents.equivariant.irreps.IrrepGroup` (D_N, O, I, Oh, Ih, C1, C2).
        in_repr: Representation of the input; inputs are in its basis.
        hidden_fields: number of regular fields per hidden layer (may be empty: one linear layer).
        out_repr: Representation of the output.
        first_layer_norm_tanh: TD-MPC's Q trunk: after the first linear an equivariant LayerNorm (mean
            and variance over all hidden features, eps 1e-5; weight and bias per field, shared over its
            |G| entries) and Tanh instead of ELU.

    Parameters: ``layers.{i}.weight`` / ``layers.{i}.bias`` (see :class:`FourierLinear`) and
    ``norm_weight`` / ``norm_bias``. Zeroing ``layers[-1].weight`` (and bias) zeroes the output.
    """

    def __init__(
        self,
        group,
        in_repr,
        hidden_fields: Sequence[int],
        out_repr,
        first_layer_norm_tanh: bool = False,
    ) -> None:
        super().__init__()
        check_fourier_group(group)
        try:
            hidden = [int(h) for h in hidden_fields]
        except (TypeError, ValueError):
            raise ValueError(f"hidden_fields must be a sequence of positive integers, got {hidden_fields!r}") from None
        if any(h < 1 for h in hidden):
            raise ValueError(f"hidden_fields must be positive integers, got {hidden}")
        if first_layer_norm_tanh and not hidden:
            raise ValueError("first_layer_norm_tanh=True needs at least one hidden layer (hidden_fields is empty)")
        for what, rep in (("in_repr", in_repr), ("out_repr", out_repr)):
            if rep.group != group:
                raise ValueError(f"{what} must be a representation of {group.name}, got one of {rep.group.name}")

        self.group = group
        self.in_repr = in_repr
        self.out_repr = out_repr
        self.hidden_fields = tuple(hidden)
        self.first_layer_norm_tanh = bool(first_layer_norm_tanh)
        self.order = int(group.order())
        # Plain ints: a forward pass under torch.compile must read no numpy array (a representation's size
        # is its numpy change of basis' shape, which dynamo would guard on as a tensor).
        self.in_size = int(in_repr.size)
        self.out_size = int(out_repr.size)

        sides = [in_repr, *hidden, out_repr]
        self.layers = nn.ModuleList(FourierLinear(group, a, b) for a, b in zip(sides[:-1], sides[1:]))
        with torch.no_grad():  # the same starting scale as the escnn backend (TD-MPC's init)
            for layer in self.layers:
                layer.weight.mul_(tdmpc_init_scale(layer.expanded()[0]))
        if self.first_layer_norm_tanh:
            self.norm_weight = nn.Parameter(torch.ones(hidden[0]))
            self.norm_bias = nn.Parameter(torch.zeros(hidden[0]))
        else:
            self.norm_weight = None
            self.norm_bias = None

    def _layer_norm_tanh(self, h: torch.Tensor, c: int, batch: int) -> torch.Tensor:
        # Statistics over all |G| c features of each sample (invariant under the regular permutations).
        # In the (|G| c, B) layout a sample is a column: reductions over the outer dimension and one
        # broadcast addcmul are each one vectorized pass, where var_mean/batch_norm over it are 10-30x
        # slower. E[h^2] - E[h]^2 is safe here: pre-activations are near zero-mean at TD-MPC's init scale.
        # _LayerNormTanh computes the same with a hand-written backward; this composite serves torch.func.
        n = self.order * c
        h2 = h.reshape(n, batch)
        if _is_plain(h2, self.norm_weight):
            return _LayerNormTanh.apply(h2, self.norm_weight, self.norm_bias, 1e-5).reshape(self.order, c * batch)
        mean = h2.sum(0) / n
        var = (h2.square().sum(0) / n - mean.square()).clamp_min(0.0)
        scale = self.norm_weight[:, None] * torch.rsqrt(var + 1e-5)  # (c, B)
        shift = self.norm_bias[:, None] - scale * mean
        out = torch.addcmul(shift, h2.reshape(self.order, c, batch), scale)
        return torch.tanh(out).reshape(self.order, c * batch)

    # Under torch.compile every call is one nested region: its graph is compiled once per input shape and
    # reused at every step of a rollout and by the twin Q heads (compiling is then several times cheaper).
    # In eager mode the decorator only calls forward.
    @torch.compiler.nested_compile_region
    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Map ``(B, in_repr.size)`` to ``(B, out_repr.size)`` (plain tensors, escnn's bases)."""
        if x.dim() != 2 or x.shape[1] != self.in_size:
            raise ValueError(f"FourierMLP expected inputs of shape (B, {self.in_size}), got {tuple(x.shape)}")
        batch = x.shape[0]
        # Between layers activations stay in the (|G|, c B) group-basis layout: no transposes.
        hs = self.layers[0].split_input(x)
        n = len(self.layers)
        for i, layer in enumerate(self.layers):
            hs = layer.apply_iso(hs, batch, escnn_out=i == n - 1)
            if i == n - 1:
                break
            (h,) = hs
            if i == 0 and self.norm_weight is not None:
                hs = [self._layer_norm_tanh(h, self.hidden_fields[0], batch)]
            else:
                hs = [_elu_(h)]  # in place: h is a fresh GEMM output that nothing else reads
        return self.layers[-1].join_output(hs)

    def expanded(self) -> list[tuple[torch.Tensor, torch.Tensor | None]]:
        """Dense (matrix, bias) of every layer in escnn's bases (as ``EscnnMLP.expanded``)."""
        return [layer.expanded() for layer in self.layers]

    @torch.no_grad()
    def export(self) -> nn.Sequential:
        """A plain torch module (Linear/ELU/LayerNorm/Tanh) with identical outputs, in eval mode.

        It is a snapshot: later updates of this module's parameters do not reach it.
        """
        mods: list[nn.Module] = []
        mats = self.expanded()
        for i, (w, b) in enumerate(mats):
            lin = nn.Linear(w.shape[1], w.shape[0], bias=b is not None, dtype=w.dtype, device=w.device)
            lin.weight.copy_(w)
            if b is not None:
                lin.bias.copy_(b)
            mods.append(lin)
            if i == len(mats) - 1:
                break
            if i == 0 and self.norm_weight is not None:
                c = self.hidden_fields[0]
                ln = nn.LayerNorm(c * self.order, eps=1e-5, dtype=w.dtype, device=w.device)
                # escnn orders fields field-major, so each field's scalar repeats over |G| entries.
                ln.weight.copy_(self.norm_weight.repeat_interleave(self.order))
                ln.bias.copy_(self.norm_bias.repeat_interleave(self.order))
                mods += [ln, nn.Tanh()]
            else:
                mods.append(nn.ELU())
        return nn.Sequential(*mods).eval()

    def extra_repr(self) -> str:
        return (f"group={self.group.name}, in={self.in_size}, hidden_fields={list(self.hidden_fields)}, "
                f"out={self.out_size}, first_layer_norm_tanh={self.first_layer_norm_tanh}")


def _benchmark(groups: Sequence[str], batch: int, rounds: int, with_escnn: bool) -> list[dict]:
    """Micro-benchmark: plain ``53 -> 512 -> 512 -> 50`` MLP vs the equal-parameter equivariant MLP.

    The equivariant MLP has hidden widths ``round(512 / sqrt|G|)`` regular fields and a latent of
    ``round(50 / sqrt|G|)`` regular fields; its input is 53-dimensional (vectors plus scalars). Times
    are the minimum over ``rounds`` interleaved repetitions (CPU time of this thread when torch runs
    single-threaded, which is robust to other processes on the machine; wall time otherwise).
    Returns one dict per group with train-step (forward + backward + Adam) and forward ratios.
    """
    import time

    from gmdp_envs.symmetry import GeometricSymmetry

    from .irreps import directsum, from_symmetry

    clock = time.thread_time if torch.get_num_threads() == 1 else time.perf_counter

    def train_step(net, x):
        opt = torch.optim.Adam(net.parameters(), 1e-3)

        def step():
            opt.zero_grad(set_to_none=True)
            net(x).square().mean().backward()
            opt.step()
        return step

    def forward(net, x):
        def fwd():
            with torch.no_grad():
                net(x)
        return fwd

    def best_times(fns: dict) -> dict:
        best = {k: float("inf") for k in fns}
        for f in fns.values():  # warm-up
            f()
            f()
        for _ in range(rounds):
            for k, f in fns.items():
                t = clock()
                f()
                best[k] = min(best[k], clock() - t)
        return best

    plain = nn.Sequential(nn.Linear(53, 512), nn.ELU(), nn.Linear(512, 512), nn.ELU(), nn.Linear(512, 50))
    x = torch.randn(batch, 53)
    rows = []
    for name in groups:
        if name not in ("O", "I", "Oh", "Ih") and not (name[:1] == "D" and name[1:].isdigit()):
            raise ValueError(f"unknown benchmark group {name!r}; allowed: D<N>, O, I, Oh, Ih")
        dim = 2 if name.startswith("D") else 3
        n_vec = 26 if dim == 2 else 17  # vector fields, then scalars up to 53 inputs
        spec = [(f"v{i}", "vector") for i in range(n_vec)] + [(f"s{i}", "scalar") for i in range(53 - n_vec * dim)]
        sym = GeometricSymmetry.from_spec(dim, f"O({dim})", spec, [("a", "vector")])
        G, obs, _ = from_symmetry(sym, name)
        in_repr = directsum(obs)
        scale = math.sqrt(G.order())
        c, c_lat = round(512 / scale), max(1, round(50 / scale))
        latent = directsum([G.regular_representation] * c_lat)
        nets = {"fourier": FourierMLP(G, in_repr, [c, c], latent)}
        if with_escnn:
            from .escnn_mlp import EscnnMLP

            eg, obs_type, _ = sym.to_escnn(name)
            nets["escnn"] = EscnnMLP(eg, list(obs_type.representations), [c, c], [eg.regular_representation] * c_lat)
        tr = best_times({"plain": train_step(plain, x), **{k: train_step(n, x) for k, n in nets.items()}})
        for n in nets.values():
            n.eval()  # escnn: cached expanded matrices, its fastest inference
        fw = best_times({"plain": forward(plain, x), **{k: forward(n, x) for k, n in nets.items()}})
        row = {"group": name, "order": G.order(), "fields": c, "latent": latent.size,
               "params": sum(p.numel() for p in nets["fourier"].parameters()),
               "plain_params": sum(p.numel() for p in plain.parameters()),
               "plain_train_ms": 1e3 * tr["plain"], "plain_fwd_ms": 1e3 * fw["plain"]}
        for k in nets:
            row[f"{k}_train_x"] = tr[k] / tr["plain"]
            row[f"{k}_fwd_x"] = fw[k] / fw["plain"]
        rows.append(row)
    return rows


def main(argv: Sequence[str] | None = None) -> None:
    """``python -m agents.equivariant.fourier [--groups D4,D8,O,I] [--threads 1] ...``: print the table."""
    import argparse

    ap = argparse.ArgumentParser(description=_benchmark.__doc__.splitlines()[0])
    ap.add_argument("--groups", default="D4,D8,O,I")
    ap.add_argument("--batch", type=int, default=512)
    ap.add_argument("--rounds", type=int, default=8)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--no-escnn", action="store_true", help="skip the (slow) escnn backend")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    rows = _benchmark(args.groups.split(","), args.batch, args.rounds, not args.no_escnn)
    backends = ["fourier"] + ([] if args.no_escnn else ["escnn"])
    head = "| G | \\|G\\| | fields | latent | params (plain) | " + " | ".join(
        f"{b} train / plain | {b} fwd / plain" for b in backends) + " |"
    print(f"batch {args.batch}, {args.threads} thread(s), min of {args.rounds} rounds; "
          f"plain train {rows[0]['plain_train_ms']:.1f} ms, fwd {rows[0]['plain_fwd_ms']:.1f} ms")
    print(head)
    print("|" + "---|" * (5 + 2 * len(backends)))
    for r in rows:
        cells = " | ".join(f"{r[f'{b}_train_x']:.2f}x | {r[f'{b}_fwd_x']:.2f}x" for b in backends)
        print(f"| {r['group']} | {r['order']} | {r['fields']} | {r['latent']} | {r['params']} ({r['plain_params']}) "
              f"| {cells} |")


if __name__ == "__main__":
    main()
