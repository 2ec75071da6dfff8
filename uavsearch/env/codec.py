"""Proxy action codecs (algorithms.md d.1): ``[.., 7]`` in [-1, 1] -> always-feasible action.

Proxy layout per agent: ``[u_bU, u_bV, u_lamU, u_lamV, u_hx, u_hy, u_z]``. Two codecs
(``CODECS``; an interface choice, DESIGN.md decision 7, never physics):

``"landed"`` (the default, the original codec):

- association: GBS index = bin of u in M equal bins of [-1, 1] (C3: exactly one GBS per device);
- offloading: lambda = (u + 1) / 2;
- direction: the valid compass direction maximising <(u_hx, u_hy), unit(d)> (masked nearest
  angle, C2, env_model A18); ties go to the first direction in ``DIRECTIONS`` order (N, NE, E,
  SE, S, SW, W, NW), so a zero heading is deterministic. Under uniform input each diagonal gets
  14.6 % and each straight move 10.4 %;
- altitude: relative coding dH = u_z V^z_max t_move(d), H' = clip(H + dH, H_min, H_max)
  (C4 and C5 by construction, A17).

``"unbiased"`` (association and altitude as above):

- offloading with dead zones: lambda = clip(0.6 (u + 1) - 0.1, 0, 1), so every u <= -5/6
  computes locally and every u >= 5/6 offloads everything (a safe "compute locally" is a region
  of the box, not its edge);
- perimeter direction map: the heading is projected radially onto the edge of the square
  [-1, 1]^2, whose perimeter (length 8) is cut into 8 equal arcs centred on the compass points
  (edge midpoints for straight moves, corners for diagonals). Radial projection of a uniform
  point of the square is uniform on the perimeter, so uniform input gives 12.5 % per direction.
  Invalid moves are masked as in "landed": the valid direction whose arc centre is nearest along
  the perimeter wins, first in compass order on ties; a zero heading counts as north.

``"ranked"`` (offloading and direction as "unbiased"):

- association by distance rank: the M bins of u pick the 1st, 2nd, ... nearest GBS (horizontal
  distance from the centre of the cell the pair moves to; ties by GBS index) instead of GBS
  0, 1, ... . A state-dependent relabelling of the same M choices (every GBS stays reachable
  from every cell), so "the nearest GBS" is one constant proxy instead of a map of the area.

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
from uavsearch.errors import UserInputError

ACTION_DIM = 7
CODECS = ("landed", "unbiased", "ranked")
#: unbiased offloading lambda = clip(_SLOPE (u + 1) - _DEAD, 0, 1)
UNBIASED_SLOPE, UNBIASED_DEAD = 0.6, 0.1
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


def perimeter_position(heading: np.ndarray) -> np.ndarray:
    """Position t in [0, 8) along the edge of [-1, 1]^2 of the heading's radial projection,
    clockwise from north (0, 1): compass point ``i`` of ``DIRECTIONS`` sits at t = i.
    A zero heading is t = 0 (north). ``FastSingleEnv`` repeats these operations on floats."""
    hx, hy = heading[..., 0], heading[..., 1]
    ax, ay = np.abs(hx), np.abs(hy)
    m = np.maximum(ax, ay)
    zero = m == 0.0
    safe = np.where(zero, 1.0, m)
    px = np.where(zero, 0.0, hx / safe)  # the projection p = h / max(|hx|, |hy|)
    py = np.where(zero, 1.0, hy / safe)
    vertical = ay >= ax  # on the top or bottom edge (corners included)
    t = np.where(
        vertical,
        np.where(py > 0.0, px, 4.0 - px),  # top: t = px; bottom: t = 4 - px
        np.where(px > 0.0, 2.0 - py, 6.0 + py),  # right: t = 2 - py; left: t = 6 + py
    )
    return np.where(t < 0.0, t + 8.0, t)


_COMPASS_T = np.arange(8, dtype=np.float64)


def decode_direction_perimeter(heading: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """[B, K] valid direction whose perimeter arc centre is nearest to the heading's projection
    (first in compass order on ties): the "unbiased" map."""
    gap = np.abs(perimeter_position(heading)[..., None] - _COMPASS_T)
    gap = np.minimum(gap, 8.0 - gap)
    return np.argmin(np.where(valid, gap, np.inf), axis=-1)


@functools.lru_cache(maxsize=16)
def _rank_table_cached(
    cells_per_side: int, cell_side_m: float, gbs_xy: tuple[tuple[float, float], ...]
) -> np.ndarray:
    xy = (np.arange(cells_per_side) + 0.5) * cell_side_m
    gbs = np.asarray(gbs_xy, dtype=np.float64)  # [M, 2]
    d2 = (xy[:, None, None] - gbs[:, 0]) ** 2 + (xy[None, :, None] - gbs[:, 1]) ** 2
    table = np.argsort(d2, axis=-1, kind="stable")  # [x, y, rank] -> GBS index
    table.setflags(write=False)
    return table


def rank_table(cfg: ScenarioConfig) -> np.ndarray:
    """[N, N, M] int indexed [x, y, rank]: the GBSs ordered by horizontal distance from the
    centre of cell (x, y), nearest first, ties by index (the "ranked" association)."""
    gbs = tuple((float(x), float(y)) for x, y in cfg.gbs_positions_m)
    return _rank_table_cached(cfg.cells_per_side, float(cfg.cell_side_m), gbs)


@dataclass(frozen=True)
class Codec:
    """One proxy <-> action map; ``get_codec(name)`` returns the shared instances."""

    name: str

    @property
    def unbiased(self) -> bool:
        """Dead-zone offloading and the perimeter direction map ("unbiased" and "ranked")."""
        return self.name in ("unbiased", "ranked")

    @property
    def ranked(self) -> bool:
        """Association bins are distance ranks from the next cell, not GBS indices."""
        return self.name == "ranked"

    def gbs(self, u: np.ndarray, next_cells: np.ndarray, cfg: ScenarioConfig) -> np.ndarray:
        """[B, K] GBS index from an association proxy [B, K] and the cells moved to [B, K, 2]."""
        q = association(u, cfg.gbs_count)
        if not self.ranked:
            return q
        return rank_table(cfg)[next_cells[..., 0], next_cells[..., 1], q]

    def encode_gbs(
        self, gbs: np.ndarray, next_cells: np.ndarray, cfg: ScenarioConfig
    ) -> np.ndarray:
        """A proxy that decodes to GBS index ``gbs`` from ``next_cells`` (the bin's centre)."""
        gbs = np.asarray(gbs, dtype=np.int64)
        if self.ranked:
            table = rank_table(cfg)[next_cells[..., 0], next_cells[..., 1]]  # [B, K, M]
            gbs = np.argmax(table == gbs[..., None], axis=-1)  # the rank of that GBS
        return encode_association(gbs, cfg.gbs_count)

    def offload(self, u: np.ndarray) -> np.ndarray:
        """Offloading fraction in [0, 1] from a proxy in [-1, 1]."""
        if self.unbiased:
            return np.clip(UNBIASED_SLOPE * (u + 1.0) - UNBIASED_DEAD, 0.0, 1.0)
        return (u + 1.0) * 0.5

    def direction(self, heading: np.ndarray, valid: np.ndarray) -> np.ndarray:
        """[B, K] direction index from a heading proxy [B, K, 2] and the valid moves [B, K, 8]."""
        if self.unbiased:
            return decode_direction_perimeter(heading, valid)
        return decode_direction(heading, valid)

    def decode(
        self, proxy: np.ndarray, cells: np.ndarray, altitude_m: np.ndarray, cfg: ScenarioConfig
    ) -> DecodedAction:
        """Decode proxy actions ``[B, K, 7]`` at the current cells and altitudes."""
        u = sanitize(proxy)
        direction = self.direction(u[..., 4:6], valid_directions(cells, cfg.cells_per_side))
        move_s = _STEP_CELLS[direction] * (cfg.cell_side_m / cfg.horizontal_speed_mps)
        climb = u[..., 6] * cfg.max_vertical_speed_mps * move_s
        next_cells = cells + DIRECTIONS[direction]
        return DecodedAction(
            gbs_uav=self.gbs(u[..., 0], next_cells, cfg),
            gbs_gv=self.gbs(u[..., 1], next_cells, cfg),
            offload_uav=self.offload(u[..., 2]),
            offload_gv=self.offload(u[..., 3]),
            direction=direction,
            next_cells=next_cells,
            move_s=move_s,
            next_altitude_m=np.minimum(
                np.maximum(altitude_m + climb, cfg.altitude_min_m), cfg.altitude_max_m
            ),
        )

    def encode_offload(self, offload: np.ndarray) -> np.ndarray:
        """A proxy that decodes to the offloading fraction ``offload`` (to rounding); with
        "unbiased", 0 and 1 map to the ends of the box, deep inside the dead zones."""
        lam = np.clip(np.asarray(offload, dtype=np.float64), 0.0, 1.0)
        if self.unbiased:
            inner = (lam + UNBIASED_DEAD) / UNBIASED_SLOPE - 1.0
            return np.where(lam <= 0.0, -1.0, np.where(lam >= 1.0, 1.0, inner))
        return 2.0 * lam - 1.0

    def encode_direction(self, direction: np.ndarray) -> np.ndarray:
        """[..., 2] heading proxy for a direction index: its unit vector, which is the arc
        centre of the perimeter map as well as the best-aligned heading of the landed map."""
        return _UNIT[np.asarray(direction)]


_CODECS = {name: Codec(name) for name in CODECS}


def get_codec(name: str | Codec) -> Codec:
    """The codec called ``name`` (one of ``CODECS``); a ``Codec`` passes through."""
    if isinstance(name, Codec):
        return name
    if name not in _CODECS:
        raise UserInputError("codec", f"must be one of {', '.join(CODECS)}, got {name!r}")
    return _CODECS[name]


def decode(
    proxy: np.ndarray,
    cells: np.ndarray,
    altitude_m: np.ndarray,
    cfg: ScenarioConfig,
    codec: str | Codec = "landed",
) -> DecodedAction:
    """Decode proxy actions ``[B, K, 7]`` at the current cells and altitudes."""
    return get_codec(codec).decode(proxy, cells, altitude_m, cfg)


# --- encoders (for baselines and MA-SD3-TP): the inverse maps onto a bin / value ----------
def encode_association(gbs: np.ndarray, gbs_count: int) -> np.ndarray:
    """Proxy at the centre of the bin of GBS index ``gbs``."""
    return -1.0 + (2.0 * np.asarray(gbs, dtype=np.float64) + 1.0) / gbs_count


def encode_offload(offload: np.ndarray) -> np.ndarray:
    """Proxy 2 lambda - 1 for an offloading fraction in [0, 1] (landed codec; see
    ``Codec.encode_offload`` for either codec)."""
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
