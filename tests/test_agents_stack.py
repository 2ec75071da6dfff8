"""Seed-stacked learners: seed s gives the same bits alone or in a stack (DESIGN.md decision 9).

Every algorithm runs S = 3 seeds as one stack and as three single learners on the same per-seed
transitions: across warm-up, with one seed masked out for a while and one seed resumed from a
checkpoint of another progress. Actions, update results and the full per-seed state (networks,
targets, optimiser moments and step counts, replay, generators, counters) must be bit-for-bit
equal on CPU float32 (one torch thread, see tests/conftest.py).
"""

from __future__ import annotations

import io

import numpy as np
import pytest
import torch
from test_agents_api import assert_states_equal

from uavsearch.agents import (
    TRAJECTORY_ACTION_DIM,
    EnvSpec,
    LearnerConfig,
    make_learner,
    make_stacked_learner,
    networks,
)
from uavsearch.errors import DivergenceError, UserInputError

MA_SPEC = EnvSpec(n_agents=3, obs_dim=5, state_dim=7, action_dim=2)
GYM_SPEC = EnvSpec(n_agents=1, obs_dim=3, state_dim=3, action_dim=1)
SEEDS = (0, 3, 7)
B = 2  # parallel episodes per seed


def _cfg(**overrides) -> LearnerConfig:
    return LearnerConfig.from_scale(
        "smoke",
        **{"warmup_steps": 20, "batch_size": 8, "buffer_size": 120, "update_every": 1, **overrides},
    )


class SeedEnv:
    """Random transitions of one seed (its own numpy generator: independent of the stack)."""

    def __init__(self, spec: EnvSpec, action_dim: int, seed: int) -> None:
        self.spec, self.a, self.rng = spec, action_dim, np.random.default_rng(1000 + seed)
        self.obs, self.state = self.observe()

    def observe(self):
        s = self.spec
        return (
            self.rng.normal(size=(B, s.n_agents, s.obs_dim)).astype(np.float32),
            self.rng.normal(size=(B, s.state_dim)).astype(np.float32),
        )

    def step(self, actions):
        next_obs, next_state = self.observe()
        rewards = (actions.sum(axis=2) + self.rng.normal(size=actions.shape[:2])).astype(np.float32)
        done = self.rng.random(B) < 0.1
        t = (self.obs, self.state, actions, rewards, next_obs, next_state, done)
        self.obs, self.state = next_obs, next_state
        return t


CASES = [
    ("ma_sd3", MA_SPEC, {}),
    ("ma_sd3", MA_SPEC, {"importance_sampling": True, "softmax_beta": 3.0, "update_every": 2}),
    ("ma_td3", MA_SPEC, {"policy_delay": 3}),
    ("ma_ddpg", MA_SPEC, {}),
    ("sd3_joint", MA_SPEC, {}),
    ("ma_sd3_tp", MA_SPEC, {}),
    ("sd3", GYM_SPEC, {}),
    ("td3", GYM_SPEC, {}),
    ("ddpg", GYM_SPEC, {}),
    ("ma_td3", MA_SPEC, {"actor_preact_penalty": 0.01, "reward_scale": 0.5}),
    # behaviour cloning counts each seed's own learning updates (seed 2 starts 40 steps ahead)
    ("ma_sd3", MA_SPEC, {"actor_pretrain_steps": 45}),
    ("ma_ddpg", MA_SPEC, {"actor_pretrain_steps": 45, "actor_bc_weight": 0.5}),
]


