"""SD3 (Pan et al. 2020, official ``ling-pan/SD3``) and its CTDE variant MA-SD3 (algorithms.md a, c.2).

Shapes: N = agents, Bm = minibatch per agent, S = softmax samples K, A = action_dim,
Ds = state_dim. Each agent k has actors pi_k^1, pi_k^2 (local obs), centralized critics
Q_k^1, Q_k^2 (global state + joint action) and four targets. Stacked networks (one batched
matmul per layer, members h * N + k): the actors of both halves [2N], each half's critics [N]
(own Adam each), the target actors [2N] and target critics [2N], so min(Q1', Q2') over all S
samples of all agents is one pass. Single-agent SD3 is N = 1 with obs = state.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch
from torch import nn

from uavsearch.agents.base import Learner, Plan
from uavsearch.agents.config import EnvSpec, LearnerConfig
from uavsearch.agents.networks import (
    Layers,
    StackedMLP,
    actor_forward,
    copy_as_target,
    critic_forward,
    critic_forward_samples,
    make_adam,
    mlp_forward,
    polyak_update,
)
from uavsearch.agents.replay import Minibatch, ReplayBuffer
from uavsearch.errors import UserInputError

HALVES = (0, 1)


def softmax_value(
    q: torch.Tensor, beta: float, log_density: torch.Tensor | None = None
) -> torch.Tensor:
    """SD3 softmax operator over the sample axis: q [..., S] -> V [..., 1] (a.3 steps 6-7).

    V = sum_j w_j q_j / sum_j w_j with w_j = exp(beta (q_j - max q)) (divided by the sampling
    density p_j when ``log_density`` [..., S] is given, in log space). A weighted average of q,
    not a probability vector.
    """
    logits = beta * (q - q.amax(dim=-1, keepdim=True))
    if log_density is not None:
        logits = logits - log_density
        logits = logits - logits.amax(dim=-1, keepdim=True)
    w = torch.exp(logits)
    return (w * q).sum(dim=-1, keepdim=True) / w.sum(dim=-1, keepdim=True)


def gaussian_log_density(noise: torch.Tensor, sigma: float) -> torch.Tensor:
    """log prod_d N(eps_d; 0, sigma^2) of the unclipped noise: [..., S, A] -> [..., S] (a.3 step 3)."""
    a = noise.shape[-1]
    return -(noise**2).sum(dim=-1) / (2.0 * sigma**2) - a * math.log(
        sigma * math.sqrt(2.0 * math.pi)
    )


class SD3Learner(Learner):
    """SD3 / MA-SD3: two actor-critic halves updated in turn, softmax target, no policy delay.

    Both halves' actors are one stacked [2N] network (members h*N + k) with one Adam: Adam is
    elementwise and both halves step once per update, so this equals one Adam per actor. The
    update order differs from a.4 only where nothing depends on it (see :meth:`update_with`).
    """

    algorithm = "ma_sd3"

    def _build(self) -> None:
        cfg, spec = self.config, self.spec
        n = spec.n_agents
        critic_in = spec.state_dim + n * spec.action_dim
        self.actor = self._new_net(2 * n, spec.obs_dim, spec.action_dim)
        self.critics = [self._new_net(n, critic_in, 1) for _ in HALVES]
        # targets of both halves stacked, members [h * N + k]: pi_k^{h'} and Q_k^{h'}
        self.actor_targets = copy_as_target(self.actor)
        self.critic_targets = _stacked_copy(self.critics)
        self.nets.update(actor=self.actor, critic1=self.critics[0], critic2=self.critics[1])
        self.nets.update(actor_targets=self.actor_targets, critic_targets=self.critic_targets)
        self.optimizers["actor"] = make_adam(self.actor.parameters(), cfg.actor_lr)
        for i in HALVES:  # each critic its own Adam (a.1)
            self.optimizers[f"critic{i + 1}"] = make_adam(
                self.critics[i].parameters(), cfg.critic_lr
            )
        self._own_rows_twice = self._own_rows.repeat(2, 1)  # [2N, A]

    def half_tensors(self, net: StackedMLP, i: int) -> list[torch.Tensor]:
        """Weights then biases of half i of a [2N] stacked net (views, members i*N .. i*N+N-1)."""
        n = self.n_agents
        return [t[i * n : (i + 1) * n] for t in net.tensors()]

    def half_layers(self, net: StackedMLP, i: int) -> Layers:
        """Layers of half i of a [2N] stacked net (views): e.g. pi_k^i for all k."""
        n = self.n_agents
        return [(w[i * n : (i + 1) * n], b[i * n : (i + 1) * n]) for w, b in net.layers()]

    def _both_critics(self, detach: bool) -> Layers:
        """Q^1 and Q^2 of all agents as one [2N] stack (a copy of the weights)."""
        layers = zip(self.critics[0].layers(detach), self.critics[1].layers(detach), strict=True)
        return [(torch.cat((w1, w2)), torch.cat((b1, b2))) for (w1, b1), (w2, b2) in layers]

    def next_joint_actions(self, next_obs: list[torch.Tensor]) -> torch.Tensor:
        """Both halves' target joint actions in one pass (pi^{2'} is untouched by half 1).

        next_obs[i] [N_k, Bm, N_m, O] (half i's batches) -> [2, N_k, Bm, N_m, A].
        """
        n_k, bm, n_m, o = next_obs[0].shape
        x = torch.cat([x.permute(2, 0, 1, 3).reshape(n_m, n_k * bm, o) for x in next_obs])
        mu = actor_forward(self.actor_targets, x)  # [2N_m, N_k*Bm, A], member m sees o'_m
        return mu.view(2, n_m, n_k, bm, -1).permute(0, 2, 3, 1, 4)

    # ------------------------------------------------------------------ acting (a.5, c.2)
    def _select_actions(self, obs: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        """Each agent takes the better of its two actors, each scored by its own critic,
        the other agents held at their actor-1 actions."""
        n, b = obs.shape[0], obs.shape[1]
        a = actor_forward(self.actor, obs.repeat(2, 1, 1))  # [2N, B, A]: pi_k^1 then pi_k^2
        a1, a2 = a[:n], a[n:]
        joint1 = a1.transpose(0, 1).unsqueeze(0).expand(n, b, n, -1)  # [N, B, N, A]
        joints = torch.cat((joint1, self._replace_own(joint1, a2))).flatten(2)  # [2N, B, N*A]
        q = critic_forward(self._both_critics(detach=True), state.expand(2 * n, b, -1), joints)
        return torch.where((q[:n] >= q[n:]).unsqueeze(-1), a1, a2)

    # ------------------------------------------------------------------ learning
    def draw_plan(self) -> Plan:
        """A fresh minibatch per (agent, half) and target noise [N, Bm, S, A] per half."""
        n, bm = self.n_agents, self.config.batch_size
        s, a = self.config.softmax_samples, self.action_dim
        plan: Plan = {}
        for i in HALVES:
            plan[f"indices{i}"] = self.replay.sample_indices((n, bm), self.generators["sample"])
            plan[f"noise{i}"] = self.config.target_noise * self._randn(
                (n, bm, s, a), "target_noise"
            )
        return plan

    def target_value(
        self,
        i: int,
        batch: Minibatch,
        noise: torch.Tensor,
        next_joint: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """y [N, Bm] of half i (a.3 / c.2): softmax over agent k's own K perturbed target actions,
        other agents at their target-actor-i actions, min of both target critics per sample.

        ``next_joint`` [N, Bm, N, A]: the target actions pi^{i'}(o') if already computed.
        """
        cfg = self.config
        n, bm = batch.rewards.shape
        with torch.no_grad():
            if next_joint is None:
                next_joint = self._joint_target_actions(
                    self.half_layers(self.actor_targets, i), batch.next_obs
                )
            own_mu = self._own_slot(next_joint)  # [N, Bm, A]
            clipped = noise.clamp(-cfg.target_noise_clip, cfg.target_noise_clip)
            own_samples = (own_mu.unsqueeze(2) + clipped).clamp(-1.0, 1.0)  # [N, Bm, S, A]
            context = torch.cat(
                (batch.next_state, (next_joint * self._others_mask).flatten(2)), dim=-1
            )
            q = critic_forward_samples(
                self.critic_targets.layers(),
                context.repeat(2, 1, 1),
                own_samples.repeat(2, 1, 1, 1),
                self._own_rows_twice,
            )  # [2N, Bm, S]
            q = q.view(2, n, bm, -1).amin(dim=0)  # min over both target critics per sample
            log_density = (
                gaussian_log_density(noise, cfg.target_noise) if cfg.importance_sampling else None
            )
            v = softmax_value(q, cfg.softmax_beta, log_density).squeeze(-1)  # [N, Bm]
            return batch.rewards + cfg.gamma * (1.0 - batch.done) * v  # eq. (9)

    def actor_loss_per_agent(self, batches: list[Minibatch]) -> torch.Tensor:
        """-mean Q_k^i(x, pi_k^i(o_k), a_-k from the buffer): [2, N] (half i on batches[i]);
        critics detached."""
        n = self.n_agents
        own = actor_forward(self.actor, torch.cat([b.own_obs for b in batches]))  # [2N, Bm, A]
        state_actions = torch.cat([b.state_actions for b in batches])  # [2N, Bm, D]
        critics = self._both_critics(detach=True)
        q = self._q_own_action(critics, state_actions, own, self._own_rows_twice)  # [2N, Bm]
        return -q.mean(dim=1).view(2, n)

    def update_with(self, plan: Plan) -> dict[str, float]:
        """One SD3 step (a.4) for all agents.

        a.4 runs, per half i: target, critic i step, actor i step, Polyak of Q_i' and pi_i'. Here
        the actor steps of both halves run together after both critic steps: actor i's loss
        reads only critic i (already stepped) and actor i, and nothing in half 2 reads actor 1
        or pi_1', so every number is the same as in the sequential order (checked against the
        per-agent reference in tests/test_agents_equivalence.py).
        """
        cfg, n = self.config, self.n_agents
        stats: dict[str, torch.Tensor] = {}
        batches = [self.replay.gather(plan[f"indices{i}"]) for i in HALVES]
        with torch.no_grad():
            next_joint = self.next_joint_actions([b.next_obs for b in batches])
        for i in HALVES:
            batch = batches[i]
            y = self.target_value(i, batch, plan[f"noise{i}"], next_joint[i])  # [N, Bm], no grad
            q = mlp_forward(self.critics[i].layers(), batch.state_actions).squeeze(
                -1
            )  # Q_k^i(x, a)
            critic_loss = ((q - y) ** 2).mean(dim=1).sum()  # sum over agents of each agent's MSE
            opt = self.optimizers[f"critic{i + 1}"]
            opt.zero_grad(set_to_none=True)
            critic_loss.backward()
            opt.step()
            polyak_update(
                self.half_tensors(self.critic_targets, i), self.critics[i].tensors(), cfg.tau
            )
            stats[f"critic{i + 1}_loss"] = critic_loss.detach() / n
            stats[f"q{i + 1}_mean"] = q.detach().mean()
            stats[f"target{i + 1}_mean"] = y.mean()

        actor_loss = self.actor_loss_per_agent(batches)  # [2, N]
        opt = self.optimizers["actor"]
        opt.zero_grad(set_to_none=True)
        actor_loss.sum().backward()
        opt.step()
        polyak_update(self.actor_targets.tensors(), self.actor.tensors(), cfg.tau)
        stats["actor1_loss"], stats["actor2_loss"] = actor_loss.detach().mean(dim=1)
        self.learn_steps += 1
        return self._check_finite(stats)


def _stacked_copy(nets: list[StackedMLP]) -> StackedMLP:
    """One frozen stacked net holding copies of ``nets`` one after another (members h*M + m)."""
    target = copy_as_target(nets[0])
    target.members = sum(net.members for net in nets)
    with torch.no_grad():
        for layer in range(len(target.weights)):
            weight = torch.cat([net.weights[layer].detach() for net in nets])
            bias = torch.cat([net.biases[layer].detach() for net in nets])
            target.weights[layer] = nn.Parameter(weight, requires_grad=False)
            target.biases[layer] = nn.Parameter(bias, requires_grad=False)
    target.requires_grad_(False)
    return target


class JointSD3Learner:
    """SD3-COTP (c.5): one SD3 agent over the global state and the joint action of all pairs.

    The public API is the multi-agent one (obs [B, N, O], actions [B, N, A], rewards [B, N]);
    inside, one SD3 agent sees the state [B, Ds], acts in [B, N*A] and learns the summed reward.
    """

    algorithm = "sd3_joint"

    def __init__(
        self,
        spec: EnvSpec,
        config: LearnerConfig,
        seed: int,
        *,
        device: torch.device | str = "cpu",
        dtype: torch.dtype = torch.float32,
    ) -> None:
        self.spec = spec
        self.config = config
        self.n_agents = spec.n_agents
        self.action_dim = spec.action_dim
        joint = EnvSpec(1, spec.state_dim, spec.state_dim, spec.n_agents * spec.action_dim)
        self.inner = SD3Learner(
            joint, config, seed, device=device, dtype=dtype, algorithm=self.algorithm
        )
        self.device = self.inner.device

    @property
    def learn_steps(self) -> int:
        return self.inner.learn_steps

    @property
    def in_warmup(self) -> bool:
        return self.inner.in_warmup

    @property
    def replay(self) -> ReplayBuffer:
        return self.inner.replay

    def _check_obs(self, obs: np.ndarray, name: str) -> None:
        shape = np.shape(obs)
        if len(shape) != 3 or shape[1:] != (self.n_agents, self.spec.obs_dim):
            raise ValueError(
                f"{name}: expected shape (B, {self.n_agents}, {self.spec.obs_dim}), got {shape}"
            )

    def act(self, obs: np.ndarray, state: np.ndarray, explore: bool) -> np.ndarray:
        """obs [B, N, O] (unused but checked), state [B, Ds] -> [B, N, A]."""
        self._check_obs(obs, "obs")
        state = np.asarray(state)
        joint = self.inner.act(state[:, None, :], state, explore)  # [B, 1, N*A]
        return joint.reshape(state.shape[0], self.n_agents, self.action_dim)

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
        """Store with the team reward sum_k r_k (c.5) and the joint action."""
        self._check_obs(obs, "obs")
        self._check_obs(next_obs, "next_obs")
        state, next_state = np.asarray(state), np.asarray(next_state)
        actions, rewards = np.asarray(actions), np.asarray(rewards)
        b = state.shape[0]
        if actions.shape != (b, self.n_agents, self.action_dim):
            raise ValueError(
                f"actions: expected shape ({b}, {self.n_agents}, {self.action_dim}), got {actions.shape}"
            )
        if rewards.shape != (b, self.n_agents):
            raise ValueError(f"rewards: expected shape ({b}, {self.n_agents}), got {rewards.shape}")
        self.inner.store(
            state[:, None, :],
            state,
            actions.reshape(b, 1, -1),
            rewards.sum(axis=1, keepdims=True),
            next_state[:, None, :],
            next_state,
            done,
            active,
        )

    def update(self) -> dict[str, float]:
        return self.inner.update()

    def draw_plan(self) -> Plan:
        return self.inner.draw_plan()

    def update_with(self, plan: Plan) -> dict[str, float]:
        return self.inner.update_with(plan)

    def state_dict(self) -> dict[str, Any]:
        state = self.inner.state_dict()
        state["joint_spec"] = self.spec.to_dict()
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if state.get("joint_spec") != self.spec.to_dict():
            raise UserInputError(
                "checkpoint",
                f"joint_spec is {state.get('joint_spec')!r}, this learner has {self.spec.to_dict()!r}",
            )
        self.inner.load_state_dict(state)
