"""Greedy intelligent jammer (env_model §4, ambiguity resolutions A10, A25).

Leader-follower inside a slot: after the pairs choose their action, the jammer sees the new pair
positions and every (association, offloading) and moves for tau = max_k t_move at v_J. It picks
among 17 candidates (stay + 8 compass headings x {0.5, 1.0} v_J tau, clipped to the ground area)
the one maximising the total transmission delay J(w) = sum_i lambda_i D_i / R_i(w), computed with
expected fading (g = 1). When J is the same for every candidate (e.g. nobody offloads) it takes a
full step toward the GBS with the most associated devices, ties broken by the nearest GBS, then the
lowest index; within one step it goes onto the GBS ground point.

Shapes: B episodes, D = 2K devices (UAVs then GVs), M GBSs, C = 17 candidates.
"""

from __future__ import annotations

import math

import numpy as np

from uavsearch.config import ScenarioConfig
from uavsearch.env import model

_HEADINGS = np.array(
    [[0, 1], [1, 1], [1, 0], [1, -1], [0, -1], [-1, -1], [-1, 0], [-1, 1]], dtype=np.float64
)
_HEADINGS /= np.linalg.norm(_HEADINGS, axis=1, keepdims=True)
_LN2 = math.log(2.0)
#: [17, 2] candidate offsets in units of one full step v_J tau; index 0 = stay.
CANDIDATE_OFFSETS = np.concatenate([np.zeros((1, 2)), 0.5 * _HEADINGS, _HEADINGS])


def interference_w(
    jammer_xy: np.ndarray, gbs_xy: np.ndarray, cfg: ScenarioConfig, fading: np.ndarray | float = 1.0
) -> np.ndarray:
    """Received jamming power P_J h^J at every GBS: ``jammer_xy [..., 2]`` -> ``[..., M]``."""
    if cfg.jammer == "off" or cfg.jammer_power_w == 0.0:
        return np.zeros((*jammer_xy.shape[:-1], gbs_xy.shape[0]))
    dx = jammer_xy[..., 0, None] - gbs_xy[:, 0]
    dy = jammer_xy[..., 1, None] - gbs_xy[:, 1]
    d2 = dx * dx + dy * dy + cfg.gbs_height_m**2
    return (
        cfg.jammer_power_w
        * cfg.reference_gain_1m
        * fading
        * model.inverse_power(d2, cfg.pathloss_exponent_jammer)
    )


def candidates(jammer_xy: np.ndarray, step_m: np.ndarray, area_side_m: float) -> np.ndarray:
    """[B, 17, 2] candidate positions, clipped to [0, area]^2."""
    pos = jammer_xy[:, None, :] + step_m[:, None, None] * CANDIDATE_OFFSETS
    return np.clip(pos, 0.0, area_side_m)


def greedy_move(
    jammer_xy: np.ndarray,
    tau_s: np.ndarray,
    signal_w: np.ndarray,
    device_gbs: np.ndarray,
    load_bits: np.ndarray,
    connections: np.ndarray,
    associated: np.ndarray,
    cfg: ScenarioConfig,
) -> np.ndarray:
    """New jammer position ``[B, 2]``.

    Args:
        jammer_xy: [B, 2] position at the start of the slot.
        tau_s: [B] jammer move time max_k t_move.
        signal_w: [B, D] received power P h of each device at its own GBS (expected fading).
        device_gbs: [B, D] GBS index of each device.
        load_bits: [B, D] offloaded bits lambda D (0 for devices that do not transmit).
        connections: [B, M] number of transmitting devices per GBS.
        associated: [B, M] number of associated devices per GBS, whatever their lambda.

    The objective uses T_tr = lambda D eps ln2 / (W ln(1 + SINR)), i.e. eq. (4) with eq. (2)
    written via log1p (one array operation less on the [B, D, 17] arrays).
    """
    gbs_xy = np.asarray(cfg.gbs_positions_m, dtype=np.float64)
    rows = np.arange(jammer_xy.shape[0])[:, None]
    step = cfg.jammer_speed_mps * tau_s  # [B]
    cand_x, cand_y = candidate_xy(jammer_xy, step, cfg.area_side_m)  # [B, C] each
    noise_plus = interference_grid(cand_x, cand_y, gbs_xy, cfg)  # [B, M, C]
    noise_plus += cfg.noise_power_w
    sending = load_bits > 0
    eps = np.maximum(connections[rows, device_gbs], 1)  # [B, D]
    # per-device numerator lambda D eps ln2 / W (0 for silent devices, whose signal is set to 1)
    coeff = (load_bits * eps * (_LN2 / cfg.bandwidth_hz)).T  # [D, B]
    signal = np.where(sending, signal_w, 1.0).T
    # layout [D, B, C] so each device's slab is contiguous; in-place ufuncs avoid temporaries
    work = noise_plus[rows[:, 0], device_gbs.T]  # [D, B, C]
    np.divide(signal[:, :, None], work, out=work)
    np.log1p(work, out=work)
    with np.errstate(divide="ignore"):
        np.divide(coeff[:, :, None], work, out=work)
    objective = work[0].copy()  # [B, C]; sequential sum over devices (the scalar path's order)
    for d in range(1, work.shape[0]):
        np.add(objective, work[d], out=objective)
    best = np.argmax(objective, axis=1)
    r = rows[:, 0]
    new_xy = np.stack([cand_x[r, best], cand_y[r, best]], axis=-1)
    hi, lo = objective.max(1), objective.min(1)
    tied = (hi - lo) <= 1e-12 * np.maximum(np.abs(hi), 1e-300)
    if tied.any():
        new_xy = np.where(tied[:, None], tie_move(jammer_xy, step, associated, gbs_xy), new_xy)
    return new_xy


