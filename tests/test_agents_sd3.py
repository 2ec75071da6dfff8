"""SD3 target and action-selection checks (algorithms.md g) plus MA gradient isolation."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from reference_learners import random_transitions

from uavsearch.agents import EnvSpec, LearnerConfig, make_learner, softmax_value
from uavsearch.agents.networks import mlp_forward
from uavsearch.agents.sd3 import gaussian_log_density

SPEC = EnvSpec(n_agents=2, obs_dim=4, state_dim=6, action_dim=3)
GYM = EnvSpec(n_agents=1, obs_dim=3, state_dim=3, action_dim=1)


def _filled(algorithm: str, spec: EnvSpec = SPEC, dtype=torch.float64, **overrides):
    cfg = LearnerConfig.from_scale("smoke", warmup_steps=0, batch_size=10, **overrides)
    learner = make_learner(algorithm, spec, cfg, seed=0, dtype=dtype)
    learner.store(**random_transitions(spec, 64, seed=5))
    return learner


# ---------------------------------------------------------------- softmax operator (a.3)
def test_softmax_value_hand_computed():
    q = torch.tensor([[0.0, 1.0]], dtype=torch.float64)
    expected = 1.0 / (1.0 + math.exp(-1.0))  # w = (e^-1, 1), V = (0*e^-1 + 1) / (e^-1 + 1)
    assert softmax_value(q, 1.0).item() == pytest.approx(expected, abs=1e-12)
    # importance weights: divide w_j by p_j; p = (1, e) -> w = (e^-1, e^-1) -> V = 0.5
    log_p = torch.tensor([[0.0, 1.0]], dtype=torch.float64)
    assert softmax_value(q, 1.0, log_p).item() == pytest.approx(0.5, abs=1e-12)


def test_softmax_value_limits_and_shape():
    q = torch.randn(32, 10, generator=torch.Generator().manual_seed(0))
    v = softmax_value(q, 1e-8)
    assert v.shape == (32, 1)
    torch.testing.assert_close(v, q.mean(dim=1, keepdim=True), atol=1e-6, rtol=0)
    torch.testing.assert_close(
        softmax_value(q, 1e4), q.amax(dim=1, keepdim=True), atol=1e-4, rtol=0
    )


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_softmax_value_shift_invariance_without_overflow(dtype):
    q = torch.randn(16, 50, generator=torch.Generator().manual_seed(1), dtype=dtype)
    shifted = softmax_value(q + 1e4, 500.0)
    assert torch.isfinite(shifted).all()
    tol = 1e-8 if dtype == torch.float64 else 5e-3  # float32 spacing at 1e4 is ~1e-3
    torch.testing.assert_close(shifted, softmax_value(q, 500.0) + 1e4, atol=tol, rtol=0)


@settings(max_examples=60, deadline=None)
@given(
    values=st.lists(st.floats(-50, 50, allow_nan=False), min_size=1, max_size=12),
    beta_low=st.floats(1e-3, 10.0),
    factor=st.floats(1.0, 100.0),
)
def test_softmax_value_is_a_mean_between_min_and_max_and_grows_with_beta(values, beta_low, factor):
    q = torch.tensor([values], dtype=torch.float64)
    v_low = softmax_value(q, beta_low).item()
    v_high = softmax_value(q, beta_low * factor).item()
    assert min(values) - 1e-9 <= v_low <= max(values) + 1e-9
    assert v_high >= v_low - 1e-9  # dV/dbeta = Var_w(q) >= 0


def test_gaussian_log_density_matches_pdf_product():
    noise = torch.randn(5, 4, 3, generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    pdf = torch.exp(-(noise**2) / (2 * 0.3**2)) / (0.3 * math.sqrt(2 * math.pi))
    torch.testing.assert_close(gaussian_log_density(noise, 0.3), pdf.prod(-1).log())


# ---------------------------------------------------------------- SD3 target (a.3, g)
def test_plan_shapes_and_fresh_minibatch_per_half():
    learner = _filled("ma_sd3", softmax_samples=6)
    plan = learner.draw_plan()
    assert plan["noise0"].shape == (1, 2, 10, 6, 3)  # [S, N, Bm, K, A]
    assert plan["indices0"].shape == (1, 2, 10)
    assert not torch.equal(plan["indices0"], plan["indices1"])
    assert not torch.equal(
        plan["noise0"][:, :, :, 0], plan["noise0"][:, :, :, 1]
    )  # independent per sample
    noise_std = torch.cat([plan["noise0"], plan["noise1"]]).std().item()
    assert noise_std == pytest.approx(learner.config.target_noise, rel=0.25)


def test_target_shape_no_grad_and_done_mask():
    learner = _filled("sd3", GYM)
    plan = learner.draw_plan()
    batch = learner.stack.replay.gather(plan["indices0"])
    y = learner.target_value(0, batch, plan["noise0"])
    assert y.shape == (1, 10) and not y.requires_grad
    batch.done.fill_(1.0)  # true terminals: y = r exactly
    torch.testing.assert_close(
        learner.target_value(0, batch, plan["noise0"]), batch.rewards, atol=0, rtol=0
    )


def test_k_equals_one_gives_the_td3_target():
    sd3 = _filled("ma_sd3", softmax_samples=1, softmax_beta=7.0)
    td3 = _filled("ma_td3")
    for i in (0, 1):
        with torch.no_grad():
            for dst, src in zip(
                td3.actor_target.tensors(), sd3.half_tensors(sd3.actor_targets, i), strict=True
            ):
                dst.copy_(src)
        td3.critic_target.load_state_dict(sd3.critic_targets.state_dict())  # same [h*N + k] layout
        plan = sd3.draw_plan()
        batch = sd3.stack.replay.gather(plan[f"indices{i}"])
        y_sd3 = sd3.target_value(i, batch, plan[f"noise{i}"])
        y_td3 = td3.target_value(batch, plan[f"noise{i}"][:, :, :, 0])
        torch.testing.assert_close(y_sd3, y_td3, atol=1e-12, rtol=0)


@pytest.mark.parametrize("half", [0, 1])
def test_critic_i_target_uses_target_actor_i_only(half):
    learner = _filled("ma_sd3")
    plan = learner.draw_plan()
    batch = learner.stack.replay.gather(plan["indices0"])
    y = learner.target_value(half, batch, plan["noise0"])
    n = learner.n_agents
    with torch.no_grad():
        for w in learner.actor_targets.weights:
            w[(1 - half) * n : (2 - half) * n] += 1.0
    torch.testing.assert_close(learner.target_value(half, batch, plan["noise0"]), y, atol=0, rtol=0)
    with torch.no_grad():
        for w in learner.actor_targets.weights:
            w[half * n : (half + 1) * n] += 1.0
    assert not torch.allclose(learner.target_value(half, batch, plan["noise0"]), y)


def test_target_takes_min_of_both_target_critics_per_sample():
    learner = _filled("sd3", GYM, softmax_beta=1e4)
    plan = learner.draw_plan()
    batch = learner.stack.replay.gather(plan["indices0"])
    n = learner.n_agents
    with torch.no_grad():  # Q1' = Q2' + 5 everywhere -> the min is Q2'
        learner.critic_targets.biases[-1][:n] = learner.critic_targets.biases[-1][n:] + 5.0
    y = learner.target_value(0, batch, plan["noise0"])
    with torch.no_grad():
        learner.critic_targets.biases[-1][:n] += 100.0  # raising the larger one changes nothing
    torch.testing.assert_close(
        learner.target_value(0, batch, plan["noise0"]), y, atol=1e-12, rtol=0
    )


def test_sd3_has_no_policy_delay_and_td3_has_one():
    sd3, td3 = _filled("ma_sd3"), _filled("ma_td3")
    before = sd3.actor.weights[0].detach().clone()
    sd3.update()
    for member in range(2 * sd3.n_agents):  # both actors of every agent stepped
        assert not torch.equal(before[member], sd3.actor.weights[0][member])
    before_td3 = td3.actor.weights[0].detach().clone()
    assert "actor_loss" not in td3.update()
    assert torch.equal(before_td3, td3.actor.weights[0])
    assert "actor_loss" in td3.update()
    assert not torch.equal(before_td3, td3.actor.weights[0])


# ---------------------------------------------------------------- action selection (a.5, c.2)
@pytest.mark.parametrize("better", [0, 1])
def test_sd3_acts_with_the_actor_its_own_critic_scores_higher(better):
    learner = _filled("ma_sd3", exploration_noise=0.0)
    obs = np.random.default_rng(0).normal(size=(5, 2, 4))
    state = np.random.default_rng(1).normal(size=(5, 6))
    with torch.no_grad():
        learner.critics[better].biases[-1][:] = 1e3
        o = torch.as_tensor(obs, dtype=torch.float64).transpose(0, 1)
        expected = torch.tanh(mlp_forward(learner.half_layers(learner.actor, better), o))
    np.testing.assert_allclose(
        learner.act(obs, state, explore=False), expected.transpose(0, 1).numpy(), atol=1e-6
    )


def test_sd3_choice_is_per_agent():
    learner = _filled("ma_sd3")
    obs, state = np.zeros((3, 2, 4)), np.zeros((3, 6))
    with torch.no_grad():
        learner.critics[0].biases[-1][0] = 1e3  # agent 0 prefers actor 1
        learner.critics[1].biases[-1][1] = 1e3  # agent 1 prefers actor 2
        o = torch.zeros(2, 3, 4, dtype=torch.float64)
        a1, a2 = (torch.tanh(mlp_forward(learner.half_layers(learner.actor, i), o)) for i in (0, 1))
    act = learner.act(obs, state, explore=False)
    np.testing.assert_allclose(act[:, 0], a1[0].numpy(), atol=1e-6)
    np.testing.assert_allclose(act[:, 1], a2[1].numpy(), atol=1e-6)


# ---------------------------------------------------------------- MA gradient isolation (g)
@pytest.mark.parametrize("algorithm", ["ma_sd3", "ma_td3", "ma_ddpg"])
def test_agent_k_actor_loss_reaches_only_agent_k_actor(algorithm):
    n = 3
    learner = _filled(algorithm, EnvSpec(n_agents=n, obs_dim=4, state_dim=6, action_dim=2))
    plan = learner.draw_plan()
    if algorithm == "ma_sd3":  # losses [2, N]: actor member h*N + k
        batches = [learner.stack.replay.gather(plan[f"indices{i}"]) for i in (0, 1)]
        losses = lambda: learner.actor_loss_per_agent(batches).flatten()  # noqa: E731
        critics = learner.critics
    else:
        batch = learner.stack.replay.gather(plan["indices"])
        losses = lambda: learner.actor_loss_per_agent(batch)  # noqa: E731
        critics = [learner.critic]
    members = learner.actor.members
    for k in range(members):
        learner.actor.zero_grad(set_to_none=True)
        losses()[k].backward()
        for w in learner.actor.tensors():
            for m in range(members):
                if m == k:
                    assert w.grad[m].abs().sum() > 0
                else:
                    assert torch.count_nonzero(w.grad[m]) == 0
        assert all(p.grad is None for c in critics for p in c.parameters())  # critics untouched


# ---------------------------------------------------------------- target clamp and recipe levers
@pytest.mark.parametrize("algorithm", ["ma_sd3", "ma_td3"])
def test_noisy_target_action_is_clamped_to_the_action_box(algorithm):
    """Saturated target actors (tanh = 1 exactly): with the clamp of pi'(o') + noise to [-1, 1]
    (algorithms.md f.14) positive noise cannot move the target action, so y equals the y with
    zero noise; without the clamp the critics would see actions up to 1 + target_noise_clip."""
    learner = _filled(algorithm)
    actor = learner.actor_targets if algorithm == "ma_sd3" else learner.actor_target
    with torch.no_grad():
        actor.biases[-1][:] = 50.0  # tanh(50) == 1.0 in float64
        for w in actor.weights[-1:]:
            w.zero_()
    plan = learner.draw_plan()
    key = "indices0" if algorithm == "ma_sd3" else "indices"
    noise = plan["noise0"] if algorithm == "ma_sd3" else plan["noise"]
    batch = learner.stack.replay.gather(plan[key])

    def target(eps):
        if algorithm == "ma_sd3":
            return learner.target_value(0, batch, eps)
        return learner.target_value(batch, eps)

    positive = noise.abs() + 0.05
    y_zero = target(torch.zeros_like(noise))
    torch.testing.assert_close(target(positive), y_zero, atol=0, rtol=0)
    assert not torch.allclose(target(-positive), y_zero)  # negative noise does move it


@pytest.mark.parametrize("algorithm", ["ma_sd3", "ma_td3", "ma_ddpg"])
def test_actor_preact_penalty_adds_coef_times_mean_square_preactivation(algorithm):
    coef = 0.25
    plain, penalised = _filled(algorithm), _filled(algorithm, actor_preact_penalty=coef)
    plan = plain.draw_plan()
    if algorithm == "ma_sd3":
        batches = [plain.stack.replay.gather(plan[f"indices{i}"]) for i in (0, 1)]
        diff = penalised.actor_loss_per_agent(batches) - plain.actor_loss_per_agent(batches)
        obs = torch.cat([b.own_obs for b in batches])
        diff = diff.flatten()
    else:
        batch = plain.stack.replay.gather(plan["indices"])
        diff = penalised.actor_loss_per_agent(batch) - plain.actor_loss_per_agent(batch)
        obs = batch.own_obs
    pre = mlp_forward(plain.actor.layers(), obs)  # same init: same seed
    expected = coef * (pre**2).mean(dim=(1, 2))
    torch.testing.assert_close(diff.detach(), expected.detach(), atol=1e-12, rtol=1e-9)


def _actor_losses(learner, algorithm: str, plan) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(actor loss per member, actions pi(o), buffered own actions) on the plan's minibatches."""
    if algorithm == "ma_sd3":
        batches = [learner.stack.replay.gather(plan[f"indices{i}"]) for i in (0, 1)]
        loss = learner.actor_loss_per_agent(batches).flatten()
        obs = torch.cat([b.own_obs for b in batches])
        sa = torch.cat([b.state_actions for b in batches])
        rows = learner._own_rows_twice
    else:
        batch = learner.stack.replay.gather(plan["indices"])
        loss = learner.actor_loss_per_agent(batch)
        obs, sa, rows = batch.own_obs, batch.state_actions, learner._own_rows
    own = torch.tanh(mlp_forward(learner.actor.layers(), obs))
    buffered = torch.stack([sa[m][:, rows[m]] for m in range(sa.shape[0])])
    return loss, own, buffered


