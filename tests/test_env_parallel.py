"""PettingZoo ParallelEnv wrapper: API test, spaces, state, render, equivalence with the core."""

from __future__ import annotations

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test, parallel_seed_test

from uavsearch.config import ScenarioConfig
from uavsearch.env import BatchedSearchEnv, parallel_env
from uavsearch.errors import UserInputError


@pytest.mark.parametrize("preset", ["paper", "extended"])
def test_parallel_api(preset):
    parallel_api_test(parallel_env(preset=preset), num_cycles=300)


def test_parallel_seed():
    parallel_seed_test(lambda: parallel_env())


def test_a_non_integer_seed_is_refused():
    """reset(seed=1.5) ran seed 1's episode (int(1.5)) under another name."""
    env = parallel_env()
    for bad in (1.5, "3", True):
        with pytest.raises(UserInputError, match="seed: must be an integer"):
            env.reset(seed=bad)
    env.reset(seed=np.int64(3))  # numpy integers are integers


def test_spaces_and_state():
    env = parallel_env(pairs=3)
    obs, infos = env.reset(seed=0)
    assert env.possible_agents == ["pair_0", "pair_1", "pair_2"]
    assert set(obs) == set(env.agents) == set(infos)
    for agent in env.agents:
        assert env.observation_space(agent).contains(obs[agent])
        assert env.action_space(agent).shape == (7,)
        assert env.action_space(agent).low.min() == -1 and env.action_space(agent).high.max() == 1
    assert env.state().shape == env.state_space.shape == (101 + 12,)
    assert env.state_space.contains(env.state())


def test_matches_the_batched_core():
    cfg = ScenarioConfig()
    env = parallel_env(scenario=cfg)
    core = BatchedSearchEnv(cfg, 1)
    obs, _ = env.reset(seed=11)
    ref_obs, _ = core.reset([11])
    rng = np.random.default_rng(0)
    ret = 0.0
    while env.agents:
        a = rng.uniform(-1, 1, (1, 4, 7)).astype(np.float32)
        a[..., 2:4] = -1.0
        for i, agent in enumerate(env.agents):
            np.testing.assert_array_equal(obs[agent], ref_obs[0, i])
        obs, rew, term, trunc, _ = env.step({ag: a[0, i] for i, ag in enumerate(env.agents)})
        out = core.step(a)
        ref_obs = out.obs
        ret += sum(rew.values())
        np.testing.assert_array_equal(env.state(), out.state[0])
        assert all(v == bool(out.done[0]) for v in term.values()) and not any(trunc.values())
    assert ret == pytest.approx(float(core.episode_metrics()["episode_return"][0]), rel=1e-5)
    assert env.episode_metrics()["slots"] == core.episode_metrics()["slots"][0]
    with pytest.raises(RuntimeError):
        env.step({})


def test_render_rgb_array():
    env = parallel_env(render_mode="rgb_array")
    env.reset(seed=0)
    img = env.render()
    assert img.shape == (240, 240, 3) and img.dtype == np.uint8
    assert (img == [230, 30, 30]).all(-1).any()  # jammer
    assert (img == [0, 180, 0]).all(-1).sum() > 4 * 100  # four pairs
    env.step({a: np.zeros(7, np.float32) for a in env.agents})
    after = env.render()
    assert not np.array_equal(img, after)
    assert parallel_env().render() is None
    with pytest.raises(UserInputError, match="render_mode"):
        parallel_env(render_mode="human")


def test_overrides_are_validated():
    with pytest.raises(UserInputError, match="pairs"):
        parallel_env(pairs=9)


def test_wrong_action_length_and_missing_agents():
    env = parallel_env()
    env.reset(seed=0)
    with pytest.raises(UserInputError, match="actions: pair_0: expected 7 values"):
        env.step({"pair_0": np.zeros(5, np.float32)})
    # a missing agent is an error (it acted silently with the zero proxy); lists are accepted
    with pytest.raises(UserInputError, match="actions: no action for pair_0, pair_2, pair_3"):
        env.step({"pair_1": [0.0] * 7})
    obs, rew, term, _, _ = env.step({a: [0.0] * 7 for a in env.agents})
    assert set(obs) == set(rew) == set(term) == set(env.possible_agents)


