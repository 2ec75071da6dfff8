"""Shared machinery of the learners: a stack of S seeds, acting, storing, RNGs, checkpoints.

Shapes: S = seeds, B = parallel episodes per seed, N = agents, O = obs_dim, Ds = state_dim,
A = action_dim, Bm = minibatch per agent. The public stack API uses the env layout with a
leading seed axis ([S, B, N, ...]); inside, every per-agent tensor puts the stacked-member axis
first, members ordered (seed, agent): [S*N, Bm, ...]; a network with R roles (SD3's two halves,
TD3's two Q heads) has R*S*N members ordered (role, seed, agent): r*S*N + s*N + k.

Seed independence (DESIGN.md decision 9): seed s has its own generators (init, sample,
target_noise, explore), replay rows, counters and optimiser step counts; its draws are made in the
same order as when it runs alone (a Python loop over seeds, only for the draws), and every tensor
op either works per member or is elementwise, so seed s computes the same bits alone or stacked
(tests/test_agents_stack.py). A "plan" is every random draw of one learning update (minibatch
indices [S, N, Bm], target noise), drawn by :meth:`draw_plan` and consumed by :meth:`update_with`.

:class:`Learner` is the single-seed API of ``make_learner``: a stack with S = 1.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator
from typing import Any

import numpy as np
import torch

from uavsearch.agents.networks import (
    Joined,
    Layers,
    StackedMLP,
    critic_forward_samples,
    mlp_forward,
    stack_members,
)
from uavsearch.agents.optim import StackedAdam
from uavsearch.agents.replay import ReplayBuffer, SeedReplay
from uavsearch.errors import DivergenceError, UserInputError
from uavsearch.learner_config import EnvSpec, LearnerConfig

STATE_DICT_VERSION = 2  # 2: per-seed state of a stack (StackedAdam moments, per-member steps)
GENERATORS = ("init", "sample", "target_noise", "explore")

Plan = dict[str, torch.Tensor]
Stats = dict[str, tuple[torch.Tensor, np.ndarray]]  # name -> (values [S], which seeds report it)

_flush_depth = 0


@contextlib.contextmanager
def flush_denormals() -> Iterator[None]:
    """Flush float32 denormals to zero inside (re-entrant); the default (off) is restored.

    Adam moments of dead units decay into denormals, ~10-100x slower on x86 CPUs (a Pendulum TD3
    update slowed from 2.8 to 4.7 ms within 1.5k updates without this). The flag is per thread
    and also affects Python floats (hypothesis refuses to run under it), so it is on only inside
    an update.
    """
    global _flush_depth
    if _flush_depth == 0:
        torch.set_flush_denormal(True)
    _flush_depth += 1
    try:
        yield
    finally:
        _flush_depth -= 1
        if _flush_depth == 0:
            torch.set_flush_denormal(False)


def seed_generators(seed: int, device: torch.device) -> dict[str, torch.Generator]:
    """One generator per purpose, seeded from ``seed`` (independent streams)."""
    states = np.random.SeedSequence(int(seed)).generate_state(len(GENERATORS), dtype=np.uint64)
    return {
        name: torch.Generator(device=device).manual_seed(int(s))
        for name, s in zip(GENERATORS, states, strict=True)
    }


class StackedLearner:
    """Base class of the seed-stacked learners: subclasses build networks in :meth:`_build`
    and implement :meth:`_select_actions`, :meth:`draw_plan`, :meth:`update_with`,
    :meth:`_critic1_layers`."""

    algorithm = "base"

    def __init__(
        self,
        spec: EnvSpec,
        config: LearnerConfig,
        seeds: list[int] | tuple[int, ...],
        *,
        device: torch.device | str = "cpu",
        dtype: torch.dtype = torch.float32,
        algorithm: str | None = None,
        net_spec: EnvSpec | None = None,
    ) -> None:
        if algorithm is not None:
            self.algorithm = algorithm
        self.spec = spec  # what the caller passes (env layout)
        self.net_spec = net_spec or spec  # what the networks see (sd3_joint: one joint agent)
        self.config = config
        self.seeds = tuple(int(s) for s in seeds)
        self.n_seeds = len(self.seeds)
        self.device = torch.device(device)
        self.dtype = dtype
        ns = self.net_spec
        self.n_agents = ns.n_agents
        self.action_dim = ns.action_dim
        self.generators = [seed_generators(s, self.device) for s in self.seeds]
        self.replay = ReplayBuffer(
            self.n_seeds,
            config.buffer_size,
            ns.n_agents,
            ns.obs_dim,
            ns.state_dim,
            ns.action_dim,
            dtype=dtype,
            device=self.device,
        )
        self.learn_steps = np.zeros(self.n_seeds, dtype=np.int64)  # learning updates done
        self.update_calls = np.zeros(self.n_seeds, dtype=np.int64)  # update() calls after warm-up
        s, n, a = self.n_seeds, ns.n_agents, ns.action_dim
        m = s * n
        self._members = torch.arange(m, device=self.device)
        self._member_agent = self._members % n  # [S*N]: agent k of member s*N + k
        own = (self._member_agent[:, None] == torch.arange(n, device=self.device)[None]).to(dtype)
        self._own_mask = own.view(m, 1, n, 1)  # [S*N, 1, N_m, 1]: slot m == k
        self._others_mask = 1.0 - self._own_mask
        # first-layer rows of member's own action in concat(state, a_1..a_N): [S*N, A]
        self._own_rows = (
            ns.state_dim + self._member_agent[:, None] * a + torch.arange(a, device=self.device)
        )
        # [S*N, 1, Ds + N*A]: 1 except the member's own action columns
        self._own_columns_zero = torch.ones(
            m, 1, ns.state_dim + n * a, dtype=dtype, device=self.device
        )
        self._own_columns_zero[self._members[:, None], 0, self._own_rows] = 0.0
        self.nets: dict[str, StackedMLP] = {}
        self.optimizers: dict[str, StackedAdam] = {}
        self._build()

    # ------------------------------------------------------------------ construction
    def _new_net(self, roles: int, in_dim: int, out_dim: int) -> StackedMLP:
        """A stacked MLP of ``roles * S * N`` members; seed s's members are drawn from its own
        init generator exactly as a single learner draws them, then interleaved."""
        per_seed = [
            StackedMLP(
                roles * self.n_agents,
                in_dim,
                self.config.hidden_sizes,
                out_dim,
                generator=gens["init"],
                dtype=self.dtype,
                device=self.device,
            )
            for gens in self.generators
        ]
        return per_seed[0] if self.n_seeds == 1 else stack_members(per_seed, roles)

    def _roles(self, net_or_members: StackedMLP | int) -> int:
        members = net_or_members if isinstance(net_or_members, int) else net_or_members.members
        return members // (self.n_seeds * self.n_agents)

    def member_mask(self, seed_mask: np.ndarray, roles: int) -> np.ndarray:
        """[S] bool -> [R*S*N] bool over members (role, seed, agent)."""
        return np.tile(np.repeat(np.asarray(seed_mask, dtype=bool), self.n_agents), roles)

    def member_mask_tensor(self, seed_mask: np.ndarray, roles: int) -> torch.Tensor | None:
        """The member mask on the device, or None when every seed is in it (the fast path)."""
        if bool(np.all(seed_mask)):
            return None
        return torch.as_tensor(self.member_mask(seed_mask, roles), device=self.device)

    def seed_members(self, seed: int, roles: int) -> np.ndarray:
        """Member indices of seed index ``seed`` in a net of ``roles`` roles: [R*N]."""
        s, n = self.n_seeds, self.n_agents
        return np.array([r * s * n + seed * n + k for r in range(roles) for k in range(n)])

    def _make_adam(self, net: StackedMLP, lr: float) -> StackedAdam:
        return StackedAdam(list(net.parameters()), lr)

    # ------------------------------------------------------------------ subclass hooks
    def _build(self) -> None:
        raise NotImplementedError

    def _select_actions(self, obs: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        """Deterministic actions: obs [S*N, B, O], state [S, B, Ds] -> [S*N, B, A]."""
        raise NotImplementedError

    def _critic1_layers(self) -> Layers:
        """Critic 1 of every (seed, agent): [S*N] members (for :meth:`q_values`)."""
        raise NotImplementedError

    def draw_plan(self, seed_mask: np.ndarray | None = None) -> Plan:
        """Every random draw of one learning update of the seeds in ``seed_mask``."""
        raise NotImplementedError

    def update_with(
        self, plan: Plan, seed_mask: np.ndarray | None = None
    ) -> list[dict[str, float]]:
        """One learning update of the seeds in ``seed_mask`` from the draws in ``plan``."""
        raise NotImplementedError

    def _extra_counters(self, seed: int) -> dict[str, int]:
        return {}

    def _load_extra_counters(self, seed: int, counters: dict[str, int]) -> None:
        return None

    # ------------------------------------------------------------------ public API
    @property
    def in_warmup(self) -> np.ndarray:
        """[S] bool: True until ``warmup_steps`` transitions of that seed are stored."""
        return self.replay.total_added < self.config.warmup_steps

    def seed_mask(self, seed_mask: np.ndarray | None) -> np.ndarray:
        """None -> every seed; else a checked [S] bool array."""
        if seed_mask is None:
            return np.ones(self.n_seeds, dtype=bool)
        mask = np.asarray(seed_mask)
        if mask.shape != (self.n_seeds,) or mask.dtype != bool:
            raise ValueError(
                f"seed_mask: expected a bool array of shape ({self.n_seeds},), "
                f"got {mask.dtype} {mask.shape}"
            )
        return mask.copy()

    def _obs_for_nets(
        self, obs: np.ndarray, state: np.ndarray, name: str = "obs"
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Checked tensors (obs [S, B, N, O], state [S, B, Ds]) in the networks' layout."""
        s, ns = self.n_seeds, self.net_spec
        obs_t = self._as_tensor(obs, name, (s, None, ns.n_agents, ns.obs_dim))
        state_name = "state" if name == "obs" else "next_state"
        state_t = self._as_tensor(state, state_name, (s, obs_t.shape[1], ns.state_dim))
        return obs_t, state_t

    def _actions_out(self, actions: torch.Tensor) -> torch.Tensor:
        """Network actions [S, B, N, A] -> the caller's layout (identity but for sd3_joint)."""
        return actions

    def act(
        self,
        obs: np.ndarray,
        state: np.ndarray,
        explore: bool,
        seed_mask: np.ndarray | None = None,
    ) -> np.ndarray:
        """obs [S, B, N, O], state [S, B, Ds] -> actions [S, B, N, A] in [-1, 1] (float32).

        Masked-out seeds get zeros and none of their generators advance. With ``explore`` a seed
        in warm-up acts uniformly (a.6); the others add Gaussian noise after the choice (a.5).
        """
        obs_t, state_t = self._obs_for_nets(obs, state)
        mask = self.seed_mask(seed_mask)
        s, b, n, a = self.n_seeds, obs_t.shape[1], self.n_agents, self.action_dim
        warm = self.in_warmup & explore
        out = torch.zeros((s, b, n, a), dtype=self.dtype, device=self.device)
        if not mask.any():
            return self._actions_out(out).cpu().numpy().astype(np.float32)
        greedy = mask & ~warm
        draws = []  # per seed: its exploration draw in the order a single learner makes it
        for i in range(s):
            gen = self.generators[i]["explore"]
            if mask[i] and warm[i]:
                u = torch.rand((b, n, a), generator=gen, device=self.device, dtype=self.dtype)
                draws.append(2.0 * u - 1.0)
            elif mask[i] and explore and self.config.exploration_noise > 0:
                draws.append(
                    torch.randn((b, n, a), generator=gen, device=self.device, dtype=self.dtype)
                )
            else:
                draws.append(out[i])
        noise = torch.stack(draws)
        if greedy.any():
            with torch.no_grad():
                members_obs = obs_t.permute(0, 2, 1, 3).reshape(s * n, b, -1)
                chosen = self._select_actions(members_obs, state_t)  # [S*N, B, A]
                chosen = chosen.view(s, n, b, a).transpose(1, 2)
                if explore and self.config.exploration_noise > 0:
                    noisy = (chosen + self.config.exploration_noise * noise).clamp(-1.0, 1.0)
                else:
                    noisy = chosen
            keep = torch.as_tensor(greedy, device=self.device).view(s, 1, 1, 1)
            out = torch.where(keep, noisy, out)
        if warm.any():
            keep = torch.as_tensor(mask & warm, device=self.device).view(s, 1, 1, 1)
            out = torch.where(keep, noise, out)
        return self._actions_out(out).cpu().numpy().astype(np.float32)

    def _transitions_for_nets(
        self,
        obs: np.ndarray,
        state: np.ndarray,
        actions: np.ndarray,
        rewards: np.ndarray,
        next_obs: np.ndarray,
        next_state: np.ndarray,
        done: np.ndarray,
    ) -> dict[str, torch.Tensor]:
        s, ns = self.n_seeds, self.net_spec
        obs_t, state_t = self._obs_for_nets(obs, state)
        b = obs_t.shape[1]
        next_obs_t, next_state_t = self._obs_for_nets(next_obs, next_state, "next_obs")
        if next_obs_t.shape[1] != b:
            raise ValueError(f"next_obs: expected {b} rows per seed, got {next_obs_t.shape[1]}")
        return {
            "obs": obs_t,
            "state": state_t,
            "actions": self._as_tensor(actions, "actions", (s, b, ns.n_agents, ns.action_dim)),
            "rewards": self._as_tensor(rewards, "rewards", (s, b, ns.n_agents)),
            "next_obs": next_obs_t,
            "next_state": next_state_t,
            "done": self._as_tensor(np.asarray(done, dtype=np.float32), "done", (s, b)),
        }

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
        """Store B joint transitions per seed into that seed's buffer; ``done`` [S, B] is 1 at
        true terminals only (not time limits). ``active`` [S, B] bool keeps only those rows."""
        fields = self._transitions_for_nets(
            obs, state, actions, rewards, next_obs, next_state, done
        )
        if active is not None:
            active = np.asarray(active, dtype=bool)
            shape = tuple(fields["done"].shape)
            if active.shape != shape:
                raise ValueError(f"active: expected shape {shape}, got {active.shape}")
        self.replay.add(fields, active)

    def advance(self, seed_mask: np.ndarray | None = None) -> np.ndarray:
        """Count one update() call for the seeds in the mask; [S] bool: which learn now.

        Per seed exactly the single learner's rule: nothing in warm-up or with an empty buffer;
        after that, learn on every ``update_every``-th call.
        """
        mask = self.seed_mask(seed_mask)
        eligible = mask & ~self.in_warmup & (self.replay.size > 0)
        self.update_calls = self.update_calls + eligible
        return eligible & ((self.update_calls - 1) % self.config.update_every == 0)

    def update(self, seed_mask: np.ndarray | None = None) -> list[dict[str, float]]:
        """One update() call per seed in the mask (call once per env step): a list of S dicts,
        ``{}`` for a seed in warm-up, skipped by ``update_every`` or masked out.

        Raises ``DivergenceError`` (with ``seed_index``) when a loss or Q value is NaN or inf.
        """
        learning = self.advance(seed_mask)
        if not learning.any():
            return [{} for _ in range(self.n_seeds)]
        with flush_denormals():
            return self.update_with(self.draw_plan(learning), learning)

    @torch.no_grad()
    def q_values(self, obs: np.ndarray, state: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """Critic-1 estimate Q_k^1(x, a) per agent: obs [S, B, N, O], state [S, B, Ds],
        actions [S, B, N, A] -> [S, B, N] (critic units: rewards times ``reward_scale``)."""
        obs_t, state_t = self._obs_for_nets(obs, state)
        s, b = self.n_seeds, obs_t.shape[1]
        n, a = self.n_agents, self.action_dim
        actions_t = self._as_tensor(actions, "actions", (s, b, n, a))
        x = torch.cat((state_t, actions_t.flatten(2)), dim=-1)  # [S, B, Ds + N*A]
        x = x.unsqueeze(1).expand(s, n, b, -1).reshape(s * n, b, -1)
        q = mlp_forward(self._critic1_layers(), x).view(s, n, b)
        return q.transpose(1, 2).cpu().numpy().astype(np.float32)

    # ------------------------------------------------------------------ helpers for subclasses
    def _draw(
        self,
        seed_mask: np.ndarray,
        generator: str,
        draw: Any,
        like: torch.Tensor,
    ) -> torch.Tensor:
        """Stack per-seed draws ``draw(i, gen)`` (masked-out seeds: ``like``, no draw)."""
        return torch.stack(
            [
                draw(i, self.generators[i][generator]) if seed_mask[i] else like
                for i in range(self.n_seeds)
            ]
        )

    def _sample_indices(self, seed_mask: np.ndarray) -> torch.Tensor:
        """[S, N, Bm] local replay indices, one minibatch per (seed, agent)."""
        n, bm = self.n_agents, self.config.batch_size
        zeros = torch.zeros((n, bm), dtype=torch.int64, device=self.device)
        return self._draw(
            seed_mask,
            "sample",
            lambda i, g: self.replay.sample_indices(i, (n, bm), g),
            zeros,
        )

    def _randn(self, seed_mask: np.ndarray, shape: tuple[int, ...], generator: str) -> torch.Tensor:
        """[S, *shape] standard normal draws per seed in the mask (zeros for the others)."""
        zeros = torch.zeros(shape, dtype=self.dtype, device=self.device)
        return self._draw(
            seed_mask,
            generator,
            lambda i, g: torch.randn(shape, generator=g, device=self.device, dtype=self.dtype),
            zeros,
        )

    def _actor_pass(self, layers: Layers, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """obs [M, R, O] -> (tanh actions [M, R, A], penalty [M]): penalty is
        ``actor_preact_penalty * mean(pre-tanh output^2)`` per member (0 when off)."""
        pre = mlp_forward(layers, obs)
        coef = self.config.actor_preact_penalty
        if coef > 0:
            penalty = coef * (pre**2).flatten(1).mean(dim=1)
        else:
            penalty = torch.zeros(pre.shape[0], dtype=pre.dtype, device=pre.device)
        return torch.tanh(pre), penalty

    def _actor_objective(
        self,
        q: torch.Tensor,
        own: torch.Tensor,
        state_actions: torch.Tensor,
        own_rows: torch.Tensor,
    ) -> torch.Tensor:
        """Actor loss per member [R*S*N] without the penalty. With c = mean((pi(o) - a)^2), the
        behaviour-cloning error against the member's own buffered action a (``own_rows``
        [R*S*N, A] are its columns of ``state_actions``):

        - during the first ``actor_pretrain_steps`` learning updates of the member's seed: c;
        - after them: -mean_b Q + ``actor_bc_weight`` * c (TD3+BC-style; -mean_b Q when 0).

        q [R*S*N, Bm], own [R*S*N, Bm, A]; members are ordered (role, seed, agent)."""
        cfg = self.config
        loss = -q.mean(dim=1)
        cloning = self.learn_steps < cfg.actor_pretrain_steps  # [S]
        if cfg.actor_bc_weight == 0 and not cloning.any():
            return loss
        columns = own_rows.to(self.device).unsqueeze(1).expand(-1, own.shape[1], -1)
        target = state_actions.gather(2, columns)  # [R*S*N, Bm, A]
        cloned = ((own - target) ** 2).mean(dim=(1, 2))
        if cfg.actor_bc_weight > 0:
            loss = loss + cfg.actor_bc_weight * cloned
        if not cloning.any():
            return loss
        if cloning.all():
            return cloned
        members = self.member_mask(cloning, self._roles(own.shape[0]))
        return torch.where(torch.as_tensor(members, device=self.device), cloned, loss)

    def _critic_target(
        self, rewards: torch.Tensor, done: torch.Tensor, next_value: torch.Tensor
    ) -> torch.Tensor:
        """y = reward_scale * r + gamma (1 - d) V(s') (eq. (9); a.3 step 8)."""
        cfg = self.config
        scaled = rewards if cfg.reward_scale == 1.0 else cfg.reward_scale * rewards
        return scaled + cfg.gamma * (1.0 - done) * next_value

    def _per_seed_sum(self, per_member: torch.Tensor) -> torch.Tensor:
        """[S*N] -> [S]: sum over the seed's agents."""
        return per_member.view(self.n_seeds, self.n_agents).sum(dim=1)

    def _per_seed_mean(self, x: torch.Tensor) -> torch.Tensor:
        """[S*N, ...] -> [S]: mean over the seed's agents and everything else."""
        return x.reshape(self.n_seeds, -1).mean(dim=1)

    def _member_state(self, state_row: torch.Tensor) -> torch.Tensor:
        """[S, B, D] (one row set per seed) -> [S*N, B, D] (each agent's member of its seed)."""
        s, b = state_row.shape[:2]
        return (
            state_row.unsqueeze(1).expand(s, self.n_agents, b, -1).reshape(s * self.n_agents, b, -1)
        )

    def _seed_joint(self, actions: torch.Tensor) -> torch.Tensor:
        """Member actions [S*N, B, A] -> each member's seed's joint action [S*N, B, N, A]."""
        s, n = self.n_seeds, self.n_agents
        b, a = actions.shape[1], actions.shape[2]
        joint = actions.view(s, n, b, a).transpose(1, 2)  # [S, B, N, A]
        return joint.unsqueeze(1).expand(s, n, b, n, a).reshape(s * n, b, n, a)

    def _replace_own(self, joint: torch.Tensor, own: torch.Tensor) -> torch.Tensor:
        """joint [S*N, Bm, N, A] with member (s, k)'s slot k replaced by own [S*N, Bm, A]."""
        m = joint.shape[0]
        own_mask = self._own_mask.repeat(m // self._own_mask.shape[0], 1, 1, 1)
        return joint * (1.0 - own_mask) + own.unsqueeze(2) * own_mask

    def _q_own_action(
        self,
        layers: Layers | Joined,
        state_actions: torch.Tensor,
        own: torch.Tensor,
        own_rows: torch.Tensor,
    ) -> torch.Tensor:
        """Q_k(x, a_-k from the buffer, own_k): state_actions [M, Bm, D], own [M, Bm, A] -> [M, Bm].

        Member m's own action slot (``own_rows`` [M, A]) is zeroed in the buffer input and fed
        through the split first layer, so the backward pass only touches the own-action path.
        """
        m = own.shape[0]
        zero = self._own_columns_zero.repeat(m // self._own_columns_zero.shape[0], 1, 1)
        context = state_actions * zero
        return critic_forward_samples(
            layers, context, own.unsqueeze(2), own_rows, m // self.n_seeds
        ).squeeze(2)

    def _own_slot(self, joint: torch.Tensor) -> torch.Tensor:
        """joint [S*N, Bm, N, A] -> member (s, k)'s slot k: [S*N, Bm, A]."""
        return joint[self._members, :, self._member_agent]

    def _members_obs(self, next_obs: torch.Tensor) -> torch.Tensor:
        """next_obs [S*N_k, Bm, N_m, O] -> member (s, m) sees o'_m of every batch (s, k):
        [S*N_m, N_k*Bm, O]."""
        s, n = self.n_seeds, self.n_agents
        _, bm, _, o = next_obs.shape
        x = next_obs.view(s, n, bm, n, o).permute(0, 3, 1, 2, 4)  # [S, N_m, N_k, Bm, O]
        return x.reshape(s * n, n * bm, o)

    def _members_to_joint(self, mu: torch.Tensor, roles: int = 1) -> torch.Tensor:
        """mu [R*S*N_m, N_k*Bm, A] -> [R, S*N_k, Bm, N_m, A] (inverse of :meth:`_members_obs`)."""
        s, n = self.n_seeds, self.n_agents
        bm, a = mu.shape[1] // n, mu.shape[2]
        x = mu.view(roles, s, n, n, bm, a).permute(0, 1, 3, 4, 2, 5)  # [R, S, N_k, Bm, N_m, A]
        return x.reshape(roles, s * n, bm, n, a)

    def _joint_target_actions(self, actor: Layers, next_obs: torch.Tensor) -> torch.Tensor:
        """next_obs [S*N_k, Bm, N_m, O] -> every agent m's target action on every batch (s, k):
        [S*N_k, Bm, N_m, A]."""
        mu = torch.tanh(mlp_forward(actor, self._members_obs(next_obs)))
        return self._members_to_joint(mu)[0]

    def _finish(self, stats: Stats, learning: np.ndarray) -> list[dict[str, float]]:
        """Per-seed dicts of floats (one sync); DivergenceError naming the first non-finite
        quantity of the first diverged seed (``seed_index``), with ``diverged`` {slot: message}
        of every diverged seed and ``stats``, the dicts of all seeds."""
        self.learn_steps = self.learn_steps + learning
        names = list(stats)
        values = torch.stack([stats[k][0].detach().reshape(self.n_seeds) for k in names]).tolist()
        out: list[dict[str, float]] = []
        for i in range(self.n_seeds):
            row: dict[str, float] = {}
            if learning[i]:
                for j, name in enumerate(names):
                    if stats[name][1][i]:
                        row[name] = values[j][i]
            out.append(row)
        messages: dict[int, str] = {}  # slot -> its first non-finite quantity, in slot order
        for i, row in enumerate(out):
            bad = next(((k, v) for k, v in row.items() if not math.isfinite(v)), None)
            if bad is not None:
                messages[i] = (
                    f"{self.algorithm} seed {self.seeds[i]}: {bad[0]} is {bad[1]} "
                    f"at learner step {int(self.learn_steps[i])}"
                )
        if messages:
            first = next(iter(messages))
            error = DivergenceError(messages[first])
            error.seed_index = first  # type: ignore[attr-defined]
            error.seed = self.seeds[first]  # type: ignore[attr-defined]
            # every diverged slot with its message, and the stats of all slots: the update
            # was applied to every seed, so a caller may drop the diverged seeds and go on
            error.diverged = messages  # type: ignore[attr-defined]
            error.stats = out  # type: ignore[attr-defined]
            raise error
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
    def _header(self) -> dict[str, Any]:
        return {
            "version": STATE_DICT_VERSION,
            "algorithm": self.algorithm,
            "spec": self.spec.to_dict(),
            "config": self.config.to_dict(),
            # generator states differ by device (mt19937 on CPU, Philox on CUDA), and so do the
            # random streams: a checkpoint resumes on the device type it was written on
            "device": self.device.type,
        }

    def _check_header(self, state: dict[str, Any]) -> None:
        for key, mine in self._header().items():
            saved = state.get(key, "cpu" if key == "device" else None)  # older: CPU only
            if saved != mine:
                hint = " (resume on the device it was written on)" if key == "device" else ""
                raise UserInputError(
                    "checkpoint", f"{key} is {saved!r}, this learner has {mine!r}{hint}"
                )

    def seed_state_dict(self, i: int) -> dict[str, Any]:
        """Seed index ``i``'s state, equal to what a single learner of ``seeds[i]`` returns:
        nets, targets, optimisers, replay, generators, counters (tensors, ints, str, dicts)."""
        counters = {
            "learn_steps": int(self.learn_steps[i]),
            "update_calls": int(self.update_calls[i]),
            **self._extra_counters(i),
        }
        networks = {}
        for name, net in self.nets.items():
            index = torch.as_tensor(self.seed_members(i, self._roles(net)), device=self.device)
            networks[name] = {
                k: v.detach().index_select(0, index).clone() for k, v in net.state_dict().items()
            }
        optimizers = {}
        for name, opt in self.optimizers.items():
            optimizers[name] = opt.members_state(self.seed_members(i, self._roles(opt.members)))
        return {
            **self._header(),
            "seed": self.seeds[i],
            "networks": networks,
            "optimizers": optimizers,
            "replay": self.replay.seed_state_dict(i),
            "generators": {k: g.get_state() for k, g in self.generators[i].items()},
            "counters": counters,
        }

    def load_seed_state_dict(self, i: int, state: dict[str, Any]) -> None:
        """Put a single-seed state (:meth:`seed_state_dict`, or a single learner's
        ``state_dict()``) into slot ``i``; ``seeds[i]`` becomes the saved seed."""
        self._check_header(state)
        with torch.no_grad():
            for name, net in self.nets.items():
                index = torch.as_tensor(self.seed_members(i, self._roles(net)), device=self.device)
                params = dict(net.named_parameters())
                for k, saved in state["networks"][name].items():
                    target = params[k]
                    target.index_copy_(0, index, saved.to(device=target.device, dtype=target.dtype))
        for name, opt in self.optimizers.items():
            opt.load_members_state(
                self.seed_members(i, self._roles(opt.members)), state["optimizers"][name]
            )
        self.replay.load_seed_state_dict(i, state["replay"])
        for k, g in self.generators[i].items():
            g.set_state(state["generators"][k])
        counters = state["counters"]
        self.learn_steps = self.learn_steps.copy()
        self.update_calls = self.update_calls.copy()
        self.learn_steps[i] = int(counters["learn_steps"])
        self.update_calls[i] = int(counters["update_calls"])
        self._load_extra_counters(i, counters)
        seeds = list(self.seeds)
        seeds[i] = int(state["seed"])
        self.seeds = tuple(seeds)

    def state_dict(self) -> dict[str, Any]:
        """The whole stack: the header plus every seed's :meth:`seed_state_dict`."""
        return {
            **self._header(),
            "seeds": list(self.seeds),
            "per_seed": [self.seed_state_dict(i) for i in range(self.n_seeds)],
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a :meth:`state_dict` of a stack with the same algorithm/spec/config and S."""
        self._check_header(state)
        per_seed = state.get("per_seed")
        if not isinstance(per_seed, list) or len(per_seed) != self.n_seeds:
            raise UserInputError(
                "checkpoint",
                f"holds {len(per_seed) if isinstance(per_seed, list) else 'no'} seeds, "
                f"this stack has {self.n_seeds}",
            )
        for i, seed_state in enumerate(per_seed):
            self.load_seed_state_dict(i, seed_state)


class Learner:
    """The single-seed learner of ``make_learner``: a :class:`StackedLearner` with S = 1.

    Shapes are the env layout without the seed axis (obs [B, N, O], state [B, Ds], actions
    [B, N, A], rewards [B, N], done [B]); every call forwards to the stack (one code path).
    Attributes of the stack (networks, ``target_value``, ...) are reachable on the learner.
    """

    stack_class: type[StackedLearner] = StackedLearner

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
        self.stack = self.stack_class(
            spec, config, [seed], device=device, dtype=dtype, algorithm=algorithm
        )

    def __getattr__(self, name: str) -> Any:
        if name == "stack":  # not yet set (during unpickling)
            raise AttributeError(name)
        return getattr(self.stack, name)

    @property
    def algorithm(self) -> str:
        return self.stack.algorithm

    @property
    def seed(self) -> int:
        return self.stack.seeds[0]

    @property
    def learn_steps(self) -> int:
        return int(self.stack.learn_steps[0])

    @property
    def update_calls(self) -> int:
        return int(self.stack.update_calls[0])

    @property
    def in_warmup(self) -> bool:
        """True until ``warmup_steps`` transitions are stored (acting is uniform, no learning)."""
        return bool(self.stack.in_warmup[0])

    @property
    def replay(self) -> SeedReplay:
        return self.stack.replay.seed_view(0)

    def _check(self, x: Any, name: str, shape: tuple[int | None, ...]) -> np.ndarray:
        a = np.asarray(x)
        if a.ndim != len(shape) or any(
            e is not None and e != g for e, g in zip(shape, a.shape, strict=False)
        ):
            want = tuple("B" if e is None else e for e in shape)
            raise ValueError(f"{name}: expected shape {want}, got {tuple(a.shape)}")
        return a[None]

    def act(self, obs: np.ndarray, state: np.ndarray, explore: bool) -> np.ndarray:
        """obs [B, N, O], state [B, Ds] -> actions [B, N, A] in [-1, 1] (float32)."""
        spec = self.stack.spec
        o = self._check(obs, "obs", (None, spec.n_agents, spec.obs_dim))
        s = self._check(state, "state", (o.shape[1], spec.state_dim))
        return self.stack.act(o, s, explore)[0]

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
        spec = self.stack.spec
        n, o, a = spec.n_agents, spec.obs_dim, spec.action_dim
        obs_ = self._check(obs, "obs", (None, n, o))
        b = obs_.shape[1]
        self.stack.store(
            obs_,
            self._check(state, "state", (b, spec.state_dim)),
            self._check(actions, "actions", (b, n, a)),
            self._check(rewards, "rewards", (b, n)),
            self._check(next_obs, "next_obs", (b, n, o)),
            self._check(next_state, "next_state", (b, spec.state_dim)),
            self._check(done, "done", (b,)),
            None if active is None else self._check(active, "active", (b,)),
        )

    def update(self) -> dict[str, float]:
        """One learning update (call once per env step); ``{}`` during warm-up.

        Learns on every ``update_every``-th call after warm-up. Raises ``DivergenceError`` when a
        loss or a Q value is NaN or inf.
        """
        if not self.stack.advance()[0]:
            return {}
        with flush_denormals():
            return self.update_with(self.draw_plan())

    def draw_plan(self) -> Plan:
        return self.stack.draw_plan()

    def update_with(self, plan: Plan) -> dict[str, float]:
        """One learning update from the draws in ``plan`` (no warm-up / update_every check)."""
        with flush_denormals():
            return self.stack.update_with(plan)[0]

    def q_values(self, obs: np.ndarray, state: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """[B, N] critic-1 estimates (see :meth:`StackedLearner.q_values`)."""
        return self.stack.q_values(
            np.asarray(obs)[None], np.asarray(state)[None], np.asarray(actions)[None]
        )[0]

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue bit-for-bit (tensors, ints, floats, str, dicts, lists)."""
        return self.stack.seed_state_dict(0)

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a :meth:`state_dict` of a learner built with the same algorithm/spec/config."""
        self.stack.load_seed_state_dict(0, state)
