"""Non-learning policies and the analytic lower bound of env_model §5.

Policies produce proxy actions ``[B, K, 7]`` so they go through the same codec as the learners.
They read the simulator's state (cells, altitudes, energies, last jammer position, observed
fading in block_csi) as a centralised heuristic would.

- ``random``: uniform proxies in [-1, 1] from the policy's own seeded generator;
- ``lawnmower``: the env_model §8 heuristic. The grid is split into K rectangles, each pair sweeps
  its own rectangle as a boustrophedon of straight moves (forth and back), at fixed altitude;
- ``greedy``: move to the neighbouring cell with the most uncertainty (ties: straight moves first),
  skipping cells that pairs earlier in the order enter this slot; altitude from
  {-1, -0.5, 0, 0.5, 1} x the climb limit maximising the UAV's best expected SINR.

Both heuristics associate each device with the GBS of best expected SINR given the jammer's last
position (expected fading, or the observed g^V in block_csi) and offload at the delay-balancing
rate lambda* = R C / (R C + f) with R = W / eps log2(1 + SINR), eps = devices on that GBS.
"""

from __future__ import annotations

import abc
import itertools
import math

import numpy as np

from uavsearch.env import codec, jammer
from uavsearch.env.core import BatchedSearchEnv, link_gains
from uavsearch.errors import UserInputError

BASELINES = ("random", "lawnmower", "greedy")


class Policy(abc.ABC):
    """A baseline policy: ``reset(seeds)``, then ``act(env) -> [B, K, 7]`` proxies."""

    def __init__(self, env: BatchedSearchEnv, seed: int) -> None:
        self.env = env
        self.seed = seed

    def reset(self, seeds: list[int] | tuple[int, ...]) -> None:  # noqa: B027 - optional hook
        """Start new episodes (the env must be reset with the same seeds)."""

    @abc.abstractmethod
    def act(self, env: BatchedSearchEnv) -> np.ndarray:
        """Proxy actions [B, K, 7] for the env's current state."""


class RandomPolicy(Policy):
    """Uniform proxies; the generator is seeded from ``seed`` and each reset seed."""

    def reset(self, seeds: list[int] | tuple[int, ...]) -> None:
        self._rngs = [np.random.default_rng([self.seed, int(s)]) for s in seeds]

    def act(self, env: BatchedSearchEnv) -> np.ndarray:
        if not hasattr(self, "_rngs"):
            self.reset(list(range(env.batch_size)))
        shape = (env.n_agents, env.action_dim)
        return np.stack([rng.uniform(-1.0, 1.0, size=shape) for rng in self._rngs])


# --- shared communication rule -----------------------------------------------------------
def communication_proxies(
    env: BatchedSearchEnv, next_cells: np.ndarray, next_altitude_m: np.ndarray
) -> np.ndarray:
    """[B, K, 4] proxies (b_U, b_V, lambda_U, lambda_V): best expected SINR GBS, lambda*."""
    cfg = env.cfg
    m = cfg.gbs_count
    pos = (next_cells + 0.5) * cfg.cell_side_m
    h_uav, h_gv = link_gains(cfg, pos, next_altitude_m)
    g = env.observed_gv_fading()
    if g is not None:
        h_gv = h_gv * g
    noise = cfg.noise_power_w + jammer.interference_w(env.jammer_xy, env.gbs_xy, cfg)[:, None]
    sinr_u = cfg.uav_tx_power_w * h_uav / noise  # [B, K, M]
    sinr_v = cfg.gv_tx_power_w * h_gv / noise
    bu, bv = sinr_u.argmax(-1), sinr_v.argmax(-1)
    alive = env.uav_alive
    q = np.arange(m)
    eps = ((bu[..., None] == q) & alive[..., None]).sum(1) + (bv[..., None] == q).sum(1)
    eps = np.maximum(eps, 1)  # [B, M]
    rate_u = (
        cfg.bandwidth_hz
        / np.take_along_axis(eps, bu, 1)
        * np.log2(1.0 + np.take_along_axis(sinr_u, bu[..., None], 2)[..., 0])
    )
    rate_v = (
        cfg.bandwidth_hz
        / np.take_along_axis(eps, bv, 1)
        * np.log2(1.0 + np.take_along_axis(sinr_v, bv[..., None], 2)[..., 0])
    )
    lam_u = rate_u * cfg.cycles_per_bit / (rate_u * cfg.cycles_per_bit + cfg.uav_cpu_hz)
    lam_v = rate_v * cfg.cycles_per_bit / (rate_v * cfg.cycles_per_bit + cfg.gv_cpu_hz)
    return np.stack(
        [
            codec.encode_association(bu, m),
            codec.encode_association(bv, m),
            codec.encode_offload(lam_u),
            codec.encode_offload(lam_v),
        ],
        axis=-1,
    )