def test_an_unknown_keyword_names_the_allowed_ones():
    with pytest.raises(UserInputError, match="colour: unknown keyword; allowed: preset, "):
        parallel_env(colour="red")
    with pytest.raises(UserInputError, match="did you mean 'pairs'"):
        parallel_env(pair=3)
    with pytest.raises(UserInputError, match="did you mean 'observation'"):
        parallel_env(observaton="sectors")  # the env's own keywords are matched too
    with pytest.raises(UserInputError, match="colour: unknown field; allowed: pairs, "):
        ScenarioConfig.from_preset(colour="red")  # ScenarioConfig's own error lists its fields


@pytest.mark.parametrize(
    ("update", "message"),
    [
        ({"detection_accuracy": 1.5}, r"detection_accuracy: must be in \(0, 1\), got 1.5"),
        ({"pairs": 9}, "pairs: must be in 1..6"),
        ({"jammer_power_w": -1.0}, "jammer_power_w: must be >= 0"),
        ({"pairs": "x"}, "pairs: must be a valid integer"),
    ],
)
def test_a_scenario_is_checked_again_by_the_env(update, message):
    """``model_copy(update=...)`` (what the keyword error suggests) skips pydantic's checks: the
    env validates the scenario it is given (1.5 was simulated silently, 9 pairs failed in numpy)."""
    scenario = ScenarioConfig.from_preset("paper").model_copy(update=update)
    with pytest.raises(UserInputError, match=message):
        parallel_env(scenario=scenario)
    with pytest.raises(UserInputError, match=message):
        BatchedSearchEnv(scenario, 2)
    with pytest.raises(UserInputError, match="scenario: must be a ScenarioConfig"):
        BatchedSearchEnv({"pairs": 3}, 1)  # type: ignore[arg-type]


def test_unseeded_resets_follow_the_last_seed():
    def first_obs_after(seed):
        env = parallel_env()
        env.reset(seed=seed)
        fading = []
        for _ in range(3):
            env.reset()
            fading.append(env.core._fgv[0].tolist())
        return fading

    a, b = first_obs_after(7), first_obs_after(7)
    assert a == b  # deterministic
    assert a[0] != a[1] != a[2]  # distinct episodes
    assert first_obs_after(8) != a


def test_options_reach_the_core_and_pass_the_api_test():
    env = parallel_env(codec="unbiased", observation="egocentric")
    assert env.core.codec.name == "unbiased" and env.core.obs_dim == 130
    assert env.observation_space("pair_0").shape == (130,)
    parallel_api_test(env, num_cycles=100)
    cfg = ScenarioConfig()
    env = parallel_env(scenario=cfg, codec="unbiased", observation="egocentric")
    core = BatchedSearchEnv(cfg, 1, codec="unbiased", observation="egocentric")
    obs, _ = env.reset(seed=4)
    ref, _ = core.reset([4])
    rng = np.random.default_rng(1)
    while env.agents:
        a = rng.uniform(-1, 1, (1, 4, 7)).astype(np.float32)
        for i, agent in enumerate(env.agents):
            np.testing.assert_array_equal(obs[agent], ref[0, i])
        obs, _, _, _, infos = env.step({ag: a[0, i] for i, ag in enumerate(env.agents)})
        out = core.step(a)
        ref = out.obs
        assert [infos[f"pair_{i}"]["direction"] for i in range(4)] == out.info["direction"][
            0
        ].tolist()


def test_the_slot_cap_is_a_truncation_not_a_termination():
    env = parallel_env(max_slots=3, fading="mean", jammer="off")
    env.reset(seed=0)
    local = np.array([-1, -1, -1, -1, 1, 0, 0], np.float32)  # compute locally, head east
    for step in range(3):
        _, _, term, trunc, _ = env.step({a: local for a in env.agents})
        assert not any(term.values())
        assert all(trunc.values()) == (step == 2)
    assert not env.agents
    # an episode that runs out of time terminates instead
    env = parallel_env(fading="mean", jammer="off")
    env.reset(seed=0)
    while env.agents:
        _, _, term, trunc, _ = env.step({a: local for a in env.agents})
    assert all(term.values()) and not any(trunc.values())
