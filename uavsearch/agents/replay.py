"""Per-seed replay buffers of joint transitions in one preallocated tensor, uniform sampling.

Shapes: S = seeds, C = capacity (per seed), B = transitions added at once per seed (parallel
episodes), N = agents, O = obs_dim, Ds = state_dim, A = action_dim, Bm = minibatch per agent.
Seed s owns rows [s, :] of the storage and its own pointer / size / total_added; minibatch
indices are drawn per seed from that seed's generator and gathered for all seeds at once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

FIELDS = ("obs", "state", "actions", "rewards", "next_obs", "next_state", "done")


@dataclass
class Minibatch:
    """One minibatch per (seed, agent k) member (rows [s*N + k, :]); joint quantities keep N."""

    own_obs: torch.Tensor  # [S*N, Bm, O]     agent k's obs in agent k's batch
    next_obs: torch.Tensor  # [S*N, Bm, N, O]  all agents' next obs
    state: torch.Tensor  # [S*N, Bm, Ds]
    next_state: torch.Tensor  # [S*N, Bm, Ds]
    actions: torch.Tensor  # [S*N, Bm, N, A]  joint action from the buffer
    state_actions: torch.Tensor  # [S*N, Bm, Ds + N*A] concat(state, joint action): critic input
    rewards: torch.Tensor  # [S*N, Bm]        agent k's reward
    done: torch.Tensor  # [S*N, Bm]        1.0 at true terminals


class ReplayBuffer:
    """S circular buffers of ``capacity`` joint transitions each, stored as one float tensor."""

    def __init__(
        self,
        n_seeds: int,
        capacity: int,
        n_agents: int,
        obs_dim: int,
        state_dim: int,
        action_dim: int,
        *,
        dtype: torch.dtype = torch.float32,
        device: torch.device | str = "cpu",
    ) -> None:
        self.n_seeds = n_seeds
        self.capacity = capacity
        self.n_agents = n_agents
        shapes = {
            "obs": (n_agents, obs_dim),
            "state": (state_dim,),
            "actions": (n_agents, action_dim),
            "rewards": (n_agents,),
            "next_obs": (n_agents, obs_dim),
            "next_state": (state_dim,),
            "done": (),
        }
        # one row per transition, fields side by side: a minibatch is a single gather;
        # state and actions are adjacent, so the critic input is a view
        widths = {k: math.prod(s) for k, s in shapes.items()}
        self.width = sum(widths.values())
        # uninitialised: only rows below a seed's size are ever read, and untouched pages cost
        # nothing (zeroing 10 seeds x 20 000 rows took ~0.4 s per stack built, twice per seed
        # with compaction)
        self.flat = torch.empty((n_seeds, capacity, self.width), dtype=dtype, device=device)
        self.columns: dict[str, slice] = {}
        start = 0
        for k, w in widths.items():
            self.columns[k] = slice(start, start + w)
            start += w
        self.shapes = shapes
        self.data = {k: self._field(self.flat, k) for k in shapes}  # views [S, C, *shape]
        self.pointer = np.zeros(n_seeds, dtype=np.int64)  # next row to write, per seed
        self.size = np.zeros(n_seeds, dtype=np.int64)  # filled rows, per seed
        self.total_added = np.zeros(n_seeds, dtype=np.int64)  # transitions ever added, per seed

    def _field(self, rows: torch.Tensor, name: str) -> torch.Tensor:
        """rows [..., W] -> the view of field ``name``: [..., *shape]."""
        return rows[..., self.columns[name]].view(*rows.shape[:-1], *self.shapes[name])

    def add(self, fields: dict[str, torch.Tensor], active: np.ndarray | None = None) -> None:
        """Append B transitions per seed (each field [S, B, ...]); ``active`` [S, B] bool keeps
        only those rows. A seed overwrites its oldest rows when full."""
        s, b = fields["done"].shape
        rows = torch.cat(
            [fields[k].reshape(s, b, -1).to(self.flat.dtype) for k in FIELDS], dim=-1
        )  # [S, B, W]
        keep = np.ones((s, b), dtype=bool) if active is None else np.array(active, dtype=bool)
        counts = keep.sum(axis=1)
        rank = np.cumsum(keep, axis=1) - 1  # position among the seed's kept rows
        skip = np.maximum(counts - self.capacity, 0)  # only the newest `capacity` rows survive
        keep &= rank >= skip[:, None]
        if not keep.any():
            return
        dest = (self.pointer[:, None] + rank - skip[:, None]) % self.capacity
        dest = dest + np.arange(s)[:, None] * self.capacity
        device = self.flat.device
        if keep.all():
            values = rows.reshape(s * b, -1)
            index = torch.as_tensor(dest.reshape(-1), device=device)
        else:
            values = rows.reshape(s * b, -1)[torch.as_tensor(keep.reshape(-1), device=device)]
            index = torch.as_tensor(dest[keep], device=device)
        self.flat.view(s * self.capacity, -1).index_copy_(0, index, values)
        written = np.minimum(counts, self.capacity)
        self.pointer = (self.pointer + written) % self.capacity
        self.size = np.minimum(self.size + written, self.capacity)
        self.total_added = self.total_added + counts

    def sample_indices(
        self, seed: int, shape: tuple[int, ...], generator: torch.Generator
    ) -> torch.Tensor:
        """Uniform indices with replacement into seed ``seed``'s filled rows (int64, local)."""
        return torch.randint(
            0, int(self.size[seed]), shape, generator=generator, device=self.flat.device
        )

    def gather(self, indices: torch.Tensor) -> Minibatch:
        """indices [S, N, Bm] (local per seed; row [s, k] = member s*N+k's batch) -> Minibatch."""
        s, n, bm = indices.shape
        offset = torch.arange(s, device=indices.device).view(s, 1, 1) * self.capacity
        flat_rows = self.flat.view(s * self.capacity, -1)
        rows = torch.index_select(flat_rows, 0, (indices + offset).reshape(-1))
        rows = rows.view(s * n, bm, -1)  # [S*N, Bm, W]
        member = torch.arange(s * n, device=indices.device)
        agent = member % n
        obs = self._field(rows, "obs")  # [S*N, Bm, N, O]
        return Minibatch(
            own_obs=obs[member, :, agent],
            next_obs=self._field(rows, "next_obs"),
            state=self._field(rows, "state"),
            next_state=self._field(rows, "next_state"),
            actions=self._field(rows, "actions"),
            state_actions=rows[..., self.columns["state"].start : self.columns["actions"].stop],
            rewards=self._field(rows, "rewards")[member, :, agent],
            done=self._field(rows, "done"),
        )

    def seed_view(self, seed: int) -> SeedReplay:
        """Read-only look at one seed's buffer (data views [C, ...], counters as ints)."""
        return SeedReplay(self, seed)

    def seed_state_dict(self, seed: int) -> dict[str, Any]:
        """Seed ``seed``'s filled rows, pointer and counters (tensors and ints only)."""
        size = int(self.size[seed])
        return {
            "capacity": self.capacity,
            "pointer": int(self.pointer[seed]),
            "size": size,
            "total_added": int(self.total_added[seed]),
            "data": {k: v[seed, :size].clone().cpu() for k, v in self.data.items()},
        }

    def load_seed_state_dict(self, seed: int, state: dict[str, Any]) -> None:
        """Restore what :meth:`seed_state_dict` returned into slot ``seed``."""
        if state["capacity"] != self.capacity:
            raise ValueError(
                f"replay capacity mismatch: saved {state['capacity']}, this buffer {self.capacity}"
            )
        size = int(state["size"])
        for k, v in self.data.items():
            saved = state["data"][k]
            if tuple(saved.shape[1:]) != tuple(v.shape[2:]) or saved.shape[0] != size:
                raise ValueError(
                    f"replay field {k!r}: saved shape {tuple(saved.shape)} does not fit"
                )
        for k, v in self.data.items():
            v[seed, :size] = state["data"][k].to(device=v.device, dtype=v.dtype)
        self.pointer[seed] = int(state["pointer"])
        self.size[seed] = size
        self.total_added[seed] = int(state["total_added"])


class SeedReplay:
    """One seed's slice of a :class:`ReplayBuffer` (what a single-seed learner exposes)."""

    def __init__(self, buffer: ReplayBuffer, seed: int) -> None:
        self._buffer, self._seed = buffer, seed
        self.capacity = buffer.capacity
        self.data = {k: v[seed] for k, v in buffer.data.items()}  # views [C, *shape]

    @property
    def size(self) -> int:
        return int(self._buffer.size[self._seed])

    @property
    def pointer(self) -> int:
        return int(self._buffer.pointer[self._seed])

    @property
    def total_added(self) -> int:
        return int(self._buffer.total_added[self._seed])
