"""DDPG ("OurDDPG" of ``sfujim/TD3``) and MA-DDPG (MADDPG, algorithms.md b, c.4).

Shapes: N = agents, Bm = minibatch per agent, A = action_dim, Ds = state_dim. One actor and one
centralized critic per agent, each stacked over agents; actor, critic and targets every step.
"""

from __future__ import annotations

import torch

from uavsearch.agents.base import Learner, Plan
from uavsearch.agents.networks import (
    actor_forward,
    copy_as_target,
    critic_forward,
    make_adam,
    mlp_forward,
    polyak_update,
)
from uavsearch.agents.replay import Minibatch


class DDPGLearner(Learner):
    """Single critic, target y = r + gamma (1 - d) Q'(x', pi'(o')), no target noise."""

    algorithm = "ma_ddpg"

    def _build(self) -> None:
        cfg, spec = self.config, self.spec
        n = spec.n_agents
        self.actor = self._new_net(n, spec.obs_dim, spec.action_dim)
        self.critic = self._new_net(n, spec.state_dim + n * spec.action_dim, 1)
        self.actor_target = copy_as_target(self.actor)
        self.critic_target = copy_as_target(self.critic)
        self.nets.update(
            actor=self.actor,
            critic=self.critic,
            actor_target=self.actor_target,
            critic_target=self.critic_target,
        )
        self.optimizers["actor"] = make_adam(self.actor.parameters(), cfg.actor_lr)
        self.optimizers["critic"] = make_adam(self.critic.parameters(), cfg.critic_lr)

    def _select_actions(self, obs: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        return actor_forward(self.actor, obs)

    def draw_plan(self) -> Plan:
        """A fresh minibatch per agent (DDPG has no target noise)."""
        n, bm = self.n_agents, self.config.batch_size
        return {"indices": self.replay.sample_indices((n, bm), self.generators["sample"])}

    def target_value(self, batch: Minibatch) -> torch.Tensor:
        """y = r_k + gamma (1 - d) Q_k'(x', pi_1'(o'_1)..pi_N'(o'_N)): [N, Bm]."""
        with torch.no_grad():
            next_joint = self._joint_target_actions(self.actor_target.layers(), batch.next_obs)
            q_next = critic_forward(
                self.critic_target.layers(), batch.next_state, next_joint.flatten(2)
            )
            return batch.rewards + self.config.gamma * (1.0 - batch.done) * q_next

    def actor_loss_per_agent(self, batch: Minibatch) -> torch.Tensor:
        """-mean Q_k(x, pi_k(o_k), a_-k from the buffer) per agent: [N]; critic detached."""
        own = actor_forward(self.actor, batch.own_obs)  # [N, Bm, A]
        q = self._q_own_action(
            self.critic.layers(detach=True), batch.state_actions, own, self._own_rows
        )
        return -q.mean(dim=1)

    def update_with(self, plan: Plan) -> dict[str, float]:
        """Target, critic step, actor step, Polyak of both targets."""
        cfg, n = self.config, self.n_agents
        batch = self.replay.gather(plan["indices"])
        y = self.target_value(batch)
        q = mlp_forward(self.critic.layers(), batch.state_actions).squeeze(-1)  # Q_k(x, a)
        critic_loss = ((q - y) ** 2).mean(dim=1).sum()
        opt = self.optimizers["critic"]
        opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        opt.step()

        actor_loss = self.actor_loss_per_agent(batch).sum()
        opt = self.optimizers["actor"]
        opt.zero_grad(set_to_none=True)
        actor_loss.backward()
        opt.step()

        polyak_update(self.critic_target.tensors(), self.critic.tensors(), cfg.tau)
        polyak_update(self.actor_target.tensors(), self.actor.tensors(), cfg.tau)
        self.learn_steps += 1
        return self._check_finite(
            {
                "critic_loss": critic_loss.detach() / n,
                "actor_loss": actor_loss.detach() / n,
                "q_mean": q.detach().mean(),
                "target_mean": y.mean(),
            }
        )
