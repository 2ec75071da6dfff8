"""Non-learning policies and the analytic lower bound of env_model §5.

Policies produce proxy actions ``[B, K, 7]`` so they go through the same codec as the learners.
They read the simulator's state (cells, altitudes, energies, last jammer position, observed
fading in block_csi) as a centralised heuristic would.

- ``random``: uniform proxies in [-1, 1] from the policy's own seeded generator;
- ``lawnmower``: the env_model §8 heuristic. The grid is split into K rectangles, each pair sweeps
  its own rectangle as a boustrophedon of straight moves (forth and back), at fixed altitude;
- ``greedy``: move to the neighbouring cell with the most uncertainty (ties: straight moves first),
  skipping cells that pairs earlier in the order enter this slot; altitude from
  {-1, -0.5, 0, 0.5, 1} x the climb limit maximising the UAV's best expected SINR;
- ``greedy_local``: the strongest simple rule found (learning_diagnosis.md): ``greedy``'s moves
  and altitude, the GV always computes locally (lambda_V = 0), the UAV offloads at lambda* to the
  GBS of best expected SINR, with eps counting the transmitting UAVs only.

The heuristics associate each device with the GBS of best expected SINR given the jammer's last
position (expected fading, or the observed g^V in block_csi) and offload at the delay-balancing
rate lambda* = R C / (R C + f) with R = W / eps log2(1 + SINR), eps = devices on that GBS.
Proxies are encoded with the env's own codec (``env.codec``), so every policy acts the same under
"landed" and "unbiased" (up to the rounding of the offloading encoder).

The deterministic heuristics ignore their ``seed``: two runs that differ only in the run seed
evaluate identical episodes (the evaluation env seeds fix the fading); only ``random`` varies.
"""

from __future__ import annotations

import abc
import itertools
import math

import numpy as np

from uavsearch.config import ScenarioConfig
from uavsearch.env import codec, jammer
from uavsearch.env.core import BatchedSearchEnv, link_gains
from uavsearch.errors import UserInputError

BASELINES = ("random", "lawnmower", "greedy", "greedy_local")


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
    env: BatchedSearchEnv,
    next_cells: np.ndarray,
    next_altitude_m: np.ndarray,
    gv_local: bool = False,
) -> np.ndarray:
    """[B, K, 4] proxies (b_U, b_V, lambda_U, lambda_V): best expected SINR GBS, lambda*;
    ``gv_local``: lambda_V = 0 and the GVs are not counted in eps."""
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
    eps = ((bu[..., None] == q) & alive[..., None]).sum(1)
    if not gv_local:
        eps = eps + (bv[..., None] == q).sum(1)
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
    if gv_local:
        lam_v = np.zeros_like(lam_v)
    return np.stack(
        [
            env.codec.encode_gbs(bu, next_cells, cfg),
            env.codec.encode_gbs(bv, next_cells, cfg),
            env.codec.encode_offload(lam_u),
            env.codec.encode_offload(lam_v),
        ],
        axis=-1,
    )


def _assemble(
    env: BatchedSearchEnv, comm: np.ndarray, direction: np.ndarray, u_z: np.ndarray
) -> np.ndarray:
    heading = env.codec.encode_direction(direction)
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
        return _assemble(env, comm, direction, np.zeros((b, k)))


# --- greedy ------------------------------------------------------------------------------
_CLIMB_CHOICES = np.array([-1.0, -0.5, 0.0, 0.5, 1.0])
# straight moves first on equal uncertainty (they take less time), then compass order
_DIR_PRIORITY = np.array([0, 2, 4, 6, 1, 3, 5, 7])


class GreedyPolicy(Policy):
    """Most-uncertain neighbour, no two pairs into one cell, best-SINR altitude, GBS, lambda*."""

    gv_local = False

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
        comm = communication_proxies(env, next_cells, next_alt, gv_local=self.gv_local)
        return _assemble(env, comm, direction, u_z)