def _assemble(comm: np.ndarray, direction: np.ndarray, u_z: np.ndarray) -> np.ndarray:
    heading = codec.encode_direction(direction)
    return np.concatenate([comm, heading, u_z[..., None]], axis=-1)


# --- lawnmower ---------------------------------------------------------------------------
def _split(pairs: int) -> tuple[int, int]:
    """(rows, cols) of the K-rectangle partition."""
    return {1: (1, 1), 2: (1, 2), 3: (1, 3), 4: (2, 2), 5: (1, 5), 6: (2, 3)}.get(pairs, (1, pairs))


def _bounds(n: int, parts: int) -> list[tuple[int, int]]:
    edges = [round(i * n / parts) for i in range(parts + 1)]
    return [(edges[i], edges[i + 1] - 1) for i in range(parts)]


def sweep_cycles(cells_per_side: int, start_cells: np.ndarray) -> list[list[tuple[int, int]]]:
    """One closed boustrophedon tour (0-based cells, straight moves only) per pair."""
    n, k = cells_per_side, len(start_cells)
    rows, cols = _split(k)
    rects = [(xs, ys) for ys in _bounds(n, rows) for xs in _bounds(n, cols)]
    centres = [((a + b) / 2, (c + d) / 2) for (a, b), (c, d) in rects]

    def cost(perm: tuple[int, ...]) -> float:
        return sum(math.dist(start_cells[i], centres[j]) for i, j in enumerate(perm))

    best = min(itertools.permutations(range(k)), key=cost)
    tours = []
    for i, j in enumerate(best):
        (x0, x1), (y0, y1) = rects[j]
        sx, sy = start_cells[i]
        xs = list(range(x0, x1 + 1))
        ys = list(range(y0, y1 + 1))
        if abs(sx - x1) < abs(sx - x0):
            xs.reverse()
        if abs(sy - y1) < abs(sy - y0):
            ys.reverse()
        path = [(x, y) for r, y in enumerate(ys) for x in (xs if r % 2 == 0 else xs[::-1])]
        tours.append(path + path[-2:0:-1] if len(path) > 1 else path)
    return tours


def _direction_to(cell: tuple[int, int], goal: tuple[int, int]) -> int:
    """Straight move index (x first) from ``cell`` toward ``goal``."""
    dx, dy = goal[0] - cell[0], goal[1] - cell[1]
    if dx != 0:
        return 2 if dx > 0 else 6
    if dy != 0:
        return 0 if dy > 0 else 4
    return 0


class LawnmowerPolicy(Policy):
    """Boustrophedon over each pair's own rectangle, fixed altitude, best-SINR GBS, lambda*."""

    def __init__(self, env: BatchedSearchEnv, seed: int) -> None:
        super().__init__(env, seed)
        self.tours = sweep_cycles(env.cfg.cells_per_side, env.start_cells)
        self._first = [{c: i for i, c in reversed(list(enumerate(t)))} for t in self.tours]
        self._pos = np.zeros((env.batch_size, env.n_agents), dtype=np.int64)

    def reset(self, seeds: list[int] | tuple[int, ...]) -> None:
        self._pos = np.zeros((len(seeds), self.env.n_agents), dtype=np.int64)

    def act(self, env: BatchedSearchEnv) -> np.ndarray:
        b, k = env.batch_size, env.n_agents
        direction = np.zeros((b, k), dtype=np.int64)
        for j in range(k):
            tour, first = self.tours[j], self._first[j]
            for i in range(b):
                cell = (int(env.cells[i, j, 0]), int(env.cells[i, j, 1]))
                cur = int(self._pos[i, j]) if tour[self._pos[i, j]] == cell else first.get(cell)
                if cur is None:  # outside its rectangle: head for the tour start
                    goal, self._pos[i, j] = tour[0], 0
                elif len(tour) == 1:  # one-cell rectangle: step out and back
                    goal = (cell[0] + (1 if cell[0] == 0 else -1), cell[1])
                    self._pos[i, j] = 0
                else:
                    self._pos[i, j] = (cur + 1) % len(tour)
                    goal = tour[self._pos[i, j]]
                direction[i, j] = _direction_to(cell, goal)
        next_cells = env.cells + codec.DIRECTIONS[direction]
        comm = communication_proxies(env, next_cells, env.altitude_m)
        return _assemble(comm, direction, np.zeros((b, k)))


# --- greedy ------------------------------------------------------------------------------
_CLIMB_CHOICES = np.array([-1.0, -0.5, 0.0, 0.5, 1.0])
# straight moves first on equal uncertainty (they take less time), then compass order
_DIR_PRIORITY = np.array([0, 2, 4, 6, 1, 3, 5, 7])


