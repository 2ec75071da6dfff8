"""Learner API: construction, acting, storing, warm-up, checkpoints, divergence, errors."""

from __future__ import annotations

import io

import numpy as np
import pytest
import torch
from reference_learners import random_transitions

from uavsearch.agents import (
    ALGORITHMS,
    LEARNERS,
    MULTI_AGENT_LEARNERS,
    SINGLE_AGENT_LEARNERS,
    TRAJECTORY_ACTION_DIM,
    EnvSpec,
    LearnerConfig,
    make_learner,
)
from uavsearch.agents.replay import ReplayBuffer
from uavsearch.errors import DivergenceError, UserInputError

MA_SPEC = EnvSpec(n_agents=3, obs_dim=6, state_dim=8, action_dim=7)
GYM_SPEC = EnvSpec(n_agents=1, obs_dim=3, state_dim=3, action_dim=1)


def spec_for(algorithm: str) -> EnvSpec:
    return GYM_SPEC if algorithm in SINGLE_AGENT_LEARNERS else MA_SPEC


def smoke(**overrides) -> LearnerConfig:
    return LearnerConfig.from_scale("smoke", **{"warmup_steps": 20, "batch_size": 8, **overrides})


class RandomEnv:
    """Deterministic random 'environment' with B parallel episodes for API tests."""

    def __init__(self, spec: EnvSpec, batch: int, seed: int) -> None:
        self.spec, self.batch, self.rng = spec, batch, np.random.default_rng(seed)

    def observe(self):
        s = self.spec
        return (
            self.rng.normal(size=(self.batch, s.n_agents, s.obs_dim)).astype(np.float32),
            self.rng.normal(size=(self.batch, s.state_dim)).astype(np.float32),
        )


def run_steps(learner, env: RandomEnv, steps: int, obs_state=None):
    obs, state = obs_state or env.observe()
    losses = []
    for _ in range(steps):
        actions = learner.act(obs, state, explore=True)
        next_obs, next_state = env.observe()
        rewards = actions.sum(axis=2) + env.rng.normal(size=actions.shape[:2])
        done = env.rng.random(env.batch) < 0.1
        learner.store(obs, state, actions, rewards, next_obs, next_state, done)
        losses.append(learner.update())
        obs, state = next_obs, next_state
    return losses, (obs, state)


# ---------------------------------------------------------------- every algorithm
@pytest.mark.parametrize("algorithm", LEARNERS)
def test_every_learner_acts_in_bounds_and_updates(algorithm):
    spec = spec_for(algorithm)
    learner = make_learner(algorithm, spec, smoke(), seed=0)
    a_dim = TRAJECTORY_ACTION_DIM if algorithm == "ma_sd3_tp" else spec.action_dim
    env = RandomEnv(spec, batch=4, seed=1)
    losses, (obs, state) = run_steps(learner, env, 12)
    assert losses[:4] == [{}] * 4  # 4 steps x 4 envs = 16 < 20 warm-up transitions
    assert all(losses[5:]) and all(np.isfinite(v) for d in losses[5:] for v in d.values())
    for explore in (True, False):
        a = learner.act(obs, state, explore=explore)
        assert a.shape == (4, spec.n_agents, a_dim) and a.dtype == np.float32
        assert np.all(np.abs(a) <= 1.0)
    assert learner.learn_steps == 12 - 4


@pytest.mark.parametrize("algorithm", ["ma_sd3", "sd3_joint", "td3"])
def test_warmup_actions_are_uniform_and_deterministic_policy_is_not(algorithm):
    spec = spec_for(algorithm)
    learner = make_learner(algorithm, spec, smoke(warmup_steps=10_000), seed=0)
    obs, state = RandomEnv(spec, 2000, 0).observe()
    a = learner.act(obs, state, explore=True)
    assert a.min() < -0.95 and a.max() > 0.95 and abs(a.mean()) < 0.05  # U(-1, 1)
    assert abs(a.std() - 1 / np.sqrt(3)) < 0.02
    greedy = learner.act(obs, state, explore=False)
    np.testing.assert_array_equal(greedy, learner.act(obs, state, explore=False))
    assert greedy.std() < 0.5


