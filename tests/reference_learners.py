"""Plain per-agent reference implementations of MA-SD3 / MA-TD3 / MA-DDPG for equivalence tests.

One ``nn.Linear`` stack per agent and per network, Python loops over agents and over the K
softmax samples, the target computed as the official code writes it (pdf product, Polyak as
tau*p + (1-tau)*p'). Weights are copied in from a batched learner; the update consumes the same
"plan" (minibatch indices, target noise) the batched learner drew, so both must agree to float
rounding. Agents are updated synchronously: every agent's target of one half is computed before
any agent of that half steps (the batched learner's semantics).
"""

from __future__ import annotations

import math

import torch
from torch import nn

from uavsearch.agents import DDPGLearner, SD3Learner, TD3Learner
from uavsearch.agents.networks import StackedMLP


def plain_mlp(stacked: StackedMLP, member: int) -> nn.Sequential:
    """nn.Linear/ReLU stack holding member ``member`` of ``stacked`` (weight = W[m].T)."""
    layers: list[nn.Module] = []
    n_layers = len(stacked.weights)
    for i, (w, b) in enumerate(zip(stacked.weights, stacked.biases, strict=True)):
        lin = nn.Linear(w.shape[1], w.shape[2], dtype=w.dtype)
        with torch.no_grad():
            lin.weight.copy_(w[member].T)
            lin.bias.copy_(b[member, 0])
        layers.append(lin)
        if i < n_layers - 1:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


def assert_same_as_stacked(
    plain: nn.Sequential, stacked: StackedMLP, member: int, atol: float
) -> None:
    """Every weight/bias of ``plain`` equals member ``member`` of ``stacked``."""
    linears = [m for m in plain if isinstance(m, nn.Linear)]
    for i, lin in enumerate(linears):
        torch.testing.assert_close(
            lin.weight.detach(), stacked.weights[i][member].detach().T, atol=atol, rtol=0
        )
        torch.testing.assert_close(
            lin.bias.detach(), stacked.biases[i][member, 0].detach(), atol=atol, rtol=0
        )


def adam(module: nn.Module, lr: float) -> torch.optim.Adam:
    return torch.optim.Adam(module.parameters(), lr=lr, fused=True)


def soft_update(target: nn.Module, online: nn.Module, tau: float) -> None:
    with torch.no_grad():
        for tp, p in zip(target.parameters(), online.parameters(), strict=True):
            tp.copy_(tau * p + (1.0 - tau) * tp)


class _Base:
    def __init__(self, learner) -> None:
        self.cfg = learner.config
        self.n = learner.n_agents
        self.data = learner.replay.data  # shared, read-only

    def rows(self, idx: torch.Tensor) -> dict[str, torch.Tensor]:
        return {k: v[idx] for k, v in self.data.items()}

    def joint(self, actions: list[torch.Tensor]) -> torch.Tensor:
        return torch.cat(actions, dim=-1)