@pytest.mark.parametrize("algorithm", ["ma_sd3", "ma_td3", "ma_ddpg"])
def test_actor_pretrain_clones_the_buffered_own_action_then_follows_q(algorithm):
    """For the first ``actor_pretrain_steps`` learning updates the actor loss is the MSE of
    pi(o_k) to agent k's own buffered action (not another agent's); after them it is -Q again,
    the same loss as with pretraining off."""
    plain = _filled(algorithm)
    cloning = _filled(algorithm, actor_pretrain_steps=2)
    plan = plain.draw_plan()
    loss, own, buffered = _actor_losses(cloning, algorithm, plan)
    expected = ((own - buffered) ** 2).mean(dim=(1, 2))
    torch.testing.assert_close(loss.detach(), expected.detach(), atol=1e-12, rtol=1e-9)
    other = ((own - buffered.roll(1, dims=0)) ** 2).mean(dim=(1, 2))  # a neighbour's actions
    assert not torch.allclose(loss.detach(), other.detach())
    cloning.stack.learn_steps[:] = 2  # the pretraining updates are done
    torch.testing.assert_close(
        _actor_losses(cloning, algorithm, plan)[0], _actor_losses(plain, algorithm, plan)[0]
    )


@pytest.mark.parametrize("algorithm", ["ma_sd3", "ma_td3", "ma_ddpg"])
def test_actor_bc_weight_adds_weight_times_the_cloning_error_to_the_q_loss(algorithm):
    plain, regularised = _filled(algorithm), _filled(algorithm, actor_bc_weight=2.5)
    plan = plain.draw_plan()
    loss, own, buffered = _actor_losses(regularised, algorithm, plan)
    expected = _actor_losses(plain, algorithm, plan)[0] + 2.5 * ((own - buffered) ** 2).mean(
        dim=(1, 2)
    )
    torch.testing.assert_close(loss.detach(), expected.detach(), atol=1e-12, rtol=1e-9)


