"""Shared machinery of the CTDE learners: acting, storing, RNGs, checkpoints, divergence checks.

Shapes: B = parallel episodes (env batch), N = agents, O = obs_dim, Ds = state_dim,
A = action_dim, Bm = minibatch per agent. The public API (``act``/``store``) uses the env layout
[B, N, ...]; internally every per-agent tensor puts the agent (stacked-member) axis first:
[N, B, ...]. A "plan" is every random draw of one learning update (minibatch indices, target
noise), drawn by :meth:`draw_plan` and consumed by :meth:`update_with`, so tests can replay it.
"""

from __future__ import annotations

import copy
import math
from typing import Any

import numpy as np
import torch

from uavsearch.agents.config import EnvSpec, LearnerConfig
from uavsearch.agents.networks import Layers, StackedMLP, critic_forward_samples, mlp_forward
from uavsearch.agents.replay import ReplayBuffer
from uavsearch.errors import DivergenceError, UserInputError

STATE_DICT_VERSION = 1
GENERATORS = ("init", "sample", "target_noise", "explore")

Plan = dict[str, torch.Tensor]


class Learner:
    """Base class: subclasses build networks in :meth:`_build` and implement the update."""

    algorithm = "base"

    def __init__(
        self,
        spec: EnvSpec,
        config: LearnerConfig,
        seed: int,
        *,
        device: torch.device | str = "cpu",
        dtype: torch.dtype = torch.float32,
        algorithm: str | None = None,
    ) -> None:
        if algorithm is not None:
            self.algorithm = algorithm
        self.spec = spec
        self.config = config
        self.seed = int(seed)
        self.device = torch.device(device)
        self.dtype = dtype
        self.n_agents = spec.n_agents
        self.action_dim = spec.action_dim
        # one generator per purpose, seeded from `seed` (independent streams)
        seeds = np.random.SeedSequence(self.seed).generate_state(len(GENERATORS), dtype=np.uint64)
        self.generators = {
            name: torch.Generator(device=self.device).manual_seed(int(s))
            for name, s in zip(GENERATORS, seeds, strict=True)
        }
        self.replay = ReplayBuffer(
            config.buffer_size,
            spec.n_agents,
            spec.obs_dim,
            spec.state_dim,
            spec.action_dim,
            dtype=dtype,
            device=self.device,
        )
        self.learn_steps = 0  # learning updates done
        self.update_calls = 0  # update() calls after warm-up
        n, a = spec.n_agents, spec.action_dim
        eye = torch.eye(n, dtype=dtype, device=self.device)
        self._own_mask = eye.view(n, 1, n, 1)  # [N_k, 1, N_m, 1]: slot m == k
        self._others_mask = 1.0 - self._own_mask
        self._agent_ids = torch.arange(n, device=self.device)
        # first-layer rows of agent k's own action in concat(state, a_1..a_N)
        self._own_rows = (
            spec.state_dim + self._agent_ids[:, None] * a + torch.arange(a, device=self.device)
        )
        # [N, 1, Ds + N*A]: 1 except agent k's own action columns (zeroes them in row k)
        self._own_columns_zero = torch.ones(
            n, 1, spec.state_dim + n * a, dtype=dtype, device=self.device
        )
        self._own_columns_zero[self._agent_ids[:, None], 0, self._own_rows] = 0.0
        self.nets: dict[str, StackedMLP] = {}
        self.optimizers: dict[str, torch.optim.Optimizer] = {}
        self._build()

    def _new_net(self, members: int, in_dim: int, out_dim: int) -> StackedMLP:
        """A stacked MLP with the configured hidden sizes, initialised from the init generator."""
        return StackedMLP(
            members,
            in_dim,
            self.config.hidden_sizes,
            out_dim,
            generator=self.generators["init"],
            dtype=self.dtype,
            device=self.device,
        )

    # ------------------------------------------------------------------ subclass hooks
    def _build(self) -> None:
        raise NotImplementedError

    def _select_actions(self, obs: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        """Deterministic actions: obs [N, B, O], state [B, Ds] -> [N, B, A]."""
        raise NotImplementedError

    def draw_plan(self) -> Plan:
        """Every random draw of one learning update (indices, target noise)."""
        raise NotImplementedError

    def update_with(self, plan: Plan) -> dict[str, float]:
        """One learning update from the draws in ``plan``."""
        raise NotImplementedError

    def _extra_counters(self) -> dict[str, int]:
        return {}

    def _load_extra_counters(self, counters: dict[str, int]) -> None:
        return None

    # ------------------------------------------------------------------ public API
    @property
    def in_warmup(self) -> bool:
        """True until ``warmup_steps`` transitions are stored (acting is uniform, no learning)."""
        return self.replay.total_added < self.config.warmup_steps

    def act(self, obs: np.ndarray, state: np.ndarray, explore: bool) -> np.ndarray:
        """obs [B, N, O], state [B, Ds] -> actions [B, N, A] in [-1, 1] (float32)."""
        obs_t = self._as_tensor(obs, "obs", (None, self.n_agents, self.spec.obs_dim))
        state_t = self._as_tensor(state, "state", (obs_t.shape[0], self.spec.state_dim))
        b = obs_t.shape[0]
        gen = self.generators["explore"]
        if explore and self.in_warmup:  # a.6: uniform actions before learning starts
            u = torch.rand(
                (b, self.n_agents, self.action_dim),
                generator=gen,
                device=self.device,
                dtype=self.dtype,
            )
            return (2.0 * u - 1.0).cpu().numpy().astype(np.float32)
        with torch.no_grad():
            actions = self._select_actions(obs_t.transpose(0, 1), state_t).transpose(0, 1)
            if explore and self.config.exploration_noise > 0:  # noise after the choice (a.5)
                noise = torch.randn(
                    actions.shape, generator=gen, device=self.device, dtype=self.dtype
                )
                actions = (actions + self.config.exploration_noise * noise).clamp(-1.0, 1.0)
        return actions.cpu().numpy().astype(np.float32)

    def store(
        self,
        obs: np.ndarray,
        state: np.ndarray,
        actions: np.ndarray,
        rewards: np.ndarray,
        next_obs: np.ndarray,
        next_state: np.ndarray,
        done: np.ndarray,
        active: np.ndarray | None = None,
    ) -> None:
        """Store B joint transitions; ``done`` [B] is 1 at true terminals only (not time limits).

        ``active`` [B] bool (optional) keeps only those rows (finished episodes of a batched env).
        """
        n, o, s, a = self.n_agents, self.spec.obs_dim, self.spec.state_dim, self.action_dim
        obs_t = self._as_tensor(obs, "obs", (None, n, o))
        b = obs_t.shape[0]
        fields = {
            "obs": obs_t,
            "state": self._as_tensor(state, "state", (b, s)),
            "actions": self._as_tensor(actions, "actions", (b, n, a)),
            "rewards": self._as_tensor(rewards, "rewards", (b, n)),
            "next_obs": self._as_tensor(next_obs, "next_obs", (b, n, o)),
            "next_state": self._as_tensor(next_state, "next_state", (b, s)),
            "done": self._as_tensor(np.asarray(done, dtype=np.float32), "done", (b,)),
        }
        if active is not None:
            keep = torch.as_tensor(np.asarray(active, dtype=bool), device=self.device)
            if keep.shape != (b,):
                raise ValueError(f"active: expected shape ({b},), got {tuple(keep.shape)}")
            fields = {k: v[keep] for k, v in fields.items()}
        self.replay.add(**fields)

    def update(self) -> dict[str, float]:
        """One learning update (call once per env step); ``{}`` during warm-up.

        Learns on every ``update_every``-th call after warm-up. Raises ``DivergenceError`` when a
        loss or a Q value is NaN or inf.
        """
        if self.in_warmup or self.replay.size == 0:
            return {}
        self.update_calls += 1
        if (self.update_calls - 1) % self.config.update_every != 0:
            return {}
        # Adam moments of dead units decay into float32 denormals, ~10-100x slower on x86 CPUs
        # (a Pendulum TD3 update slowed from 2.8 to 4.7 ms within 1.5k updates without this).
        # The flag is per thread and also affects Python floats (hypothesis refuses to run under
        # it), so it is on only inside the update and reset to the default (off) afterwards.
        torch.set_flush_denormal(True)
        try:
            return self.update_with(self.draw_plan())
        finally:
            torch.set_flush_denormal(False)

    # ------------------------------------------------------------------ helpers for subclasses
    def _randn(self, shape: tuple[int, ...], generator: str) -> torch.Tensor:
        return torch.randn(
            shape, generator=self.generators[generator], device=self.device, dtype=self.dtype
        )

    def _replace_own(self, joint: torch.Tensor, own: torch.Tensor) -> torch.Tensor:
        """joint [N, Bm, N, A] with slot k of batch k replaced by own [N, Bm, A]."""
        return joint * self._others_mask + own.unsqueeze(2) * self._own_mask

    def _q_own_action(
        self, layers: Layers, state_actions: torch.Tensor, own: torch.Tensor, own_rows: torch.Tensor
    ) -> torch.Tensor:
        """Q_k(x, a_-k from the buffer, own_k): state_actions [M, Bm, D], own [M, Bm, A] -> [M, Bm].

        Member m's own action slot (``own_rows`` [M, A]) is zeroed in the buffer input and fed
        through the split first layer, so the backward pass only touches the own-action path.
        """
        m = own.shape[0]
        context = state_actions * self._own_columns_zero.repeat(m // self.n_agents, 1, 1)
        return critic_forward_samples(layers, context, own.unsqueeze(2), own_rows).squeeze(2)

    def _own_slot(self, joint: torch.Tensor) -> torch.Tensor:
        """joint [N, Bm, N, A] -> slot k of batch k: [N, Bm, A]."""
        return joint[self._agent_ids, :, self._agent_ids]

    def _joint_target_actions(self, actor: Layers, next_obs: torch.Tensor) -> torch.Tensor:
        """next_obs [N_k, Bm, N_m, O] -> every agent m's action on every batch k: [N_k, Bm, N_m, A]."""
        n_k, bm, n_m, o = next_obs.shape
        x = next_obs.permute(2, 0, 1, 3).reshape(n_m, n_k * bm, o)  # member m sees o'_m
        mu = torch.tanh(mlp_forward(actor, x))  # [N_m, N_k*Bm, A]
        return mu.view(n_m, n_k, bm, -1).permute(1, 2, 0, 3)

    def _check_finite(self, quantities: dict[str, torch.Tensor]) -> dict[str, float]:
        """Scalars -> floats (one sync); raise DivergenceError naming the first non-finite one."""
        values = torch.stack([v.detach().reshape(()) for v in quantities.values()]).tolist()
        out = dict(zip(quantities, values, strict=True))
        for name, value in out.items():
            if not math.isfinite(value):
                raise DivergenceError(
                    f"{self.algorithm}: {name} is {value} at learner step {self.learn_steps}"
                )
        return out

    def _as_tensor(self, x: Any, name: str, shape: tuple[int | None, ...]) -> torch.Tensor:
        t = torch.as_tensor(np.asarray(x), dtype=self.dtype, device=self.device)
        if t.dim() != len(shape) or any(
            e is not None and e != g for e, g in zip(shape, t.shape, strict=False)
        ):
            want = tuple("B" if e is None else e for e in shape)
            raise ValueError(f"{name}: expected shape {want}, got {tuple(t.shape)}")
        return t

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue bit-for-bit (tensors, ints, floats, str, dicts, lists)."""
        counters = {"learn_steps": self.learn_steps, "update_calls": self.update_calls}
        counters.update(self._extra_counters())
        state = {
            "version": STATE_DICT_VERSION,
            "algorithm": self.algorithm,
            "spec": self.spec.to_dict(),
            "config": self.config.to_dict(),
            "networks": {k: dict(v.state_dict()) for k, v in self.nets.items()},
            "optimizers": {k: v.state_dict() for k, v in self.optimizers.items()},
            "replay": self.replay.state_dict(),
            "generators": {k: g.get_state() for k, g in self.generators.items()},
            "counters": counters,
        }
        return copy.deepcopy(state)

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a :meth:`state_dict` of a learner built with the same algorithm/spec/config."""
        for key, mine in (
            ("version", STATE_DICT_VERSION),
            ("algorithm", self.algorithm),
            ("spec", self.spec.to_dict()),
            ("config", self.config.to_dict()),
        ):
            if state.get(key) != mine:
                raise UserInputError(
                    "checkpoint", f"{key} is {state.get(key)!r}, this learner has {mine!r}"
                )
        for k, net in self.nets.items():
            net.load_state_dict(state["networks"][k])
        for k, opt in self.optimizers.items():
            opt.load_state_dict(state["optimizers"][k])
        self.replay.load_state_dict(state["replay"])
        for k, g in self.generators.items():
            g.set_state(state["generators"][k])
        counters = state["counters"]
        self.learn_steps = int(counters["learn_steps"])
        self.update_calls = int(counters["update_calls"])
        self._load_extra_counters(counters)
