"""Baselines and the analytic bound (env_model §5 tables, §8 sanity numbers)."""

from __future__ import annotations

import numpy as np
import pytest

from uavsearch.baselines import (
    BASELINES,
    make_policy,
    sweep_cycles,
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
        ({"detection_accuracy": 1.2}, "detection_accuracy"),
        ({"mean_slot_s": 0.0}, "mean_slot_s"),
        ({"mission_time_s": -1.0}, "mission_time_s"),
    ],
)
def test_bound_errors(kwargs, field):
    args = {"pairs": 4, "detection_accuracy": 0.6, **kwargs}
    with pytest.raises(UserInputError) as info:
        uncertainty_lower_bound(**args)
    assert info.value.field == field


def test_unknown_policy():
    env = BatchedSearchEnv(ScenarioConfig(), 1)
    with pytest.raises(UserInputError, match="policy: must be one of random, lawnmower, greedy"):
        make_policy("smart", env, 0)
    assert BASELINES == ("random", "lawnmower", "greedy")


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


def test_policies_give_valid_proxies_and_greedy_avoids_collisions():
    cfg = ScenarioConfig()
    for name in BASELINES:
        env = BatchedSearchEnv(cfg, 3)
        policy = make_policy(name, env, 0)
        env.reset([0, 1, 2])
        policy.reset([0, 1, 2])
        while not env.done.all():
            a = policy.act(env)
            assert a.shape == (3, 4, 7) and (np.abs(a) <= 1).all()
            env.step(a)
            if name == "greedy":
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