class GreedyLocalPolicy(GreedyPolicy):
    """``greedy`` with the GV always computing locally (lambda_V = 0): the strongest simple rule,
    since the GV link's fading is drawn per slot and not observed in the paper preset."""

    gv_local = True


_POLICIES: dict[str, type[Policy]] = {
    "random": RandomPolicy,
    "lawnmower": LawnmowerPolicy,
    "greedy": GreedyPolicy,
    "greedy_local": GreedyLocalPolicy,
}


def make_policy(name: str, env: BatchedSearchEnv, seed: int = 0) -> Policy:
    """A baseline policy by name (one of ``BASELINES``)."""
    if name not in _POLICIES:
        raise UserInputError("policy", f"must be one of {', '.join(BASELINES)}, got {name!r}")
    return _POLICIES[name](env, seed)


# --- analytic bounds (env_model §5) ------------------------------------------------------
_DEFAULT = ScenarioConfig()
#: one straight move of the default scenario (20 m at 15 m/s): the shortest slot when compute and
#: transmission take no time; ``uncertainty_lower_bound`` uses it when no slot length is given
STRAIGHT_MOVE_S = _DEFAULT.cell_side_m / _DEFAULT.horizontal_speed_mps
MAX_PAIRS = 6  # the pair counts with defined start cells (config.ScenarioConfig.pairs)


def _check_number(name: str, value: object, low: float, high: float, closed: bool) -> float:
    """A finite real in (low, high) (``closed``: [low, high]) or a UserInputError naming it."""
    ok = isinstance(value, (int, float)) and not isinstance(value, bool)
    v = float(value) if ok else math.nan  # type: ignore[arg-type]
    inside = low <= v <= high if closed else low < v < high
    if not (ok and math.isfinite(v) and inside):
        bounds = f"[{low:g}, {high:g}]" if closed else f"({low:g}, {high:g})"
        raise UserInputError(name, f"must be a finite number in {bounds}, got {value!r}")
    return v


