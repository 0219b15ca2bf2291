"""Prioritized replay of episodes for TD-MPC (sequences of ``horizon`` steps that never cross episodes).

Transitions are appended one agent step at a time into a ring. Each slot remembers its step index within
its episode; a slot is a valid *start* once the ``horizon`` steps from it are all written and belong to one
episode. Invalid starts have priority 0, so they are never sampled (TD-MPC v1 masks the last steps of each
episode the same way). New starts get the current maximum priority; sampling is proportional to
priority**alpha with importance weights (N p)^-beta / max, as in TD-MPC v1.
The ring grows by doubling up to ``capacity`` so that small runs stay small in memory and in checkpoints.
With ``augment`` (a group's stacked matrices), every sampled sequence is transformed by its own group element:
the observations, actions and next observations of all its steps alike (rewards are invariant); the priorities
stay with the stored starts.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor


class EpisodeReplayBuffer:
    """Prioritized, episode-aware sequence replay buffer (CPU tensors)."""

    _KEYS = ("obs", "action", "reward", "next_obs", "terminated", "t", "priority")

    def __init__(self, obs_dim: int, act_dim: int, horizon: int, capacity: int,
                 alpha: float = 0.6, beta: float = 0.4, eps: float = 1e-6, augment: Any = None) -> None:
        """``augment``: a :class:`gmdp_envs.GroupMatrices` (``symmetry.group_matrices(name)``) or None."""
        if capacity < 2 * horizon:
            raise ValueError(f"capacity must be >= 2*horizon ({2 * horizon}), got {capacity}")
        self.obs_dim, self.act_dim, self.horizon = int(obs_dim), int(act_dim), int(horizon)
        self.capacity, self.alpha, self.beta, self.eps = int(capacity), float(alpha), float(beta), float(eps)
        self.augment = augment
        self.size = 0  # slots filled
        self.ptr = 0  # next slot to write
        self._t_next = 0  # step index within the current episode of the next transition
        self._alloc(min(self.capacity, 1024))

    def _alloc(self, n: int, keep: bool = True) -> None:
        old = {k: getattr(self, "_" + k) for k in self._KEYS} if keep and hasattr(self, "_obs") else None
        self._obs = torch.zeros(n, self.obs_dim)
        self._action = torch.zeros(n, self.act_dim)
        self._reward = torch.zeros(n)
        self._next_obs = torch.zeros(n, self.obs_dim)
        self._terminated = torch.zeros(n)
        self._t = torch.full((n,), -1, dtype=torch.long)
        self._priority = torch.zeros(n, dtype=torch.float64)
        if old is not None:  # only grown before the ring wraps, so data sits at [0, size)
            for k, v in old.items():
                getattr(self, "_" + k)[: len(v)] = v

    def __len__(self) -> int:
        return self.size

    @property
    def num_valid_starts(self) -> int:
        """How many slots can start a sampled sequence."""
        return int((self._priority[: self.size] > 0).sum())

    def add(self, obs: Any, action: Any, reward: float, next_obs: Any, terminated: bool, first: bool) -> None:
        """Append one transition; ``first`` marks the first transition of an episode."""
        if first:
            self._t_next = 0
        j = self.ptr
        if j >= len(self._obs):
            self._alloc(min(self.capacity, 2 * len(self._obs)))
        self._obs[j] = torch.as_tensor(obs, dtype=torch.float32)
        self._action[j] = torch.as_tensor(action, dtype=torch.float32)
        self._reward[j] = float(reward)
        self._next_obs[j] = torch.as_tensor(next_obs, dtype=torch.float32)
        self._terminated[j] = float(terminated)
        self._t[j] = self._t_next
        # Slot j cannot start a sequence yet; this also retires the old data's start there.
        self._priority[j] = 0.0
        if self._t_next >= self.horizon - 1:  # the sequence ending here is complete and within one episode
            s = (j - self.horizon + 1) % self.capacity
            self._priority[s] = self._max_priority()
        self._t_next += 1
        self.ptr = (j + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def _max_priority(self) -> float:
        p = self._priority[: self.size]
        m = float(p.max()) if self.size else 0.0
        return m if m > 0 else 1.0

    def can_sample(self) -> bool:
        """True once at least one full sequence is stored."""
        return self.num_valid_starts > 0

    def sample(self, batch_size: int, generator: torch.Generator) -> dict[str, Tensor]:
        """Sample ``batch_size`` sequences (with replacement, as TD-MPC v1 does while not full).

        Returns ``obs`` (B, obs_dim) at the start, and for t < horizon: ``action`` (H, B, act_dim),
        ``reward`` (H, B, 1), ``next_obs`` (H, B, obs_dim), ``terminated`` (H, B, 1); plus ``idxs`` (B,)
        and importance ``weights`` (B,). With ``augment``, sequence b is transformed by element ``elements[b]``
        (also returned), drawn uniformly from ``generator`` after the starts; a group of one element draws
        nothing, so that it samples exactly what no augmentation samples.
        """
        if not self.can_sample():
            raise ValueError("the replay buffer holds no complete sequence yet")
        probs = self._priority[: self.size] ** self.alpha
        probs = probs / probs.sum()
        idxs = torch.multinomial(probs, batch_size, replacement=True, generator=generator)
        weights = (self.size * probs[idxs]) ** (-self.beta)
        weights = (weights / weights.max()).float()
        steps = (idxs[None, :] + torch.arange(self.horizon)[:, None]) % self.capacity  # (H, B)
        batch = {
            "obs": self._obs[idxs],
            "action": self._action[steps],
            "reward": self._reward[steps].unsqueeze(-1),
            "next_obs": self._next_obs[steps],
            "terminated": self._terminated[steps].unsqueeze(-1),
            "idxs": idxs,
            "weights": weights,
        }
        if self.augment is not None:
            order = self.augment.order
            k = (torch.randint(order, (batch_size,), generator=generator) if order > 1
                 else torch.zeros(batch_size, dtype=torch.long))
            moved = self.augment.transform(k.numpy(), batch["obs"].numpy(), batch["action"].numpy(),
                                           batch["next_obs"].numpy())
            batch.update(zip(("obs", "action", "next_obs"), map(torch.from_numpy, moved)), elements=k)
        return batch

    def update_priorities(self, idxs: Tensor, priorities: Tensor) -> None:
        """Set new priorities (TD-MPC: the rho-weighted L1 TD error) of sampled starts."""
        self._priority[idxs] = priorities.detach().reshape(-1).double().cpu() + self.eps

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue exactly (only the filled part of the ring)."""
        n = self.size
        out: dict[str, Any] = {k: getattr(self, "_" + k)[:n].clone() for k in self._KEYS}
        out.update(size=self.size, ptr=self.ptr, t_next=self._t_next, capacity=self.capacity)
        return out

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore from ``state_dict`` (the capacity must match); ValueError, before anything is allocated,
        for entries that do not fit this buffer (counts out of range, arrays of other shapes or dtypes)."""
        if not isinstance(state, dict) or set(state) != {*self._KEYS, "size", "ptr", "t_next", "capacity"}:
            raise ValueError(f"buffer entries {sorted(state) if isinstance(state, dict) else type(state).__name__}"
                             f" are not {sorted({*self._KEYS, 'size', 'ptr', 't_next', 'capacity'})}")
        if state["capacity"] != self.capacity:
            raise ValueError(f"buffer capacity mismatch: saved {state['capacity']}, this buffer {self.capacity}")
        n, ptr, t_next = state["size"], state["ptr"], state["t_next"]
        if (type(n) is not int or type(ptr) is not int or type(t_next) is not int or not 0 <= n <= self.capacity
                or not 0 <= ptr < self.capacity or t_next < 0 or (n < self.capacity and ptr != n)):
            raise ValueError(f"buffer size {n!r}, ptr {ptr!r}, t_next {t_next!r} do not fit a buffer of "
                             f"{self.capacity} slots")
        for k in self._KEYS:
            want = getattr(self, "_" + k)
            got = state[k]
            if type(got) is not torch.Tensor or got.dtype != want.dtype or tuple(got.shape) != (n, *want.shape[1:]):
                have = f"{got.dtype} {tuple(got.shape)}" if type(got) is torch.Tensor else type(got).__name__
                raise ValueError(f"buffer entry {k!r} is {have}, expected {want.dtype} {(n, *want.shape[1:])}")
        if n and (bool((state["priority"] < 0).any()) or bool((state["t"] < -1).any())):
            raise ValueError("buffer entries 'priority' or 't' hold negative values")
        self._alloc(max(min(self.capacity, 1024), n), keep=False)
        for k in self._KEYS:
            getattr(self, "_" + k)[:n] = state[k]
        self.size, self.ptr, self._t_next = n, int(state["ptr"]), int(state["t_next"])