def candidate_xy(
    jammer_xy: np.ndarray, step_m: np.ndarray, area_side_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """Candidate x and y, each [B, 17], clipped to [0, area] (same values as ``candidates``)."""
    x = jammer_xy[:, 0, None] + step_m[:, None] * CANDIDATE_OFFSETS[:, 0]
    y = jammer_xy[:, 1, None] + step_m[:, None] * CANDIDATE_OFFSETS[:, 1]
    np.maximum(x, 0.0, out=x)
    np.minimum(x, area_side_m, out=x)
    np.maximum(y, 0.0, out=y)
    np.minimum(y, area_side_m, out=y)
    return x, y


def interference_grid(
    x: np.ndarray, y: np.ndarray, gbs_xy: np.ndarray, cfg: ScenarioConfig
) -> np.ndarray:
    """Expected-fading jamming power [B, M, C] at every GBS for candidate positions [B, C]."""
    if cfg.jammer == "off" or cfg.jammer_power_w == 0.0:
        return np.zeros((x.shape[0], gbs_xy.shape[0], x.shape[1]))
    d2 = x[:, None, :] - gbs_xy[None, :, 0, None]
    dy = y[:, None, :] - gbs_xy[None, :, 1, None]
    np.multiply(d2, d2, out=d2)  # in place: the same operations as model.inverse_power
    np.multiply(dy, dy, out=dy)
    np.add(d2, dy, out=d2)
    d2 += cfg.gbs_height_m**2
    if cfg.pathloss_exponent_jammer == 3.0:
        power = np.sqrt(d2)
        power *= d2
        np.divide(1.0, power, out=power)
    else:
        power = model.inverse_power(d2, cfg.pathloss_exponent_jammer)
    power *= cfg.jammer_power_w * cfg.reference_gain_1m
    return power


def tie_move(
    jammer_xy: np.ndarray, step_m: np.ndarray, associated: np.ndarray, gbs_xy: np.ndarray
) -> np.ndarray:
    """Full step toward the GBS with most associated devices (then nearest, then lowest index)."""
    dist = np.linalg.norm(gbs_xy[None, :, :] - jammer_xy[:, None, :], axis=-1)  # [B, M]
    score = associated.astype(np.float64) - dist / (1e3 * (1.0 + dist.max(1, keepdims=True)))
    target = np.argmax(score, axis=1)
    rows = np.arange(jammer_xy.shape[0])
    goal = gbs_xy[target]
    d = dist[rows, target]
    frac = np.where(d <= step_m, 1.0, step_m / np.maximum(d, 1e-300))
    return jammer_xy + frac[:, None] * (goal - jammer_xy)


def straight_slots_to(
    start_xy: tuple[float, float], goal_xy: tuple[float, float], cfg: ScenarioConfig
) -> int:
    """Straight-move slots (no compute delay) the jammer needs to reach a point."""
    step = cfg.jammer_speed_mps * cfg.cell_side_m / cfg.horizontal_speed_mps
    return math.ceil(math.dist(start_xy, goal_xy) / step)
