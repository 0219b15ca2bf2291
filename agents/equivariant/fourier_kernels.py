"""The fourier backend's hand-written kernels, each with the same map in composite torch ops.

Three stages of a fourier layer have hand-written forward and backward passes (``torch.autograd.Function``),
because composing them from differentiable ops costs extra passes over the widest activations:

* :func:`irrep_blocks`: the irrep-basis linear map of a layer, every irrep block's GEMM writing into row
  ranges of one output buffer, and the backward writing its gradients the same way (composed,
  ``split``/``cat`` copy every activation four times);
* :func:`layer_norm_tanh`: TD-MPC's Q-trunk LayerNorm + Tanh over the columns of ``(|G| c, B)``;
* :func:`elu_`: ELU as ``max(x, exp(min(x, 0)) - 1)``, ~25% cheaper than torch's kernel.

Each function runs its hand-written kernel in eager mode and the composite version of the same map under
``torch.func`` transforms (vmap over stacked parameters) and under ``torch.compile`` (``_is_plain`` decides);
the tests check that both paths agree, gradients included. Activations are feature-major with the batch
innermost (the layout of :mod:`agents.equivariant.fourier_mlp`); the blocks are those of a
:class:`~agents.equivariant.fourier_layout.BlockLayout`.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch.autograd.function import once_differentiable

from agents.equivariant.fourier_layout import BlockLayout

__all__ = ["irrep_blocks", "layer_norm_tanh", "elu_"]


def _is_plain(*tensors) -> bool:
    """Whether the hand-written kernels may run: eager mode, no tensor wrapped by a torch.func transform.

    Under ``torch.compile`` the composite ops are traced instead, so that the compiler sees (and can fuse)
    every pass; the custom Functions' ``out=`` buffers would hide them from it.
    """
    if torch.compiler.is_compiling():
        return False
    wrapped = torch._C._functorch.is_functorch_wrapped_tensor
    return not any(t is not None and wrapped(t) for t in tensors)


class _IrrepBlocks(torch.autograd.Function):
    """The irrep-basis stage of a fourier layer: every block GEMM writes into one output buffer.

    Forward and backward write each block's result into row chunks of preallocated ``(rows, B)``
    buffers (``out=`` / in-place accumulation), where composing differentiable ops would join the
    outputs with ``cat`` and the gradients of the inputs again with ``cat``: extra copies of every
    activation. :func:`_irrep_blocks_composite` is the same map in plain ops (used under
    ``torch.func`` transforms); the tests check that both agree, gradients included.
    """

    @staticmethod
    def forward(ctx, layout: BlockLayout, weight: torch.Tensor, bias: torch.Tensor | None,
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


class _LayerNormTanh(torch.autograd.Function):
    """``tanh(LayerNorm(h))`` over the columns of an ``(|G| c, B)`` matrix, per-field affine, fused by hand.

    Statistics over each column (one sample), weight and bias per field (shared over its |G| entries).
    Composed from torch ops, forward and backward take ~17 passes over the activation; this takes 10.
    Column sums are GEMMs with a ones row (one streaming pass, ~2.5x faster than ``sum(0)`` over the
    outer dimension), and the backward is written in ``h`` rather than the normalized ``xhat`` so that
    ``xhat`` is never materialized. :func:`_layer_norm_tanh_composite` is the same map (used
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


def _irrep_blocks_composite(layout: BlockLayout, weight: torch.Tensor, bias: torch.Tensor | None,
                            isos: list[torch.Tensor], batch: int) -> list[torch.Tensor]:
    """:class:`_IrrepBlocks` in differentiable, vmappable torch ops (split, GEMMs, cat)."""
    xs = [torch.split(iso, sizes, dim=0) if sizes else () for iso, sizes in zip(isos, layout.in_splits)]
    weights = torch.split(weight, layout.w_sizes) if layout.w_sizes else ()
    biases = torch.split(bias, layout.bias_sizes) if bias is not None else None
    acc: dict[tuple[int, int], torch.Tensor] = {}  # (output segment, chunk) -> (d, n_out, B)
    for blk, w in zip(layout.blocks, weights):
        w = w.reshape(blk.n_out, blk.n_in)
        xb = xs[blk.in_seg][blk.in_chunk].reshape(blk.dim, -1, batch)
        # Batch-innermost GEMMs, as the Function does: torch.compile lowers matmul(matrix, stack) to a
        # GEMM over transposed copies of the activations instead.
        y = torch.mm(w, xb[0]).unsqueeze(0) if blk.dim == 1 else torch.bmm(w.expand(blk.dim, blk.n_out, blk.n_in), xb)
        if blk.bias:
            y = y + biases[blk.out_seg].reshape(1, -1, 1)
        key = (blk.out_seg, blk.out_chunk)
        acc[key] = y if blk.first else acc[key] + y
    for f in layout.fills:  # the bias alone (no input copy of the trivial irrep), or zero
        rows = layout.out_splits[f.out_seg][f.out_chunk]
        acc[(f.out_seg, f.out_chunk)] = (biases[f.out_seg].reshape(1, -1, 1).expand(1, -1, batch) if f.bias
                                         else isos[0].new_zeros(1, rows, batch))
    outs = []
    for o, sizes in enumerate(layout.out_splits):
        parts = [acc[(o, b)].reshape(-1, batch) for b in range(len(sizes))]
        outs.append(parts[0] if len(parts) == 1 else torch.cat(parts, dim=0))
    return outs


def irrep_blocks(layout: BlockLayout, weight: torch.Tensor, bias: torch.Tensor | None,
                 isos: list[torch.Tensor], batch: int) -> list[torch.Tensor] | tuple[torch.Tensor, ...]:
    """The irrep-basis linear map of a layer: per output segment its ``(rows, B)`` isotypic matrix.

    Args:
        layout: the layer's blocks.
        weight, bias: the layer's flat parameters (``bias`` None without one).
        isos: per input segment its ``(rows, B)`` isotypic matrix (rows: the chunks of ``layout.in_splits``).
        batch: B.
    """
    if _is_plain(weight, *isos):
        return _IrrepBlocks.apply(layout, weight, bias, *isos)
    return _irrep_blocks_composite(layout, weight, bias, isos, batch)


def _layer_norm_tanh_composite(h2: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor, order: int,
                               n_fields: int, batch: int, eps: float) -> torch.Tensor:
    """:class:`_LayerNormTanh` in differentiable, vmappable torch ops."""
    n = order * n_fields
    mean = h2.sum(0) / n
    var = (h2.square().sum(0) / n - mean.square()).clamp_min(0.0)
    scale = weight[:, None] * torch.rsqrt(var + eps)  # (c, B)
    shift = bias[:, None] - scale * mean
    out = torch.addcmul(shift, h2.reshape(order, n_fields, batch), scale)
    return torch.tanh(out)


def layer_norm_tanh(h: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor, order: int, n_fields: int,
                    batch: int, eps: float) -> torch.Tensor:
    """``tanh(LayerNorm(h))`` of ``n_fields`` regular fields in the ``(|G|, c B)`` layout, per-field affine.

    Statistics over all |G| c features of each sample (invariant under the regular permutations). In the
    ``(|G| c, B)`` layout a sample is a column: reductions over the outer dimension and one broadcast
    addcmul are each one vectorized pass, where var_mean/batch_norm over it are 10-30x slower.
    E[h^2] - E[h]^2 is safe here: pre-activations are near zero-mean at TD-MPC's init scale.
    Returns the ``(|G|, c B)`` result.
    """
    h2 = h.reshape(order * n_fields, batch)
    if _is_plain(h2, weight):
        out = _LayerNormTanh.apply(h2, weight, bias, eps)
    else:
        out = _layer_norm_tanh_composite(h2, weight, bias, order, n_fields, batch, eps)
    return out.reshape(order, n_fields * batch)


def elu_(h: torch.Tensor) -> torch.Tensor:
    """ELU in place on a fresh activation (``F.elu_`` under torch.func transforms)."""
    return _ELUInPlace.apply(h) if _is_plain(h) else F.elu_(h)
