"""Batched core: hand-computed slots, complete-or-discard, co-location, battery, invariants."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from uavsearch.config import ScenarioConfig
from uavsearch.env import BatchedSearchEnv, codec
from uavsearch.env.core import FastSingleEnv
from uavsearch.errors import UserInputError

PAPER = ScenarioConfig()
QUIET = ScenarioConfig.from_preset("paper", fading="mean", jammer="off")
STRAIGHT = 20 / 15
E, W = 2, 6  # direction indices


def _actions(directions, lam_u=-1.0, lam_v=-1.0, gbs_u=-1.0, gbs_v=-1.0, u_z=0.0, b=1):
    k = len(directions)
    a = np.zeros((b, k, 7))
    a[..., 0], a[..., 1], a[..., 2], a[..., 3], a[..., 6] = gbs_u, gbs_v, lam_u, lam_v, u_z
    a[..., 4:6] = codec.encode_direction(np.asarray(directions))
    return a


# --- config -------------------------------------------------------------------------------
def test_config_presets_hash_and_dict():
    paper, ext = ScenarioConfig.from_preset("paper"), ScenarioConfig.from_preset("extended")
    assert paper == ScenarioConfig()
    assert (paper.fading, paper.sensing, paper.observe_interference) == ("blind", "S0", False)
    assert (ext.fading, ext.sensing, ext.observe_interference) == ("block_csi", "S1", True)
    assert ext.altitude_accuracy_loss == 0.1
    assert len(paper.config_hash()) == 16 and paper.config_hash() != ext.config_hash()
    assert paper.config_hash() == ScenarioConfig(pairs=4).config_hash()
    assert ScenarioConfig(**paper.to_dict()) == paper
    assert paper.start_cells == ((1, 1), (10, 10), (1, 10), (10, 1))


@pytest.mark.parametrize(
    ("overrides", "field", "fragment"),
    [
        ({"detection_accuracy": 1.0}, "detection_accuracy", "(0, 1)"),
        ({"detection_accuracy": 0.0}, "detection_accuracy", "(0, 1)"),
        ({"pairs": 0}, "pairs", "1..6"),
        ({"pairs": 7}, "pairs", "6 defined start cells"),
        ({"jammer_power_w": -0.1}, "jammer_power_w", ">= 0"),
        ({"altitude_min_m": 120.0}, "altitude_min_m", "altitude_max_m"),
        ({"altitude_min_m": 20.0, "initial_altitude_m": 50.0}, "altitude_min_m", "gbs_height_m"),
        ({"fading": "rician"}, "fading", ""),
        ({"nonsense": 1}, "nonsense", "unknown field"),
    ],
)
def test_config_errors_name_the_field(overrides, field, fragment):
    with pytest.raises(UserInputError) as info:
        ScenarioConfig.from_preset("paper", **overrides)
    assert info.value.field == field
    assert fragment in info.value.message


def test_unknown_preset():
    with pytest.raises(UserInputError, match="preset: must be one of paper, extended"):
        ScenarioConfig.from_preset("fancy")


# --- shapes -------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("preset", "overrides", "obs_dim", "state_dim"),
    [
        ("paper", {}, 105, 117),
        ("extended", {}, 105 + 2 + 2, 117 + 2 + 2 + 8),
        ("paper", {"observe_other_pairs": True, "pairs": 3}, 105 + 6, 101 + 12),
    ],
)
def test_dimensions(preset, overrides, obs_dim, state_dim):
    env = BatchedSearchEnv(ScenarioConfig.from_preset(preset, **overrides), 2)
    obs, state = env.reset([0, 1])
    k = env.n_agents
    assert (env.obs_dim, env.state_dim, env.action_dim) == (obs_dim, state_dim, 7)
    assert obs.shape == (2, k, obs_dim) and obs.dtype == np.float32
    assert state.shape == (2, state_dim) and state.dtype == np.float32
    assert (obs >= 0).all() and (obs <= 1).all() and (state >= 0).all() and (state <= 1).all()
    step = env.step(np.zeros((2, k, 7)))
    assert step.rewards.shape == (2, k) and step.done.shape == (2,)


def test_reset_observation_layout():
    env = BatchedSearchEnv(PAPER, 1)
    obs, state = env.reset([0])
    o = obs[0, 1]  # pair 1 starts at cell (10, 10) -> centre (190, 190) m
    assert (o[:100] == 1).all()
    np.testing.assert_allclose(o[100:105], [1.0, 0.95, 0.95, 0.5, 0.0], atol=1e-7)
    np.testing.assert_allclose(
        state[0, 101:104], [0.05, 0.05, 0.5], atol=1e-7
    )  # pair 0 at (10, 10) m


# --- hand-computed slots ------------------------------------------------------------------
def test_first_slot_all_local_by_hand():
    env = BatchedSearchEnv(QUIET, 1)
    env.reset([0])
    out = env.step(_actions([E, W, E, W]))
    slot = STRAIGHT + 3.0  # move + max(T_loc_U = 3 s, T_loc_V = 0.5 s)
    np.testing.assert_allclose(out.info["slot_s"], [slot])
    np.testing.assert_allclose(out.rewards, np.full((1, 4), 0.6 - 0.05 * slot), rtol=1e-6)
    energy = 138.5348 * STRAIGHT + 168.4842 * 3.0 + 3.0  # cruise + hover + CPU (kappa f^2 D C)
    np.testing.assert_allclose(env.energy_j, np.full((1, 4), energy), rtol=1e-5)
    assert env.cells[0].tolist() == [[1, 0], [8, 9], [1, 9], [8, 0]]
    assert env.u[0, 0, 1] == pytest.approx(0.4) and env.u[0, 9, 8] == pytest.approx(0.4)
    assert env.u.sum() == pytest.approx(96 + 4 * 0.4)
    assert out.obs[0, 0, 100] == pytest.approx((240 - slot) / 240)


def _uav_rate_by_hand(x, y, h, gbs, eps, cfg=QUIET):
    dh = math.dist((x, y), gbs)
    dz = h - cfg.gbs_height_m
    theta = math.degrees(math.atan2(dz, dh))
    p_los = 1 / (1 + 9.61 * math.exp(-0.16 * (theta - 9.61)))
    excess_db = (1 - 20) * p_los + 20
    d = math.hypot(dh, dz)
    gain = 10 ** (-excess_db / 10) * (4 * math.pi * 2e9 * d / 3e8) ** -2
    return 1e6 / eps * math.log2(1 + 0.1 * gain / 1e-14)


def test_uav_offloading_slot_by_hand():
    env = BatchedSearchEnv(QUIET, 1)
    env.reset([0])
    out = env.step(_actions([E, W, E, W], lam_u=1.0, gbs_u=-1.0))  # all UAVs -> GBS 0, eps = 4
    positions = [(30, 10), (170, 190), (30, 190), (170, 10)]
    tr = [3e6 / _uav_rate_by_hand(x, y, 75.0, (90, 10), 4) for x, y in positions]
    slot = STRAIGHT + max(max(tr), 0.5)
    np.testing.assert_allclose(out.info["slot_s"], [slot], rtol=1e-10)
    energy = [138.5348 * STRAIGHT + 168.4842 * (slot - STRAIGHT) + 0.1 * t for t in tr]
    np.testing.assert_allclose(env.energy_j[0], energy, rtol=1e-5)


def test_gv_offloading_with_jammer_by_hand():
    cfg = ScenarioConfig.from_preset(
        "paper", fading="mean", jammer="static", jammer_start_m=(90.0, 10.0), pairs=1
    )
    env = BatchedSearchEnv(cfg, 1)
    env.reset([0])
    out = env.step(_actions([E], lam_v=1.0, gbs_v=-1.0))  # the GV -> GBS 0 (jammed), eps = 1
    jam = 0.15 * 1e-6 * 25.0**-3  # jammer right under GBS 0
    gain = 1e-6 * (60.0**2 + 25.0**2) ** -1.5  # GV at (30, 10) m
    tr = 1e6 / (1e6 * math.log2(1 + 0.2 * gain / (1e-14 + jam)))
    assert tr > 3.0
    np.testing.assert_allclose(out.info["slot_s"], [STRAIGHT + tr], rtol=1e-10)
    # four GVs on the jammed GBS share the band: far too slow, the slot is discarded
    env = BatchedSearchEnv(cfg.model_copy(update={"pairs": 4}), 1)
    env.reset([0])
    out = env.step(_actions([E, W, E, W], lam_v=1.0, gbs_v=-1.0))
    assert out.info["discarded"][0] and out.done[0]
    np.testing.assert_allclose(out.info["slot_s"], [240.0])
    np.testing.assert_allclose(out.rewards, np.full((1, 4), -0.05 * 240), rtol=1e-6)
    assert (env.u == 1).all() and env.slots[0] == 0


def test_lambda_below_minimum_is_local_and_not_a_connection():
    env = BatchedSearchEnv(QUIET, 1)
    env.reset([0])
    tiny = 2 * 0.0005 - 1  # lambda = 5e-4 < lambda_min
    out = env.step(_actions([E, W, E, W], lam_u=tiny, lam_v=tiny))
    np.testing.assert_allclose(out.info["slot_s"], [STRAIGHT + 3.0])


# --- search semantics ---------------------------------------------------------------------
def test_co_located_pairs_share_the_joint_reduction():
    env = BatchedSearchEnv(QUIET.model_copy(update={"pairs": 2}), 1)
    env.reset([0])
    env.cells[0] = [[4, 4], [6, 4]]
    out = env.step(_actions([E, W]))
    assert env.u[0, 4, 5] == pytest.approx(0.4 * 0.4)
    np.testing.assert_allclose(out.info["uncertainty_reduction"][0], [0.42, 0.42])
    slot = out.info["slot_s"][0]
    np.testing.assert_allclose(out.rewards[0], 0.42 - 0.05 * slot, rtol=1e-6)


def test_revisit_multiplies_again():
    env = BatchedSearchEnv(QUIET.model_copy(update={"pairs": 1}), 1)
    env.reset([0])
    env.step(_actions([E]))
    env.step(_actions([W]))
    out = env.step(_actions([E]))
    assert env.u[0, 0, 1] == pytest.approx(0.16)
    assert env.u[0, 0, 0] == pytest.approx(0.4)  # start cell searched only when re-entered
    assert out.info["uncertainty_reduction"][0, 0] == pytest.approx(0.6 * 0.4)


def test_exhausted_battery_gv_only_search():
    env = BatchedSearchEnv(QUIET, 1)
    env.reset([0])
    env.energy_j[0, 0] = QUIET.battery_j  # pair 0's UAV is empty at the start of the slot
    out = env.step(_actions([E, W, E, W], u_z=1.0, lam_u=1.0))
    red = out.info["uncertainty_reduction"][0]
    np.testing.assert_allclose(red, [0.3, 0.6, 0.6, 0.6])
    assert env.altitude_m[0, 0] == 75.0 and env.altitude_m[0, 1] > 75.0
    assert env.energy_j[0, 0] == QUIET.battery_j  # no more energy use
    assert not out.info["uav_alive"][0, 0]
    assert out.obs[0, 0, 103] == 0.0 and out.obs[0, 0, 104] == 1.0
    assert env.snapshot()["pairs_xyz"][0, 0, 2] == 0.0
    assert env.episode_metrics()["battery_depletions"][0] == 1


def test_complete_or_discard_sums_to_mission_time():
    env = BatchedSearchEnv(QUIET.model_copy(update={"battery_j": 1e9}), 1)
    env.reset([0])
    total, steps, rewards = 0.0, 0, None
    while not env.done[0]:
        left = env.time_left_s[0]
        out = env.step(_actions([E, W, E, W] if steps % 2 == 0 else [W, E, W, E]))
        total += out.info["slot_s"][0]
        steps += 1
        rewards = out.rewards
    slot = STRAIGHT + 3.0
    assert steps == math.floor(240 / slot) + 1  # the last slot does not fit and is discarded
    assert total == pytest.approx(240.0, abs=1e-9)
    assert out.info["discarded"][0]
    np.testing.assert_allclose(rewards, np.full((1, 4), -0.05 * left), rtol=1e-6)
    assert env.episode_metrics()["slots"][0] == steps - 1
    assert env.episode_metrics()["mean_slot_duration_s"][0] == pytest.approx(slot)
    # frozen afterwards
    before = env.u.copy()
    again = env.step(_actions([E, W, E, W]))
    assert (again.rewards == 0).all() and again.done[0] and (env.u == before).all()


def test_slot_cap():
    env = BatchedSearchEnv(QUIET.model_copy(update={"max_slots": 5}), 1)
    env.reset([0])
    for i in range(5):
        out = env.step(_actions([E, W, E, W] if i % 2 == 0 else [W, E, W, E]))
    assert out.done[0] and env.slots[0] == 5 and not out.info["discarded"][0]


def test_trajectory_only_actions_and_snapshot():
    env = BatchedSearchEnv(PAPER, 2)
    env.reset([0, 1])
    traj = np.zeros((2, 4, 3))
    traj[..., 0] = 1.0  # east
    full = env.trajectory_only_actions(traj)
    assert full.shape == (2, 4, 7)
    assert (full[..., 2:4] == 0).all()  # offloading 0.5
    # pair 0 moves to (1, 0): nearest GBS is GBS 0 (bottom); pair 2 to (1, 9): GBS 1 (top)
    assert codec.association(full[0, :, 0], 2).tolist() == [0, 1, 1, 0]
    snap = env.snapshot()
    assert snap["pairs_xyz"].shape == (2, 4, 3) and snap["jammer_xy"].shape == (2, 2)
    assert snap["uncertainty"].shape == (2, 10, 10)
    np.testing.assert_allclose(snap["pairs_xyz"][0, 1], [190, 190, 75])


def test_bad_inputs():
    with pytest.raises(UserInputError, match="batch_size"):
        BatchedSearchEnv(PAPER, 0)
    env = BatchedSearchEnv(PAPER, 2)
    with pytest.raises(UserInputError, match="seeds"):
        env.reset([0])
    env.reset([0, 1])
    with pytest.raises(UserInputError, match="actions"):
        env.step(np.zeros((2, 3, 7)))


def test_fading_modes():
    def first_slot(cfg, seed):
        env = BatchedSearchEnv(cfg, 1)
        env.reset([seed])
        return env.step(_actions([E, W, E, W], lam_v=0.0)).info["slot_s"][0]

    mean = PAPER.model_copy(update={"fading": "mean"})
    assert first_slot(mean, 0) == first_slot(mean, 1)
    assert first_slot(PAPER, 0) != first_slot(PAPER, 1)
    assert first_slot(PAPER, 3) == first_slot(PAPER, 3)
    # block_csi uses the same draws as blind and exposes them as 1 - exp(-g)
    block = PAPER.model_copy(update={"fading": "block_csi"})
    assert first_slot(block, 5) == first_slot(PAPER, 5)
    env = BatchedSearchEnv(block, 1)
    obs, _ = env.reset([5])
    g = env.observed_gv_fading()
    np.testing.assert_allclose(obs[0, :, -2:], 1 - np.exp(-g[0]), rtol=1e-6)


# --- invariants (hypothesis) --------------------------------------------------------------
def _policy_actions(rng, b, k, local_prob):
    a = rng.uniform(-1, 1, size=(b, k, 7))
    local = rng.random((b, k, 2)) < local_prob
    a[..., 2:4] = np.where(local, -1.0, a[..., 2:4])
    return a


def _run(cfg, seeds, action_seed, local_prob):
    env = BatchedSearchEnv(cfg, len(seeds))
    rng = np.random.default_rng(action_seed)
    out = [env.reset(seeds)]
    while not env.done.all():
        out.append(env.step(_policy_actions(rng, len(seeds), env.n_agents, local_prob)))
    return env, out


@settings(max_examples=12, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    action_seed=st.integers(0, 2**31 - 1),
    preset=st.sampled_from(["paper", "extended"]),
    pairs=st.integers(1, 6),
    local_prob=st.floats(0.5, 1.0),
)
def test_invariants_over_random_episodes(seed, action_seed, preset, pairs, local_prob):
    cfg = ScenarioConfig.from_preset(preset, pairs=pairs)
    env = BatchedSearchEnv(cfg, 2)
    rng = np.random.default_rng(action_seed)
    env.reset([seed, seed + 1])
    total = np.zeros(2)
    prev_u, prev_alt = env.u.copy(), env.altitude_m.copy()
    while not env.done.all():
        a = _policy_actions(rng, 2, pairs, local_prob)
        out = env.step(a)
        total += out.info["slot_s"]
        assert ((env.u >= 0) & (env.u <= 1)).all() and (env.u <= prev_u).all()
        assert ((env.cells >= 0) & (env.cells < 10)).all()
        assert ((env.altitude_m >= 50) & (env.altitude_m <= 100)).all()
        assert (np.abs(env.altitude_m - prev_alt) <= 10 * 20 * math.sqrt(2) / 15 + 1e-9).all()
        assert np.isfinite(out.rewards).all()
        assert (out.info["uncertainty_reduction"] >= 0).all()
        prev_u, prev_alt = env.u.copy(), env.altitude_m.copy()
    assert (env.slots <= cfg.max_slots).all()
    capped = env.slots == cfg.max_slots
    np.testing.assert_allclose(total[~capped], cfg.mission_time_s, atol=1e-6)


@settings(max_examples=6, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), preset=st.sampled_from(["paper", "extended"]))
def test_same_seed_same_episode(seed, preset):
    cfg = ScenarioConfig.from_preset(preset)
    env_a, out_a = _run(cfg, [seed], 7, 0.8)
    env_b, out_b = _run(cfg, [seed], 7, 0.8)
    assert len(out_a) == len(out_b)
    for ma, mb in zip(
        env_a.episode_metrics().values(), env_b.episode_metrics().values(), strict=True
    ):
        np.testing.assert_array_equal(ma, mb)


@settings(max_examples=6, deadline=None)
@given(
    seeds=st.lists(st.integers(0, 10**6), min_size=2, max_size=4),
    preset=st.sampled_from(["paper", "extended"]),
)
def test_batched_equals_separate_episodes(seeds, preset):
    cfg = ScenarioConfig.from_preset(preset)
    b, k = len(seeds), cfg.pairs
    rng = np.random.default_rng(123)
    actions = [_policy_actions(rng, b, k, 0.8) for _ in range(cfg.max_slots)]
    batched = BatchedSearchEnv(cfg, b)
    outs = [batched.reset(seeds)]
    for a in actions:
        if batched.done.all():
            break
        outs.append(batched.step(a))
    for i, seed in enumerate(seeds):
        single = BatchedSearchEnv(cfg, 1)
        obs, state = single.reset([seed])
        np.testing.assert_array_equal(obs[0], outs[0][0][i])
        np.testing.assert_array_equal(state[0], outs[0][1][i])
        for t, a in enumerate(actions):
            if single.done[0]:
                break
            one = single.step(a[i : i + 1])
            ref = outs[t + 1]
            np.testing.assert_array_equal(one.obs[0], ref.obs[i])
            np.testing.assert_array_equal(one.state[0], ref.state[i])
            np.testing.assert_array_equal(one.rewards[0], ref.rewards[i])
            assert one.done[0] == ref.done[i]
        for name, value in single.episode_metrics().items():
            np.testing.assert_array_equal(value[0], batched.episode_metrics()[name][i])


# --- B = 1 fast path ----------------------------------------------------------------------
@settings(max_examples=16, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    overrides=st.sampled_from(
        [
            ("paper", {}),
            ("extended", {}),
            ("paper", {"jammer": "static", "pairs": 6}),
            ("paper", {"fading": "mean", "pairs": 2, "battery_j": 4000.0}),
            ("extended", {"observe_other_pairs": True, "pairs": 3}),
            ("paper", {"jammer": "off", "sensing": "S1"}),
        ]
    ),
    local_prob=st.floats(0.5, 1.0),
    options=st.sampled_from(
        [
            {},
            {"codec": "unbiased"},
            {"observation": "egocentric"},
            {"codec": "unbiased", "observation": "egocentric"},
            {"codec": "ranked", "observation": "sectors"},
        ]
    ),
)
def test_fast_single_env_matches_the_batched_core(seed, overrides, local_prob, options):
    preset, kw = overrides
    cfg = ScenarioConfig.from_preset(preset, **kw)
    ref, fast = BatchedSearchEnv(cfg, 1, **options), FastSingleEnv(cfg, **options)
    for x, y in zip(ref.reset([seed]), fast.reset([seed]), strict=True):
        np.testing.assert_array_equal(x, y)
    rng = np.random.default_rng(seed)
    for _ in range(cfg.max_slots + 2):  # also steps after the end (frozen)
        a = _policy_actions(rng, 1, cfg.pairs, local_prob)
        r, f = ref.step(a), fast.step(a)
        np.testing.assert_array_equal(ref.cells, fast.cells)
        assert r.done[0] == f.done[0] and ref.slots[0] == fast.slots[0]
        np.testing.assert_allclose(f.obs, r.obs, rtol=1e-6, atol=1e-7)  # float32
        np.testing.assert_allclose(f.state, r.state, rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(f.rewards, r.rewards, rtol=1e-6, atol=1e-7)
        for key in ("slot_s", "uncertainty_reduction"):
            np.testing.assert_allclose(f.info[key], r.info[key], rtol=1e-12, atol=1e-15)
        for key in ("uav_alive", "direction", "truncated", "completed", "discarded"):
            np.testing.assert_array_equal(f.info[key], r.info[key], err_msg=key)
        np.testing.assert_allclose(fast.jammer_xy, ref.jammer_xy, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(fast.energy_j, ref.energy_j, rtol=1e-12)
        np.testing.assert_allclose(fast.u, ref.u, rtol=1e-12)
    for key, value in ref.episode_metrics().items():
        np.testing.assert_allclose(fast.episode_metrics()[key], value, rtol=1e-12)
    np.testing.assert_allclose(fast.snapshot()["pairs_xyz"], ref.snapshot()["pairs_xyz"])


def test_fast_single_env_bad_actions():
    fast = FastSingleEnv(PAPER)
    with pytest.raises(RuntimeError):
        fast.step(np.zeros((1, 4, 7)))
    fast.reset([0])
    with pytest.raises(UserInputError, match="actions"):
        fast.step(np.zeros((2, 4, 7)))


def test_batch_of_twenty_equals_separate_runs_through_both_step_paths():
    """Rows finish at different times, so the batch runs the masked path (>= 90 % running) and
    then the compacted path; both must reproduce the single-episode runs exactly."""
    cfg = PAPER
    b = 20
    rng = np.random.default_rng(5)
    actions = rng.uniform(-1, 1, size=(cfg.max_slots, b, cfg.pairs, 7))
    local = rng.random((cfg.max_slots, b, cfg.pairs, 2)) < np.linspace(0.5, 1.0, b)[:, None, None]
    actions[..., 2:4] = np.where(local, -1.0, actions[..., 2:4])
    batched = BatchedSearchEnv(cfg, b)
    batched.reset(list(range(b)))
    outs, running = [], []
    for a in actions:
        if batched.done.all():
            break
        running.append(int((~batched.done).sum()))
        outs.append(batched.step(a))
    assert any(b > r >= 0.9 * b for r in running) and any(0 < r < 0.9 * b for r in running)
    for i in range(b):
        single = BatchedSearchEnv(cfg, 1)
        single.reset([i])
        for t, a in enumerate(actions):
            if single.done[0]:
                break
            one = single.step(a[i : i + 1])
            np.testing.assert_array_equal(one.obs[0], outs[t].obs[i])
            np.testing.assert_array_equal(one.rewards[0], outs[t].rewards[i])
            for key, value in one.info.items():
                np.testing.assert_array_equal(value[0], outs[t].info[key][i])
        for name, value in single.episode_metrics().items():
            np.testing.assert_array_equal(value[0], batched.episode_metrics()[name][i])