def _check_int(name: str, value: object, low: int, high: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise UserInputError(name, f"must be an integer, got {value!r}")
    if value < low or (high is not None and value > high):
        span = f"{low}..{high}" if high is not None else f">= {low}"
        raise UserInputError(name, f"must be in {span}, got {value}")
    return int(value)


def bound_slots(
    mean_slot_s: float | None = None, mission_time_s: float = 240.0, max_slots: int = 180
) -> int:
    """N = min(max_slots, floor(T / t)) of :func:`uncertainty_lower_bound` (t = ``mean_slot_s``,
    ``None``: one straight move, ``STRAIGHT_MOVE_S``)."""
    mission = _check_number("mission_time_s", mission_time_s, 0.0, math.inf, closed=False)
    max_slots = _check_int("max_slots", max_slots, 1)
    slot = STRAIGHT_MOVE_S
    if mean_slot_s is not None:
        slot = _check_number("mean_slot_s", mean_slot_s, 0.0, math.inf, closed=False)
    return min(max_slots, math.floor(mission / slot + 1e-9))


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

    N = min(max_slots, floor(T / t)) slots of length t = ``mean_slot_s`` (``None``: one straight
    move, ``STRAIGHT_MOVE_S`` = 4/3 s, the zero-delay limit: N = 180 for T = 240 s), V = K N visits
    spread as evenly as possible: U_min = (C - r) q^m + r q^(m+1), m = V // C, r = V % C,
    q = 1 - rho (interpretation A) or (1 - rho)^2 (``joint_detection=False``, interpretation B).
    Valid for every episode whose slots all last at least t; with ``mean_slot_s`` the mean
    slot length of an episode it is the §5 sensitivity estimate (a bound for that episode's N).
    """
    pairs = _check_int("pairs", pairs, 1, MAX_PAIRS)
    rho = _check_number("detection_accuracy", detection_accuracy, 0.0, 1.0, closed=False)
    mission = _check_number("mission_time_s", mission_time_s, 0.0, math.inf, closed=False)
    cells = _check_int("cells", cells, 1)
    max_slots = _check_int("max_slots", max_slots, 1)
    slots = bound_slots(mean_slot_s, mission, max_slots)
    q = 1.0 - rho
    if not joint_detection:
        q = q * q
    visits = pairs * slots
    m, r = divmod(visits, cells)
    return ((cells - r) * q**m + r * q ** (m + 1)) / cells


def _best_rates_bps(cfg: ScenarioConfig) -> tuple[np.ndarray, np.ndarray]:
    """Upper bounds on one device's rate at each GBS when it is alone there and nobody jams,
    [M] each (UAV, GV); the GV's is infinite under Rayleigh fading (g^V is unbounded)."""
    gbs = np.asarray(cfg.gbs_positions_m, dtype=np.float64)
    n, lc = cfg.cells_per_side, cfg.cell_side_m
    centre = (np.arange(n) + 0.5) * lc
    dx = centre[:, None, None] - gbs[:, 0]
    dy = centre[None, :, None] - gbs[:, 1]
    dh2 = (dx * dx + dy * dy).reshape(-1, gbs.shape[0]).min(0)  # nearest cell centre, [M]
    # eq. (1) with P_LoS in [0, 1] -> excess loss >= min(eta_LoS, eta_NLoS); d >= H_min - H_b
    d_uav = np.sqrt(dh2 + (cfg.altitude_min_m - cfg.gbs_height_m) ** 2)
    excess_db = min(cfg.eta_los_db, cfg.eta_nlos_db)
    kd = 4.0 * math.pi * cfg.carrier_frequency_hz / cfg.speed_of_light_mps * d_uav
    h_uav = 10.0 ** (-excess_db / 10.0) / (kd * kd)
    rate_uav = cfg.bandwidth_hz * np.log2(1.0 + cfg.uav_tx_power_w * h_uav / cfg.noise_power_w)
    if cfg.fading != "mean":
        return rate_uav, np.full(gbs.shape[0], math.inf)
    h_gv = cfg.reference_gain_1m * (dh2 + cfg.gbs_height_m**2) ** (-cfg.pathloss_exponent_gv / 2)
    rate_gv = cfg.bandwidth_hz * np.log2(1.0 + cfg.gv_tx_power_w * h_gv / cfg.noise_power_w)
    return rate_uav, rate_gv


def _compositions(total: int, parts: int):
    """Every tuple of ``parts`` non-negative ints with sum <= ``total``."""
    if parts == 0:
        yield ()
        return
    for first in range(total + 1):
        for rest in _compositions(total - first, parts - 1):
            yield (first, *rest)


def _least_device_delay_s(cfg: ScenarioConfig, uavs_alive: int) -> float:
    """min over every association / offloading choice of max over devices of the device delay
    max(T_loc, T_tr) (eqs. 3-4), with ``uavs_alive`` UAVs and K GVs, each connected device at
    its best rate R / eps (eps = devices sharing its GBS, A7) and no jamming."""
    rate_u, rate_v = _best_rates_bps(cfg)
    m, k = cfg.gbs_count, cfg.pairs
    per_cycle_u = cfg.uav_cpu_hz / cfg.cycles_per_bit  # f / C: local bits per second
    per_cycle_v = cfg.gv_cpu_hz / cfg.cycles_per_bit
    local_u = cfg.uav_task_bits / per_cycle_u  # lambda = 0: T_loc = D C / f
    local_v = cfg.gv_task_bits / per_cycle_v
    best = math.inf
    for uavs in _compositions(uavs_alive, m):  # connected UAVs per GBS, the rest compute locally
        for gvs in _compositions(k, m):
            worst = local_u if sum(uavs) < uavs_alive else 0.0
            worst = max(worst, local_v if sum(gvs) < k else 0.0)
            for q in range(m):
                eps = uavs[q] + gvs[q]
                # min over lambda of max((1 - lambda) D C / f, lambda D / R) = D / (R + f / C)
                if uavs[q]:
                    worst = max(worst, cfg.uav_task_bits / (rate_u[q] / eps + per_cycle_u))
                if gvs[q] and math.isfinite(rate_v[q]):
                    worst = max(worst, cfg.gv_task_bits / (rate_v[q] / eps + per_cycle_v))
            best = min(best, worst)
    return best


def min_slot_length_s(scenario: ScenarioConfig, uavs_alive: int | None = None) -> float:
    """The shortest slot the model allows with ``uavs_alive`` live UAVs (default: all K).

    t[n] = max_k (t_move_k + max(T_loc_U, T_loc_V, T_tr_U, T_tr_V)) (env_model §2 step 7), so
    t[n] >= t_move + min over the slot's choices of the largest device delay, where

    - t_move >= L_c / V^h, one straight move: every pair moves one cell every slot (§5);
    - a device that computes locally (lambda <= lambda_min) takes D C / f (eq. 3): 3 s for a
      UAV, 0.5 s for a GV at the defaults;
    - a device that offloads to GBS q takes at least min over lambda of max((1 - lambda) D C / f,
      lambda D / R) = D / (R + f / C) (the closed form of §2), with R at its best: no jamming
      (interference >= 0), the bandwidth W / eps split over the eps devices connected to q (A7),
      and the best channel the model allows: for the UAV eq. (1) with P_LoS = 1 at the cell
      centre nearest to q and the lowest altitude H_min (d >= H_min - H_b); for the GV,
      beta_0 g d^-alpha with d >= H_b, where Rayleigh fading ("blind", "block_csi") is
      unbounded, so an offloading GV costs nothing but its connection; with fading "mean", g = 1;
    - edge computing and the download take 0 s (A15).

    The minimum is taken over every split of the live UAVs and the K GVs between local
    computing and the M GBSs. At the defaults (K = 4): all 8 devices offload, 4 per GBS, and
    the UAVs' D_U / (R_max / 4 + f_U / C) = 0.484 s gives 4/3 + 0.484 = 1.817 s.
    """
    k = scenario.pairs
    alive = k if uavs_alive is None else _check_int("uavs_alive", uavs_alive, 0, k)
    move_s = scenario.cell_side_m / scenario.horizontal_speed_mps
    return float(move_s + _least_device_delay_s(scenario, alive))


def tight_lower_bound(scenario: ScenarioConfig) -> float:
    """A lower bound on the final mean uncertainty that uses the minimum slot lengths.

    A slot with j live UAVs lasts at least ``min_slot_length_s(scenario, j)`` and multiplies the
    visited cells by at most j factors (1 - rho) and K - j factors (1 - rho / 2) (S1 and
    co-location only weaken them). So the total log-reduction sum_i -ln(u_i) over the cells is
    at most X = min(T max_j r_j, N_max K l_A), r_j = (j l_A + (K - j) l_G) / t_min(j),
    l_A = -ln(1 - rho), l_G = -ln(1 - rho / 2): the completed slots fit in T (C1) and number at
    most N_max. By convexity of exp (Jensen), mean_i u_i >= exp(-X / C). The result is the
    larger of that and the zero-delay bound ``uncertainty_lower_bound`` (both are valid).
    Battery exhaustion is covered (j < K); it assumes the paper's search model (A1-A5).

    ``uncertainty_lower_bound(K, rho, mean_slot_s=min_slot_length_s(scenario))`` (the even
    integer spread over floor(T / t_min) slots) is slightly higher and valid for episodes in
    which every UAV keeps flying.
    """
    k, rho = scenario.pairs, scenario.detection_accuracy
    l_a, l_g = -math.log1p(-rho), -math.log1p(-rho / 2.0)
    rate = max((j * l_a + (k - j) * l_g) / min_slot_length_s(scenario, j) for j in range(k + 1))
    log_reduction = min(scenario.mission_time_s * rate, scenario.max_slots * k * l_a)
    zero_delay = uncertainty_lower_bound(
        k,
        rho,
        mean_slot_s=scenario.cell_side_m / scenario.horizontal_speed_mps,
        mission_time_s=scenario.mission_time_s,
        cells=scenario.cells,
        max_slots=scenario.max_slots,
    )
    return max(math.exp(-log_reduction / scenario.cells), zero_delay)
