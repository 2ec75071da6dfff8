"""System model of env_model §2-§3: pure numpy functions, one per equation.

Shapes: every function broadcasts; the simulator calls them with ``[B]`` (per episode),
``[B, K]`` (per pair) or ``[B, K, M]`` (per pair and GBS) arrays. Units are SI (m, s, W, J,
Hz, bit). Ambiguity resolutions implemented here: A7 (bandwidth split over connections, noise
not scaled), A13 (elevation in degrees), A14 (excess loss averaged in dB), A15 (edge compute and
download delay 0), A19 (UAV energy), A3/A5 (joint detection, co-located pairs).
"""

from __future__ import annotations

import math

import numpy as np

from uavsearch.config import ScenarioConfig

Array = np.ndarray
LN10_OVER_10 = math.log(10.0) / 10.0


# --- eq. (1): UAV -> GBS -------------------------------------------------------------------
def elevation_deg(horizontal_m: Array, height_diff_m: Array) -> Array:
    """Elevation angle theta [deg] of a link with the given horizontal distance and height gap."""
    return np.degrees(np.arctan2(height_diff_m, horizontal_m))


def los_probability(theta_deg: Array, a1: float, a2: float) -> Array:
    """Al-Hourani LoS probability P_LoS = 1 / (1 + a1 exp(-a2 (theta - a1))), theta in degrees."""
    return 1.0 / (1.0 + a1 * np.exp(-a2 * (theta_deg - a1)))


def free_space_loss_db(distance_m: Array, frequency_hz: float, speed_of_light_mps: float) -> Array:
    """Free-space path loss 20 log10(4 pi f d / c) [dB]."""
    return 20.0 * np.log10(4.0 * math.pi * frequency_hz * distance_m / speed_of_light_mps)


def uav_channel_gain(
    distance_m: Array,
    p_los: Array,
    eta_los_db: float,
    eta_nlos_db: float,
    frequency_hz: float,
    speed_of_light_mps: float,
) -> Array:
    """Eq. (1): h = 10^(-[(eta_LoS - eta_NLoS) P_LoS + eta_NLoS]/10) (4 pi f d / c)^-2.

    Written as exp(-excess ln(10)/10) / (4 pi f d / c)^2 (fast ufuncs; the scalar fast path in
    core.py uses the same form)."""
    excess_db = (eta_los_db - eta_nlos_db) * p_los + eta_nlos_db
    kd = 4.0 * math.pi * frequency_hz / speed_of_light_mps * distance_m
    return np.exp(excess_db * -LN10_OVER_10) / (kd * kd)


# --- Rayleigh ground links -----------------------------------------------------------------
def ground_channel_gain(
    distance_m: Array, fading: Array, reference_gain_1m: float, exponent: float
) -> Array:
    """h = beta_0 g d^-alpha for the GV->GBS and jammer->GBS links (g: Rayleigh power gain)."""
    return reference_gain_1m * fading * distance_m**-exponent


def inverse_power(d2: Array, exponent: float) -> Array:
    """d^-alpha from the squared distance d2; alpha = 2, 3, 4 avoid the slow general power and
    give the same bits as ``inverse_power_scalar`` (sqrt and division are correctly rounded)."""
    if exponent == 3.0:
        return 1.0 / (d2 * np.sqrt(d2))
    if exponent == 2.0:
        return 1.0 / d2
    if exponent == 4.0:
        return 1.0 / (d2 * d2)
    return d2 ** (-0.5 * exponent)


def inverse_power_scalar(d2: float, exponent: float) -> float:
    """Python-float twin of ``inverse_power``."""
    if exponent == 3.0:
        return 1.0 / (d2 * math.sqrt(d2))
    if exponent == 2.0:
        return 1.0 / d2
    if exponent == 4.0:
        return 1.0 / (d2 * d2)
    return d2 ** (-0.5 * exponent)


# --- eq. (2) -------------------------------------------------------------------------------
def rate_bps(
    bandwidth_hz: float,
    connections: Array,
    tx_power_w: Array | float,
    gain: Array,
    noise_w: float,
    interference_w: Array,
) -> Array:
    """Eq. (2): R = W / eps log2(1 + P h / (sigma^2 + P_J h^J)); connections >= 1."""
    sinr = tx_power_w * gain / (noise_w + interference_w)
    return bandwidth_hz / connections * np.log2(1.0 + sinr)


# --- eqs. (3)-(4) --------------------------------------------------------------------------
def local_delay_s(offload: Array, task_bits: float, cycles_per_bit: float, cpu_hz: float) -> Array:
    """Eq. (3): T_loc = (1 - lambda) D C / f."""
    return (1.0 - offload) * (task_bits * cycles_per_bit / cpu_hz)


