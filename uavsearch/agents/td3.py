"""TD3 (Fujimoto et al. 2018, ``sfujim/TD3``) and MA-TD3 (MATD3, algorithms.md b, c.3).

Shapes: N = agents, Bm = minibatch per agent, A = action_dim, Ds = state_dim. One actor per
agent (stacked [N]); the twin centralized critics of all agents are one stacked [2N] network
(members [h * N + k]) with one Adam, as TD3's single critic module with two Q heads.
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


class TD3Learner(Learner):
    """Clipped double Q, target smoothing on the own target action, delayed policy updates."""

    algorithm = "ma_td3"

    def _build(self) -> None:
        cfg, spec = self.config, self.spec
        n = spec.n_agents
        self.actor = self._new_net(n, spec.obs_dim, spec.action_dim)
        self.critic = self._new_net(2 * n, spec.state_dim + n * spec.action_dim, 1)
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
        self.critic_updates = 0

    def _extra_counters(self) -> dict[str, int]:
        return {"critic_updates": self.critic_updates}

    def _load_extra_counters(self, counters: dict[str, int]) -> None:
        self.critic_updates = int(counters["critic_updates"])

    def _select_actions(self, obs: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        return actor_forward(self.actor, obs)

    def draw_plan(self) -> Plan:
        """A fresh minibatch per agent and smoothing noise [N, Bm, A] for the own target action."""
        n, bm = self.n_agents, self.config.batch_size
        return {
            "indices": self.replay.sample_indices((n, bm), self.generators["sample"]),
            "noise": self.config.target_noise
            * self._randn((n, bm, self.action_dim), "target_noise"),
        }

    def target_value(self, batch: Minibatch, noise: torch.Tensor) -> torch.Tensor:
        """y = r + gamma (1 - d) min(Q1', Q2')(x', a'), a'_k smoothed, a'_-k = pi'_-k(o'_-k): [N, Bm]."""
        cfg = self.config
        n, bm = batch.rewards.shape
        with torch.no_grad():
            next_joint = self._joint_target_actions(
                self.actor_target.layers(), batch.next_obs
            )  # [N,Bm,N,A]
            clipped = noise.clamp(-cfg.target_noise_clip, cfg.target_noise_clip)
            own = (self._own_slot(next_joint) + clipped).clamp(-1.0, 1.0)
            next_joint = self._replace_own(next_joint, own)
            q_next = critic_forward(
                self.critic_target.layers(),
                batch.next_state.repeat(2, 1, 1),
                next_joint.flatten(2).repeat(2, 1, 1),
            ).view(2, n, bm)
            return batch.rewards + cfg.gamma * (1.0 - batch.done) * q_next.amin(dim=0)

    def actor_loss_per_agent(self, batch: Minibatch) -> torch.Tensor:
        """-mean Q_k^1(x, pi_k(o_k), a_-k from the buffer) per agent: [N]; critic detached."""
        n = self.n_agents
        own = actor_forward(self.actor, batch.own_obs)  # [N, Bm, A]
        q1_layers = [(w[:n], b[:n]) for w, b in self.critic.layers(detach=True)]
        return -self._q_own_action(q1_layers, batch.state_actions, own, self._own_rows).mean(dim=1)

    def update_with(self, plan: Plan) -> dict[str, float]:
        """Critic step every call; actor step and Polyak of all targets every policy_delay-th."""
        cfg, n = self.config, self.n_agents
        batch = self.replay.gather(plan["indices"])
        y = self.target_value(batch, plan["noise"])  # [N, Bm]
        q = mlp_forward(self.critic.layers(), batch.state_actions.repeat(2, 1, 1)).view(2, n, -1)
        critic_loss = (
            ((q - y) ** 2).mean(dim=2).sum()
        )  # MSE(Q1, y) + MSE(Q2, y), summed over agents
        opt = self.optimizers["critic"]
        opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        opt.step()
        self.critic_updates += 1
        stats = {
            "critic_loss": critic_loss.detach() / n,
            "q_mean": q.detach().mean(),
            "target_mean": y.mean(),
        }

        if self.critic_updates % cfg.policy_delay == 0:
            actor_loss = self.actor_loss_per_agent(batch).sum()
            opt = self.optimizers["actor"]
            opt.zero_grad(set_to_none=True)
            actor_loss.backward()
            opt.step()
            polyak_update(self.critic_target.tensors(), self.critic.tensors(), cfg.tau)
            polyak_update(self.actor_target.tensors(), self.actor.tensors(), cfg.tau)
            stats["actor_loss"] = actor_loss.detach() / n
        self.learn_steps += 1
        return self._check_finite(stats)