@pytest.mark.parametrize("algorithm", ["ma_td3", "ma_sd3"])
def test_exploration_noise_is_added_after_warmup(algorithm):
    cfg = smoke(warmup_steps=0, exploration_noise=0.1)
    learner = make_learner(algorithm, MA_SPEC, cfg, seed=0)
    obs, state = RandomEnv(MA_SPEC, 500, 0).observe()
    diff = learner.act(obs, state, explore=True) - learner.act(obs, state, explore=False)
    inside = np.abs(learner.act(obs, state, explore=False)) < 0.7  # away from the clip
    assert abs(diff[inside].std() - 0.1) < 0.01


def test_same_seed_same_run_different_seed_different_run():
    def final(seed):
        learner = make_learner("ma_sd3", MA_SPEC, smoke(), seed=seed)
        run_steps(learner, RandomEnv(MA_SPEC, 3, 0), 10)
        return learner.actor.weights[0].detach().clone()

    assert torch.equal(final(1), final(1))
    assert not torch.equal(final(1), final(2))


# ---------------------------------------------------------------- checkpoints
def _flat(state, prefix=""):
    if isinstance(state, dict):
        for k, v in state.items():
            yield from _flat(v, f"{prefix}/{k}")
    elif isinstance(state, list | tuple):
        for i, v in enumerate(state):
            yield from _flat(v, f"{prefix}/{i}")
    else:
        yield prefix, state


def assert_states_equal(a, b):
    fa, fb = dict(_flat(a)), dict(_flat(b))
    assert fa.keys() == fb.keys()
    for key, va in fa.items():
        vb = fb[key]
        if isinstance(va, torch.Tensor):
            assert torch.equal(va, vb), key
        else:
            assert va == vb, key


@pytest.mark.parametrize("algorithm", LEARNERS)
def test_resume_equals_uninterrupted_bit_for_bit(algorithm):
    spec = spec_for(algorithm)
    cfg = smoke(buffer_size=50)  # small buffer: the pointer wraps before the save
    env_a = RandomEnv(spec, 3, seed=7)
    uninterrupted = make_learner(algorithm, spec, cfg, seed=11)
    _, carry = run_steps(uninterrupted, env_a, 25)
    buffer = io.BytesIO()
    torch.save(uninterrupted.state_dict(), buffer)
    env_state = env_a.rng.bit_generator.state
    run_steps(uninterrupted, env_a, 15, carry)

    resumed = make_learner(algorithm, spec, cfg, seed=999)  # seed is overwritten by the load
    buffer.seek(0)
    resumed.load_state_dict(torch.load(buffer, weights_only=True))
    env_b = RandomEnv(spec, 3, seed=0)
    env_b.rng.bit_generator.state = env_state
    run_steps(resumed, env_b, 15, carry)

    assert_states_equal(uninterrupted.state_dict(), resumed.state_dict())
    obs, state = env_a.observe()
    np.testing.assert_array_equal(
        uninterrupted.act(obs, state, True), resumed.act(obs, state, True)
    )


def test_load_rejects_a_checkpoint_of_another_learner():
    learner = make_learner("ma_sd3", MA_SPEC, smoke(), seed=0)
    with pytest.raises(UserInputError, match="checkpoint: algorithm"):
        learner.load_state_dict(make_learner("ma_td3", MA_SPEC, smoke(), seed=0).state_dict())
    with pytest.raises(UserInputError, match="checkpoint: config"):
        learner.load_state_dict(
            make_learner("ma_sd3", MA_SPEC, smoke(gamma=0.5), seed=0).state_dict()
        )


def test_checkpoint_resumes_only_on_the_device_type_it_was_written_on():
    """Generator states (mt19937 on CPU, Philox on CUDA) and random streams differ by device:
    a checkpoint from another device type is a one-line error, not a failure deep inside
    Generator.set_state; a checkpoint from before the device was recorded counts as CPU."""
    learner = make_learner("ma_td3", MA_SPEC, smoke(), seed=0)
    state = make_learner("ma_td3", MA_SPEC, smoke(), seed=0).state_dict()
    assert state["device"] == "cpu"
    with pytest.raises(UserInputError, match="checkpoint: device is 'cuda', this learner has"):
        learner.load_state_dict({**state, "device": "cuda"})
    learner.load_state_dict({k: v for k, v in state.items() if k != "device"})


