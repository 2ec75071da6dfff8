"""SD3 (Pan et al. 2020, official ``ling-pan/SD3``) and its CTDE variant MA-SD3 (algorithms.md a, c.2).

Shapes: S = seeds, N = agents, M = S*N members, Bm = minibatch per agent, K = softmax samples,
A = action_dim, Ds = state_dim. Each agent k of each seed has actors pi_k^1, pi_k^2 (local obs),
centralized critics Q_k^1, Q_k^2 (global state + joint action) and four targets. Stacked
networks (one batched matmul per layer, members h*M + s*N + k): the actors of both halves [2M],
each half's critics [M] (own Adam each), the target actors [2M] and target critics [2M], so
min(Q1', Q2') over all K samples of all agents of all seeds is one pass. Single-agent SD3 is
N = 1 with obs = state; sd3_joint is one joint agent (:class:`StackedJointSD3`).
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

from uavsearch.agents.base import Learner, Plan, StackedLearner, Stats
from uavsearch.agents.networks import (
    Joined,
    Layers,
    StackedMLP,
    actor_forward,
    copy_as_target,
    critic_forward,
    critic_forward_samples,
    mlp_forward,
    polyak_update,
)
from uavsearch.agents.replay import Minibatch
from uavsearch.learner_config import EnvSpec, LearnerConfig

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


class StackedSD3(StackedLearner):
    """SD3 / MA-SD3 over S seeds: two actor-critic halves updated in turn, softmax target,
    no policy delay.

    Both halves' actors are one stacked [2M] network with one Adam: Adam is elementwise and both
    halves step once per update, so this equals one Adam per actor. The update order differs
    from a.4 only where nothing depends on it (see :meth:`update_with`).
    """

    algorithm = "ma_sd3"

    def _build(self) -> None:
        cfg, spec = self.config, self.net_spec
        n = spec.n_agents
        critic_in = spec.state_dim + n * spec.action_dim
        self.actor = self._new_net(2, spec.obs_dim, spec.action_dim)
        self.critics = [self._new_net(1, critic_in, 1) for _ in HALVES]
        # targets of both halves stacked, members [h * M + s * N + k]: pi_k^{h'} and Q_k^{h'}
        self.actor_targets = copy_as_target(self.actor)
        self.critic_targets = _stacked_copy(self.critics)
        self.nets.update(actor=self.actor, critic1=self.critics[0], critic2=self.critics[1])
        self.nets.update(actor_targets=self.actor_targets, critic_targets=self.critic_targets)
        self.optimizers["actor"] = self._make_adam(self.actor, cfg.actor_lr)
        for i in HALVES:  # each critic its own Adam (a.1)
            self.optimizers[f"critic{i + 1}"] = self._make_adam(self.critics[i], cfg.critic_lr)
        self._own_rows_twice = self._own_rows.repeat(2, 1)  # [2M, A]

    @property
    def _m(self) -> int:
        return self.n_seeds * self.n_agents

    def half_tensors(self, net: StackedMLP, i: int) -> list[torch.Tensor]:
        """Weights then biases of half i of a [2M] stacked net (views, members i*M .. i*M+M-1)."""
        m = self._m
        return [t[i * m : (i + 1) * m] for t in net.tensors()]

    def half_layers(self, net: StackedMLP, i: int) -> Layers:
        """Layers of half i of a [2M] stacked net (views): e.g. pi_k^i for all (s, k)."""
        m = self._m
        return [(w[i * m : (i + 1) * m], b[i * m : (i + 1) * m]) for w, b in net.layers()]

    def _both_critics(self, detach: bool) -> Joined:
        """Q^1 and Q^2 of all members as one [2M] stack (no copy of the weights)."""
        return Joined(self.critics[0].layers(detach), self.critics[1].layers(detach))

    def _critic1_layers(self) -> Layers:
        return self.critics[0].layers(detach=True)

    def next_joint_actions(self, next_obs: list[torch.Tensor]) -> torch.Tensor:
        """Both halves' target joint actions in one pass (pi^{2'} is untouched by half 1).

        next_obs[i] [M, Bm, N_m, O] (half i's batches) -> [2, M, Bm, N_m, A].
        """
        x = torch.cat([self._members_obs(x) for x in next_obs])  # [2M, N_k*Bm, O]
        mu = actor_forward(self.actor_targets, x)  # member (h, s, m) sees o'_m
        return self._members_to_joint(mu, roles=2)

    # ------------------------------------------------------------------ acting (a.5, c.2)
    def _select_actions(self, obs: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        """Each agent takes the better of its two actors, each scored by its own critic,
        the other agents held at their actor-1 actions."""
        m = obs.shape[0]
        a = actor_forward(self.actor, obs.repeat(2, 1, 1))  # [2M, B, A]: pi^1 then pi^2
        a1, a2 = a[:m], a[m:]
        joint1 = self._seed_joint(a1)  # [M, B, N, A]
        joints = torch.cat((joint1, self._replace_own(joint1, a2))).flatten(2)  # [2M, B, N*A]
        states = self._member_state(state).repeat(2, 1, 1)  # [2M, B, Ds]
        q = critic_forward(self._both_critics(detach=True), states, joints)
        return torch.where((q[:m] >= q[m:]).unsqueeze(-1), a1, a2)

    # ------------------------------------------------------------------ learning
    def draw_plan(self, seed_mask: np.ndarray | None = None) -> Plan:
        """Per seed in the mask, as a single learner draws them: a fresh minibatch per
        (agent, half) [S, N, Bm] and target noise [S, N, Bm, K, A] per half."""
        mask = self.seed_mask(seed_mask)
        n, bm = self.n_agents, self.config.batch_size
        k, a = self.config.softmax_samples, self.action_dim
        plan: Plan = {}
        for i in HALVES:
            plan[f"indices{i}"] = self._sample_indices(mask)
            plan[f"noise{i}"] = self.config.target_noise * self._randn(
                mask, (n, bm, k, a), "target_noise"
            )
        return plan

    def target_value(
        self,
        i: int,
        batch: Minibatch,
        noise: torch.Tensor,
        next_joint: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """y [M, Bm] of half i (a.3 / c.2): softmax over agent k's own K perturbed target
        actions, other agents at their target-actor-i actions, min of both target critics per
        sample. ``noise`` [M, Bm, K, A] (or [S, N, Bm, K, A]).

        ``next_joint`` [M, Bm, N, A]: the target actions pi^{i'}(o') if already computed.
        """
        cfg = self.config
        m, bm = batch.rewards.shape
        noise = noise.reshape(m, bm, *noise.shape[-2:])
        with torch.no_grad():
            if next_joint is None:
                next_joint = self._joint_target_actions(
                    self.half_layers(self.actor_targets, i), batch.next_obs
                )
            own_mu = self._own_slot(next_joint)  # [M, Bm, A]
            clipped = noise.clamp(-cfg.target_noise_clip, cfg.target_noise_clip)
            own_samples = (own_mu.unsqueeze(2) + clipped).clamp(-1.0, 1.0)  # [M, Bm, K, A]
            context = torch.cat(
                (batch.next_state, (next_joint * self._others_mask).flatten(2)), dim=-1
            )
            if m > 1:  # Q1' then Q2' on the same inputs; chunks as one [2M] stack
                q = torch.cat(
                    [
                        critic_forward_samples(
                            self.half_layers(self.critic_targets, h),
                            context,
                            own_samples,
                            self._own_rows,
                            2 * self.n_agents,
                        )
                        for h in HALVES
                    ]
                )  # [2M, Bm, K]
            else:  # one member per half: one [2] pass (a lone member would be padded)
                q = critic_forward_samples(
                    self.critic_targets.layers(),
                    context.repeat(2, 1, 1),
                    own_samples.repeat(2, 1, 1, 1),
                    self._own_rows_twice,
                    2 * self.n_agents,
                )
            q = q.view(2, m, bm, -1).amin(dim=0)  # min over both target critics per sample
            log_density = (
                gaussian_log_density(noise, cfg.target_noise) if cfg.importance_sampling else None
            )
            v = softmax_value(q, cfg.softmax_beta, log_density).squeeze(-1)  # [M, Bm]
            return self._critic_target(batch.rewards, batch.done, v)  # eq. (9)

    def actor_loss_per_agent(self, batches: list[Minibatch]) -> torch.Tensor:
        """-mean Q_k^i(x, pi_k^i(o_k), a_-k from the buffer) (+ the pre-activation penalty):
        [2, M] (half i on batches[i]), or its cloning form (``_actor_objective``); critics
        detached."""
        m = self._m
        obs = torch.cat([b.own_obs for b in batches])  # [2M, Bm, O]
        own, penalty = self._actor_pass(self.actor.layers(), obs)  # [2M, Bm, A], [2M]
        state_actions = torch.cat([b.state_actions for b in batches])  # [2M, Bm, D]
        critics = self._both_critics(detach=True)
        q = self._q_own_action(critics, state_actions, own, self._own_rows_twice)  # [2M, Bm]
        loss = self._actor_objective(q, own, state_actions, self._own_rows_twice)
        return (loss + penalty).view(2, m)

    def update_with(
        self, plan: Plan, seed_mask: np.ndarray | None = None
    ) -> list[dict[str, float]]:
        """One SD3 step (a.4) for all agents of the seeds in ``seed_mask``.

        a.4 runs, per half i: target, critic i step, actor i step, Polyak of Q_i' and pi_i'. Here
        the actor steps of both halves run together after both critic steps: actor i's loss
        reads only critic i (already stepped) and actor i, and nothing in half 2 reads actor 1
        or pi_1', so every number is the same as in the sequential order (checked against the
        per-agent reference in tests/test_agents_equivalence.py).
        """
        cfg, n = self.config, self.n_agents
        learning = self.seed_mask(seed_mask)
        one = self.member_mask(learning, 1)
        one_t = self.member_mask_tensor(learning, 1)
        stats: Stats = {}
        batches = [self.replay.gather(plan[f"indices{i}"]) for i in HALVES]
        with torch.no_grad():
            next_joint = self.next_joint_actions([b.next_obs for b in batches])
        for i in HALVES:
            batch = batches[i]
            y = self.target_value(i, batch, plan[f"noise{i}"], next_joint[i])  # [M, Bm], no grad
            q = mlp_forward(self.critics[i].layers(), batch.state_actions).squeeze(-1)
            critic_loss = self._per_seed_sum(((q - y) ** 2).mean(dim=1))  # [S]: sum of MSEs
            opt = self.optimizers[f"critic{i + 1}"]
            opt.zero_grad()
            critic_loss.sum().backward()
            opt.step(one)
            polyak_update(
                self.half_tensors(self.critic_targets, i),
                self.critics[i].tensors(),
                cfg.tau,
                one_t,
            )
            stats[f"critic{i + 1}_loss"] = (critic_loss.detach() / n, learning)
            stats[f"q{i + 1}_mean"] = (self._per_seed_mean(q.detach()), learning)
            stats[f"target{i + 1}_mean"] = (self._per_seed_mean(y), learning)

        actor_loss = self.actor_loss_per_agent(batches)  # [2, M]
        opt = self.optimizers["actor"]
        opt.zero_grad()
        actor_loss.sum().backward()
        opt.step(self.member_mask(learning, 2))
        polyak_update(
            self.actor_targets.tensors(),
            self.actor.tensors(),
            cfg.tau,
            self.member_mask_tensor(learning, 2),
        )
        per_seed = actor_loss.detach().view(2, self.n_seeds, n).mean(dim=2)  # [2, S]
        stats["actor1_loss"] = (per_seed[0], learning)
        stats["actor2_loss"] = (per_seed[1], learning)
        return self._finish(stats, learning)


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


def joint_spec(spec: EnvSpec) -> EnvSpec:
    """The one joint agent of sd3_joint: obs = state = the global state, joint action."""
    return EnvSpec(1, spec.state_dim, spec.state_dim, spec.n_agents * spec.action_dim)


class StackedJointSD3(StackedSD3):
    """SD3-COTP (c.5): one SD3 agent over the global state and the joint action of all pairs.

    The public API is the multi-agent one (obs [S, B, N, O], actions [S, B, N, A], rewards
    [S, B, N]); inside, one SD3 agent per seed sees the state, acts in N*A values and learns
    the summed reward. ``q_values`` repeats the joint critic's value for every agent (it
    estimates the team return).
    """

    algorithm = "sd3_joint"

    def __init__(
        self,
        spec: EnvSpec,
        config: LearnerConfig,
        seeds: list[int] | tuple[int, ...],
        *,
        device: torch.device | str = "cpu",
        dtype: torch.dtype = torch.float32,
        algorithm: str | None = None,
    ) -> None:
        super().__init__(
            spec,
            config,
            seeds,
            device=device,
            dtype=dtype,
            algorithm=algorithm,
            net_spec=joint_spec(spec),
        )

    def _check_obs(self, obs: np.ndarray, name: str) -> tuple[int, ...]:
        shape = np.shape(obs)
        want = (self.n_seeds, self.spec.n_agents, self.spec.obs_dim)
        if len(shape) != 4 or (shape[0], *shape[2:]) != want:
            raise ValueError(
                f"{name}: expected shape ({self.n_seeds}, B, {self.spec.n_agents}, "
                f"{self.spec.obs_dim}), got {shape}"
            )
        return shape

    def _obs_for_nets(
        self, obs: np.ndarray, state: np.ndarray, name: str = "obs"
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """obs [S, B, N, O] (checked, unused) -> (state as the joint agent's obs, state)."""
        shape = self._check_obs(obs, name)
        state_name = "state" if name == "obs" else "next_state"
        state_t = self._as_tensor(state, state_name, (self.n_seeds, shape[1], self.spec.state_dim))
        return state_t.unsqueeze(2), state_t

    def _actions_out(self, actions: torch.Tensor) -> torch.Tensor:
        s, b = actions.shape[:2]
        return actions.reshape(s, b, self.spec.n_agents, self.spec.action_dim)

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
        """The joint action and the team reward sum_k r_k (c.5)."""
        obs_t, state_t = self._obs_for_nets(obs, state)
        s, b = state_t.shape[:2]
        n, a = self.spec.n_agents, self.spec.action_dim
        next_obs_t, next_state_t = self._obs_for_nets(next_obs, next_state, "next_obs")
        if next_obs_t.shape[1] != b:
            raise ValueError(f"next_obs: expected {b} rows per seed, got {next_obs_t.shape[1]}")
        actions_t = self._as_tensor(actions, "actions", (s, b, n, a))
        # cast first, then sum: the team reward's bits must not depend on the caller's dtype
        rewards_t = self._as_tensor(rewards, "rewards", (s, b, n))
        return {
            "obs": obs_t,
            "state": state_t,
            "actions": actions_t.reshape(s, b, 1, n * a),
            "rewards": rewards_t.sum(dim=2, keepdim=True),
            "next_obs": next_obs_t,
            "next_state": next_state_t,
            "done": self._as_tensor(np.asarray(done, dtype=np.float32), "done", (s, b)),
        }

    @torch.no_grad()
    def q_values(self, obs: np.ndarray, state: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """The joint critic-1 value Q^1(x, a_1..a_N), repeated for every agent: [S, B, N]."""
        s, b = np.shape(state)[:2]
        joint = np.asarray(actions).reshape(s, b, 1, -1)
        q = super().q_values(obs, state, joint)  # [S, B, 1]
        return np.repeat(q, self.spec.n_agents, axis=2)


class SD3Learner(Learner):
    """Single-seed SD3 / MA-SD3 (``make_learner``): a :class:`StackedSD3` of one seed."""

    stack_class = StackedSD3


class JointSD3Learner(Learner):
    """Single-seed sd3_joint: a :class:`StackedJointSD3` of one seed."""

    stack_class = StackedJointSD3
