"""The fourier backend: G-equivariant linear layers and MLPs on regular fields, computed in the irrep basis.

The same function class and parameter count as :class:`agents.equivariant.escnn_mlp.EscnnMLP` (escnn
``nn.Linear`` layers, regular hidden fields, pointwise ELU; :class:`FourierMLP` says what else differs), but
each linear layer is applied block-diagonally in the isotypic basis instead of as a dense expanded matrix.
By Schur's lemma an equivariant map between representations made of real-type irreps is, in the irrep
basis, one matrix ``W_rho`` (output multiplicity x input multiplicity of ``rho``) per irrep, acting
identically on each of the ``d_rho`` coordinates of the irrep. A layer between ``c_in`` and ``c_out``
regular fields thus costs ``c_in c_out sum(d^3)`` multiply-adds per sample instead of ``c_in c_out |G|^2``,
plus two ``|G| x |G|`` changes of basis around the pointwise nonlinearity (which lives in the group basis).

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
(:func:`agents.equivariant.irreps.directsum`, e.g. ``latent + action``) are cut into segments where their
change of basis is block diagonal (:mod:`agents.equivariant.fourier_layout`); runs of regular fields inside
them (a latent of regular fields) use the cheap ``|G| x |G|`` changes of basis instead of a dense one.
The irrep blocks, the ELU and the Q trunk's LayerNorm + Tanh run hand-written kernels
(:mod:`agents.equivariant.fourier_kernels`). Its speed against a plain MLP and the escnn backend:
``python -m benchmarks.speed.equivariant_mlp``.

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

from collections.abc import Sequence

import torch
from torch import nn

from agents.equivariant.fourier_kernels import elu_, irrep_blocks, layer_norm_tanh
from agents.equivariant.fourier_layout import BlockLayout, check_fourier_group, segments
from agents.equivariant.mlp_base import LAYER_NORM_EPS, EquivariantMLP, tdmpc_init_scale

__all__ = ["FourierLinear", "FourierMLP"]


class FourierLinear(nn.Module):
    """G-equivariant linear map, computed in the irrep basis, with escnn ``nn.Linear``'s parameters.

    Args:
        group: an :class:`~agents.equivariant.irreps.IrrepGroup`.
        in_type, out_type: a Representation of ``group`` or an int (that many regular fields).
        bias: learn a bias on the trivial irreps of the output (escnn's convention).

    Parameters: ``weight`` (flat; for every irrep shared by input and output, an ``(n_out, n_in)``
    block per pair of segments, ``n_out`` and ``n_in`` its multiplicities there, in the isotypic basis) and
    ``bias`` (one per copy of the trivial irrep in the output), so the count equals that of escnn's
    ``nn.Linear`` between the same field types. Initialization matches escnn's ``generalized_he_init``
    (each block entry ~ N(0, 1 / n_in), n_in the irrep's multiplicity in the input); the bias starts at zero.
    ``layout`` (a :class:`~agents.equivariant.fourier_layout.BlockLayout`) says how they split into blocks.

    :meth:`forward` maps ``(B, in_size)`` to ``(B, out_size)`` in escnn's bases (regular fields
    field-major); :class:`FourierMLP` calls the layout-level :meth:`apply_iso` between layers.
    """

    def __init__(self, group, in_type, out_type, bias: bool = True) -> None:
        super().__init__()
        check_fourier_group(group)
        self.group = group
        self.in_segments = segments(group, in_type)
        self.out_segments = segments(group, out_type)
        self.in_size = sum(s.size for s in self.in_segments)
        self.out_size = sum(s.size for s in self.out_segments)
        self.layout = BlockLayout.build(group, self.in_segments, self.out_segments, bias)
        dtype = torch.get_default_dtype()
        # Changes of basis restricted to the irreps that are used: constants, never stale.
        for i, (s, used) in enumerate(zip(self.in_segments, self.layout.in_irreps)):
            self.register_buffer(f"change_of_basis_inv_{i}",
                                 torch.as_tensor(s.change_of_basis_inv[s.rows_for(used), :], dtype=dtype),
                                 persistent=False)
        for o, (s, used) in enumerate(zip(self.out_segments, self.layout.out_irreps)):
            self.register_buffer(f"change_of_basis_{o}",
                                 torch.as_tensor(s.change_of_basis[:, s.rows_for(used)], dtype=dtype),
                                 persistent=False)
        self.weight = nn.Parameter(torch.empty(sum(self.layout.w_sizes), dtype=dtype))
        has_bias = self.layout.has_bias
        self.bias = nn.Parameter(torch.zeros(sum(self.layout.bias_sizes), dtype=dtype)) if has_bias else None
        self.reset_parameters()

    @property
    def n_params(self) -> int:
        """Number of learnable scalars (equals escnn ``nn.Linear``'s)."""
        return sum(p.numel() for p in self.parameters())

    def init_std(self) -> torch.Tensor:
        """Per-entry std of ``weight`` at initialization: ``1 / sqrt(n_in)`` for an irrep's block, where
        ``n_in`` is that irrep's multiplicity in the input (escnn's ``generalized_he_init`` for real irreps)."""
        sizes, stds = self.layout.w_sizes, self.layout.init_std
        parts = [torch.full((n,), s, dtype=self.weight.dtype) for n, s in zip(sizes, stds)]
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
                its own basis (any strides).
            batch: B.
            escnn_out: return every output segment as ``(B, size)`` in escnn's basis (the last layer).

        Returns:
            Per output segment: regular: ``(|G|, c B)`` in the group basis (unless ``escnn_out``);
            other: ``(B, size)``.
        """
        isos = [torch.mm(getattr(self, f"change_of_basis_inv_{i}"), x).reshape(-1, batch) for i, x in enumerate(xs)]
        outs = irrep_blocks(self.layout, self.weight, self.bias, isos, batch)
        ys = []
        for o, (s, out) in enumerate(zip(self.out_segments, outs)):
            mat = getattr(self, f"change_of_basis_{o}")
            if s.regular and not escnn_out:
                ys.append(torch.mm(mat, out.reshape(mat.shape[1], -1)))
            elif s.regular:
                # (c B, |G|) = out^T Q^T, then swap the outer axes to escnn's field-major (B, c, |G|).
                y = torch.mm(out.reshape(mat.shape[1], -1).t(), mat.t())
                ys.append(y.reshape(s.n_fields, batch, -1).transpose(0, 1).reshape(batch, -1))
            else:
                ys.append(torch.mm(out.t(), mat.t()))
        return ys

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


class FourierMLP(EquivariantMLP):
    """Equivariant MLP ``in_repr -> [regular]*h_1 -> ... -> [regular]*h_k -> out_repr`` in the irrep basis.

    The fourier counterpart of :class:`agents.equivariant.escnn_mlp.EscnnMLP`: the same function class (the
    tests check that each layer spans the same equivariant maps), parameter count, init scale and
    constructor arguments, and ``expanded`` / ``export`` mean the same. It is not a drop-in replacement:

    * ``group`` is an :class:`~agents.equivariant.irreps.IrrepGroup` (numpy; real-type irreps only), not an
      escnn group, and ``in_repr`` / ``out_repr`` are its Representations, one each: a sequence of field
      representations (which EscnnMLP takes) must be joined with ``irreps.directsum`` first
      (:func:`agents.equivariant.mlp.build_equivariant_mlp` does);
    * inputs are ``(B, in_size)`` matrices (EscnnMLP takes any leading dimensions);
    * the parameters are other coefficients under other names (``layers.{i}.weight`` in the isotypic basis
      and ``norm_weight`` / ``norm_bias``; EscnnMLP has ``layers.{i}.weights`` in escnn's basis and
      ``norm.weight`` / ``norm.bias``), and the numpy group numbers its elements, hence the entries of
      regular fields, in its own order: state dicts do not carry over, and the same seed gives another
      network;
    * it keeps no cache (EscnnMLP caches its dense matrices in eval mode and under ``no_grad``).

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

    def __init__(self, group, in_repr, hidden_fields: Sequence[int], out_repr,
                 first_layer_norm_tanh: bool = False) -> None:
        check_fourier_group(group)
        super().__init__(group, [in_repr], hidden_fields, [out_repr], first_layer_norm_tanh)
        hidden = list(self.hidden_fields)
        self.in_repr = in_repr
        self.out_repr = out_repr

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
                hs = [layer_norm_tanh(h, self.norm_weight, self.norm_bias, self.order, self.hidden_fields[0], batch,
                                      LAYER_NORM_EPS)]
            else:
                hs = [elu_(h)]  # in place: h is a fresh GEMM output that nothing else reads
        return self.layers[-1].join_output(hs)

    def expanded(self) -> list[tuple[torch.Tensor, torch.Tensor | None]]:
        """Dense (matrix, bias) of every layer in escnn's bases (as ``EscnnMLP.expanded``)."""
        return [layer.expanded() for layer in self.layers]

    def norm_affine(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Per-feature (weight, bias) of the first LayerNorm: escnn orders fields field-major, so each
        field's scalar repeats over its |G| entries."""
        return self.norm_weight.repeat_interleave(self.order), self.norm_bias.repeat_interleave(self.order)
