"""Baselines and the analytic bound (env_model §5 tables, §8 sanity numbers)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uavsearch.baselines import (
    BASELINES,
    STRAIGHT_MOVE_S,
    make_policy,
    min_slot_length_s,
    sweep_cycles,
    tight_lower_bound,
    uncertainty_lower_bound,
)
from uavsearch.config import ScenarioConfig
from uavsearch.env import BatchedSearchEnv, simulate
from uavsearch.errors import UserInputError

# env_model §5, K = 4, V = 720: rho -> (A sum, B sum)
TABLE_RHO = {
    0.3: (7.741, 0.609),
    0.4: (2.575, 6.83e-2),
    0.5: (0.7031, 5.19e-3),
    0.6: (0.1442, 2.23e-4),
    0.7: (1.881e-2, 3.91e-6),
    0.8: (1.075e-3, 1.32e-8),
    0.9: (8.20e-6, 8.0e-13),
}
TABLE_PAIRS = {
    1: (20.80, 5.248),
    2: (4.096, 0.2032),
    3: (0.7782, 6.96e-3),
    4: (0.1442, 2.23e-4),
    5: (2.621e-2, 6.87e-6),
    6: (5.453e-3, 3.61e-7),
}
TABLE_SLOT = {
    1.333: 1.44e-3,
    1.6: 4.10e-3,
    1.886: 9.75e-3,
    2.0: 1.33e-2,
    2.5: 3.17e-2,
    3.0: 5.63e-2,
    4.0: 0.122,
}


@pytest.mark.parametrize(("rho", "sums"), TABLE_RHO.items())
def test_bound_accuracy_table(rho, sums):
    assert uncertainty_lower_bound(4, rho) == pytest.approx(sums[0] / 100, rel=2e-3)
    assert uncertainty_lower_bound(4, rho, joint_detection=False) == pytest.approx(
        sums[1] / 100, rel=1e-2
    )


@pytest.mark.parametrize(("pairs", "sums"), TABLE_PAIRS.items())
def test_bound_pairs_table(pairs, sums):
    assert uncertainty_lower_bound(pairs, 0.6) == pytest.approx(sums[0] / 100, rel=2e-3)
    assert uncertainty_lower_bound(pairs, 0.6, joint_detection=False) == pytest.approx(
        sums[1] / 100, rel=1e-2
    )


@pytest.mark.parametrize(("slot", "mean_u"), TABLE_SLOT.items())
def test_bound_mean_slot_table(slot, mean_u):
    assert uncertainty_lower_bound(4, 0.6, mean_slot_s=slot) == pytest.approx(mean_u, rel=5e-3)


def test_bound_exact_formula_and_monotonicity():
    # V = 720, m = 7, r = 20: (80 * 0.4^7 + 20 * 0.4^8) / 100
    assert uncertainty_lower_bound(4, 0.6) == pytest.approx(
        (80 * 0.4**7 + 20 * 0.4**8) / 100, rel=1e-12
    )
    assert uncertainty_lower_bound(4, 0.6, mean_slot_s=1.0) == uncertainty_lower_bound(4, 0.6)
    values = [uncertainty_lower_bound(k, 0.6) for k in range(1, 7)]
    assert all(a > b for a, b in zip(values, values[1:], strict=False))


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"pairs": 0}, "pairs"),
        ({"pairs": 7}, "pairs"),
        ({"pairs": 99}, "pairs"),
        ({"pairs": 2.0}, "pairs"),
        ({"pairs": True}, "pairs"),
        ({"detection_accuracy": 1.2}, "detection_accuracy"),
        ({"detection_accuracy": 0.0}, "detection_accuracy"),
        ({"detection_accuracy": 1.0}, "detection_accuracy"),
        ({"detection_accuracy": math.nan}, "detection_accuracy"),
        ({"mean_slot_s": 0.0}, "mean_slot_s"),
        ({"mean_slot_s": -2.0}, "mean_slot_s"),
        ({"mean_slot_s": math.nan}, "mean_slot_s"),
        ({"mean_slot_s": math.inf}, "mean_slot_s"),
        ({"mission_time_s": -1.0}, "mission_time_s"),
        ({"mission_time_s": 0.0}, "mission_time_s"),
        ({"mission_time_s": math.inf}, "mission_time_s"),
        ({"mission_time_s": math.nan}, "mission_time_s"),
        ({"cells": 0}, "cells"),
        ({"max_slots": 0}, "max_slots"),
    ],
)
def test_bound_errors(kwargs, field):
    args = {"pairs": 4, "detection_accuracy": 0.6, **kwargs}
    with pytest.raises(UserInputError) as info:
        uncertainty_lower_bound(**args)
    assert info.value.field == field
    assert "must be" in str(info.value)  # the message names the allowed range


def test_bound_uses_the_mission_time_without_a_slot_length():
    # T = 120 s: 90 straight slots, V = 360 = K = 2 at 240 s (the §5 table's 4.096 / 100)
    assert uncertainty_lower_bound(4, 0.6, mission_time_s=120.0) == pytest.approx(
        (40 * 0.4**3 + 60 * 0.4**4) / 100, rel=1e-12
    )
    assert uncertainty_lower_bound(4, 0.6, mission_time_s=120.0) == uncertainty_lower_bound(
        4, 0.6, mission_time_s=120.0, mean_slot_s=STRAIGHT_MOVE_S
    )
    assert uncertainty_lower_bound(4, 0.6, mission_time_s=120.0) > uncertainty_lower_bound(4, 0.6)
    # the max_slots cap still binds for long missions
    assert uncertainty_lower_bound(4, 0.6, mission_time_s=480.0) == uncertainty_lower_bound(4, 0.6)
    assert pytest.approx(20 / 15) == STRAIGHT_MOVE_S


# --- the minimum slot length and the tight bound ------------------------------------------
def test_min_slot_length_by_hand_at_the_defaults():
    cfg = ScenarioConfig()
    # best UAV link: above the GBS (its cell centre), H_min = 50 m -> d = 25 m, P_LoS = 1
    fs = 4 * math.pi * 2e9 / 3e8
    h = 10 ** (-1 / 10) / (fs * 25.0) ** 2
    rate = 1e6 * math.log2(1 + 0.1 * h / 1e-14)
    assert rate == pytest.approx(20.79e6, rel=1e-3)
    # K = 4: all 8 devices offload, 4 per GBS (GVs computing locally would take 0.5 s)
    four = 3e6 / (rate / 4 + 1e9 / 1000)
    assert four == pytest.approx(0.4841, abs=1e-4) and four < 0.5
    assert min_slot_length_s(cfg) == pytest.approx(20 / 15 + four, rel=1e-12)
    # one live UAV: alone on a GBS, the GVs on the other
    assert min_slot_length_s(cfg, 1) == pytest.approx(20 / 15 + 3e6 / (rate + 1e6), rel=1e-12)
    assert min_slot_length_s(cfg, 0) == pytest.approx(20 / 15)  # unbounded GV fading
    # fading "mean": the GV link is bounded too (d = 25 m, g = 1)
    mean = cfg.model_copy(update={"fading": "mean"})
    rate_v = 1e6 * math.log2(1 + 0.2 * 1e-6 * 25.0**-3 / 1e-14)
    assert min_slot_length_s(mean, 0) == pytest.approx(20 / 15 + 1e6 / (rate_v / 2 + 2e6))
    # K = 6: 12 devices on 2 GBSs cost more than the GVs' 0.5 s of local computing
    assert min_slot_length_s(ScenarioConfig(pairs=6)) == pytest.approx(20 / 15 + 0.5)
    slots = [min_slot_length_s(cfg, j) for j in range(5)]
    assert slots == sorted(slots)
    with pytest.raises(UserInputError, match="uavs_alive"):
        min_slot_length_s(cfg, 5)


def test_tight_bound_at_the_defaults():
    cfg = ScenarioConfig()
    x = 240 * 4 * -math.log(0.4) / min_slot_length_s(cfg)  # all UAVs alive is the best rate
    assert tight_lower_bound(cfg) == pytest.approx(math.exp(-x / 100), rel=1e-12)
    assert tight_lower_bound(cfg) == pytest.approx(7.907e-3, rel=1e-3)
    assert tight_lower_bound(cfg) > 5 * uncertainty_lower_bound(4, 0.6)
    # the integer spread over floor(240 / 1.817) = 132 slots is higher (all UAVs flying)
    assert uncertainty_lower_bound(4, 0.6, mean_slot_s=min_slot_length_s(cfg)) == pytest.approx(
        (72 * 0.4**5 + 28 * 0.4**6) / 100
    )


SCENARIOS = [
    ("paper", {}),
    ("extended", {}),
    ("paper", {"pairs": 1}),
    ("paper", {"pairs": 2, "detection_accuracy": 0.9}),
    ("paper", {"pairs": 6, "detection_accuracy": 0.3}),
    ("paper", {"fading": "mean", "jammer": "off"}),
    ("paper", {"battery_j": 8000.0, "jammer": "off"}),  # UAVs die early: GV-only slots
    ("extended", {"jammer": "off", "mission_time_s": 120.0}),
]


@pytest.mark.parametrize(("preset", "overrides"), SCENARIOS)
def test_no_baseline_episode_goes_below_the_tight_bound(preset, overrides):
    cfg = ScenarioConfig.from_preset(preset, **overrides)
    tight = tight_lower_bound(cfg)
    zero_delay = uncertainty_lower_bound(
        cfg.pairs, cfg.detection_accuracy, mission_time_s=cfg.mission_time_s
    )
    assert tight >= zero_delay
    shortest = min_slot_length_s(cfg, 0)
    for name in BASELINES:
        env = BatchedSearchEnv(cfg, 6)
        policy = make_policy(name, env, 0)
        seeds = list(range(6))
        env.reset(seeds)
        policy.reset(seeds)
        while not env.done.all():
            out = env.step(policy.act(env))
            done_slots = out.info["completed"]
            assert (out.info["slot_s"][done_slots] >= shortest - 1e-9).all()
        final = env.episode_metrics()["avg_uncertainty"]
        assert (final >= tight).all(), (name, final.min(), tight)


def test_unknown_policy():
    env = BatchedSearchEnv(ScenarioConfig(), 1)
    with pytest.raises(
        UserInputError, match="policy: must be one of random, lawnmower, greedy, greedy_local"
    ):
        make_policy("smart", env, 0)
    assert BASELINES == ("random", "lawnmower", "greedy", "greedy_local")


@pytest.mark.parametrize("pairs", range(1, 7))
def test_lawnmower_tours_are_straight_closed_and_cover_the_grid(pairs):
    cfg = ScenarioConfig(pairs=pairs)
    starts = np.asarray(cfg.start_cells) - 1
    tours = sweep_cycles(10, starts)
    covered = set()
    for tour in tours:
        closed = [*tour, tour[0]]
        for a, b in zip(closed, closed[1:], strict=False):
            assert abs(a[0] - b[0]) + abs(a[1] - b[1]) == 1  # one straight move
        covered |= set(tour)
    assert covered == {(x, y) for x in range(10) for y in range(10)}
    assert sum(len(set(t)) for t in tours) == 100  # disjoint regions


@pytest.mark.parametrize("codec", ["landed", "unbiased"])
def test_policies_give_valid_proxies_and_greedy_avoids_collisions(codec):
    cfg = ScenarioConfig()
    for name in BASELINES:
        env = BatchedSearchEnv(cfg, 3, codec=codec)
        policy = make_policy(name, env, 0)
        env.reset([0, 1, 2])
        policy.reset([0, 1, 2])
        while not env.done.all():
            a = policy.act(env)
            assert a.shape == (3, 4, 7) and (np.abs(a) <= 1).all()
            env.step(a)
            if name.startswith("greedy"):
                flat = env.cells[..., 1] * 10 + env.cells[..., 0]
                for row in flat:
                    assert len(set(row.tolist())) == 4


def _mean_metrics(policy, cfg, seeds=(0, 1, 2)):
    rows = [simulate(policy, cfg, s) for s in seeds]
    return {k: float(np.mean([r[k] for r in rows])) for k in rows[0]}


@pytest.mark.parametrize("preset", ["paper", "extended"])
def test_heuristics_beat_random_and_respect_the_bound(preset):
    cfg = ScenarioConfig.from_preset(preset)
    rnd = _mean_metrics("random", cfg)
    bound = uncertainty_lower_bound(cfg.pairs, cfg.detection_accuracy)
    for name in ("lawnmower", "greedy"):
        m = _mean_metrics(name, cfg)
        assert m["avg_uncertainty"] < 0.5 * rnd["avg_uncertainty"]
        assert m["slots"] > 3 * rnd["slots"]
        assert m["avg_uncertainty"] >= bound
        slot_bound = uncertainty_lower_bound(
            cfg.pairs, cfg.detection_accuracy, mean_slot_s=m["mean_slot_duration_s"]
        )
        assert m["avg_uncertainty"] >= slot_bound


def test_lawnmower_matches_env_model_section_8():
    """§8: quadrant snake, fixed 75 m, best SINR, lambda*, block CSI: 97 slots / 0.050 with the
    jammer, 123 / 0.023 without, 103 / 0.042 without fading."""
    cases = [
        (dict(fading="block_csi"), 97, 0.050),
        (dict(fading="block_csi", jammer="off"), 123, 0.023),
        (dict(fading="mean"), 103, 0.042),
    ]
    for overrides, slots, mean_u in cases:
        m = _mean_metrics("lawnmower", ScenarioConfig.from_preset("paper", **overrides))
        assert abs(m["slots"] - slots) <= 4
        assert m["avg_uncertainty"] == pytest.approx(mean_u, rel=0.15)


def test_random_policy_is_seeded():
    cfg = ScenarioConfig()
    assert simulate("random", cfg, 3) == simulate("random", cfg, 3)
    env = BatchedSearchEnv(cfg, 1)
    a, b = make_policy("random", env, 0), make_policy("random", env, 1)
    a.reset([0])
    b.reset([0])
    assert not np.array_equal(a.act(env), b.act(env))


def test_greedy_local_keeps_the_gv_local_and_beats_greedy():
    cfg = ScenarioConfig()
    local = _mean_metrics("greedy_local", cfg)
    greedy = _mean_metrics("greedy", cfg)
    assert local["mean_offload_gv"] == 0.0 and local["mean_offload_uav"] > 0.5
    assert local["avg_uncertainty"] < 0.2 * greedy["avg_uncertainty"]
    assert local["slots"] > 2 * greedy["slots"]
    # its UAV proxies are lambda* from the expected SINR, counting the transmitting UAVs only
    env = BatchedSearchEnv(cfg, 1)
    env.reset([0])
    a = make_policy("greedy_local", env, 0).act(env)
    assert (a[..., 3] == -1.0).all() and (a[..., 2] > -1.0).all()


@pytest.mark.parametrize("name", ["lawnmower", "greedy", "greedy_local"])
def test_baselines_act_alike_under_either_codec(name):
    cfg = ScenarioConfig()
    for seed in (0, 1):
        landed = simulate(name, cfg, seed)
        unbiased = simulate(name, cfg, seed, codec="unbiased")
        assert landed["slots"] == unbiased["slots"]
        assert landed["avg_uncertainty"] == pytest.approx(unbiased["avg_uncertainty"], rel=1e-9)
        assert landed["mean_offload_uav"] == pytest.approx(unbiased["mean_offload_uav"], rel=1e-9)


def test_deterministic_baselines_ignore_the_run_seed():
    """Issue 10 item 7: the run seed does not change what a heuristic evaluates; only the env
    seeds (the fading) do. So n run seeds of one heuristic are one evaluation, not n."""
    cfg = ScenarioConfig()
    for name in ("lawnmower", "greedy", "greedy_local"):
        results = []
        for run_seed in (0, 1, 2):
            env = BatchedSearchEnv(cfg, 2)
            policy = make_policy(name, env, run_seed)
            env.reset([1_000_000, 1_000_001])
            policy.reset([1_000_000, 1_000_001])
            while not env.done.all():
                env.step(policy.act(env))
            results.append(env.episode_metrics()["avg_uncertainty"])
        assert all(np.array_equal(results[0], r) for r in results[1:])
    assert simulate("greedy", cfg, 0) != simulate("greedy", cfg, 1)  # env seeds do matter
