"""TD-MPC's Task-Oriented Latent Dynamics model (TOLD) and its plain MLP components.

The components are built separately (``build_components``) so that a subclass of the agent can swap any of
them for an equivariant one; ``TOLD`` only wires them together:

- ``encoder``  h:   obs -> z
- ``dynamics`` d:   (z, a) -> z'
- ``reward``   R:   (z, a) -> (B, 1)
- ``q1``, ``q2`` Q: (z, a) -> (B, 1)
- ``pi``       pi:  z -> pre-squash mean (B, act_dim); the squash is the action geometry's.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from agents.tdmpc.action_space import ActionGeometry

COMPONENTS = ("encoder", "dynamics", "reward", "q1", "q2", "pi")


class ZA(nn.Module):
    """Adapter for a plain network of (z, a): concatenates its two inputs."""

    def __init__(self, net: nn.Module) -> None:
        super().__init__()
        self.net = net

    def forward(self, z: Tensor, a: Tensor) -> Tensor:
        return self.net(torch.cat([z, a], dim=-1))


def mlp(in_dim: int, hidden: int, out_dim: int) -> nn.Sequential:
    """TD-MPC's two-hidden-layer ELU MLP."""
    return nn.Sequential(
        nn.Linear(in_dim, hidden), nn.ELU(), nn.Linear(hidden, hidden), nn.ELU(), nn.Linear(hidden, out_dim)
    )


def q_mlp(in_dim: int, hidden: int) -> nn.Sequential:
    """TD-MPC's Q head: LayerNorm + Tanh after the first layer, then ELU."""
    return nn.Sequential(
        nn.Linear(in_dim, hidden), nn.LayerNorm(hidden), nn.Tanh(),
        nn.Linear(hidden, hidden), nn.ELU(), nn.Linear(hidden, 1),
    )


def orthogonal_init(m: nn.Module) -> None:
    """TD-MPC's init: orthogonal weights, zero biases for every Linear layer."""
    if isinstance(m, nn.Linear):
        nn.init.orthogonal_(m.weight)
        if m.bias is not None:
            nn.init.zeros_(m.bias)


def zero_last_layer(net: nn.Sequential) -> None:
    """Zero the output layer (TD-MPC does it for the reward and Q heads: they start predicting 0)."""
    last = net[-1]
    nn.init.zeros_(last.weight)
    nn.init.zeros_(last.bias)


def build_components(obs_dim: int, act_dim: int, enc_dim: int, mlp_dim: int, latent_dim: int) -> dict[str, nn.Module]:
    """The plain TOLD components of TD-MPC v1, initialized as in its code."""
    encoder = nn.Sequential(nn.Linear(obs_dim, enc_dim), nn.ELU(), nn.Linear(enc_dim, latent_dim))
    dynamics = mlp(latent_dim + act_dim, mlp_dim, latent_dim)
    reward = mlp(latent_dim + act_dim, mlp_dim, 1)
    pi = mlp(latent_dim, mlp_dim, act_dim)
    q1, q2 = q_mlp(latent_dim + act_dim, mlp_dim), q_mlp(latent_dim + act_dim, mlp_dim)
    for net in (encoder, dynamics, reward, pi, q1, q2):
        net.apply(orthogonal_init)
    for net in (reward, q1, q2):
        zero_last_layer(net)
    return {"encoder": encoder, "dynamics": ZA(dynamics), "reward": ZA(reward), "q1": ZA(q1), "q2": ZA(q2), "pi": pi}


class TOLD(nn.Module):
    """TD-MPC's model: h (encoder), d (dynamics), R (reward), twin Q, pi (policy prior)."""

    def __init__(self, components: dict[str, nn.Module], geometry: ActionGeometry) -> None:
        super().__init__()
        missing = [k for k in COMPONENTS if k not in components]
        extra = [k for k in components if k not in COMPONENTS]
        if missing or extra:
            raise ValueError(f"components must have exactly the keys {COMPONENTS}; missing {missing}, extra {extra}")
        self.components = nn.ModuleDict({k: components[k] for k in COMPONENTS})
        self.geometry = geometry

    def h(self, obs: Tensor) -> Tensor:
        """Encode observations into latent states z."""
        return self.components["encoder"](obs)

    def next(self, z: Tensor, a: Tensor) -> tuple[Tensor, Tensor]:
        """Latent dynamics and reward: (z', R(z, a))."""
        return self.components["dynamics"](z, a), self.components["reward"](z, a)

    def Q(self, z: Tensor, a: Tensor) -> tuple[Tensor, Tensor]:
        """Twin Q values (a loop, not vmap: escnn modules do not support vmap)."""
        return self.components["q1"](z, a), self.components["q2"](z, a)

    def pi(self, z: Tensor, std: float = 0.0, noise: Tensor | None = None, clip: float = 0.3) -> Tensor:
        """Policy prior: the squashed mean, or (noise given, std > 0) a sample of TD-MPC's truncated normal.

        ``noise`` is standard normal with the shape of the mean. The noise is scaled by ``std``, clipped to
        ``clip`` and the sum clamped to the action set with a straight-through gradient, as TD-MPC does
        (clipping and clamping through the action geometry).
        """
        mu = self.geometry.squash(self.components["pi"](z))
        if noise is None or std <= 0:
            return mu
        x = mu + self.geometry.clip(std * noise, clip)
        return x + (self.geometry.clamp(x) - x).detach()

    def track_q_grad(self, enable: bool = True) -> None:
        """Switch gradients of the Q heads on or off (off while the policy is updated)."""
        for k in ("q1", "q2"):
            self.components[k].requires_grad_(enable)
