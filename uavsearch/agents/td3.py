"""TD3 (Fujimoto et al. 2018, ``sfujim/TD3``) and MA-TD3 (MATD3, algorithms.md b, c.3).

Shapes: S = seeds, N = agents, M = S*N members, Bm = minibatch per agent, A = action_dim,
Ds = state_dim. One actor per (seed, agent) (stacked [M]); the twin centralized critics of all
members are one stacked [2M] network (members h*M + s*N + k) with one Adam, as TD3's single
critic module with two Q heads. The policy delay counts critic updates per seed.
"""

from __future__ import annotations

import numpy as np
import torch

from uavsearch.agents.base import Learner, Plan, StackedLearner, Stats
from uavsearch.agents.networks import (
    Layers,
    copy_as_target,
    critic_forward,
    mlp_forward,
    polyak_update,
)
from uavsearch.agents.replay import Minibatch


class StackedTD3(StackedLearner):
    """Clipped double Q, target smoothing on the own target action, delayed policy updates."""

    algorithm = "ma_td3"

    def _build(self) -> None:
        cfg, spec = self.config, self.net_spec
        n = spec.n_agents
        self.actor = self._new_net(1, spec.obs_dim, spec.action_dim)
        self.critic = self._new_net(2, spec.state_dim + n * spec.action_dim, 1)
        self.actor_target = copy_as_target(self.actor)
        self.critic_target = copy_as_target(self.critic)
        self.nets.update(
            actor=self.actor,
            critic=self.critic,
            actor_target=self.actor_target,
            critic_target=self.critic_target,
        )
        self.optimizers["actor"] = self._make_adam(self.actor, cfg.actor_lr)
        self.optimizers["critic"] = self._make_adam(self.critic, cfg.critic_lr)
        self.critic_updates = np.zeros(self.n_seeds, dtype=np.int64)

    def _extra_counters(self, seed: int) -> dict[str, int]:
        return {"critic_updates": int(self.critic_updates[seed])}

    def _load_extra_counters(self, seed: int, counters: dict[str, int]) -> None:
        self.critic_updates = self.critic_updates.copy()
        self.critic_updates[seed] = int(counters["critic_updates"])

    def _select_actions(self, obs: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        return torch.tanh(mlp_forward(self.actor.layers(), obs))

    def _critic1_layers(self) -> Layers:
        m = self.n_seeds * self.n_agents
        return [(w[:m], b[:m]) for w, b in self.critic.layers(detach=True)]

    def draw_plan(self, seed_mask: np.ndarray | None = None) -> Plan:
        """Per seed: a fresh minibatch per agent [S, N, Bm] and smoothing noise [S, N, Bm, A]
        for the own target action."""
        mask = self.seed_mask(seed_mask)
        n, bm = self.n_agents, self.config.batch_size
        return {
            "indices": self._sample_indices(mask),
            "noise": self.config.target_noise
            * self._randn(mask, (n, bm, self.action_dim), "target_noise"),
        }

    def target_value(self, batch: Minibatch, noise: torch.Tensor) -> torch.Tensor:
        """y = r + gamma (1 - d) min(Q1', Q2')(x', a'), a'_k smoothed, a'_-k = pi'_-k(o'_-k):
        [M, Bm]; ``noise`` [M, Bm, A] (or [S, N, Bm, A])."""
        cfg = self.config
        m, bm = batch.rewards.shape
        noise = noise.reshape(m, bm, -1)
        with torch.no_grad():
            next_joint = self._joint_target_actions(self.actor_target.layers(), batch.next_obs)
            clipped = noise.clamp(-cfg.target_noise_clip, cfg.target_noise_clip)
            own = (self._own_slot(next_joint) + clipped).clamp(-1.0, 1.0)
            next_joint = self._replace_own(next_joint, own)
            q_next = critic_forward(
                self.critic_target.layers(),
                batch.next_state.repeat(2, 1, 1),
                next_joint.flatten(2).repeat(2, 1, 1),
            ).view(2, m, bm)
            return self._critic_target(batch.rewards, batch.done, q_next.amin(dim=0))

    def actor_loss_per_agent(self, batch: Minibatch) -> torch.Tensor:
        """-mean Q_k^1(x, pi_k(o_k), a_-k from the buffer) (+ the pre-activation penalty) per
        member: [M], or its cloning form (``_actor_objective``); critic detached."""
        own, penalty = self._actor_pass(self.actor.layers(), batch.own_obs)  # [M, Bm, A]
        q = self._q_own_action(self._critic1_layers(), batch.state_actions, own, self._own_rows)
        return self._actor_objective(q, own, batch.state_actions, self._own_rows) + penalty

    def update_with(
        self, plan: Plan, seed_mask: np.ndarray | None = None
    ) -> list[dict[str, float]]:
        """Critic step every call; actor step and Polyak of all targets every policy_delay-th
        critic update of that seed."""
        cfg, n = self.config, self.n_agents
        learning = self.seed_mask(seed_mask)
        batch = self.replay.gather(plan["indices"])
        y = self.target_value(batch, plan["noise"])  # [M, Bm]
        m = y.shape[0]
        q = mlp_forward(self.critic.layers(), batch.state_actions.repeat(2, 1, 1)).view(2, m, -1)
        per_head = ((q - y) ** 2).mean(dim=2)  # [2, M]
        critic_loss = self._per_seed_sum(per_head[0] + per_head[1])  # MSE(Q1, y) + MSE(Q2, y)
        opt = self.optimizers["critic"]
        opt.zero_grad()
        critic_loss.sum().backward()
        opt.step(self.member_mask(learning, 2))
        self.critic_updates = self.critic_updates + learning
        stats: Stats = {
            "critic_loss": (critic_loss.detach() / n, learning),
            "q_mean": (q.detach().transpose(0, 1).reshape(self.n_seeds, -1).mean(dim=1), learning),
            "target_mean": (self._per_seed_mean(y), learning),
        }
        acting = learning & (self.critic_updates % cfg.policy_delay == 0)
        if acting.any():
            actor_loss = self._per_seed_sum(self.actor_loss_per_agent(batch))  # [S]
            opt = self.optimizers["actor"]
            opt.zero_grad()
            actor_loss.sum().backward()
            opt.step(self.member_mask(acting, 1))
            polyak_update(
                self.critic_target.tensors(),
                self.critic.tensors(),
                cfg.tau,
                self.member_mask_tensor(acting, 2),
            )
            polyak_update(
                self.actor_target.tensors(),
                self.actor.tensors(),
                cfg.tau,
                self.member_mask_tensor(acting, 1),
            )
            stats["actor_loss"] = (actor_loss.detach() / n, acting)
        return self._finish(stats, learning)


class TD3Learner(Learner):
    """Single-seed TD3 / MA-TD3 (``make_learner``): a :class:`StackedTD3` of one seed."""

    stack_class = StackedTD3