class ReferenceMASD3(_Base):
    """actors[k][i], critics[k][i], their targets, one Adam each (algorithms.md a.4, c.2).

    ``loop_samples=True`` loops over the K softmax samples; ``False`` evaluates them in one
    3-D critic pass per agent, as the official SD3 code does (the benchmark's baseline).
    """

    def __init__(self, learner: SD3Learner, loop_samples: bool = True) -> None:
        super().__init__(learner)
        self.loop_samples = loop_samples
        n = self.n
        self.actors = [[plain_mlp(learner.actor, i * n + k) for i in (0, 1)] for k in range(n)]
        self.critics = [[plain_mlp(learner.critics[i], k) for i in (0, 1)] for k in range(n)]
        self.actor_targets = [
            [plain_mlp(learner.actor_targets, i * n + k) for i in (0, 1)] for k in range(n)
        ]
        self.critic_targets = [
            [plain_mlp(learner.critic_targets, i * n + k) for i in (0, 1)] for k in range(n)
        ]
        self.actor_opts = [
            [adam(self.actors[k][i], self.cfg.actor_lr) for i in (0, 1)] for k in range(n)
        ]
        self.critic_opts = [
            [adam(self.critics[k][i], self.cfg.critic_lr) for i in (0, 1)] for k in range(n)
        ]

    def target(
        self, k: int, i: int, d: dict[str, torch.Tensor], noise: torch.Tensor
    ) -> torch.Tensor:
        """y for agent k, half i on rows d; noise [Bm, S, A]."""
        cfg = self.cfg
        with torch.no_grad():
            mu = [torch.tanh(self.actor_targets[m][i](d["next_obs"][:, m])) for m in range(self.n)]
            if not self.loop_samples:
                return self._target_one_pass(k, i, d, noise, mu)
            qs = []
            for j in range(noise.shape[1]):
                eps = noise[:, j].clamp(-cfg.target_noise_clip, cfg.target_noise_clip)
                own = (mu[k] + eps).clamp(-1.0, 1.0)
                x = torch.cat(
                    [
                        d["next_state"],
                        self.joint([own if m == k else mu[m] for m in range(self.n)]),
                    ],
                    -1,
                )
                q1 = self.critic_targets[k][0](x)
                q2 = self.critic_targets[k][1](x)
                qs.append(torch.min(q1, q2).squeeze(-1))
            q = torch.stack(qs, dim=-1)  # [Bm, S]
            return self._softmax_target(k, d, noise, q)

    def _target_one_pass(self, k, i, d, noise, mu) -> torch.Tensor:
        cfg = self.cfg
        s = noise.shape[1]
        eps = noise.clamp(-cfg.target_noise_clip, cfg.target_noise_clip)
        own = (mu[k].unsqueeze(1) + eps).clamp(-1.0, 1.0)  # [Bm, S, A]
        acts = [own if m == k else mu[m].unsqueeze(1).expand(-1, s, -1) for m in range(self.n)]
        x = torch.cat([d["next_state"].unsqueeze(1).expand(-1, s, -1), self.joint(acts)], -1)
        q = torch.min(self.critic_targets[k][0](x), self.critic_targets[k][1](x)).squeeze(-1)
        return self._softmax_target(k, d, noise, q)

    def _softmax_target(self, k, d, noise, q) -> torch.Tensor:
        """Official SD3 softmax: exp(beta (q - max q)), divided by the pdf product if IS."""
        cfg = self.cfg
        with torch.no_grad():
            w = torch.exp(cfg.softmax_beta * (q - q.max(dim=-1, keepdim=True).values))
            if cfg.importance_sampling:
                sigma = cfg.target_noise
                pdf = torch.exp(-(noise**2) / (2 * sigma**2)) / (sigma * math.sqrt(2 * math.pi))
                w = w / pdf.prod(dim=-1)
            v = (w * q).sum(-1) / w.sum(-1)
            return d["rewards"][:, k] + cfg.gamma * (1.0 - d["done"]) * v

    def update(self, plan: dict[str, torch.Tensor]) -> None:
        cfg = self.cfg
        for i in (0, 1):  # the plan of a one-seed stack: [1, N, ...]
            idx, noise = plan[f"indices{i}"][0], plan[f"noise{i}"][0]
            batches = [self.rows(idx[k]) for k in range(self.n)]
            ys = [self.target(k, i, batches[k], noise[k]) for k in range(self.n)]
            for k in range(self.n):
                d = batches[k]
                x = torch.cat([d["state"], d["actions"].flatten(1)], -1)
                critic_loss = ((self.critics[k][i](x).squeeze(-1) - ys[k]) ** 2).mean()
                self.critic_opts[k][i].zero_grad()
                critic_loss.backward()
                self.critic_opts[k][i].step()

                acts = [d["actions"][:, m] for m in range(self.n)]
                acts[k] = torch.tanh(self.actors[k][i](d["obs"][:, k]))
                actor_loss = -self.critics[k][i](
                    torch.cat([d["state"], self.joint(acts)], -1)
                ).mean()
                self.actor_opts[k][i].zero_grad()
                actor_loss.backward()
                self.actor_opts[k][i].step()

                soft_update(self.critic_targets[k][i], self.critics[k][i], cfg.tau)
                soft_update(self.actor_targets[k][i], self.actors[k][i], cfg.tau)

    def assert_matches(self, learner: SD3Learner, atol: float) -> None:
        n = self.n
        for k in range(n):
            for i in (0, 1):
                assert_same_as_stacked(self.actors[k][i], learner.actor, i * n + k, atol)
                assert_same_as_stacked(self.critics[k][i], learner.critics[i], k, atol)
                assert_same_as_stacked(
                    self.actor_targets[k][i], learner.actor_targets, i * n + k, atol
                )
                assert_same_as_stacked(
                    self.critic_targets[k][i], learner.critic_targets, i * n + k, atol
                )