def transmission_delay_s(offload: Array, task_bits: float, rate: Array) -> Array:
    """Eq. (4): T_tr = lambda D / R (0 when nothing is offloaded)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        delay = offload * task_bits / rate
    return np.where(offload > 0, delay, 0.0)


def pair_slot_s(move_s: Array, *delays_s: Array) -> Array:
    """t_k = t_move + max(T_loc_U, T_loc_V, T_tr_U, T_tr_V) (pairs synchronise on the max, A9)."""
    return move_s + np.maximum.reduce(delays_s)


def optimal_offload(rate: Array, cycles_per_bit: float, cpu_hz: float) -> Array:
    """lambda* = R C / (R C + f): balances local and transmission delay (env_model §2)."""
    rc = rate * cycles_per_bit
    return rc / (rc + cpu_hz)


def balanced_delay_s(rate: Array, task_bits: float, cycles_per_bit: float, cpu_hz: float) -> Array:
    """The delay D / (R + f / C) reached at lambda*."""
    return task_bits / (rate + cpu_hz / cycles_per_bit)


# --- UAV energy (Zeng et al. 2019; env_model §2 step 8, A19) ------------------------------
def rotor_constants(cfg: ScenarioConfig) -> tuple[float, float, float, float]:
    """(P_0, P_i, U_tip, v_0) of the rotary-wing model from the physical parameters."""
    rho, s, area = cfg.air_density_kg_m3, cfg.rotor_solidity, cfg.rotor_disc_area_m2
    omega, radius, w = cfg.blade_angular_speed_rad_s, cfg.rotor_radius_m, cfg.uav_weight_n
    p0 = cfg.profile_drag_coefficient / 8.0 * rho * s * area * omega**3 * radius**3
    pi = (1.0 + cfg.induced_power_correction) * w**1.5 / math.sqrt(2.0 * rho * area)
    u_tip = omega * radius
    v0 = math.sqrt(w / (2.0 * rho * area))
    return p0, pi, u_tip, v0


def propulsion_power_w(speed_mps: Array | float, cfg: ScenarioConfig) -> Array:
    """Zeng's P(V) = P0(1 + 3V^2/U^2) + Pi(sqrt(1 + V^4/(4 v0^4)) - V^2/(2 v0^2))^(1/2)
    + d0 rho s A V^3 / 2."""
    p0, pi, u_tip, v0 = rotor_constants(cfg)
    v = np.asarray(speed_mps, dtype=float)
    blade = p0 * (1.0 + 3.0 * v**2 / u_tip**2)
    induced = pi * np.sqrt(np.sqrt(1.0 + v**4 / (4.0 * v0**4)) - v**2 / (2.0 * v0**2))
    parasite = 0.5 * cfg.fuselage_drag_ratio * cfg.air_density_kg_m3 * cfg.rotor_solidity
    return blade + induced + parasite * cfg.rotor_disc_area_m2 * v**3


def uav_slot_energy_j(
    move_s: Array,
    slot_s: Array,
    climb_m: Array,
    tx_s: Array,
    offload: Array,
    cruise_power_w: float,
    hover_power_w: float,
    cfg: ScenarioConfig,
) -> Array:
    """E_k = P(V) t_move + W_U max(0, dH) + P(0)(t - t_move) + P_U T_tr + kappa f^2 (1-lambda) D C."""
    cpu = cfg.cpu_energy_coefficient * cfg.uav_cpu_hz**2 * cfg.uav_task_bits * cfg.cycles_per_bit
    return (
        cruise_power_w * move_s
        + cfg.uav_weight_n * np.maximum(climb_m, 0.0)
        + hover_power_w * (slot_s - move_s)
        + cfg.uav_tx_power_w * tx_s
        + cpu * (1.0 - offload)
    )


# --- search model (eq. 5, §3) and reward (eq. 7) ------------------------------------------
def pair_detection_accuracy(
    rho: float,
    altitude_m: Array,
    uav_alive: Array,
    sensing: str,
    xi: float,
    altitude_min_m: float,
    altitude_max_m: float,
) -> Array:
    """Joint accuracy of one pair visit: rho (S0) or 1-(1-rho_U(H))(1-rho/2) (S1); rho/2 when the
    UAV battery is exhausted (A1, A5)."""
    if sensing == "S0":
        joint = np.full(np.shape(altitude_m), rho)
    else:
        frac = (altitude_m - altitude_min_m) / (altitude_max_m - altitude_min_m)
        rho_uav = rho / (2.0 - rho) * (1.0 - xi * frac)
        joint = 1.0 - (1.0 - rho_uav) * (1.0 - rho / 2.0)
    return np.where(uav_alive, joint, rho / 2.0)


def uncertainty_update(u: Array, accuracy: Array) -> Array:
    """Eq. (5): u <- (1 - rho) u for one visit."""
    return (1.0 - accuracy) * u


def reward(reduction_share: Array, slot_s: Array, delay_weight: float) -> Array:
    """Eq. (7): own share of the actual uncertainty reduction minus lambda_1 t[n]."""
    return reduction_share - delay_weight * slot_s
