"""The fourier backend's bookkeeping: a group's irrep tables, the segments of a layer side, its block layout.

All of it is numpy and plain Python, computed once when a layer is built. The vocabulary is escnn's: a
representation is a direct sum of irreps, each irrep ``rho`` appearing with a *multiplicity* (its number of
copies), and its *change of basis* ``Q`` maps the irrep basis to the representation's own basis
(``rep(g) = Q (+)_k rho_k(g) Q^-1``). A layer reorders the irrep basis into the *isotypic* basis
``(irrep, m, copy)``, ``m`` the coordinate the irrep acts on, so that each irrep's part is one contiguous
``(d, multiplicity, B)`` block (see :mod:`agents.equivariant.fourier_mlp` for why).

- :func:`group_tables`: the irreps of a group, their ids and dimensions, its regular and trivial representations;
- :class:`Segment` and :func:`segments`: a layer side (input or output) cut where its change of basis is
  block diagonal, with the isotypic change of basis of each segment;
- :class:`BlockLayout`: how the weight, the bias and the isotypic activations of one layer split into the
  per-irrep blocks that the kernels (:mod:`agents.equivariant.fourier_kernels`) multiply.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from agents.equivariant.irreps import IrrepGroup

__all__ = ["IrrepId", "GroupTables", "group_tables", "check_fourier_group", "Segment", "segments", "Block", "Fill",
           "BlockLayout"]

# An irrep is keyed by its id (a tuple); orders below are always the group's ``irreps()`` order.
IrrepId = tuple


def _irrep_key(irrep_id) -> IrrepId:
    return tuple(irrep_id)


class GroupTables(NamedTuple):
    """What the layout needs of a group, with irreps keyed by :data:`IrrepId`."""

    irreps: list  # the group's irreps, in its order
    ids: list[IrrepId]  # their ids, in the same order
    dims: dict[IrrepId, int]  # dimension of each irrep
    regular: Any  # the regular representation
    trivial: IrrepId  # id of the trivial irrep


def group_tables(group: IrrepGroup) -> GroupTables:
    """The irrep tables of ``group``."""
    irreps = group.irreps()
    ids = [_irrep_key(irr.id) for irr in irreps]
    dims = {i: irr.size for i, irr in zip(ids, irreps)}
    return GroupTables(irreps, ids, dims, group.regular_representation, _irrep_key(group.trivial_representation.id))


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


class Segment:
    """A contiguous range ``[start, stop)`` of a layer side's own basis, and its isotypic change of basis.

    Either ``n_fields`` regular fields (``regular``; activations in the ``(|G|, c B)`` group-basis layout, the
    changes of basis the ``|G| x |G|`` ones of one field, an irrep of dimension ``d`` has multiplicity
    ``d * n_fields``, its copies indexed by ``(copy j, field)``) or any other representation given by its
    irreps and change of basis (activations ``(size, B)``).

    Attributes:
        irreps: ids of the irreps present, in the group's order.
        multiplicity: ``multiplicity[rho]``, the number of copies of irrep ``rho`` (all fields together).
        rows: ``rows[rho]``, the isotypic rows of irrep ``rho`` (of one field, for a regular segment).
        change_of_basis: ``(size, size)`` (one field's, for a regular segment): the change of basis with its
            columns in isotypic order ``(irrep, m, copy)``: isotypic basis -> own basis.
        change_of_basis_inv: its inverse, rows in isotypic order: own basis -> isotypic basis.
    """

    def __init__(self, group, start: int, irreps_ids: Sequence, change_of_basis: np.ndarray,
                 change_of_basis_inv: np.ndarray, n_fields: int | None = None) -> None:
        tables = group_tables(group)
        self.regular = n_fields is not None
        offsets: dict[IrrepId, list[int]] = {r: [] for r in tables.ids}  # per irrep: where each copy starts
        pos = 0
        for irr_id in irreps_ids:
            key = _irrep_key(irr_id)
            if key not in offsets:
                raise ValueError(f"irrep {key} is not an irrep of {group.name}")
            offsets[key].append(pos)
            pos += tables.dims[key]
        # Isotypic order (irrep, m, copy): row index -> position in the irrep basis.
        order = [p + m for r in tables.ids for m in range(tables.dims[r]) for p in offsets[r]]
        self.irreps = [r for r in tables.ids if offsets[r]]
        fields = int(n_fields) if self.regular else 1
        self.n_fields = fields if self.regular else None
        self.multiplicity = {r: len(offsets[r]) * fields for r in self.irreps}
        self.rows: dict[IrrepId, np.ndarray] = {}
        row = 0
        for r in self.irreps:
            n = tables.dims[r] * len(offsets[r])
            self.rows[r] = np.arange(row, row + n)
            row += n
        self.change_of_basis_inv = np.asarray(change_of_basis_inv, dtype=np.float64)[order, :]
        self.change_of_basis = np.asarray(change_of_basis, dtype=np.float64)[:, order]
        # An int, so that forward passes read no numpy array (torch.compile).
        self.field_size = self.change_of_basis_inv.shape[1]
        self.start = int(start)
        self.size = pos * fields
        self.stop = self.start + self.size

    def rows_for(self, subset: Sequence[IrrepId]) -> np.ndarray:
        """Isotypic rows (of one field, for regular segments) of the irreps in ``subset``, in order."""
        return np.concatenate([self.rows[r] for r in subset]) if subset else np.zeros(0, dtype=np.int64)

    def to_layout(self, x):
        """``(B, size)`` torch slice in the own basis -> the layer input layout (see class doc)."""
        if self.regular:
            order = self.field_size
            # escnn orders regular fields field-major, (B, c, |G|). Swapping only the two outer axes
            # copies contiguous runs of |G| (about twice as fast as a full transpose to (|G|, c, B));
            # the transposed view is then read directly by the first GEMM.
            return x.reshape(x.shape[0], self.n_fields, order).transpose(0, 1).reshape(-1, order).t()
        return x.t()


class _DiagonalBlock(NamedTuple):
    """A diagonal block ``[start, stop)`` of a representation's change of basis."""

    start: int
    stop: int
    irreps: list[IrrepId]  # the irreps of the block, in the representation's order
    regular: bool  # whether it is exactly one regular field


def segments(group, spec) -> list[Segment]:
    """Split a side (a Representation, or an int: that many regular fields) into segments.

    A representation is cut where its change of basis is block diagonal (as ``directsum``
    builds it); runs of blocks equal to the regular representation become regular segments (cheap
    ``|G| x |G|`` transforms, e.g. a latent of regular fields), the rest generic segments.
    """
    tables = group_tables(group)
    regular = tables.regular
    reg_ids = [_irrep_key(i) for i in regular.irreps]
    if isinstance(spec, (int, np.integer)):
        if spec < 1:
            raise ValueError(f"the number of regular fields must be positive, got {spec}")
        return [Segment(group, 0, reg_ids, regular.change_of_basis, regular.change_of_basis_inv, int(spec))]
    rep = spec
    if rep.group != group:
        raise ValueError(f"representation {rep.name} is a representation of {rep.group.name}, not {group.name}")
    cob, cob_inv = np.asarray(rep.change_of_basis), np.asarray(rep.change_of_basis_inv)
    ids = [_irrep_key(i) for i in rep.irreps]
    starts = np.cumsum([0] + [tables.dims[i] for i in ids])
    nz = (np.abs(cob) > 1e-12) | (np.abs(cob_inv.T) > 1e-12)
    rows = np.arange(rep.size)
    last = np.maximum.accumulate(np.where(nz.any(1), np.max(np.where(nz, rows[None, :], -1), axis=1), -1))
    first = np.minimum.accumulate(np.min(np.where(nz, rows[None, :], rep.size), axis=1)[::-1])[::-1]
    # p is a block boundary iff no row above p reaches a column >= p and no row below reaches one < p.
    cuts = [0] + [int(p) for p in starts[1:-1] if last[p - 1] < p and first[p] >= p] + [rep.size]
    blocks: list[_DiagonalBlock] = []
    k = 0
    for a, b in zip(cuts[:-1], cuts[1:]):
        block_ids = []
        while k < len(ids) and starts[k] < b:
            block_ids.append(ids[k])
            k += 1
        is_reg = (b - a == regular.size and block_ids == reg_ids
                  and np.allclose(cob[a:b, a:b], regular.change_of_basis, atol=1e-9))
        blocks.append(_DiagonalBlock(a, b, block_ids, is_reg))
    result: list[Segment] = []
    i = 0
    while i < len(blocks):
        j = i
        while j + 1 < len(blocks) and blocks[j + 1].regular == blocks[i].regular:
            j += 1
        a, b = blocks[i].start, blocks[j].stop
        if blocks[i].regular:
            result.append(Segment(group, a, reg_ids, regular.change_of_basis, regular.change_of_basis_inv, j - i + 1))
        else:
            seg_ids = [r for blk in blocks[i:j + 1] for r in blk.irreps]
            result.append(Segment(group, a, seg_ids, cob[a:b, a:b], cob_inv[a:b, a:b]))
        i = j + 1
    return result


class Block(NamedTuple):
    """One weight block of a layer: an ``(n_out, n_in)`` matrix that maps the copies of one irrep in one
    input segment to its copies in one output segment, the same for each of the irrep's ``dim`` coordinates."""

    out_seg: int  # output segment
    in_seg: int  # input segment
    dim: int  # dimension d of the irrep
    n_out: int  # its multiplicity in the output segment
    n_in: int  # its multiplicity in the input segment
    weight_chunk: int  # index of the block's chunk of the flat weight
    in_chunk: int  # row chunk of the input segment's isotypic matrix that it reads
    out_chunk: int  # row chunk of the output segment's isotypic matrix that it writes
    first: bool  # the first block writing that output chunk (the others add to it)
    bias: bool  # it adds the output segment's bias chunk (first block of the trivial irrep)


class Fill(NamedTuple):
    """An output row chunk that no input copy reaches: the bias alone, or zero."""

    out_seg: int  # output segment
    out_chunk: int  # row chunk of its isotypic matrix
    bias: bool  # whether it holds the bias (else zero)


@dataclass(frozen=True)
class BlockLayout:
    """How a fourier layer's irrep blocks cut its tensors (each cut is one ``split``); see :meth:`build`.

    The flat ``weight`` splits into ``w_sizes`` chunks (one per :class:`Block`, in order), ``bias`` into
    ``bias_sizes`` (one chunk per output segment), and the ``(rows, B)`` isotypic matrix of input segment
    ``i`` / output segment ``o`` into ``in_splits[i]`` / ``out_splits[o]`` row chunks, one per irrep of
    ``in_irreps[i]`` / ``out_irreps[o]`` (a ``(d, multiplicity, B)`` block).
    """

    in_irreps: tuple[tuple[IrrepId, ...], ...]  # per input segment: its irreps that reach the output
    out_irreps: tuple[tuple[IrrepId, ...], ...]  # per output segment: its irreps with weights and/or the bias
    w_sizes: tuple[int, ...]  # the weight chunk of each block
    init_std: tuple[float, ...]  # per block: 1 / sqrt(the irrep's multiplicity over all input segments)
    has_bias: bool  # whether the layer has a bias (asked for, and the output has a trivial irrep)
    bias_sizes: tuple[int, ...]  # per output segment: the trivial irrep's multiplicity (0 without bias)
    in_splits: tuple[tuple[int, ...], ...]  # per input segment: rows of each irrep chunk
    out_splits: tuple[tuple[int, ...], ...]  # per output segment: rows of each irrep chunk
    blocks: tuple[Block, ...]  # in the weight's flat order (output segment, irrep, input segment)
    fills: tuple[Fill, ...]  # output chunks without any input copy
    bias_chunks: tuple[tuple[int, int], ...]  # (output segment, chunk) of every chunk that carries a bias

    @staticmethod
    def build(group, in_segments: Sequence[Segment], out_segments: Sequence[Segment], bias: bool) -> BlockLayout:
        """The layout of an equivariant linear map ``in_segments -> out_segments`` of ``group``, with a bias on
        the trivial irreps of the output if ``bias`` (escnn's convention)."""
        tables = group_tables(group)
        dims, trivial = tables.dims, tables.trivial
        in_all = {r for s in in_segments for r in s.irreps}
        out_all = {r for s in out_segments for r in s.irreps}
        has_bias = bool(bias) and trivial in out_all
        bias_irrep = trivial if has_bias else None
        in_irreps = tuple(tuple(r for r in s.irreps if r in out_all) for s in in_segments)
        out_irreps = tuple(tuple(r for r in s.irreps if r in in_all or r == bias_irrep) for s in out_segments)
        total_in = {r: sum(s.multiplicity.get(r, 0) for s in in_segments) for r in tables.ids}
        # Weight blocks in flat order (output segment, irrep, input segment).
        pairs = [(o, r, i, so.multiplicity[r], si.multiplicity[r])
                 for o, (so, used_o) in enumerate(zip(out_segments, out_irreps)) for r in used_o
                 for i, (si, used_i) in enumerate(zip(in_segments, in_irreps)) if r in used_i]
        blocks, seen = [], set()
        for k, (o, r, i, n_out, n_in) in enumerate(pairs):
            first = (o, r) not in seen
            seen.add((o, r))
            blocks.append(Block(o, i, dims[r], n_out, n_in, k, in_irreps[i].index(r), out_irreps[o].index(r),
                                first, r == bias_irrep and first))
        fills = tuple(Fill(o, b, r == bias_irrep) for o, used in enumerate(out_irreps)
                      for b, r in enumerate(used) if (o, r) not in seen)
        bias_chunks = (tuple((blk.out_seg, blk.out_chunk) for blk in blocks if blk.bias)
                       + tuple((f.out_seg, f.out_chunk) for f in fills if f.bias))

        def splits(segs, used_per):
            return tuple(tuple(dims[r] * seg.multiplicity[r] for r in used) for seg, used in zip(segs, used_per))

        return BlockLayout(
            in_irreps=in_irreps,
            out_irreps=out_irreps,
            w_sizes=tuple(n_out * n_in for _, _, _, n_out, n_in in pairs),
            init_std=tuple(1.0 / math.sqrt(total_in[r]) for _, r, *_ in pairs),
            has_bias=has_bias,
            bias_sizes=tuple(s.multiplicity[trivial] if has_bias and trivial in s.multiplicity else 0
                             for s in out_segments),
            in_splits=splits(in_segments, in_irreps),
            out_splits=splits(out_segments, out_irreps),
            blocks=tuple(blocks),
            fills=fills,
            bias_chunks=bias_chunks,
        )