class TwinCritic(nn.Module):
    """TD3's critic module: two Q heads, one optimizer."""

    def __init__(self, q1: nn.Sequential, q2: nn.Sequential) -> None:
        super().__init__()
        self.q1, self.q2 = q1, q2


class ReferenceMATD3(_Base):
    """actor[k], twin critic[k] (one Adam), targets; policy delay (algorithms.md b, c.3)."""

    def __init__(self, learner: TD3Learner) -> None:
        super().__init__(learner)
        n = self.n
        self.actors = [plain_mlp(learner.actor, k) for k in range(n)]
        self.critics = [
            TwinCritic(plain_mlp(learner.critic, k), plain_mlp(learner.critic, n + k))
            for k in range(n)
        ]
        self.actor_targets = [plain_mlp(learner.actor_target, k) for k in range(n)]
        self.critic_targets = [
            TwinCritic(plain_mlp(learner.critic_target, k), plain_mlp(learner.critic_target, n + k))
            for k in range(n)
        ]
        self.actor_opts = [adam(a, self.cfg.actor_lr) for a in self.actors]
        self.critic_opts = [adam(c, self.cfg.critic_lr) for c in self.critics]
        self.total_it = 0

    def update(self, plan: dict[str, torch.Tensor]) -> None:
        cfg = self.cfg
        self.total_it += 1
        plan = {k: v[0] for k, v in plan.items()}  # the plan of a one-seed stack: [1, N, ...]
        batches = [self.rows(plan["indices"][k]) for k in range(self.n)]
        ys = []
        for k in range(self.n):
            d = batches[k]
            with torch.no_grad():
                mu = [torch.tanh(self.actor_targets[m](d["next_obs"][:, m])) for m in range(self.n)]
                eps = plan["noise"][k].clamp(-cfg.target_noise_clip, cfg.target_noise_clip)
                mu[k] = (mu[k] + eps).clamp(-1.0, 1.0)
                x = torch.cat([d["next_state"], self.joint(mu)], -1)
                q = torch.min(self.critic_targets[k].q1(x), self.critic_targets[k].q2(x)).squeeze(
                    -1
                )
                ys.append(d["rewards"][:, k] + cfg.gamma * (1.0 - d["done"]) * q)
        for k in range(self.n):
            d = batches[k]
            x = torch.cat([d["state"], d["actions"].flatten(1)], -1)
            c = self.critics[k]
            loss = ((c.q1(x).squeeze(-1) - ys[k]) ** 2).mean() + (
                (c.q2(x).squeeze(-1) - ys[k]) ** 2
            ).mean()
            self.critic_opts[k].zero_grad()
            loss.backward()
            self.critic_opts[k].step()
            if self.total_it % cfg.policy_delay == 0:
                acts = [d["actions"][:, m] for m in range(self.n)]
                acts[k] = torch.tanh(self.actors[k](d["obs"][:, k]))
                actor_loss = -c.q1(torch.cat([d["state"], self.joint(acts)], -1)).mean()
                self.actor_opts[k].zero_grad()
                actor_loss.backward()
                self.actor_opts[k].step()
                soft_update(self.critic_targets[k], c, cfg.tau)
                soft_update(self.actor_targets[k], self.actors[k], cfg.tau)

    def assert_matches(self, learner: TD3Learner, atol: float) -> None:
        n = self.n
        for k in range(n):
            assert_same_as_stacked(self.actors[k], learner.actor, k, atol)
            assert_same_as_stacked(self.actor_targets[k], learner.actor_target, k, atol)
            for h, name in enumerate(("q1", "q2")):
                assert_same_as_stacked(
                    getattr(self.critics[k], name), learner.critic, h * n + k, atol
                )
                assert_same_as_stacked(
                    getattr(self.critic_targets[k], name), learner.critic_target, h * n + k, atol
                )


