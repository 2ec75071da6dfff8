"""System-model functions pinned to hand-computed numbers (env_model §1 derived checks)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uavsearch.config import ScenarioConfig
from uavsearch.env import jammer, model

CFG = ScenarioConfig()


def test_free_space_loss_at_100m():
    assert model.free_space_loss_db(100.0, 2e9, 3e8) == pytest.approx(78.46, abs=0.005)


@pytest.mark.parametrize(
    ("altitude", "horizontal", "expected"),
    [
        (50, 20, 0.988),
        (50, 100, 0.174),
        (50, 200, 0.065),
        (100, 20, 1.00),
        (100, 100, 0.891),
        (100, 200, 0.375),
    ],
)
def test_los_probability_table(altitude, horizontal, expected):
    theta = model.elevation_deg(np.float64(horizontal), np.float64(altitude - 25.0))
    assert model.los_probability(theta, 9.61, 0.16) == pytest.approx(expected, abs=5e-4)


def test_elevation_is_in_degrees():
    assert model.elevation_deg(np.float64(10.0), np.float64(10.0)) == pytest.approx(45.0)
    assert model.elevation_deg(np.float64(0.0), np.float64(5.0)) == pytest.approx(90.0)


def test_uav_gain_is_fspl_plus_weighted_excess_db():
    # full LoS: 1 dB excess; full NLoS: 20 dB excess, over free space
    d = np.float64(100.0)
    fspl_db = model.free_space_loss_db(d, 2e9, 3e8)
    for p_los, excess in ((1.0, 1.0), (0.0, 20.0), (0.5, 10.5)):
        h = model.uav_channel_gain(d, np.float64(p_los), 1.0, 20.0, 2e9, 3e8)
        assert -10 * math.log10(h) == pytest.approx(fspl_db + excess, abs=1e-9)


def test_strongest_jamming_under_the_gbs():
    gbs = np.array([[90.0, 10.0]])
    power = jammer.interference_w(np.array([90.0, 10.0]), gbs, CFG)[0]
    assert 10 * math.log10(power * 1e3) == pytest.approx(-80.2, abs=0.05)
    low = CFG.model_copy(update={"gbs_height_m": 10.0})
    power10 = jammer.interference_w(np.array([90.0, 10.0]), gbs, low)[0]
    assert 10 * math.log10(power10 * 1e3) == pytest.approx(-68.2, abs=0.05)


def test_ground_gain_and_rate():
    h = model.ground_channel_gain(np.float64(10.0), np.float64(2.0), 1e-6, 3.0)
    assert h == pytest.approx(2e-9)
    # SINR = 1 -> log2(2) = 1 -> rate W / eps
    rate = model.rate_bps(
        1e6, np.float64(4), np.float64(1.0), np.float64(2e-14), 1e-14, np.float64(1e-14)
    )
    assert rate == pytest.approx(0.25e6)


def test_delays_and_optimal_offload():
    assert model.local_delay_s(np.float64(0.25), 3e6, 1000.0, 1e9) == pytest.approx(2.25)
    assert model.transmission_delay_s(np.float64(0.5), 3e6, np.float64(1e6)) == pytest.approx(1.5)
    assert model.transmission_delay_s(np.float64(0.0), 3e6, np.float64(0.0)) == 0.0
    lam = model.optimal_offload(np.float64(1e6), 1000.0, 1e9)
    assert lam == pytest.approx(0.5)
    # lambda* balances local and transmission delay, and equals D / (R + f / C)
    for rate in (1e4, 3e5, 2e6):
        lam = model.optimal_offload(np.float64(rate), 1000.0, 2e9)
        loc = model.local_delay_s(lam, 1e6, 1000.0, 2e9)
        tr = model.transmission_delay_s(lam, 1e6, np.float64(rate))
        assert loc == pytest.approx(tr)
        assert loc == pytest.approx(model.balanced_delay_s(np.float64(rate), 1e6, 1000.0, 2e9))
        # and it is the minimiser of the max
        grid = np.linspace(0, 1, 2001)
        worst = np.maximum(
            model.local_delay_s(grid, 1e6, 1000.0, 2e9),
            model.transmission_delay_s(grid, 1e6, np.full_like(grid, rate)),
        )
        assert loc <= worst.min() + 1e-9


def test_slot_is_move_plus_max_delay():
    t = model.pair_slot_s(
        np.array([1.0, 2.0]),
        np.array([0.5, 0.1]),
        np.array([3.0, 0.2]),
        np.array([0.0, 0.3]),
        np.array([1.0, 0.0]),
    )
    np.testing.assert_allclose(t, [4.0, 2.3])


def test_rotor_power_and_move_energy():
    p0, pi, u_tip, v0 = model.rotor_constants(CFG)
    assert (p0, pi, u_tip, v0) == pytest.approx((79.86, 88.63, 120.0, 4.03), abs=0.01)
    assert model.propulsion_power_w(15.0, CFG) == pytest.approx(138.5, abs=0.05)
    assert model.propulsion_power_w(0.0, CFG) == pytest.approx(168.5, abs=0.05)
    cruise = float(model.propulsion_power_w(15.0, CFG))
    assert cruise * 20 / 15 == pytest.approx(184.7, abs=0.05)
    assert cruise * 20 * math.sqrt(2) / 15 == pytest.approx(261.2, abs=0.05)


def test_uav_slot_energy_terms():
    # 1.333 s cruise + 10 m climb + hover for the rest + 1 s transmit + CPU on half the task
    e = model.uav_slot_energy_j(
        np.float64(4 / 3),
        np.float64(3.0),
        np.float64(10.0),
        np.float64(1.0),
        np.float64(0.5),
        138.5,
        168.5,
        CFG,
    )
    expected = 138.5 * 4 / 3 + 20 * 10 + 168.5 * (3 - 4 / 3) + 0.1 * 1.0 + 3.0 * 0.5
    assert e == pytest.approx(expected)
    descend = model.uav_slot_energy_j(
        np.float64(4 / 3),
        np.float64(4 / 3),
        np.float64(-10.0),
        np.float64(0.0),
        np.float64(1.0),
        138.5,
        168.5,
        CFG,
    )
    assert descend == pytest.approx(138.5 * 4 / 3)  # descending costs no climb energy


def test_detection_accuracy_modes():
    alive = np.array([True, True, False])
    h = np.array([50.0, 100.0, 100.0])
    np.testing.assert_allclose(
        model.pair_detection_accuracy(0.6, h, alive, "S0", 0.1, 50, 100), [0.6, 0.6, 0.3]
    )
    s1 = model.pair_detection_accuracy(0.6, h, alive, "S1", 0.1, 50, 100)
    np.testing.assert_allclose(s1, [0.6, 1 - (1 - 0.6 / 1.4 * 0.9) * 0.7, 0.3])
    assert s1[1] == pytest.approx(0.57, abs=1e-9)


@pytest.mark.parametrize(("rho", "rho_u"), [(0.3, 0.176), (0.6, 0.429), (0.9, 0.818)])
def test_fused_uav_accuracy_reproduces_pair_accuracy(rho, rho_u):
    assert rho / (2 - rho) == pytest.approx(rho_u, abs=5e-4)
    joint = model.pair_detection_accuracy(
        rho, np.array([50.0]), np.array([True]), "S1", 0.2, 50, 100
    )
    assert joint[0] == pytest.approx(rho)


def test_uncertainty_update_and_reward():
    u = np.array([1.0, 0.5])
    np.testing.assert_allclose(model.uncertainty_update(u, np.array([0.6, 0.3])), [0.4, 0.35])
    assert model.reward(np.float64(0.6), np.float64(2.0), 0.05) == pytest.approx(0.5)


@pytest.mark.parametrize("alpha", [2.0, 2.5, 3.0, 4.0])
def test_inverse_power_paths_agree(alpha):
    d2 = np.array([1.0, 625.0, 4225.0, 1e5])
    expected = d2 ** (-alpha / 2)
    np.testing.assert_allclose(model.inverse_power(d2, alpha), expected, rtol=1e-14)
    for value, ref in zip(d2, model.inverse_power(d2, alpha), strict=True):
        scalar = model.inverse_power_scalar(float(value), alpha)
        if alpha in (2.0, 3.0, 4.0):  # sqrt and division only: the same bits
            assert scalar == ref
        else:
            assert scalar == pytest.approx(ref, rel=1e-15)
