"""Greedy jammer (env_model §4): traffic-seeking move, tie rule, in-slot step length."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uavsearch.config import ScenarioConfig
from uavsearch.env import BatchedSearchEnv, codec, jammer

CFG = ScenarioConfig()
GBS = np.asarray(CFG.gbs_positions_m)
TAU = 20 / 15
STEP = 10 * TAU


def _move(start, device_gbs, load, associated=None, tau=TAU, signal=1e-12):
    d = len(device_gbs)
    device_gbs = np.asarray(device_gbs)[None]
    load = np.asarray(load, float)[None]
    sending = load > 0
    connections = np.stack([((device_gbs == q) & sending).sum(1) for q in range(2)], 1)
    associated = (
        np.stack([(device_gbs == q).sum(1) for q in range(2)], 1)
        if associated is None
        else np.asarray(associated)[None]
    )
    return jammer.greedy_move(
        np.asarray(start, float)[None],
        np.array([tau]),
        np.full((1, d), signal),
        device_gbs,
        load,
        connections,
        associated,
        CFG,
    )[0]


def test_seventeen_candidates_with_half_and_full_steps():
    cand = jammer.candidates(np.array([[100.0, 100.0]]), np.array([STEP]), 200.0)[0]
    assert cand.shape == (17, 2)
    dist = np.linalg.norm(cand - [100, 100], axis=1)
    np.testing.assert_allclose(np.sort(dist), [0] + [STEP / 2] * 8 + [STEP] * 8)
    clipped = jammer.candidates(np.array([[0.0, 0.0]]), np.array([STEP]), 200.0)[0]
    assert (clipped >= 0).all()


@pytest.mark.parametrize("target", [0, 1])
def test_moves_a_full_step_toward_the_gbs_carrying_traffic(target):
    start = np.array([100.0, 100.0])
    new = _move(start, [target] * 4 + [1 - target] * 4, [3e6] * 4 + [0.0] * 4)
    assert np.linalg.norm(new - start) == pytest.approx(STEP)
    before = np.linalg.norm(GBS[target] - start)
    after = np.linalg.norm(GBS[target] - new)
    assert after < before - 0.95 * STEP  # the best compass heading is within 22.5 deg


def test_heavier_traffic_wins():
    start = np.array([100.0, 100.0])
    new = _move(start, [0, 0, 1, 1], [3e6, 3e6, 1e5, 0.0])
    assert np.linalg.norm(GBS[0] - new) < np.linalg.norm(GBS[0] - start)


def test_objective_is_maximised():
    start = np.array([60.0, 50.0])
    new = _move(start, [0, 1, 0, 1], [1e6, 2e6, 3e5, 1e5])
    cand = jammer.candidates(start[None], np.array([STEP]), 200.0)[0]
    interference = jammer.interference_w(cand, GBS, CFG)
    sinr = 1e-12 / (CFG.noise_power_w + interference[:, [0, 1, 0, 1]])
    rate = 1e6 / 2 * np.log2(1 + sinr)
    objective = (np.array([1e6, 2e6, 3e5, 1e5]) / rate).sum(1)
    np.testing.assert_allclose(new, cand[objective.argmax()])


def test_tie_rule_most_associated_then_nearest_then_onto_the_gbs():
    start = np.array([0.0, 0.0])
    # nobody offloads; 3 devices associated with GBS 1 vs 1 with GBS 0 -> toward GBS 1
    new = _move(start, [1, 1, 1, 0], [0.0] * 4)
    direction = (GBS[1] - start) / np.linalg.norm(GBS[1] - start)
    np.testing.assert_allclose(new, start + STEP * direction)
    # equal association -> the nearest GBS (GBS 0 from the origin)
    new = _move(start, [1, 1, 0, 0], [0.0] * 4)
    direction = (GBS[0] - start) / np.linalg.norm(GBS[0] - start)
    np.testing.assert_allclose(new, start + STEP * direction)
    # within one step -> onto the GBS ground point
    new = _move(GBS[0] + [3.0, -4.0], [0, 0], [0.0, 0.0])
    np.testing.assert_allclose(new, GBS[0])


def test_reaches_gbs_in_about_seven_straight_slots():
    pos = np.array([0.0, 0.0])
    for _ in range(7):
        pos = _move(pos, [0] * 8, [1e6] * 8)
    assert np.linalg.norm(pos - GBS[0]) < STEP
    assert jammer.straight_slots_to((0, 0), tuple(GBS[0]), CFG) == 7


def test_env_jammer_step_length_is_v_tau():
    env = BatchedSearchEnv(CFG.model_copy(update={"fading": "mean"}), 1)
    env.reset([0])
    a = np.zeros((1, 4, 7))
    a[..., 2:4] = 1.0  # everybody offloads everything
    a[..., 4:6] = codec.encode_direction(np.array([2, 6, 2, 6]))  # E / W straight moves
    start = env.jammer_xy.copy()
    env.step(a)
    assert np.linalg.norm(env.jammer_xy - start) == pytest.approx(STEP)
    a[0, 0, 4:6] = codec.encode_direction(np.array([1]))[0]  # one diagonal move (NE)
    start = env.jammer_xy.copy()
    env.step(a)
    assert np.linalg.norm(env.jammer_xy - start) == pytest.approx(10 * 20 * math.sqrt(2) / 15)


def test_static_and_off_jammers():
    for mode in ("static", "off"):
        env = BatchedSearchEnv(CFG.model_copy(update={"jammer": mode}), 1)
        env.reset([0])
        env.step(np.zeros((1, 4, 7)))
        np.testing.assert_allclose(env.jammer_xy, [[0.0, 0.0]])
    off = CFG.model_copy(update={"jammer": "off"})
    assert (jammer.interference_w(GBS, GBS, off) == 0).all()


def test_many_gbs_layout_matches_the_scalar_path():
    """34 GBSs: association bins and the jammer objective agree with the scalar path."""
    from uavsearch.env.core import FastSingleEnv

    gbs = tuple((float(5 + 5 * i), float(10 + (i % 3) * 80)) for i in range(34))
    cfg = CFG.model_copy(update={"gbs_positions_m": gbs})
    ref, fast = BatchedSearchEnv(cfg, 1), FastSingleEnv(cfg)
    ref.reset([3])
    fast.reset([3])
    rng = np.random.default_rng(0)
    for _ in range(6):
        a = rng.uniform(-1, 1, (1, 4, 7))
        a[..., 2:4] = rng.uniform(0.0, 0.5, (1, 4, 2))  # everybody offloads a little
        ref.step(a)
        fast.step(a)
        np.testing.assert_allclose(fast.jammer_xy, ref.jammer_xy, rtol=1e-12, atol=1e-12)
    assert not np.allclose(ref.jammer_xy, 0.0)
