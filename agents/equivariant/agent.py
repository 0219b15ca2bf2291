"""Equivariant TD-MPC: TD-MPC whose components are G-equivariant for a group G chosen by the user.

G is a finite group (regular-representation latent fields, the ``fourier`` or ``escnn`` backend) or one of
the continuous groups O(3), SO(3), O(2), SO(2) (scalar and vector channels, the ``vector`` backend:
:mod:`agents.equivariant.continuous`).

``EqTDMPC`` differs from :class:`agents.tdmpc.agent.TDMPC` only through the seams TD-MPC exposes:

- ``_build_components``: equivariant encoder and latent dynamics on regular-representation latent fields,
  invariant reward and twin Q, equivariant policy mean (see :mod:`agents.equivariant.networks`); any of
  them can be switched back to a plain TD-MPC network (``eq_encoder=False``, ...) for ablations;
- ``_build_action_geometry``: TD-MPC's own per-coordinate geometry where a finite G acts on the actions by
  signed permutations (which it already commutes with, so the planner is exactly TD-MPC's), else (and for
  every continuous G) a
  :class:`~agents.tdmpc.action_space.FieldGeometry` (radial squash/clamp, isotropic std per vector field),
  so that the planner's sampling distribution transforms with rho_A;
- ``_act_transforms``: with ``g_augment``, every planning candidate is also evaluated transformed by each
  group element.

Hidden widths start at the plain widths divided by sqrt(|G|) (in regular fields) and are then adjusted so
that each component's parameter count is within a few percent of the plain TD-MPC component's; both counts
are logged at INFO (logger ``agents.equivariant.agent``) when the agent is built.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import logging
import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch
from torch import nn

from agents import DEFAULT_PRESET
from agents.group_choice import require_symmetry, resolve_group
from agents.params import count_params
from agents.tdmpc.action_space import ActionGeometry, BoxGeometry, FieldGeometry
from agents.tdmpc.agent import TDMPC
from agents.tdmpc.config import TDMPCConfig
from agents.tdmpc.networks import COMPONENTS, build_components

from . import irreps
from .continuous import (
    ContinuousSpaces,
    build_continuous_component,
    continuous_count_fn,
    make_continuous_spaces,
    start_widths,
)
from .mlp import BACKENDS
from .networks import (
    COMPONENT_KINDS,
    EqSpaces,
    build_component,
    component_count_fn,
    default_latent_fields,
    make_spaces,
    match_hidden_fields,
)

__all__ = ["EqTDMPC", "EqTDMPCConfig", "resolve_group"]

logger = logging.getLogger(__name__)

# Which config flag switches which component.
_FLAG = {"encoder": "eq_encoder", "dynamics": "eq_dynamics", "reward": "eq_reward", "q1": "eq_q", "q2": "eq_q",
         "pi": "eq_pi"}
#: Every backend name: the finite groups' (:data:`BACKENDS`) and the continuous groups' ``vector``.
ALL_BACKENDS = (*BACKENDS, "vector")


@dataclass
class EqTDMPCConfig(TDMPCConfig):
    """TD-MPC's config plus the equivariance options (every field can be overridden by name).

    Attributes:
        group: group name accepted by ``env.unwrapped.symmetry.group``: finite (2D: ``D4``, ``D8``, ``C8``...;
            3D: ``O``, ``I``, ``Oh``, ``Ih``) or continuous (2D: ``O2``, ``SO2``; 3D: ``O3``, ``SO3``), or
            ``"auto"`` (2D: D8 if exact else the largest exact D_N; 3D: I). Resolved at construction and
            recorded in the agent's config.
        backend: equivariant MLP backend, ``"auto"`` (the default: fourier where G has only real-type irreps,
            as D_N, O, I, Oh, Ih do, without importing escnn; else escnn), ``"fourier"`` (irrep basis computed
            with numpy: the same function class, several times faster) or ``"escnn"`` (dense; needs the
            ``gmdp[escnn]`` extra; the reference); a continuous group takes ``"vector"`` (``"auto"`` picks it:
            scalar and vector channels, :mod:`agents.equivariant.vector_mlp`). Resolved at construction and
            recorded in the agent's config.
        eq_encoder, eq_dynamics, eq_reward, eq_q, eq_pi: make that component equivariant (False: plain MLP
            on the flat vectors, the paper's ablations).
        latent_fields: regular fields of the latent; 0: ``round(latent_dim / sqrt(|G|))``. For a continuous
            group: vector channels of the latent (0: ``round(latent_dim / (2 dim))``; scalars fill the rest).
        g_augment: also evaluate every planning candidate transformed by each group element.
    """

    group: str = "auto"  # group of the env's symmetry the networks are equivariant to (finite, O3/SO3/O2/SO2), or "auto"
    # auto: the escnn and fourier backends learned alike in the reference cross-check (results/README.md),
    # and fourier is faster and needs no escnn.
    backend: str = "auto"  # equivariant MLP backend: "auto", "fourier", "escnn" (finite groups) or "vector" (continuous)
    eq_encoder: bool = True  # equivariant encoder (False: plain MLP, an ablation)
    eq_dynamics: bool = True  # equivariant latent dynamics
    eq_reward: bool = True  # invariant reward head
    eq_q: bool = True  # invariant twin Q heads
    eq_pi: bool = True  # equivariant policy mean
    latent_fields: int = 0  # regular fields (continuous G: vector channels) of the latent; 0: automatic
    g_augment: bool = False  # also evaluate every planning candidate transformed by each group element

    def validate(self) -> None:
        """TD-MPC's checks plus the equivariance options."""
        super().validate()
        if self.backend not in (*ALL_BACKENDS, "auto"):
            raise ValueError(f"unknown backend {self.backend!r}; allowed: {', '.join(ALL_BACKENDS)}, auto")
        if self.latent_fields < 0:
            raise ValueError(f"latent_fields must be >= 0 (0: automatic), got {self.latent_fields}")
        if not isinstance(self.group, str) or not self.group:
            raise ValueError(f"group must be a group name or 'auto', got {self.group!r}")


def fourier_supports(symmetry: Any, name: str) -> bool:
    """Whether the fourier backend handles the finite group ``name`` of ``symmetry`` (only real-type irreps).

    Builds the group's irreps with numpy (cached); never imports escnn.
    """
    try:
        irreps.irrep_group(symmetry.group(name))
    except ValueError:
        return False
    return True


def _is_signed_permutation(m: np.ndarray, atol: float = 1e-6) -> bool:
    """Whether ``m`` has exactly one entry of magnitude 1 in each row and column, and zeros elsewhere."""
    nonzero = ~np.isclose(m, 0.0, atol=atol)
    return bool(np.all(np.isclose(np.abs(m[nonzero]), 1.0, atol=atol))
                and np.all(nonzero.sum(axis=0) == 1) and np.all(nonzero.sum(axis=1) == 1))


class EqTDMPC(TDMPC):
    """TD-MPC with G-equivariant components (``agents.make("eq-tdmpc", env, group="D4")``, ``group="O3"``)."""

    config_class: ClassVar[type] = EqTDMPCConfig

    def __init__(self, env: Any, config: EqTDMPCConfig) -> None:
        """Build the agent for ``env`` (which must expose ``env.unwrapped.symmetry``); logs the per-component
        parameter counts of tdmpc and eq-tdmpc at INFO."""
        self._eq: dict[str, Any] | None = None
        super().__init__(env, config)

    @classmethod
    def plan_param_counts(cls, env: Any, preset: str = DEFAULT_PRESET, **overrides: Any) -> dict[str, dict[str, Any]]:
        """:meth:`component_plan` for ``env`` at ``preset``/``overrides`` without building any network.

        Cheap even at preset ``paper`` with the icosahedral group: only the widths are searched.
        """
        from agents.config import resolve_config
        from agents.trainer import check_spaces

        config = resolve_config(cls.config_class, preset, overrides)
        config.validate()
        agent = cls.__new__(cls)  # only what component_plan reads; no networks, buffers or optimizers
        agent.config, agent._eq = config, None
        agent.symmetry = getattr(env.unwrapped, "symmetry", None)
        agent.obs_dim, agent.act_dim = check_spaces(env)
        agent.device = torch.device("cpu")
        return agent.component_plan()

    # ----------------------------------------------------------------- setup shared by the seams
    def _setup_equivariance(self) -> dict[str, Any]:
        """Resolve the group and backend and build their spaces once (the seams are called from TDMPC.__init__)."""
        if self._eq is not None:
            return self._eq
        c = self.config
        sym = require_symmetry(self.symmetry, self.obs_dim, self.act_dim, "eq-tdmpc")
        name = resolve_group(sym, c.group)
        # The resolved group and backend are recorded in the agent's config (and so with the run).
        if name in getattr(sym, "continuous_groups", list)():
            self.config = dataclasses.replace(c, group=name)
            return self._setup_continuous(sym, name)
        if c.backend == "vector":
            raise ValueError(f"backend 'vector' is for the continuous groups ({', '.join(sym.continuous_groups())}), "
                             f"not {name}; finite groups take {', '.join(BACKENDS)} or auto")
        backend = c.backend if c.backend != "auto" else "fourier" if fourier_supports(sym, name) else "escnn"
        self.config = c = dataclasses.replace(c, group=name, backend=backend)
        if c.backend == "fourier":  # numpy-built group and field representations
            G, obs_type, act_type = irreps.from_symmetry(sym, name)
            elements = list(G.elements)  # element indices, the identity first
            mats = [G.standard_matrix(e) for e in elements]
        else:
            from .escnn_mlp import ESCNN_MISSING

            if importlib.util.find_spec("escnn") is None:
                raise ImportError(ESCNN_MISSING)
            G, obs_type, act_type = sym.to_escnn(name)
            elements = list(G.elements)
            # Identity first, so that candidate block 0 of g-augmentation is the plain candidate set.
            elements.sort(key=lambda e: e != G.identity)
            mats = [sym.escnn_standard_matrix(G, e) for e in elements]
        order = int(G.order())
        n_lat = c.latent_fields or default_latent_fields(c.latent_dim, order)
        spaces = make_spaces(G, obs_type, act_type, n_lat)
        rho_act = np.stack([sym.rho_act(g) for g in mats])
        self._eq = {"name": name, "group": G, "spaces": spaces, "elements": elements, "rho_act": rho_act,
                    "rho_obs": np.stack([sym.rho_obs(g) for g in mats])}
        return self._eq

    def _setup_continuous(self, sym: Any, name: str) -> dict[str, Any]:
        """The continuous group's spaces (the ``vector`` backend); g-augmentation needs a finite group."""
        c = self.config
        if c.backend == "auto":
            self.config = c = dataclasses.replace(c, backend="vector")  # record the resolved backend
        if c.backend != "vector":
            raise ValueError(f"backend {c.backend!r} is for finite groups; the continuous group {name} takes "
                             "backend 'vector' (or 'auto')")
        if c.g_augment:
            raise ValueError(f"g_augment evaluates candidates under every element of a finite group; {name} is "
                             "continuous (use a finite subgroup, e.g. group='O', for g_augment)")
        spaces = make_continuous_spaces(sym, name, c.latent_dim, c.latent_fields)
        self._eq = {"name": name, "spaces": spaces, "continuous": True}
        return self._eq

    @property
    def eq_spaces(self) -> EqSpaces | ContinuousSpaces:
        """The group and representations the agent is built on (escnn's or numpy's, per backend; the
        layouts of a continuous group)."""
        return self._setup_equivariance()["spaces"]

    def continuous_matrices(self, elements: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(rho_obs, rho_act, rho_latent) of orthogonal matrices ``elements`` (n, dim, dim) of a continuous G."""
        eq = self._setup_equivariance()
        if not eq.get("continuous"):
            raise ValueError(f"continuous_matrices is for a continuous group; {eq['name']} is finite: use representation_matrices")
        sp: ContinuousSpaces = eq["spaces"]
        return tuple(np.stack([f(g) for g in elements])  # type: ignore[return-value]
                     for f in (self.symmetry.rho_obs, self.symmetry.rho_act, sp.rho_latent))

    def representation_matrices(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(rho_obs, rho_act, rho_latent) of every element of a finite G (identity first): (|G|, n, n) each."""
        eq = self._setup_equivariance()
        if eq.get("continuous"):
            raise ValueError(f"{eq['name']} is a continuous group: use continuous_matrices(elements) with "
                             f"elements drawn by env.unwrapped.symmetry.group({eq['name']!r}).sample(n, rng)")
        sp = eq["spaces"]
        lat = np.stack([sp.rho_latent(e) for e in eq["elements"]])
        return eq["rho_obs"], eq["rho_act"], lat

    # ----------------------------------------------------------------- seams
    def _build_action_geometry(self) -> ActionGeometry:
        """TD-MPC's BoxGeometry where rho_A is a signed permutation for every element, else FieldGeometry.

        A per-coordinate std, tanh and clamp commute with signed permutations, so there the planner stays
        identical to TD-MPC's and a comparison measures the networks only.
        """
        eq = self._setup_equivariance()
        if not eq.get("continuous") and all(_is_signed_permutation(m) for m in eq["rho_act"]):
            return BoxGeometry(self.act_dim)
        return FieldGeometry(self.symmetry.act_fields)

    def component_plan(self) -> dict[str, dict[str, Any]]:
        """Per component: whether it is equivariant, its hidden regular fields, and both parameter counts.

        ``{"encoder": {"equivariant": True, "hidden_fields": (47,), "tdmpc": 7090, "eq_tdmpc": 7021}, ...}``:
        ``tdmpc`` is the plain TD-MPC component at this config, ``eq_tdmpc`` the exact count of the component
        this agent builds (computed without building it). Pure computation; ``_build_components`` uses it.
        """
        c = self.config
        eq = self._setup_equivariance()
        sp = eq["spaces"]
        # Built on the meta device: only the counts are needed (no memory, no orthogonal-init QRs).
        with torch.device("meta"):
            reference = build_components(self.obs_dim, self.act_dim, c.enc_dim, c.mlp_dim, c.latent_dim)
            plain = build_components(self.obs_dim, self.act_dim, c.enc_dim, c.mlp_dim, self._latent_dim())
        s = 1.0 if eq.get("continuous") else math.sqrt(sp.order)
        out: dict[str, dict[str, Any]] = {}
        for key in COMPONENTS:
            ref = count_params(reference[key])
            if not getattr(c, _FLAG[key]):
                out[key] = {"equivariant": False, "hidden_fields": (), "tdmpc": ref, "eq_tdmpc": count_params(plain[key])}
                continue
            kind = COMPONENT_KINDS[key]
            if eq.get("continuous"):
                count, start = continuous_count_fn(kind, sp), start_widths(kind, c.enc_dim, c.mlp_dim)
            else:
                count = component_count_fn(kind, sp)
                start = [c.enc_dim / s] if kind == "encoder" else [c.mlp_dim / s, c.mlp_dim / s]
            hidden = match_hidden_fields(count, ref, start)
            out[key] = {"equivariant": True, "hidden_fields": hidden, "tdmpc": ref, "eq_tdmpc": count(hidden)}
        return out

    def _latent_dim(self) -> int:
        """Latent size: the regular fields if any component is equivariant, else TD-MPC's ``latent_dim``."""
        c = self.config
        if any(getattr(c, f) for f in set(_FLAG.values())):
            return self._setup_equivariance()["spaces"].latent_dim
        return c.latent_dim

    def _build_components(self) -> dict[str, nn.Module]:
        """Equivariant TOLD components (plain where switched off), parameter counts matched per component."""
        c = self.config
        eq = self._setup_equivariance()
        sp = eq["spaces"]
        comp_plan = self.component_plan()
        latent_dim = self._latent_dim()
        plain: dict[str, nn.Module] = {}
        if not all(p["equivariant"] for p in comp_plan.values()):  # plain ablation components
            plain = build_components(self.obs_dim, self.act_dim, c.enc_dim, c.mlp_dim, latent_dim)
        components: dict[str, nn.Module] = {}
        for key, p in comp_plan.items():
            if p["equivariant"] and eq.get("continuous"):
                components[key] = build_continuous_component(COMPONENT_KINDS[key], sp, p["hidden_fields"])
            elif p["equivariant"]:
                components[key] = build_component(COMPONENT_KINDS[key], sp, p["hidden_fields"], backend=c.backend)
            else:
                components[key] = plain[key]
        self.eq_plan = comp_plan
        if logger.isEnabledFor(logging.INFO):
            if eq.get("continuous"):
                head = f"eq-tdmpc: group {eq['name']}, backend {c.backend}, {sp.describe()} (tdmpc: {c.latent_dim})"
                unit = "widths"
            else:
                head = (f"eq-tdmpc: group {eq['name']} (|G|={sp.order}), backend {c.backend}, latent "
                        f"{sp.latent_fields} regular fields = {latent_dim} dims (tdmpc: {c.latent_dim})")
                unit = "regular fields"
            lines = [head]
            for key, p in comp_plan.items():
                n, ref = count_params(components[key]), p["tdmpc"]
                desc = f"{list(p['hidden_fields'])} {unit}" if p["equivariant"] else "plain"
                lines.append(f"  {key:<8} tdmpc {ref:>9,d}  eq-tdmpc {n:>9,d}  ({(n - ref) / ref:+.1%})  {desc}")
            logger.info("\n".join(lines))
        return components

    # fourier_basis: written only with the fourier backend (escnn checkpoints keep TD-MPC's layout).
    CHECKPOINT_OPTIONAL: ClassVar[dict[str, Any]] = {**TDMPC.CHECKPOINT_OPTIONAL, "fourier_basis": int}

    def _state(self) -> dict[str, Any]:
        """TD-MPC's checkpoint plus, with the fourier backend, the version of its irrep bases."""
        state = super()._state()
        if self.config.backend == "fourier":
            state["fourier_basis"] = irreps.BASIS_VERSION
        return state

    def _load_state(self, ckpt: dict[str, Any]) -> None:
        """Refuse fourier weights saved in other bases (they would load without error but mean other networks)."""
        saved = ckpt.get("fourier_basis")
        if self.config.backend == "fourier" and saved != irreps.BASIS_VERSION:
            where = f"basis version {saved}" if saved is not None else "escnn's bases (gmdp before the numpy irreps)"
            raise ValueError(f"this eq-tdmpc checkpoint's fourier weights are in {where}, not in basis version "
                             f"{irreps.BASIS_VERSION}: here they would be other networks; retrain, or load it with "
                             "the gmdp version that saved it")
        super()._load_state(ckpt)

    def _compile_unsupported(self) -> str | None:
        """escnn's modules do not trace without graph breaks (its basis expansions hash tensors)."""
        c = self.config
        if c.backend == "escnn" and any(getattr(c, f) for f in set(_FLAG.values())):
            return "the escnn backend's modules do not compile without graph breaks (use backend='fourier')"
        return None

    def _act_transforms(self) -> torch.Tensor | None:
        """rho_A of every group element (identity first) when ``g_augment``; else None."""
        if not self.config.g_augment:
            return None
        if getattr(self, "_act_transforms_cache", None) is None:
            mats = torch.as_tensor(self._setup_equivariance()["rho_act"], dtype=torch.float32)
            self._act_transforms_cache = mats.to(self.device)
        return self._act_transforms_cache