# ---------------------------------------------------------------- storage
def test_store_layout_and_active_mask():
    learner = make_learner("ma_ddpg", MA_SPEC, smoke(), seed=0)
    t = random_transitions(MA_SPEC, 5, seed=0)
    active = np.array([True, False, True, True, False])
    learner.store(**t, active=active)
    d = learner.replay.data
    assert learner.replay.size == 3
    np.testing.assert_array_equal(d["obs"][:3].numpy(), t["obs"][active])
    np.testing.assert_array_equal(d["rewards"][:3].numpy(), t["rewards"][active])
    np.testing.assert_array_equal(d["done"][:3].numpy(), t["done"][active].astype(np.float32))
    with pytest.raises(ValueError, match=r"actions: expected shape \(5, 3, 7\)"):
        learner.store(**{**t, "actions": t["actions"][:, :, :3]})


def test_sd3_joint_stores_state_joint_action_and_team_reward():
    learner = make_learner("sd3_joint", MA_SPEC, smoke(), seed=0)
    t = random_transitions(MA_SPEC, 4, seed=0)
    learner.store(**t)
    d = learner.replay.data
    np.testing.assert_array_equal(d["obs"][:4, 0].numpy(), t["state"])
    np.testing.assert_array_equal(d["actions"][:4, 0].numpy(), t["actions"].reshape(4, 21))
    np.testing.assert_allclose(d["rewards"][:4, 0].numpy(), t["rewards"].sum(axis=1), rtol=1e-6)


def test_replay_wraps_and_samples_the_filled_part_uniformly():
    buf = ReplayBuffer(2, 10, 1, 1, 1, 1)  # 2 seeds, 10 rows each
    for start in (0, 6, 12):
        v = torch.arange(start, start + 6, dtype=torch.float32)
        v = torch.stack((v, -v))  # seed 1 stores the negatives
        fields = dict(
            obs=v.view(2, 6, 1, 1),
            state=v.view(2, 6, 1),
            actions=v.view(2, 6, 1, 1),
            rewards=v.view(2, 6, 1),
            next_obs=v.view(2, 6, 1, 1),
            next_state=v.view(2, 6, 1),
            done=torch.zeros(2, 6),
        )
        active = np.ones((2, 6), dtype=bool)
        active[1, :3] = start != 12  # seed 1 keeps only 3 of the last 6
        buf.add(fields, active)
    assert list(buf.size) == [10, 10] and list(buf.pointer) == [8, 5]
    assert list(buf.total_added) == [18, 15]
    assert sorted(buf.data["state"][0, :, 0].tolist()) == list(range(8, 18))  # newest 10 kept
    assert sorted(-buf.data["state"][1, :, 0]) == [5, 6, 7, 8, 9, 10, 11, 15, 16, 17]
    idx = buf.sample_indices(0, (20_000,), torch.Generator().manual_seed(0))
    counts = torch.bincount(idx, minlength=10)
    assert idx.min() >= 0 and idx.max() <= 9 and counts.min() > 1800 and counts.max() < 2200
    big = {k: torch.cat([v] * 3, dim=1) for k, v in fields.items()}  # 18 rows > capacity 10
    buf.add(big)
    assert list(buf.total_added) == [36, 33] and list(buf.pointer) == [8, 5]
    newest = ([12.0, 13, 14, 15, 16, 17] * 3)[-10:]  # only the newest `capacity` rows survive
    assert sorted(buf.data["state"][0, :, 0].tolist()) == sorted(newest)


# ---------------------------------------------------------------- divergence and errors
@pytest.mark.parametrize("algorithm", ["ma_sd3", "ma_td3", "ma_ddpg", "sd3_joint"])
def test_nan_reward_raises_divergence_error_naming_step_and_quantity(algorithm):
    learner = make_learner(algorithm, MA_SPEC, smoke(warmup_steps=0), seed=0)
    t = random_transitions(MA_SPEC, 8, seed=0)
    t["rewards"][:] = np.nan
    learner.store(**t)
    with pytest.raises(
        DivergenceError, match=r"(critic1_loss|critic_loss) is nan at learner step 1"
    ):
        learner.update()


def test_unknown_algorithm_and_bad_arguments_name_the_field():
    cfg = smoke()
    with pytest.raises(
        UserInputError, match="algorithm: unknown learner 'maddpg'; allowed: ma_sd3, ma_td3"
    ):
        make_learner("maddpg", MA_SPEC, cfg, 0)
    with pytest.raises(UserInputError, match="algorithm: td3 is single-agent"):
        make_learner("td3", MA_SPEC, cfg, 0)
    with pytest.raises(
        UserInputError, match="device: unknown device 'tpu'; allowed: cpu, cuda, auto"
    ):
        make_learner("ma_sd3", MA_SPEC, cfg, 0, device="tpu")
    with pytest.raises(UserInputError, match="seed"):
        make_learner("ma_sd3", MA_SPEC, cfg, -1)
    with pytest.raises(UserInputError, match="spec.obs_dim"):
        EnvSpec(2, 0, 3, 7)
    assert make_learner("ma_sd3", MA_SPEC, cfg, 0, device="auto").device.type in ("cpu", "cuda")