class GreedyPolicy(Policy):
    """Most-uncertain neighbour, no two pairs into one cell, best-SINR altitude, GBS, lambda*."""

    def act(self, env: BatchedSearchEnv) -> np.ndarray:
        cfg = env.cfg
        n = cfg.cells_per_side
        b, k = env.batch_size, env.n_agents
        rows = np.arange(b)
        u = env.u
        valid = codec.valid_directions(env.cells, n)  # [B, K, 8]
        nxt = env.cells[:, :, None, :] + codec.DIRECTIONS  # [B, K, 8, 2]
        nx, ny = np.clip(nxt[..., 0], 0, n - 1), np.clip(nxt[..., 1], 0, n - 1)
        value = u[rows[:, None, None], ny, nx]  # [B, K, 8]
        taken = np.full((b, n * n), False)
        direction = np.zeros((b, k), dtype=np.int64)
        for j in range(k):  # sequential so later pairs avoid earlier pairs' cells
            flat = ny[:, j] * n + nx[:, j]  # [B, 8]
            score = np.where(valid[:, j], value[:, j], -np.inf)[:, _DIR_PRIORITY]
            blocked = taken[rows[:, None], flat[:, _DIR_PRIORITY]]
            free = np.where(blocked, -np.inf, score)
            use_free = np.isfinite(free).any(1)
            pick = np.where(use_free, free.argmax(1), score.argmax(1))
            direction[:, j] = _DIR_PRIORITY[pick]
            taken[rows, flat[rows, direction[:, j]]] = True
        next_cells = env.cells + codec.DIRECTIONS[direction]
        move_s = codec.move_time_s(direction, cfg)
        # altitude: best UAV SINR among the climb choices
        pos = (next_cells + 0.5) * cfg.cell_side_m
        alts = np.clip(
            env.altitude_m[..., None]
            + _CLIMB_CHOICES * cfg.max_vertical_speed_mps * move_s[..., None],
            cfg.altitude_min_m,
            cfg.altitude_max_m,
        )  # [B, K, 5]
        noise = cfg.noise_power_w + jammer.interference_w(env.jammer_xy, env.gbs_xy, cfg)
        h_uav, _ = link_gains(
            cfg, np.broadcast_to(pos[:, :, None, :], (*alts.shape, 2)), alts
        )  # [B, K, 5, M]
        best_sinr = (h_uav / noise[:, None, None, :]).max(-1)
        choice = best_sinr.argmax(-1)
        u_z = _CLIMB_CHOICES[choice]
        next_alt = np.take_along_axis(alts, choice[..., None], -1)[..., 0]
        comm = communication_proxies(env, next_cells, next_alt)
        return _assemble(comm, direction, u_z)


_POLICIES: dict[str, type[RandomPolicy | LawnmowerPolicy | GreedyPolicy]] = {
    "random": RandomPolicy,
    "lawnmower": LawnmowerPolicy,
    "greedy": GreedyPolicy,
}


def make_policy(name: str, env: BatchedSearchEnv, seed: int = 0) -> Policy:
    """A baseline policy by name (one of ``BASELINES``)."""
    if name not in _POLICIES:
        raise UserInputError("policy", f"must be one of {', '.join(BASELINES)}, got {name!r}")
    return _POLICIES[name](env, seed)


# --- analytic bound (env_model §5) -------------------------------------------------------
def uncertainty_lower_bound(
    pairs: int,
    detection_accuracy: float,
    mean_slot_s: float | None = None,
    mission_time_s: float = 240.0,
    cells: int = 100,
    joint_detection: bool = True,
    max_slots: int = 180,
) -> float:
    """Mean-over-cells lower bound on the final uncertainty (env_model §5).

    N = min(max_slots, floor(T / mean_slot_s)) slots (``None``: the max_slots cap), V = K N
    visits spread as evenly as possible: U_min = (C - r) q^m + r q^(m+1), m = V // C, r = V % C,
    q = 1 - rho (interpretation A) or (1 - rho)^2 (``joint_detection=False``, interpretation B).
    """
    if not isinstance(pairs, int) or pairs < 1:
        raise UserInputError("pairs", f"must be an integer >= 1, got {pairs!r}")
    if not 0.0 < detection_accuracy < 1.0:
        raise UserInputError("detection_accuracy", f"must be in (0, 1), got {detection_accuracy}")
    if mission_time_s <= 0:
        raise UserInputError("mission_time_s", f"must be > 0, got {mission_time_s}")
    if cells < 1:
        raise UserInputError("cells", f"must be >= 1, got {cells}")
    if max_slots < 1:
        raise UserInputError("max_slots", f"must be >= 1, got {max_slots}")
    slots = max_slots
    if mean_slot_s is not None:
        if not mean_slot_s > 0:
            raise UserInputError("mean_slot_s", f"must be > 0, got {mean_slot_s}")
        slots = min(max_slots, math.floor(mission_time_s / mean_slot_s + 1e-9))
    q = 1.0 - detection_accuracy
    if not joint_detection:
        q = q * q
    visits = pairs * slots
    m, r = divmod(visits, cells)
    return ((cells - r) * q**m + r * q ** (m + 1)) / cells