@pytest.mark.parametrize(("algorithm", "spec", "overrides"), CASES)
def test_seed_gives_the_same_bits_alone_and_stacked(algorithm, spec, overrides):
    cfg = _cfg(**overrides)
    a_dim = TRAJECTORY_ACTION_DIM if algorithm == "ma_sd3_tp" else spec.action_dim
    steps, masked = 120, range(35, 60)  # seed index 1 sits out steps 35..59 entirely

    # seed index 2 arrives at another progress: 40 steps done alone, then put into the stack
    alone = [make_learner(algorithm, spec, cfg, seed=s) for s in SEEDS]
    envs = [SeedEnv(spec, a_dim, s) for s in SEEDS]
    for _ in range(40):
        t = envs[2].step(alone[2].act(envs[2].obs, envs[2].state, explore=True))
        alone[2].store(*t)
        alone[2].update()
    stack = make_stacked_learner(algorithm, spec, cfg, seeds=[0, 3, 99])
    stack.load_seed_state_dict(2, alone[2].state_dict())
    assert stack.seeds == SEEDS and stack.n_seeds == 3
    assert list(stack.in_warmup) == [True, True, False]

    learned = np.zeros(3, dtype=int)
    for step in range(steps):
        mask = np.ones(3, dtype=bool)
        if step in masked:
            mask[1] = False
        explore = step % 7 != 3  # some deterministic steps in between
        obs = np.stack([e.obs for e in envs])
        state = np.stack([e.state for e in envs])
        actions = stack.act(obs, state, explore=explore, seed_mask=mask)
        assert actions.shape == (3, B, spec.n_agents, a_dim) and actions.dtype == np.float32
        assert not actions[~mask].any()  # masked seeds get zeros
        transitions = []
        for i in range(3):
            if mask[i]:
                expected = alone[i].act(envs[i].obs, envs[i].state, explore=explore)
                np.testing.assert_array_equal(actions[i], expected, err_msg=f"step {step} seed {i}")
                transitions.append(envs[i].step(actions[i]))
            else:  # a masked seed's env does not move; its slot gets filler rows
                transitions.append(
                    (
                        envs[i].obs,
                        envs[i].state,
                        actions[i],
                        np.zeros((B, spec.n_agents)),
                        envs[i].obs,
                        envs[i].state,
                        np.zeros(B, dtype=bool),
                    )
                )
        fields = [np.stack(f) for f in zip(*transitions, strict=True)]
        active = np.repeat(mask[:, None], B, axis=1)
        stack.store(*fields, active=active)
        results = stack.update(seed_mask=mask)
        assert len(results) == 3
        for i in range(3):
            if mask[i]:
                alone[i].store(*transitions[i])
                expected = alone[i].update()
                assert results[i] == expected, f"step {step} seed {i}"
                learned[i] += bool(expected)
            else:
                assert results[i] == {}
    assert learned.min() > 20  # every seed crossed warm-up and learned
    for i in range(3):
        assert_states_equal(stack.seed_state_dict(i), alone[i].state_dict())
        assert stack.learn_steps[i] == alone[i].learn_steps


@pytest.mark.parametrize(("algorithm", "spec", "overrides"), [CASES[0], CASES[2], CASES[6]])
def test_member_groups_keep_a_seeds_bits(monkeypatch, algorithm, spec, overrides):
    """With a tiny GROUP_ELEMENTS every pass runs in groups of 2 members (networks.member_group):
    the stack's groups mix members of two seeds, an odd stack ends in a lone member, and the
    seeds alone are grouped otherwise; each seed's bits must still match."""
    monkeypatch.setattr(networks, "GROUP_ELEMENTS", 1)
    monkeypatch.setattr(networks, "MIN_GROUP", 0)
    assert networks.member_group(9, 100) == 2
    test_seed_gives_the_same_bits_alone_and_stacked(algorithm, spec, overrides)


def test_masked_seed_is_untouched_by_act_store_and_update():
    cfg = _cfg(warmup_steps=0)
    stack = make_stacked_learner("ma_sd3", MA_SPEC, cfg, seeds=[1, 2])
    env = [SeedEnv(MA_SPEC, 2, s) for s in (1, 2)]
    for _ in range(5):
        t = [
            np.stack(f)
            for f in zip(*[e.step(np.zeros((B, 3, 2), np.float32)) for e in env], strict=False)
        ]
        stack.store(*t)
    before = stack.seed_state_dict(1)
    mask = np.array([True, False])
    obs = np.stack([e.obs for e in env])
    state = np.stack([e.state for e in env])
    for _ in range(3):
        stack.act(obs, state, explore=True, seed_mask=mask)
        stack.store(*t, active=np.array([[True, True], [False, False]]))
        assert stack.update(seed_mask=mask)[1] == {}
    assert_states_equal(stack.seed_state_dict(1), before)
    assert stack.seed_state_dict(0)["counters"]["learn_steps"] == 3


def test_whole_stack_checkpoint_resumes_bit_for_bit():
    cfg = _cfg(buffer_size=30)  # the pointers wrap before the save
    spec = MA_SPEC

    def drive(stack, envs, steps):
        for _ in range(steps):
            obs = np.stack([e.obs for e in envs])
            state = np.stack([e.state for e in envs])
            actions = stack.act(obs, state, explore=True)
            stack.store(
                *[
                    np.stack(f)
                    for f in zip(
                        *[e.step(a) for e, a in zip(envs, actions, strict=False)], strict=False
                    )
                ]
            )
            stack.update()

    envs = [SeedEnv(spec, 2, s) for s in (4, 5)]
    uninterrupted = make_stacked_learner("ma_td3", spec, cfg, seeds=[4, 5])
    drive(uninterrupted, envs, 25)
    buffer = io.BytesIO()
    torch.save(uninterrupted.state_dict(), buffer)
    env_states = [e.rng.bit_generator.state for e in envs]
    carry = [(e.obs, e.state) for e in envs]
    drive(uninterrupted, envs, 15)

    resumed = make_stacked_learner("ma_td3", spec, cfg, seeds=[8, 9])
    buffer.seek(0)
    resumed.load_state_dict(torch.load(buffer, weights_only=True))
    assert resumed.seeds == (4, 5)
    envs_b = [SeedEnv(spec, 2, s) for s in (4, 5)]
    for e, st, (o, s) in zip(envs_b, env_states, carry, strict=True):
        e.rng.bit_generator.state, e.obs, e.state = st, o, s
    drive(resumed, envs_b, 15)
    assert_states_equal(uninterrupted.state_dict(), resumed.state_dict())


