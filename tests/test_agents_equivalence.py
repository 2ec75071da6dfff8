"""The batched learners equal the plain per-agent reference (tests/reference_learners.py)."""

from __future__ import annotations

import pytest
import torch
from reference_learners import random_transitions, reference_for

from uavsearch.agents import EnvSpec, LearnerConfig, make_learner

SPEC = EnvSpec(n_agents=3, obs_dim=5, state_dim=7, action_dim=2)


def _learner(algorithm: str, spec: EnvSpec = SPEC, **overrides):
    cfg = LearnerConfig.from_scale(
        "smoke",
        hidden_sizes=(8, 6, 5),
        batch_size=6,
        softmax_samples=4,
        warmup_steps=0,
        **overrides,
    )
    learner = make_learner(algorithm, spec, cfg, seed=3, dtype=torch.float64)
    learner.store(**random_transitions(spec, 40, seed=1))
    return learner


@pytest.mark.parametrize(
    ("algorithm", "overrides"),
    [
        ("ma_sd3", {}),
        ("ma_sd3", {"importance_sampling": True, "softmax_beta": 3.0}),
        ("ma_sd3", {"softmax_beta": 50.0, "gamma": 0.9}),
        ("ma_td3", {}),
        ("ma_td3", {"policy_delay": 3}),
        ("ma_ddpg", {}),
    ],
)
def test_batched_update_equals_per_agent_reference(algorithm, overrides):
    learner = _learner(algorithm, **overrides)
    reference = reference_for(learner)
    reference.assert_matches(learner, atol=0.0)  # same init weights copied in
    for _ in range(4):  # covers TD3's delayed actor/target steps
        plan = learner.draw_plan()
        learner.update_with(plan)
        reference.update(plan)
    reference.assert_matches(learner, atol=1e-10)


@pytest.mark.parametrize("algorithm", ["sd3", "td3", "ddpg"])
def test_single_agent_learners_equal_the_reference(algorithm):
    learner = _learner(algorithm, EnvSpec(n_agents=1, obs_dim=3, state_dim=3, action_dim=1))
    reference = reference_for(learner)
    for _ in range(3):
        plan = learner.draw_plan()
        learner.update_with(plan)
        reference.update(plan)
    reference.assert_matches(learner, atol=1e-10)


@pytest.mark.parametrize("importance_sampling", [False, True])
def test_one_pass_sample_reference_equals_batched(importance_sampling):
    """The benchmark's per-agent baseline (K samples in one critic pass) is the same algorithm."""
    learner = _learner("ma_sd3", importance_sampling=importance_sampling)
    reference = reference_for(learner, loop_samples=False)
    for _ in range(2):
        plan = learner.draw_plan()
        learner.update_with(plan)
        reference.update(plan)
    reference.assert_matches(learner, atol=1e-10)


def test_reference_detects_a_wrong_plan():
    """The equivalence test can fail: a different minibatch gives different weights."""
    learner = _learner("ma_sd3")
    reference = reference_for(learner)
    plan = learner.draw_plan()
    learner.update_with(plan)
    other = dict(plan, indices1=(plan["indices1"] + 1) % 40)
    reference.update(other)
    with pytest.raises(AssertionError):
        reference.assert_matches(learner, atol=1e-10)


def test_float32_learner_matches_reference_closely():
    cfg = LearnerConfig.from_scale("smoke", warmup_steps=0, batch_size=8)
    learner = make_learner("ma_sd3", SPEC, cfg, seed=0)
    learner.store(**random_transitions(SPEC, 50, seed=2))
    reference = reference_for(learner)
    plan = learner.draw_plan()
    learner.update_with(plan)
    reference.update(plan)
    reference.assert_matches(learner, atol=1e-5)