def test_algorithm_lists_match_the_contract():
    assert MULTI_AGENT_LEARNERS == ("ma_sd3", "ma_td3", "ma_ddpg", "sd3_joint", "ma_sd3_tp")
    assert SINGLE_AGENT_LEARNERS == ("sd3", "td3", "ddpg")
    assert ALGORITHMS[: len(LEARNERS)] == LEARNERS


def test_baseline_names_match_the_baselines_module():
    baselines = pytest.importorskip("uavsearch.baselines")
    assert ALGORITHMS[len(LEARNERS) :] == tuple(baselines.BASELINES)


# ---------------------------------------------------------------- config
def test_scales_and_overrides():
    quick, paper = LearnerConfig.from_scale("quick"), LearnerConfig.from_scale("paper")
    assert quick.hidden_sizes == (64, 64, 64) and quick.batch_size == 64
    assert paper.hidden_sizes == (256, 256, 128) and paper.softmax_samples == 50
    assert LearnerConfig.from_scale("smoke", softmax_beta=10.0).softmax_beta == 10.0
    assert LearnerConfig() == quick
    with pytest.raises(
        UserInputError, match="scale: unknown scale 'huge'; allowed: smoke, quick, paper"
    ):
        LearnerConfig.from_scale("huge")
    with pytest.raises(UserInputError, match="learner:gama: unknown field"):
        LearnerConfig.from_scale("quick", gama=0.9)
    with pytest.raises(UserInputError, match="learner:gamma"):
        LearnerConfig.from_scale("quick", gamma=1.5)
    with pytest.raises(UserInputError, match="learner:hidden_sizes"):
        LearnerConfig.from_scale("quick", hidden_sizes=())
    with pytest.raises(UserInputError, match="importance_sampling needs target_noise"):
        LearnerConfig.from_scale("quick", importance_sampling=True, target_noise=0.0)
    with pytest.raises(Exception, match="frozen"):
        quick.gamma = 0.5  # type: ignore[misc]


def test_update_flushes_denormals_only_inside_and_restores_them():
    learner = make_learner("ma_td3", MA_SPEC, smoke(warmup_steps=0), seed=0)
    learner.store(**random_transitions(MA_SPEC, 16, seed=0))
    assert learner.update()
    tiny = float(np.float64(1e-310))  # a float64 subnormal
    assert tiny * 1.0 != 0.0  # would be 0 if the flush-to-zero flag leaked out of update()


def test_recipes_set_the_levers_and_are_recorded():
    from uavsearch.agents import RECIPE_FIELDS, RECIPES

    paper = LearnerConfig.from_scale("quick")
    assert paper == LearnerConfig.from_scale("quick", recipe="paper")
    assert (paper.codec, paper.observation, paper.warmup) == ("landed", "paper", "uniform")
    assert (paper.actor_preact_penalty, paper.reward_scale) == (0.0, 1.0)
    v1 = LearnerConfig.from_scale("paper", recipe="v1")
    assert (v1.codec, v1.observation, v1.warmup) == ("unbiased", "egocentric", "local_offload")
    assert v1.actor_preact_penalty == 1e-3 and v1.hidden_sizes == (256, 256, 128)
    assert LearnerConfig.from_scale("quick", recipe="v1", codec="landed").codec == "landed"
    for name, preset in RECIPES.items():
        assert set(RECIPE_FIELDS) <= set(preset), name
    recorded = v1.to_dict()
    assert {k: recorded[k] for k in RECIPE_FIELDS} == RECIPES["v1"]
    with pytest.raises(
        UserInputError, match="recipe: unknown recipe 'v9'; allowed: paper, v1, v2, v3"
    ):
        LearnerConfig.from_scale("quick", recipe="v9")
    with pytest.raises(UserInputError, match="learner:reward_scale"):
        LearnerConfig.from_scale("quick", reward_scale=0.0)
    with pytest.raises(UserInputError, match="learner:actor_preact_penalty"):
        LearnerConfig.from_scale("quick", actor_preact_penalty=-1.0)
    with pytest.raises(UserInputError, match="learner:codec"):
        LearnerConfig.from_scale("quick", codec="fancy")