class ReferenceMADDPG(_Base):
    """actor[k], critic[k], targets, every step (algorithms.md b, c.4)."""

    def __init__(self, learner: DDPGLearner) -> None:
        super().__init__(learner)
        n = self.n
        self.actors = [plain_mlp(learner.actor, k) for k in range(n)]
        self.critics = [plain_mlp(learner.critic, k) for k in range(n)]
        self.actor_targets = [plain_mlp(learner.actor_target, k) for k in range(n)]
        self.critic_targets = [plain_mlp(learner.critic_target, k) for k in range(n)]
        self.actor_opts = [adam(a, self.cfg.actor_lr) for a in self.actors]
        self.critic_opts = [adam(c, self.cfg.critic_lr) for c in self.critics]

    def update(self, plan: dict[str, torch.Tensor]) -> None:
        cfg = self.cfg
        plan = {k: v[0] for k, v in plan.items()}  # the plan of a one-seed stack: [1, N, ...]
        batches = [self.rows(plan["indices"][k]) for k in range(self.n)]
        ys = []
        for k in range(self.n):
            d = batches[k]
            with torch.no_grad():
                mu = [torch.tanh(self.actor_targets[m](d["next_obs"][:, m])) for m in range(self.n)]
                q = self.critic_targets[k](
                    torch.cat([d["next_state"], self.joint(mu)], -1)
                ).squeeze(-1)
                ys.append(d["rewards"][:, k] + cfg.gamma * (1.0 - d["done"]) * q)
        for k in range(self.n):
            d = batches[k]
            x = torch.cat([d["state"], d["actions"].flatten(1)], -1)
            loss = ((self.critics[k](x).squeeze(-1) - ys[k]) ** 2).mean()
            self.critic_opts[k].zero_grad()
            loss.backward()
            self.critic_opts[k].step()
            acts = [d["actions"][:, m] for m in range(self.n)]
            acts[k] = torch.tanh(self.actors[k](d["obs"][:, k]))
            actor_loss = -self.critics[k](torch.cat([d["state"], self.joint(acts)], -1)).mean()
            self.actor_opts[k].zero_grad()
            actor_loss.backward()
            self.actor_opts[k].step()
            soft_update(self.critic_targets[k], self.critics[k], cfg.tau)
            soft_update(self.actor_targets[k], self.actors[k], cfg.tau)

    def assert_matches(self, learner: DDPGLearner, atol: float) -> None:
        for k in range(self.n):
            assert_same_as_stacked(self.actors[k], learner.actor, k, atol)
            assert_same_as_stacked(self.critics[k], learner.critic, k, atol)
            assert_same_as_stacked(self.actor_targets[k], learner.actor_target, k, atol)
            assert_same_as_stacked(self.critic_targets[k], learner.critic_target, k, atol)


def reference_for(learner, loop_samples: bool = True):
    """The plain reference matching ``learner``'s class."""
    if isinstance(learner, SD3Learner):
        return ReferenceMASD3(learner, loop_samples=loop_samples)
    if isinstance(learner, TD3Learner):
        return ReferenceMATD3(learner)
    if isinstance(learner, DDPGLearner):
        return ReferenceMADDPG(learner)
    raise TypeError(type(learner))


def random_transitions(spec, batch: int, seed: int, action_dim: int | None = None) -> dict:
    """Random arguments of ``learner.store`` (env layout), with ~10% terminals."""
    import numpy as np

    rng = np.random.default_rng(seed)
    n, a = spec.n_agents, action_dim or spec.action_dim
    return dict(
        obs=rng.normal(size=(batch, n, spec.obs_dim)).astype(np.float32),
        state=rng.normal(size=(batch, spec.state_dim)).astype(np.float32),
        actions=rng.uniform(-1, 1, size=(batch, n, a)).astype(np.float32),
        rewards=rng.normal(size=(batch, n)).astype(np.float32),
        next_obs=rng.normal(size=(batch, n, spec.obs_dim)).astype(np.float32),
        next_state=rng.normal(size=(batch, spec.state_dim)).astype(np.float32),
        done=rng.random(batch) < 0.1,
    )
