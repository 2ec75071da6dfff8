"""Shared replay buffer of joint transitions: preallocated tensors, uniform sampling.

Shapes: C = capacity, B = transitions added at once (parallel episodes), N = agents,
O = obs_dim, Ds = state_dim, A = action_dim. A minibatch is drawn per agent: indices [N, Bm].
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch

FIELDS = ("obs", "state", "actions", "rewards", "next_obs", "next_state", "done")


@dataclass
class Minibatch:
    """One minibatch per agent k (rows [k, :]); joint quantities keep the agent axis N."""

    own_obs: torch.Tensor  # [N, Bm, O]     agent k's obs in agent k's batch
    next_obs: torch.Tensor  # [N, Bm, N, O]  all agents' next obs
    state: torch.Tensor  # [N, Bm, Ds]
    next_state: torch.Tensor  # [N, Bm, Ds]
    actions: torch.Tensor  # [N, Bm, N, A]  joint action from the buffer
    state_actions: torch.Tensor  # [N, Bm, Ds + N*A] concat(state, joint action): critic input
    rewards: torch.Tensor  # [N, Bm]        agent k's reward
    done: torch.Tensor  # [N, Bm]        1.0 at true terminals


class ReplayBuffer:
    """Circular buffer over ``capacity`` joint transitions, stored as float tensors on ``device``."""

    def __init__(
        self,
        capacity: int,
        n_agents: int,
        obs_dim: int,
        state_dim: int,
        action_dim: int,
        *,
        dtype: torch.dtype = torch.float32,
        device: torch.device | str = "cpu",
    ) -> None:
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
        self.flat = torch.zeros((capacity, sum(widths.values())), dtype=dtype, device=device)
        self.columns: dict[str, slice] = {}
        start = 0
        for k, w in widths.items():
            self.columns[k] = slice(start, start + w)
            start += w
        self.shapes = shapes
        self.data = {k: self._field(self.flat, k) for k in shapes}  # views [C, *shape]
        self.pointer = 0  # next row to write
        self.size = 0  # filled rows
        self.total_added = 0  # transitions ever added

    def _field(self, rows: torch.Tensor, name: str) -> torch.Tensor:
        """rows [..., W] -> the view of field ``name``: [..., *shape]."""
        return rows[..., self.columns[name]].view(*rows.shape[:-1], *self.shapes[name])

    def add(self, **fields: torch.Tensor) -> None:
        """Append B transitions (each field with leading dim B); overwrites the oldest when full."""
        b = fields["done"].shape[0]
        if b == 0:
            return
        if b > self.capacity:  # only the newest `capacity` rows survive
            fields = {k: v[-self.capacity :] for k, v in fields.items()}
            self.total_added += b - self.capacity
            b = self.capacity
        rows = torch.arange(self.pointer, self.pointer + b, device=fields["done"].device)
        rows = rows % self.capacity
        for k in FIELDS:
            self.data[k][rows] = fields[k].to(self.data[k].dtype)
        self.pointer = (self.pointer + b) % self.capacity
        self.size = min(self.size + b, self.capacity)
        self.total_added += b

    def sample_indices(self, shape: tuple[int, ...], generator: torch.Generator) -> torch.Tensor:
        """Uniform indices with replacement into the filled part, shape ``shape`` (int64)."""
        device = self.data["done"].device
        return torch.randint(0, self.size, shape, generator=generator, device=device)

    def gather(self, indices: torch.Tensor) -> Minibatch:
        """indices [N, Bm] (row k = agent k's batch) -> Minibatch (one gather of whole rows)."""
        n, bm = indices.shape
        rows = torch.index_select(self.flat, 0, indices.reshape(-1)).view(n, bm, -1)  # [N, Bm, W]
        agent = torch.arange(self.n_agents, device=indices.device)
        obs = self._field(rows, "obs")  # [N, Bm, N, O]
        return Minibatch(
            own_obs=obs[agent, :, agent],
            next_obs=self._field(rows, "next_obs"),
            state=self._field(rows, "state"),
            next_state=self._field(rows, "next_state"),
            actions=self._field(rows, "actions"),
            state_actions=rows[..., self.columns["state"].start : self.columns["actions"].stop],
            rewards=self._field(rows, "rewards")[agent, :, agent],
            done=self._field(rows, "done"),
        )

    def state_dict(self) -> dict[str, Any]:
        """Filled rows, pointer and counters (tensors and ints only)."""
        return {
            "capacity": self.capacity,
            "pointer": self.pointer,
            "size": self.size,
            "total_added": self.total_added,
            "data": {k: v[: self.size].clone().cpu() for k, v in self.data.items()},
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`state_dict` returned (same capacity and shapes)."""
        if state["capacity"] != self.capacity:
            raise ValueError(
                f"replay capacity mismatch: saved {state['capacity']}, this buffer {self.capacity}"
            )
        size = state["size"]
        for k, v in self.data.items():
            saved = state["data"][k]
            if tuple(saved.shape[1:]) != tuple(v.shape[1:]) or saved.shape[0] != size:
                raise ValueError(
                    f"replay field {k!r}: saved shape {tuple(saved.shape)} does not fit"
                )
            v[:size] = saved.to(device=v.device, dtype=v.dtype)
        self.flat[size:] = 0
        self.pointer = state["pointer"]
        self.size = size
        self.total_added = state["total_added"]