def test_divergence_error_names_the_seed():
    cfg = _cfg(warmup_steps=0)
    stack = make_stacked_learner("ma_ddpg", MA_SPEC, cfg, seeds=[5, 6])
    envs = [SeedEnv(MA_SPEC, 2, s) for s in (5, 6)]
    t = [
        np.stack(f)
        for f in zip(*[e.step(np.zeros((B, 3, 2), np.float32)) for e in envs], strict=False)
    ]
    t[3] = t[3].copy()
    t[3][1] = np.nan  # seed 6's rewards
    stack.store(*t)
    with pytest.raises(DivergenceError, match=r"ma_ddpg seed 6: critic_loss is nan") as info:
        stack.update()
    assert info.value.seed_index == 1 and info.value.seed == 6


def test_q_values_are_critic_one_per_agent():
    cfg = _cfg(warmup_steps=0)
    obs = np.random.default_rng(0).normal(size=(2, 4, 3, 5)).astype(np.float32)
    state = np.random.default_rng(1).normal(size=(2, 4, 7)).astype(np.float32)
    actions = np.random.default_rng(2).uniform(-1, 1, size=(2, 4, 3, 2)).astype(np.float32)
    for algorithm in ("ma_sd3", "ma_td3", "ma_ddpg"):
        stack = make_stacked_learner(algorithm, MA_SPEC, cfg, seeds=[0, 1])
        q = stack.q_values(obs, state, actions)
        assert q.shape == (2, 4, 3)
        critic = stack.critics[0] if algorithm == "ma_sd3" else stack.critic
        x = torch.cat((torch.as_tensor(state[1]), torch.as_tensor(actions[1]).flatten(1)), -1)
        with torch.no_grad():  # member s*N + k = seed 1, agent 2
            w = [(wt[5], bt[5, 0]) for wt, bt in zip(critic.weights, critic.biases, strict=True)]
            h = x
            for j, (wt, bt) in enumerate(w):
                h = h @ wt + bt
                h = torch.relu(h) if j < len(w) - 1 else h
        np.testing.assert_allclose(q[1, :, 2], h[:, 0].numpy(), rtol=1e-5, atol=1e-5)
    joint = make_stacked_learner("sd3_joint", MA_SPEC, cfg, seeds=[0, 1])
    q = joint.q_values(obs, state, actions)
    assert q.shape == (2, 4, 3) and np.all(q == q[:, :, :1])  # the team Q for every agent


def test_stack_arguments_are_checked():
    cfg = _cfg()
    with pytest.raises(UserInputError, match="seeds"):
        make_stacked_learner("ma_sd3", MA_SPEC, cfg, seeds=[])
    with pytest.raises(UserInputError, match="seeds"):
        make_stacked_learner("ma_sd3", MA_SPEC, cfg, seeds=3)
    with pytest.raises(UserInputError, match="algorithm"):
        make_stacked_learner("maddpg", MA_SPEC, cfg, seeds=[0])
    stack = make_stacked_learner("ma_sd3", MA_SPEC, cfg, seeds=[0, 1])
    obs, state = np.zeros((2, 4, 3, 5)), np.zeros((2, 4, 7))
    with pytest.raises(ValueError, match="seed_mask"):
        stack.act(obs, state, explore=True, seed_mask=np.array([1, 0]))
    with pytest.raises(ValueError, match=r"obs: expected shape \(2, 'B', 3, 5\)"):
        stack.act(np.zeros((3, 4, 3, 5)), state, explore=True)
    other = make_stacked_learner("ma_td3", MA_SPEC, cfg, seeds=[0])
    with pytest.raises(UserInputError, match="checkpoint: algorithm"):
        stack.load_seed_state_dict(0, other.seed_state_dict(0))
    with pytest.raises(UserInputError, match="checkpoint: holds 1 seeds"):
        stack.load_state_dict(make_stacked_learner("ma_sd3", MA_SPEC, cfg, seeds=[0]).state_dict())
