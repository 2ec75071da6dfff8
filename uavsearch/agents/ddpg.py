"""DDPG ("OurDDPG" of ``sfujim/TD3``) and MA-DDPG (MADDPG, algorithms.md b, c.4).

Shapes: S = seeds, N = agents, M = S*N members, Bm = minibatch per agent, A = action_dim,
Ds = state_dim. One actor and one centralized critic per (seed, agent), each stacked [M];
actor, critic and targets every step.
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


class StackedDDPG(StackedLearner):
    """Single critic, target y = r + gamma (1 - d) Q'(x', pi'(o')), no target noise."""

    algorithm = "ma_ddpg"

    def _build(self) -> None:
        cfg, spec = self.config, self.net_spec
        n = spec.n_agents
        self.actor = self._new_net(1, spec.obs_dim, spec.action_dim)
        self.critic = self._new_net(1, spec.state_dim + n * spec.action_dim, 1)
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

    def _select_actions(self, obs: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        return torch.tanh(mlp_forward(self.actor.layers(), obs))

    def _critic1_layers(self) -> Layers:
        return self.critic.layers(detach=True)

    def draw_plan(self, seed_mask: np.ndarray | None = None) -> Plan:
        """A fresh minibatch per (seed, agent): [S, N, Bm] (DDPG has no target noise)."""
        return {"indices": self._sample_indices(self.seed_mask(seed_mask))}

    def target_value(self, batch: Minibatch) -> torch.Tensor:
        """y = r_k + gamma (1 - d) Q_k'(x', pi_1'(o'_1)..pi_N'(o'_N)): [M, Bm]."""
        with torch.no_grad():
            next_joint = self._joint_target_actions(self.actor_target.layers(), batch.next_obs)
            q_next = critic_forward(
                self.critic_target.layers(), batch.next_state, next_joint.flatten(2)
            )
            return self._critic_target(batch.rewards, batch.done, q_next)

    def actor_loss_per_agent(self, batch: Minibatch) -> torch.Tensor:
        """-mean Q_k(x, pi_k(o_k), a_-k from the buffer) (+ the pre-activation penalty) per
        member: [M], or its cloning form (``_actor_objective``); critic detached."""
        own, penalty = self._actor_pass(self.actor.layers(), batch.own_obs)  # [M, Bm, A]
        q = self._q_own_action(
            self.critic.layers(detach=True), batch.state_actions, own, self._own_rows
        )
        return self._actor_objective(q, own, batch.state_actions, self._own_rows) + penalty

    def update_with(
        self, plan: Plan, seed_mask: np.ndarray | None = None
    ) -> list[dict[str, float]]:
        """Target, critic step, actor step, Polyak of both targets."""
        cfg, n = self.config, self.n_agents
        learning = self.seed_mask(seed_mask)
        one = self.member_mask(learning, 1)
        one_t = self.member_mask_tensor(learning, 1)
        batch = self.replay.gather(plan["indices"])
        y = self.target_value(batch)
        q = mlp_forward(self.critic.layers(), batch.state_actions).squeeze(-1)  # Q_k(x, a)
        critic_loss = self._per_seed_sum(((q - y) ** 2).mean(dim=1))  # [S]
        opt = self.optimizers["critic"]
        opt.zero_grad()
        critic_loss.sum().backward()
        opt.step(one)

        actor_loss = self._per_seed_sum(self.actor_loss_per_agent(batch))  # [S]
        opt = self.optimizers["actor"]
        opt.zero_grad()
        actor_loss.sum().backward()
        opt.step(one)

        polyak_update(self.critic_target.tensors(), self.critic.tensors(), cfg.tau, one_t)
        polyak_update(self.actor_target.tensors(), self.actor.tensors(), cfg.tau, one_t)
        stats: Stats = {
            "critic_loss": (critic_loss.detach() / n, learning),
            "actor_loss": (actor_loss.detach() / n, learning),
            "q_mean": (self._per_seed_mean(q.detach()), learning),
            "target_mean": (self._per_seed_mean(y), learning),
        }
        return self._finish(stats, learning)


class DDPGLearner(Learner):
    """Single-seed DDPG / MA-DDPG (``make_learner``): a :class:`StackedDDPG` of one seed."""

    stack_class = StackedDDPG