@pytest.mark.parametrize("algorithm", ["ma_sd3", "ma_td3", "ma_ddpg"])
def test_actor_pretrain_moves_the_actor_to_the_buffered_actions(algorithm):
    """Cloning a buffer whose own actions are one constant vector: the actor's output on the
    buffer's observations ends near that vector (an end-to-end check of the update path)."""
    cfg = LearnerConfig.from_scale(
        "smoke", warmup_steps=0, batch_size=16, actor_pretrain_steps=300, actor_lr=3e-3
    )
    learner = make_learner(algorithm, SPEC, cfg, seed=0, dtype=torch.float64)
    target = np.array([0.5, -0.5, 0.8])[: SPEC.action_dim]
    data = random_transitions(SPEC, 64, seed=6)
    data["actions"] = np.broadcast_to(target, data["actions"].shape).astype(np.float32)
    learner.store(**data)

    def error() -> float:
        out = learner.act(data["obs"], data["state"], explore=False)
        return float(np.abs(out - target).max())

    before = error()
    for _ in range(300):
        learner.update()
    assert error() < 0.1 < before


@pytest.mark.parametrize("algorithm", ["ma_sd3", "ma_td3", "ma_ddpg"])
def test_reward_scale_multiplies_the_reward_in_the_target(algorithm):
    learner = _filled(algorithm, reward_scale=3.0)
    plan = learner.draw_plan()
    key = "indices0" if algorithm == "ma_sd3" else "indices"
    batch = learner.stack.replay.gather(plan[key])
    batch.done.fill_(1.0)  # terminal: y = reward_scale * r
    if algorithm == "ma_sd3":
        y = learner.target_value(0, batch, plan["noise0"])
    elif algorithm == "ma_td3":
        y = learner.target_value(batch, plan["noise"])
    else:
        y = learner.target_value(batch)
    torch.testing.assert_close(y, 3.0 * batch.rewards, atol=0, rtol=0)
