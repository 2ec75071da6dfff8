"""Proxy action codec (algorithms.md d.1): ``[.., 7]`` in [-1, 1] -> always-feasible action.

Proxy layout per agent: ``[u_bU, u_bV, u_lamU, u_lamV, u_hx, u_hy, u_z]``.

- association: GBS index = bin of u in M equal bins of [-1, 1] (C3: exactly one GBS per device);
- offloading: lambda = (u + 1) / 2;
- direction: the valid compass direction maximising <(u_hx, u_hy), unit(d)> (masked nearest
  angle, C2, env_model A18); ties go to the first direction in ``DIRECTIONS`` order (N, NE, E,
  SE, S, SW, W, NW), so a zero heading is deterministic;
- altitude: relative coding dH = u_z V^z_max t_move(d), H' = clip(H + dH, H_min, H_max)
  (C4 and C5 by construction, A17).

NaN inputs are treated as 0 and values outside [-1, 1] are clipped, so C2-C5 hold for any input.
Ambiguity resolutions: A16 (the association of a device that does not offload has no effect;
that is the core's job), A17 (altitude changes during the move, the link uses the new one),
A18 (masked nearest-angle direction).
Shapes: proxy ``[B, K, 7]``, cells ``[B, K, 2]`` (0-based integer x, y), altitude ``[B, K]``.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from uavsearch.config import ScenarioConfig

ACTION_DIM = 7
#: Compass moves (dx, dy) in cells; "north" is +y (env_model §1).
DIRECTIONS = np.array(
    [[0, 1], [1, 1], [1, 0], [1, -1], [0, -1], [-1, -1], [-1, 0], [-1, 1]], dtype=np.int64
)
DIRECTION_NAMES = ("N", "NE", "E", "SE", "S", "SW", "W", "NW")
_UNIT = DIRECTIONS / np.linalg.norm(DIRECTIONS, axis=1, keepdims=True)  # [8, 2]
_STEP_CELLS = np.linalg.norm(DIRECTIONS, axis=1)  # [8]: 1 or sqrt(2)


@dataclass(frozen=True)
class DecodedAction:
    """A feasible action for every pair; all arrays ``[B, K]`` unless noted."""

    gbs_uav: np.ndarray  # int, GBS index of the UAV
    gbs_gv: np.ndarray  # int, GBS index of the GV
    offload_uav: np.ndarray  # float in [0, 1]
    offload_gv: np.ndarray  # float in [0, 1]
    direction: np.ndarray  # int in 0..7 (index into DIRECTIONS)
    next_cells: np.ndarray  # [B, K, 2] int, inside the grid
    move_s: np.ndarray  # move time t_move [s]
    next_altitude_m: np.ndarray  # in [H_min, H_max], |dH| <= V^z_max t_move


def sanitize(proxy: np.ndarray) -> np.ndarray:
    """NaN -> 0, then clip to [-1, 1] (+-inf -> +-1)."""
    u = np.clip(np.asarray(proxy, dtype=np.float64), -1.0, 1.0)
    nan = np.isnan(u)
    if nan.any():
        u[nan] = 0.0
    return u


def association(u: np.ndarray, gbs_count: int) -> np.ndarray:
    """GBS index 0..M-1 from a proxy in [-1, 1] (M equal bins)."""
    return np.minimum(gbs_count - 1, np.floor((u + 1.0) * 0.5 * gbs_count)).astype(np.int64)


@functools.lru_cache(maxsize=8)
def _valid_table(cells_per_side: int) -> np.ndarray:
    """[N, N, 8] bool indexed [x, y, direction]: the move stays inside the grid."""
    xy = np.arange(cells_per_side)
    nx = xy[:, None, None] + DIRECTIONS[:, 0]
    ny = xy[None, :, None] + DIRECTIONS[:, 1]
    return (nx >= 0) & (nx < cells_per_side) & (ny >= 0) & (ny < cells_per_side)


def valid_directions(cells: np.ndarray, cells_per_side: int) -> np.ndarray:
    """[B, K, 8] bool: the move stays inside the grid (C2)."""
    return _valid_table(cells_per_side)[cells[..., 0], cells[..., 1]]


def decode_direction(heading: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """[B, K] direction index maximising <heading, unit(d)> among valid ones (first on ties)."""
    score = heading[..., 0, None] * _UNIT[:, 0] + heading[..., 1, None] * _UNIT[:, 1]
    return np.argmax(np.where(valid, score, -np.inf), axis=-1)


def decode(
    proxy: np.ndarray, cells: np.ndarray, altitude_m: np.ndarray, cfg: ScenarioConfig
) -> DecodedAction:
    """Decode proxy actions ``[B, K, 7]`` at the current cells and altitudes."""
    u = sanitize(proxy)
    m = cfg.gbs_count
    direction = decode_direction(u[..., 4:6], valid_directions(cells, cfg.cells_per_side))
    move_s = _STEP_CELLS[direction] * (cfg.cell_side_m / cfg.horizontal_speed_mps)
    climb = u[..., 6] * cfg.max_vertical_speed_mps * move_s
    return DecodedAction(
        gbs_uav=association(u[..., 0], m),
        gbs_gv=association(u[..., 1], m),
        offload_uav=(u[..., 2] + 1.0) * 0.5,
        offload_gv=(u[..., 3] + 1.0) * 0.5,
        direction=direction,
        next_cells=cells + DIRECTIONS[direction],
        move_s=move_s,
        next_altitude_m=np.minimum(
            np.maximum(altitude_m + climb, cfg.altitude_min_m), cfg.altitude_max_m
        ),
    )


# --- encoders (for baselines and MA-SD3-TP): the inverse maps onto a bin / value ----------
def encode_association(gbs: np.ndarray, gbs_count: int) -> np.ndarray:
    """Proxy at the centre of the bin of GBS index ``gbs``."""
    return -1.0 + (2.0 * np.asarray(gbs, dtype=np.float64) + 1.0) / gbs_count


def encode_offload(offload: np.ndarray) -> np.ndarray:
    """Proxy 2 lambda - 1 for an offloading fraction in [0, 1]."""
    return 2.0 * np.clip(offload, 0.0, 1.0) - 1.0


def encode_direction(direction: np.ndarray) -> np.ndarray:
    """[..., 2] heading proxy (the unit vector of the direction index)."""
    return _UNIT[np.asarray(direction)]


def encode_altitude(
    target_m: np.ndarray, altitude_m: np.ndarray, move_s: np.ndarray, cfg: ScenarioConfig
) -> np.ndarray:
    """u_z that moves from ``altitude_m`` toward ``target_m`` as far as C4 allows."""
    return np.clip((target_m - altitude_m) / (cfg.max_vertical_speed_mps * move_s), -1.0, 1.0)


def move_time_s(direction: np.ndarray, cfg: ScenarioConfig) -> np.ndarray:
    """t_move of a direction index: one cell straight or diagonally at V^h."""
    return _STEP_CELLS[np.asarray(direction)] * (cfg.cell_side_m / cfg.horizontal_speed_mps)
