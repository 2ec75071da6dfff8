"""``BatchedSearchEnv``: B independent episodes of the UAV-GV search, vectorised with numpy.

Shapes: B episodes, K pairs, M GBSs, N x N cells. ``u[b, iy, ix]`` (row = y, so a row-major
flattening is the paper's 100-value map and ``imshow(origin="lower")`` draws north up).

One step = one slot of env_model §2 / §6:
1. decode the proxy actions (codec, C2-C5); the UAV takes part iff its energy at the *start* of
   the slot is below E_b (A1), otherwise the pair searches with the GV only (rho / 2);
2. pairs move one cell; the jammer moves in-slot (leader-follower) for tau = max_k t_move (A10);
3. all links use the new positions (A17); receiver-side jamming at every GBS (A25); bandwidth
   W / eps_q over devices with b = q and lambda > lambda_min (A7, A16; a device below lambda_min
   computes everything locally); edge compute and download take 0 s (A15);
4. t[n] = max_k (t_move_k + max(T_loc_U, T_loc_V, T_tr_U, T_tr_V)) (A9, A26);
5. complete-or-discard (A8): if t[n] > T_r the slot's searches are not applied, every agent gets
   -lambda_1 T_r and the episode ends, so the charged durations sum to T (C1); cap N_max slots;
6. search (eq. 5, A2-A5): each visit multiplies u by (1 - rho_k); m pairs entering one cell give
   u prod_j (1 - rho_j) and share the reduction equally; start cells are not searched (A4);
7. reward (7) per agent: own share of the actual reduction minus lambda_1 t[n] (A20).

Fading (A12): each episode's Exp(1) gains (g^V per pair and GBS, g^J per GBS, per slot) are the
stream of ``np.random.default_rng(seed)``, drawn at reset (``FadingStream`` reseeds one PCG64 in
place, which is cheaper than building a generator), so a batched run equals B separate runs.
Rows never interact: ``reset_rows`` restarts some rows while the others carry on, and an
episode in any row equals, bit for bit, the same episode in a B = 1 env. ``blind``: g^V floored at g_min, not observed; ``block_csi``: the same
draws, observed before acting; ``mean``: g = 1.

Observation (env_model §6, A6) per agent: [u (N*N, row-major y then x); T_r / T; x / side,
y / side, (H - H_min) / (H_max - H_min) (0 once the UAV is exhausted); min(E / E_b, 1)]
(+ the other pairs' (x, y, h) with ``observe_other_pairs``, + last-slot interference-plus-noise
per GBS in dB above the noise floor / 50 with ``observe_interference`` (A11), + this slot's g^V
per GBS as 1 - exp(-g) in ``block_csi``). Global state: [u; T_r / T; (x, y, h) per pair;
E / E_b per pair] (+ jammer (x, y) / side and the interference feature with
``observe_interference``, + every pair's observed g^V in ``block_csi``). All values in [0, 1].

Options (interface, not physics): ``codec=`` picks the proxy decoding (codec.py: "landed" or
"unbiased"); ``observation="egocentric"`` appends to each agent's observation the 5 x 5 window of
u centred on its cell (``WINDOW_OUTSIDE`` = 0 outside the grid) and appends every pair's window,
pair by pair, to the global state (the centralised critics value a move by the cells around the
pair); ``observation="sectors"`` appends the window and 8 sector means (per compass direction,
the 1/distance-weighted mean u of the cells in its 45-degree sector: where uncertainty is left
beyond the window), to the observation and, per pair, to the state. Both are deterministic
functions of the paper's state (u and the pair's cell). ``step.info["direction"]`` is the
compass index moved (-1: no move), ``info["truncated"]`` marks an end by the N_max cap only.

``FastSingleEnv`` (bottom of this file) is the B = 1 specialisation used by the PettingZoo env.
"""

from __future__ import annotations

import copy
import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from uavsearch.config import ScenarioConfig
from uavsearch.env import codec, jammer, model
from uavsearch.errors import UserInputError

_codec = codec  # the module, where a method's argument is called ``codec``

_INTERFERENCE_RANGE_DB = 50.0  # normalisation of the observed interference-plus-noise
OBSERVATIONS = ("paper", "egocentric", "sectors")
#: side of the egocentric window of the uncertainty map (odd; centred on the pair's cell)
WINDOW = 5
#: value of the window's cells that lie outside the grid: 0, "nothing left to find there"
WINDOW_OUTSIDE = 0.0
#: values each agent gets beyond the paper's observation, per observation encoding
EXTRA_DIMS = {"paper": 0, "egocentric": WINDOW * WINDOW, "sectors": WINDOW * WINDOW + 8}


@functools.lru_cache(maxsize=8)
def sector_weights(cells_per_side: int) -> np.ndarray:
    """[N*N, 8, N*N] float32: row p (a pair's cell, row-major y then x) gives, per compass
    direction d (``codec.DIRECTIONS`` order N, NE, ..., NW), the weights over the map whose
    dot product with u is the 1/distance-weighted mean uncertainty of the cells in d's 45-degree
    sector seen from p (nearest compass bearing; integer offsets never tie). Distance is
    Chebyshev (moves to reach the cell). A sector with no cell (the pair at a border) is all 0:
    "nothing left to find there", as outside the window."""
    n = cells_per_side
    ys, xs = np.divmod(np.arange(n * n), n)
    unit = _codec.DIRECTIONS / np.linalg.norm(_codec.DIRECTIONS, axis=1, keepdims=True)
    out = np.zeros((n * n, 8, n * n), np.float64)
    for p in range(n * n):
        dx, dy = xs - xs[p], ys - ys[p]
        other = (dx != 0) | (dy != 0)
        offsets = np.stack([dx, dy], 1)[other].astype(np.float64)
        sector = (offsets / np.linalg.norm(offsets, axis=1, keepdims=True) @ unit.T).argmax(1)
        weight = 1.0 / np.maximum(np.abs(dx), np.abs(dy))[other]
        cells = np.flatnonzero(other)
        for d in range(8):
            inside = sector == d
            if inside.any():
                out[p, d, cells[inside]] = weight[inside] / weight[inside].sum()
    return out.astype(np.float32)


def sector_means(weights: np.ndarray, u: np.ndarray) -> np.ndarray:
    """``(weights * u).sum(-1)`` in float64, cast to float32: the same numbers for one pair or a
    batch (one row-wise sum order), so the batched core and ``FastSingleEnv`` agree bit for bit."""
    return (weights.astype(np.float64) * np.asarray(u, np.float64)).sum(-1).astype(np.float32)


#: PCG64's 128-bit LCG multiplier (numpy's PCG_DEFAULT_MULTIPLIER_128) and mask
_PCG_MULTIPLIER = (2549297995355413924 << 64) + 4865540595714422341
_MASK128 = (1 << 128) - 1


def _pcg64_state(seed: int) -> Any:
    """The state of ``np.random.PCG64(seed)`` (numpy's ``pcg64_set_seed`` on the SeedSequence
    words), without constructing a bit generator."""
    words = np.random.SeedSequence(seed).generate_state(4, np.uint64).tolist()
    initstate, initseq = (words[0] << 64) | words[1], (words[2] << 64) | words[3]
    inc = ((initseq << 1) | 1) & _MASK128
    state = (inc + initstate) & _MASK128  # state = 0; step; state += initstate
    state = (state * _PCG_MULTIPLIER + inc) & _MASK128  # step
    return {
        "bit_generator": "PCG64",
        "state": {"state": state, "inc": inc},
        "has_uint32": 0,
        "uinteger": 0,
    }


class FadingStream:
    """Exp(1) draws exactly equal to ``np.random.default_rng(seed).standard_exponential``, from
    one PCG64 reseeded in place: building a Generator per episode cost more than a slot."""

    def __init__(self) -> None:
        self._bits = np.random.PCG64(0)
        self._generator = np.random.Generator(self._bits)

    def fill(self, seed: int, out: np.ndarray) -> None:
        """Overwrite the contiguous float64 array ``out`` with seed ``seed``'s stream."""
        self._bits.state = _pcg64_state(seed)
        self._generator.standard_exponential(out=out)


def _check_seed(seed: object) -> int:
    """An episode seed: an integer >= 0 (numpy's SeedSequence rule)."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise UserInputError("seeds", f"each seed must be an integer >= 0, got {seed!r}")
    return int(seed)


def _checked_scenario(scenario: object) -> ScenarioConfig:
    """A ScenarioConfig, validated again (:meth:`ScenarioConfig.revalidated`): an out-of-range
    value of a ``model_copy(update=...)`` would be simulated silently (an accuracy of 1.5) or
    fail deep in numpy (9 pairs)."""
    if not isinstance(scenario, ScenarioConfig):
        raise UserInputError(
            "scenario",
            f"must be a ScenarioConfig (ScenarioConfig.from_preset(...)), "
            f"got {type(scenario).__name__}",
        )
    return scenario.revalidated()


def _check_finite(actions: np.ndarray) -> None:
    """Refuse NaN or inf proxies (a diverged policy would otherwise step silently: clipping and
    the codec keep a NaN, and the episode runs on with plausible rewards)."""
    if np.isfinite(actions).all():  # the usual case: one pass, no per-row work
        return
    rows = np.flatnonzero(~np.isfinite(actions).all(axis=(1, 2)))
    shown = ", ".join(map(str, rows[:5])) + (", ..." if rows.size > 5 else "")
    raise UserInputError("actions", f"must be finite (no NaN or inf); not in batch row {shown}")


@dataclass
class StepResult:
    """Output of one ``BatchedSearchEnv.step``."""

    obs: np.ndarray  # [B, K, obs_dim] float32
    state: np.ndarray  # [B, state_dim] float32
    rewards: np.ndarray  # [B, K] float32
    done: np.ndarray  # [B] bool
    info: dict[str, np.ndarray] = field(default_factory=dict)


def uav_gain(cfg: ScenarioConfig, dh2: np.ndarray, dz: np.ndarray) -> np.ndarray:
    """Eq. (1) from the squared horizontal distance and the height above the GBS antenna."""
    theta = np.degrees(np.arctan2(dz, np.sqrt(dh2)))
    p_los = model.los_probability(theta, cfg.los_a1, cfg.los_a2)
    return model.uav_channel_gain(
        np.sqrt(dh2 + dz * dz),
        p_los,
        cfg.eta_los_db,
        cfg.eta_nlos_db,
        cfg.carrier_frequency_hz,
        cfg.speed_of_light_mps,
    )


def gv_mean_gain(cfg: ScenarioConfig, dh2: np.ndarray) -> np.ndarray:
    """beta_0 d^-alpha of the GV -> GBS link without fading (GV antenna at 0 m, A24)."""
    d2 = dh2 + cfg.gbs_height_m**2
    return cfg.reference_gain_1m * model.inverse_power(d2, cfg.pathloss_exponent_gv)


def link_gains(
    cfg: ScenarioConfig, pos_xy: np.ndarray, altitude_m: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Gains to every GBS: UAV (eq. 1) and GV without fading (beta_0 d^-alpha), each [B, K, M]."""
    gbs = np.asarray(cfg.gbs_positions_m, dtype=np.float64)
    dx = pos_xy[..., 0, None] - gbs[:, 0]
    dy = pos_xy[..., 1, None] - gbs[:, 1]
    dh2 = dx * dx + dy * dy  # [B, K, M]
    dz = (altitude_m - cfg.gbs_height_m)[..., None]
    return uav_gain(cfg, dh2, dz), gv_mean_gain(cfg, dh2)


class BatchedSearchEnv:
    """B independent episodes; see the module docstring for the slot semantics."""

    action_dim = codec.ACTION_DIM

    def __init__(
        self,
        scenario: ScenarioConfig,
        batch_size: int,
        *,
        codec: str = "landed",
        observation: str = "paper",
    ) -> None:
        if not isinstance(batch_size, int) or batch_size < 1:
            raise UserInputError("batch_size", f"must be an integer >= 1, got {batch_size!r}")
        if observation not in OBSERVATIONS:
            raise UserInputError(
                "observation", f"must be one of {', '.join(OBSERVATIONS)}, got {observation!r}"
            )
        self.cfg = cfg = _checked_scenario(scenario)
        self.batch_size = batch_size
        self.codec = _codec.get_codec(codec)
        self.observation = observation
        self.n_agents = cfg.pairs
        k, m, n = cfg.pairs, cfg.gbs_count, cfg.cells_per_side
        self._gbs_xy = np.asarray(cfg.gbs_positions_m, dtype=np.float64)
        self._start_cells = np.asarray(cfg.start_cells, dtype=np.int64) - 1  # [K, 2]
        self._cruise_w = float(model.propulsion_power_w(cfg.horizontal_speed_mps, cfg))
        self._hover_w = float(model.propulsion_power_w(0.0, cfg))
        self._cpu_j = (
            cfg.cpu_energy_coefficient * cfg.uav_cpu_hz**2 * cfg.uav_task_bits * cfg.cycles_per_bit
        )
        self._loc_u_s = cfg.uav_task_bits * cfg.cycles_per_bit / cfg.uav_cpu_hz
        self._loc_v_s = cfg.gv_task_bits * cfg.cycles_per_bit / cfg.gv_cpu_hz
        self._noise_db = 10.0 * math.log10(cfg.noise_power_w)
        # observation layout
        self.obs_dim = n * n + 5
        self.obs_dim += 3 * (k - 1) if cfg.observe_other_pairs else 0
        self.obs_dim += m if cfg.observe_interference else 0
        self.obs_dim += m if cfg.fading == "block_csi" else 0
        self._window_at = self.obs_dim
        self.obs_dim += EXTRA_DIMS[observation]
        self.state_dim = n * n + 1 + 4 * k
        self.state_dim += 2 + m if cfg.observe_interference else 0
        self.state_dim += k * m if cfg.fading == "block_csi" else 0
        # egocentric: the centralised critics see every pair's window too (a function of u)
        self._state_window_at = self.state_dim
        self.state_dim += k * EXTRA_DIMS[observation]
        self._rows = np.arange(batch_size)
        self._rows_k = self._rows[:, None]
        self._agents = np.arange(k)
        self._others = np.array([[j for j in range(k) if j != i] for i in range(k)], dtype=int)
        self._jammer_start = np.asarray(cfg.jammer_start_m, dtype=np.float64)
        # "previous slot" interference at reset: jammer at its start, expected fading
        self._reset_interference = (
            jammer.interference_w(self._jammer_start[None], self._gbs_xy, cfg)[0]
            + cfg.noise_power_w
        )
        self._stream = FadingStream()
        self._reset_done = False

    # ------------------------------------------------------------------ reset
    def reset(self, seeds: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
        """Start B episodes; ``seeds`` (length B) seed each episode's fading generator."""
        self._reset_state(seeds)
        return self._observe(), self._global_state()

    def reset_rows(
        self, rows: Sequence[int] | np.ndarray, seeds: Sequence[int]
    ) -> tuple[np.ndarray, np.ndarray]:
        """Start new episodes in the given rows only; the other rows carry on mid-episode.

        ``rows``: row indices, or a [B] bool mask; ``seeds``: one per selected row, in row order
        (with a mask, a length-B sequence indexed by row is accepted too). The rows' state,
        fading draws, metrics and accumulators are re-initialised exactly as ``reset`` does, so
        an episode run in row i equals, bit for bit, the same episode in a B = 1 env (rows
        never interact). Returns the observation and state of every row, [B, K, O] and [B, S].
        """
        b = self.batch_size
        mask = np.asarray(rows)
        if mask.dtype == bool:
            if mask.shape != (b,):
                raise UserInputError("rows", f"a bool mask needs shape ({b},), got {mask.shape}")
            index = np.flatnonzero(mask)
            seeds = list(seeds)
            if len(seeds) == b and index.size != b:
                seeds = [seeds[i] for i in index]
        else:
            index = mask.astype(np.int64).reshape(-1)
            if mask.size and not np.issubdtype(mask.dtype, np.integer):
                raise UserInputError(
                    "rows", f"must be int indices or a bool mask, got {mask.dtype}"
                )
            if ((index < 0) | (index >= b)).any():
                raise UserInputError("rows", f"indices must be in 0..{b - 1}, got {index.tolist()}")
            if np.unique(index).size != index.size:
                raise UserInputError("rows", f"indices must be distinct, got {index.tolist()}")
        seeds = list(seeds)
        if len(seeds) != index.size:
            raise UserInputError(
                "seeds", f"needs one seed per reset row ({index.size}), got {len(seeds)}"
            )
        if not self._reset_done:
            if index.size != b:
                raise RuntimeError("call reset(seeds) before resetting a subset of rows")
            self._allocate()
        self._init_rows(index, seeds)
        self._reset_done = True
        return self._observe(), self._global_state()

    def _reset_state(self, seeds: Sequence[int]) -> None:
        """Initial state and the per-episode fading draws (shared with ``FastSingleEnv``)."""
        seeds = list(seeds)
        if len(seeds) != self.batch_size:
            raise UserInputError(
                "seeds", f"needs exactly batch_size={self.batch_size} seeds, got {len(seeds)}"
            )
        self._allocate()
        self._init_rows(self._rows, seeds)
        self._reset_done = True

    def _allocate(self) -> None:
        """State arrays for B rows (their values are set by ``_init_rows``)."""
        cfg, b, k = self.cfg, self.batch_size, self.n_agents
        m, n, s = cfg.gbs_count, cfg.cells_per_side, cfg.max_slots
        self.cells = np.empty((b, k, 2), dtype=np.int64)
        self.altitude_m = np.empty((b, k))
        self.energy_j = np.empty((b, k))
        self.u = np.empty((b, n, n))
        self.time_left_s = np.empty(b)
        self.slots = np.empty(b, dtype=np.int64)
        self.done = np.empty(b, dtype=bool)
        self.jammer_xy = np.empty((b, 2))
        # one Exp(1) stream per episode: S*K*M GV gains (floored at g_min), then S*M jammer gains
        self._draws = np.ones((b, s * (k * m + m)))
        self._fading_gv = self._draws[:, : s * k * m].reshape(b, s, k, m)  # views
        self._fading_jam = self._draws[:, s * k * m :].reshape(b, s, m)
        self.interference_w = np.empty((b, m))
        self._sum_slot_s = np.empty(b)
        self._sum_offload_uav = np.empty(b)
        self._count_offload_uav = np.empty(b)
        self._sum_offload_gv = np.empty(b)
        self._return = np.empty(b)

    def _init_rows(self, rows: np.ndarray, seeds: Sequence[int]) -> None:
        """Initial state of episodes ``rows`` (int indices) seeded by ``seeds``."""
        cfg = self.cfg
        self.cells[rows] = self._start_cells
        self.altitude_m[rows] = cfg.initial_altitude_m
        self.energy_j[rows] = 0.0
        self.u[rows] = 1.0
        self.time_left_s[rows] = cfg.mission_time_s
        self.slots[rows] = 0
        self.done[rows] = False
        self.jammer_xy[rows] = self._jammer_start
        for i, seed in zip(rows.tolist(), seeds, strict=True):
            self._fill_fading(i, seed)
        self.interference_w[rows] = self._reset_interference
        for acc in (
            self._sum_slot_s,
            self._sum_offload_uav,
            self._count_offload_uav,
            self._sum_offload_gv,
            self._return,
        ):
            acc[rows] = 0.0

    def _fill_fading(self, row: int, seed: int) -> None:
        """Row ``row``'s fading draws for ``seed``: the stream of ``default_rng(seed)``, S*K*M GV
        gains floored at g_min, then S*M jammer gains (all ones with fading "mean")."""
        seed = _check_seed(seed)
        cfg = self.cfg
        if cfg.fading == "mean":
            return
        draws = self._draws[row]
        self._stream.fill(seed, draws)
        gv = draws[: cfg.max_slots * cfg.pairs * cfg.gbs_count]
        np.maximum(gv, cfg.fading_floor, out=gv)

    # ------------------------------------------------------------------ step
    _STATE = (
        "cells",
        "altitude_m",
        "energy_j",
        "u",
        "time_left_s",
        "slots",
        "done",
        "jammer_xy",
        "interference_w",
        "_sum_slot_s",
        "_sum_offload_uav",
        "_count_offload_uav",
        "_sum_offload_gv",
        "_return",
    )

    def step(self, actions: np.ndarray) -> StepResult:
        """Advance every unfinished episode by one slot; ``actions`` [B, K, 7] proxies."""
        if not self._reset_done:
            raise RuntimeError("call reset(seeds) before step()")
        actions = np.asarray(actions, dtype=np.float64)
        b, k = self.batch_size, self.n_agents
        if actions.shape != (b, k, self.action_dim):
            raise UserInputError(
                "actions", f"expected shape {(b, k, self.action_dim)}, got {actions.shape}"
            )
        _check_finite(actions)
        slot_idx = np.minimum(self.slots, self.cfg.max_slots - 1)
        first = int(slot_idx[0])
        if (slot_idx == first).all():  # episodes in lockstep (the usual case): views, no gather
            g_gv, g_jam = self._fading_gv[:, first], self._fading_jam[:, first]
        else:
            g_gv, g_jam = (
                self._fading_gv[self._rows, slot_idx],
                self._fading_jam[self._rows, slot_idx],
            )
        running = np.flatnonzero(~self.done)
        if running.size >= 0.9 * b:  # (nearly) all running: one pass, finished rows masked
            rewards, info = self._advance(actions, g_gv, g_jam)
        else:  # run the slot on the running episodes only and scatter the result back
            sub = copy.copy(self)
            sub.batch_size = running.size
            sub._rows = np.arange(running.size)
            sub._rows_k = sub._rows[:, None]
            for name in self._STATE:
                setattr(sub, name, getattr(self, name)[running])
            rewards = np.zeros((b, k))
            sub_info: dict[str, np.ndarray] = {}
            if running.size:
                sub_rewards, sub_info = sub._advance(
                    actions[running], g_gv[running], g_jam[running]
                )
                for name in self._STATE:
                    getattr(self, name)[running] = getattr(sub, name)
                rewards[running] = sub_rewards
            info = {
                "slot_s": np.zeros(b),
                "discarded": np.zeros(b, bool),
                "completed": np.zeros(b, bool),
                "truncated": np.zeros(b, bool),
                "uncertainty_reduction": np.zeros((b, k)),
                "uav_alive": self.energy_j < self.cfg.battery_j,  # frozen rows: current state
                "direction": np.full((b, k), -1, dtype=np.int64),
            }
            for key, value in sub_info.items():
                info[key][running] = value
        return StepResult(
            self._observe(),
            self._global_state(),
            rewards.astype(np.float32),
            self.done.copy(),
            info,
        )

    def _advance(
        self, actions: np.ndarray, g_gv: np.ndarray, g_jam: np.ndarray
    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """The slot of env_model §2/§6 for every row (finished rows are masked); updates the
        state in place and returns (rewards [B, K], info). ``g_gv`` [B, K, M] and ``g_jam``
        [B, M] are this slot's fading draws."""
        cfg = self.cfg
        b, m = self.batch_size, cfg.gbs_count
        rows_k = self._rows_k
        active = ~self.done
        dec = self.codec.decode(actions, self.cells, self.altitude_m, cfg)
        alive = self.energy_j < cfg.battery_j  # participation at the start of the slot (A1)
        new_alt = np.where(alive, dec.next_altitude_m, self.altitude_m)
        climb = new_alt - self.altitude_m
        move_s = dec.move_s
        g_gv_slot = g_gv

        lam_min = cfg.min_offload_fraction
        lam_u = np.where(alive & (dec.offload_uav > lam_min), dec.offload_uav, 0.0)
        lam_v = np.where(dec.offload_gv > lam_min, dec.offload_gv, 0.0)
        bu, bv = dec.gbs_uav, dec.gbs_gv
        px = (dec.next_cells[..., 0] + 0.5) * cfg.cell_side_m
        py = (dec.next_cells[..., 1] + 0.5) * cfg.cell_side_m
        gx, gy = self._gbs_xy[:, 0], self._gbs_xy[:, 1]
        dx, dy = px - gx[bu], py - gy[bu]
        h_uav = uav_gain(cfg, dx * dx + dy * dy, new_alt - cfg.gbs_height_m)  # [B, K]
        dx, dy = px - gx[bv], py - gy[bv]
        h_gv_mean = gv_mean_gain(cfg, dx * dx + dy * dy)
        h_gv = h_gv_mean * g_gv_slot[rows_k, self._agents, bv]

        send_u, send_v = lam_u > 0, lam_v > 0
        slot_base = rows_k * m  # flat (episode, GBS) index for counting devices per GBS
        connections = np.bincount(
            np.concatenate([(slot_base + bu)[send_u], (slot_base + bv)[send_v]]), minlength=b * m
        ).reshape(b, m)  # [B, M]
        if cfg.jammer == "greedy":
            associated = np.bincount(
                np.concatenate([(slot_base + bu)[alive], (slot_base + bv).ravel()]),
                minlength=b * m,
            ).reshape(b, m)
            signal = np.concatenate([cfg.uav_tx_power_w * h_uav, cfg.gv_tx_power_w * h_gv_mean], 1)
            load = np.concatenate([lam_u * cfg.uav_task_bits, lam_v * cfg.gv_task_bits], 1)
            device_gbs = np.concatenate([bu, bv], 1)
            tau = move_s.max(1)
            if active.all():
                new_jammer = jammer.greedy_move(
                    self.jammer_xy, tau, signal, device_gbs, load, connections, associated, cfg
                )
            else:  # finished episodes keep their jammer: evaluate only the running ones
                run = np.flatnonzero(active)
                new_jammer = self.jammer_xy.copy()
                if run.size:
                    new_jammer[run] = jammer.greedy_move(
                        self.jammer_xy[run],
                        tau[run],
                        signal[run],
                        device_gbs[run],
                        load[run],
                        connections[run],
                        associated[run],
                        cfg,
                    )
        else:
            new_jammer = self.jammer_xy
        interference = jammer.interference_w(new_jammer, self._gbs_xy, cfg, g_jam)  # [B, M]
        noise_plus = interference + cfg.noise_power_w
        eps = np.maximum(connections, 1)
        w, noise = cfg.bandwidth_hz, cfg.noise_power_w
        rate_u = model.rate_bps(
            w, eps[rows_k, bu], cfg.uav_tx_power_w, h_uav, noise, interference[rows_k, bu]
        )  # eq. (2)
        rate_v = model.rate_bps(
            w, eps[rows_k, bv], cfg.gv_tx_power_w, h_gv, noise, interference[rows_k, bv]
        )
        loc_u = np.where(
            alive,
            model.local_delay_s(lam_u, cfg.uav_task_bits, cfg.cycles_per_bit, cfg.uav_cpu_hz),
            0.0,
        )  # eq. (3)
        loc_v = model.local_delay_s(lam_v, cfg.gv_task_bits, cfg.cycles_per_bit, cfg.gv_cpu_hz)
        tr_u = model.transmission_delay_s(lam_u, cfg.uav_task_bits, rate_u)
        tr_v = model.transmission_delay_s(lam_v, cfg.gv_task_bits, rate_v)
        pair_s = model.pair_slot_s(move_s, loc_u, loc_v, tr_u, tr_v)
        slot_s = pair_s.max(1)
        energy = np.where(
            alive,
            self._cruise_w * move_s
            + cfg.uav_weight_n * np.maximum(climb, 0.0)
            + self._hover_w * (slot_s[:, None] - move_s)
            + cfg.uav_tx_power_w * tr_u
            + self._cpu_j * (1.0 - lam_u),
            0.0,
        )

        discard = active & (slot_s > self.time_left_s)
        complete = active & ~discard
        everyone = bool(complete.all())  # the common case: skip the masking below

        def pick(new: np.ndarray, old: np.ndarray | float, mask: np.ndarray) -> np.ndarray:
            """np.where(mask, new, old), or just ``new`` when every episode completes."""
            return new if everyone else np.where(mask, new, old)

        # search (eq. 5) with co-location (A3): same[b, j, k] = pairs j and k enter one cell
        acc = model.pair_detection_accuracy(
            cfg.detection_accuracy,
            new_alt,
            alive,
            cfg.sensing,
            cfg.altitude_accuracy_loss,
            cfg.altitude_min_m,
            cfg.altitude_max_m,
        )
        n = cfg.cells_per_side
        cell = dec.next_cells[..., 1] * n + dec.next_cells[..., 0]  # [B, K] row-major (y, x)
        same = cell[:, :, None] == cell[:, None, :]
        if np.count_nonzero(same) == b * cfg.pairs:  # nobody shares a cell: 1 - rho_k, m = 1
            factor, sharing = 1.0 - acc, 1
        else:  # factor_k = prod_j (1 - rho_j) over the pairs j entering k's cell, j ascending
            keep = (1.0 - acc)[:, :, None]
            factor = np.where(same[:, 0], keep[:, 0], 1.0)
            sharing = same[:, 0].astype(np.int64)
            for j in range(1, cfg.pairs):
                factor = factor * np.where(same[:, j], keep[:, j], 1.0)
                sharing += same[:, j]
        u_flat = self.u.reshape(b, n * n)
        u_cell = u_flat[rows_k, cell]
        c2 = complete[:, None]
        share = pick(u_cell * (1.0 - factor) / sharing, 0.0, c2)
        u_flat[rows_k, cell] = pick(u_cell * factor, u_cell, c2)

        charged_s = pick(slot_s, np.where(discard, self.time_left_s, 0.0), complete)
        rewards = share - cfg.delay_weight * charged_s[:, None]

        # commit completed slots
        self.cells = pick(dec.next_cells, self.cells, c2[..., None])
        self.altitude_m = pick(new_alt, self.altitude_m, c2)
        self.energy_j = self.energy_j + pick(energy, 0.0, c2)
        self.jammer_xy = pick(new_jammer, self.jammer_xy, c2)
        self.interference_w = pick(noise_plus, self.interference_w, c2)
        self.time_left_s = pick(
            self.time_left_s - slot_s, np.where(discard, 0.0, self.time_left_s), complete
        )
        self.slots = self.slots + complete
        self._sum_slot_s += charged_s if everyone else np.where(complete, slot_s, 0.0)
        alive_c = alive & c2
        self._sum_offload_uav += np.where(alive_c, dec.offload_uav, 0.0).sum(1)
        self._count_offload_uav += alive_c.sum(1)
        self._sum_offload_gv += pick(dec.offload_gv, 0.0, c2).sum(1)
        self._return += rewards.sum(1)
        out_of_time = self.time_left_s <= 1e-9
        capped = complete & (self.slots >= cfg.max_slots)
        self.done = self.done | discard | (complete & out_of_time) | capped
        info = {
            "slot_s": charged_s,
            "discarded": discard,
            "completed": complete,
            "truncated": capped & ~out_of_time,  # ended by the N_max cap only: not a terminal
            "uncertainty_reduction": share,
            "uav_alive": alive,
            "direction": np.where(c2, dec.direction, -1),  # compass index moved, -1: no move
        }
        return rewards, info

    # ------------------------------------------------------------------ views
    def _pair_features(self) -> np.ndarray:
        """[B, K, 3]: x / side, y / side, normalised altitude (0 for an exhausted UAV)."""
        cfg = self.cfg
        xy = (self.cells + 0.5) / cfg.cells_per_side
        h = (self.altitude_m - cfg.altitude_min_m) / (cfg.altitude_max_m - cfg.altitude_min_m)
        h = np.where(self.energy_j < cfg.battery_j, h, 0.0)
        return np.concatenate([xy, h[..., None]], axis=-1)

    def _interference_feature(self) -> np.ndarray:
        """[B, M] last-slot interference-plus-noise in dB above the noise floor, / 50, in [0, 1]."""
        db = 10.0 * np.log10(self.interference_w) - self._noise_db
        return np.clip(db / _INTERFERENCE_RANGE_DB, 0.0, 1.0)

    def _fading_feature(self) -> np.ndarray:
        """[B, K, M] this slot's observed g^V as its Exp(1) quantile 1 - exp(-g)."""
        idx = np.minimum(self.slots, self.cfg.max_slots - 1)
        return 1.0 - np.exp(-self._fading_gv[np.arange(self.batch_size), idx])

    def _observe(self) -> np.ndarray:
        """[B, K, obs_dim] float32: u (row-major), T_r/T, x, y, h, E/E_b (+ extensions)."""
        cfg, b, k, c = self.cfg, self.batch_size, self.n_agents, self.cfg.cells
        obs = np.empty((b, k, self.obs_dim), np.float32)
        obs[:, :, :c] = self.u.reshape(b, c).astype(np.float32)[:, None, :]  # cast once
        obs[:, :, c] = (self.time_left_s / cfg.mission_time_s)[:, None]
        pair = self._pair_features()
        obs[:, :, c + 1 : c + 4] = pair
        obs[:, :, c + 4] = np.minimum(self.energy_j / cfg.battery_j, 1.0)
        at = c + 5
        if cfg.observe_other_pairs:
            obs[:, :, at : at + 3 * (k - 1)] = pair[:, self._others].reshape(b, k, -1)
            at += 3 * (k - 1)
        if cfg.observe_interference:
            obs[:, :, at : at + cfg.gbs_count] = self._interference_feature()[:, None]
            at += cfg.gbs_count
        if cfg.fading == "block_csi":
            obs[:, :, at : at + cfg.gbs_count] = self._fading_feature()
        if self.observation != "paper":
            obs[:, :, self._window_at :] = self._extras()
        return obs

    def _window(self) -> np.ndarray:
        """[B, K, 25] float32: the 5 x 5 window of u centred on each pair's cell, row-major
        (dy = -2..2 outer, dx = -2..2 inner, the map's own orientation); cells outside the grid
        read ``WINDOW_OUTSIDE``."""
        b, n, r = self.batch_size, self.cfg.cells_per_side, WINDOW // 2
        padded = np.full((b, n + 2 * r, n + 2 * r), WINDOW_OUTSIDE, np.float32)
        padded[:, r : r + n, r : r + n] = self.u
        span = np.arange(WINDOW)
        ys = self.cells[..., 1, None] + span  # [B, K, 5] rows of the padded map
        xs = self.cells[..., 0, None] + span
        window = padded[self._rows[:, None, None, None], ys[..., :, None], xs[..., None, :]]
        return window.reshape(b, self.n_agents, WINDOW * WINDOW)

    def _sectors(self) -> np.ndarray:
        """[B, K, 8] float32: per compass direction, the 1/distance-weighted mean uncertainty of
        the cells in its 45-degree sector seen from the pair (``sector_weights``)."""
        n = self.cfg.cells_per_side
        weights = sector_weights(n)[self.cells[..., 1] * n + self.cells[..., 0]]  # [B, K, 8, C]
        return sector_means(weights, self.u.reshape(self.batch_size, 1, 1, n * n))

    def _extras(self) -> np.ndarray:
        """[B, K, EXTRA_DIMS[observation]]: the window, then (``sectors``) the sector means."""
        if self.observation == "egocentric":
            return self._window()
        return np.concatenate([self._window(), self._sectors()], axis=-1)

    def _global_state(self) -> np.ndarray:
        """[B, state_dim] float32: u, T_r/T, (x, y, h) per pair, E/E_b per pair
        (+ jammer xy and interference with observe_interference, + all g^V in block_csi)."""
        cfg, b, k, c = self.cfg, self.batch_size, self.n_agents, self.cfg.cells
        state = np.empty((b, self.state_dim), np.float32)
        state[:, :c] = self.u.reshape(b, c)
        state[:, c] = self.time_left_s / cfg.mission_time_s
        state[:, c + 1 : c + 1 + 3 * k] = self._pair_features().reshape(b, -1)
        at = c + 1 + 3 * k
        state[:, at : at + k] = np.minimum(self.energy_j / cfg.battery_j, 1.0)
        at += k
        if cfg.observe_interference:
            state[:, at : at + 2] = self.jammer_xy / cfg.area_side_m
            state[:, at + 2 : at + 2 + cfg.gbs_count] = self._interference_feature()
            at += 2 + cfg.gbs_count
        if cfg.fading == "block_csi":
            state[:, at : self._state_window_at] = self._fading_feature().reshape(b, -1)
        if self.observation != "paper":
            state[:, self._state_window_at :] = self._extras().reshape(b, -1)
        return state

    def observe(self) -> tuple[np.ndarray, np.ndarray]:
        """Current (obs [B, K, obs_dim], state [B, state_dim])."""
        return self._observe(), self._global_state()

    @property
    def uav_alive(self) -> np.ndarray:
        """[B, K] bool: the UAV takes part in the next slot (energy below E_b)."""
        return self.energy_j < self.cfg.battery_j

    @property
    def start_cells(self) -> np.ndarray:
        """[K, 2] 0-based start cells (env_model §1)."""
        return self._start_cells.copy()

    @property
    def gbs_xy(self) -> np.ndarray:
        """[M, 2] GBS ground positions [m]."""
        return self._gbs_xy

    def observed_gv_fading(self) -> np.ndarray | None:
        """[B, K, M] g^V of the coming slot when the agents observe it (block_csi), else None."""
        if self.cfg.fading != "block_csi":
            return None
        return self._fading_gv[
            np.arange(self.batch_size), np.minimum(self.slots, self.cfg.max_slots - 1)
        ]

    def episode_metrics(self) -> dict[str, np.ndarray]:
        """Per-episode metrics, each [B] (ARCHITECTURE.md)."""
        slots = np.maximum(self.slots, 1)
        return {
            "avg_uncertainty": self.u.reshape(self.batch_size, -1).mean(1),
            "slots": self.slots.copy(),
            "mean_slot_duration_s": np.where(self.slots > 0, self._sum_slot_s / slots, np.nan),
            "uav_energy_j": self.energy_j.mean(1),
            "battery_depletions": (self.energy_j >= self.cfg.battery_j).sum(1),
            "mean_offload_uav": self._sum_offload_uav / np.maximum(self._count_offload_uav, 1),
            "mean_offload_gv": self._sum_offload_gv / (slots * self.n_agents),
            "episode_return": self._return.copy(),
        }

    def trajectory_only_actions(self, traj: np.ndarray) -> np.ndarray:
        """MA-SD3-TP: ``traj [B, K, 3] = (hx, hy, z)`` -> proxies [B, K, 7] with nearest-GBS
        association (from the cell the pair moves to) and offloading 0.5 (DESIGN.md 4)."""
        traj = codec.sanitize(traj)
        valid = codec.valid_directions(self.cells, self.cfg.cells_per_side)
        direction = self.codec.direction(traj[..., 0:2], valid)
        next_cells = self.cells + codec.DIRECTIONS[direction]
        nxt = (next_cells + 0.5) * self.cfg.cell_side_m
        nearest = np.argmin(((nxt[..., None, :] - self._gbs_xy) ** 2).sum(-1), axis=-1)
        assoc = self.codec.encode_gbs(nearest, next_cells, self.cfg)
        half = np.zeros_like(assoc)  # offloading 0.5 under either codec
        return np.stack(
            [assoc, assoc, half, half, traj[..., 0], traj[..., 1], traj[..., 2]], axis=-1
        )

    def snapshot(self) -> dict[str, np.ndarray]:
        """Pair positions [B, K, 3] (x, y, z in m; z = 0 for an exhausted UAV, A1), jammer [B, 2],
        uncertainty [B, N, N] indexed [b, iy, ix]."""
        xy = (self.cells + 0.5) * self.cfg.cell_side_m
        z = np.where(self.uav_alive, self.altitude_m, 0.0)
        return {
            "pairs_xyz": np.concatenate([xy, z[..., None]], axis=-1),
            "jammer_xy": self.jammer_xy.copy(),
            "uncertainty": self.u.copy(),
        }


class FastSingleEnv:
    """B = 1 fast path with the semantics of ``BatchedSearchEnv`` (same API, shapes [1, ...]).

    A single episode is dominated by numpy's per-call overhead on tiny arrays, so this class runs
    the slot arithmetic of ``BatchedSearchEnv.step`` on Python floats (same formulas, same order
    of operations, same fading draws) and keeps a ``BatchedSearchEnv`` with B = 1 as its state
    store for observations, metrics and snapshots. Results agree with the batched core to
    floating-point rounding (tests/test_env_core.py checks the two paths side by side).
    """

    batch_size = 1
    action_dim = codec.ACTION_DIM

    def __init__(
        self, scenario: ScenarioConfig, *, codec: str = "landed", observation: str = "paper"
    ) -> None:
        self._ref = ref = BatchedSearchEnv(scenario, 1, codec=codec, observation=observation)
        self.cfg = cfg = scenario = ref.cfg  # checked there
        self.n_agents, self.obs_dim, self.state_dim = ref.n_agents, ref.obs_dim, ref.state_dim
        self.codec, self.observation = ref.codec, ref.observation
        self._unbiased = ref.codec.unbiased
        # "ranked" association: [x * n + y][rank] -> GBS index (codec.rank_table as lists)
        self._ranked = (
            _codec.rank_table(scenario).reshape(-1, scenario.gbs_count).tolist()
            if ref.codec.ranked
            else None
        )
        self._gbs = [tuple(map(float, g)) for g in cfg.gbs_positions_m]
        self._dirs = [tuple(int(v) for v in d) for d in _codec.DIRECTIONS]
        self._unit = [tuple(float(v) for v in u) for u in _codec._UNIT]
        step_s = cfg.cell_side_m / cfg.horizontal_speed_mps
        self._move = [float(v) * step_s for v in _codec._STEP_CELLS]
        self._offsets = [tuple(float(v) for v in o) for o in jammer.CANDIDATE_OFFSETS]
        self._fs = 4.0 * math.pi * cfg.carrier_frequency_hz / cfg.speed_of_light_mps
        self._jam_gain = cfg.jammer_power_w * cfg.reference_gain_1m
        self._jam_on = cfg.jammer != "off" and cfg.jammer_power_w != 0.0
        self._scaled_offsets: dict[float, list[tuple[float, float]]] = {}
        # per cell (index x * N + y): valid moves (index, unit x, unit y, dx, dy, t_move) in
        # compass order, and per GBS the squared horizontal distance and the GV mean gain
        # (the same expressions, in the same order, as the batched core)
        n, lc = cfg.cells_per_side, cfg.cell_side_m
        valid = _codec._valid_table(n)
        self._moves_from = [
            [(i, *self._unit[i], *self._dirs[i], self._move[i]) for i in range(8) if valid[x, y, i]]
            for x in range(n)
            for y in range(n)
        ]
        self._dh2_to, self._hvm_to = [], []
        for x in range(n):
            for y in range(n):
                px, py = (x + 0.5) * lc, (y + 0.5) * lc
                dh2 = [(px - gx) * (px - gx) + (py - gy) * (py - gy) for gx, gy in self._gbs]
                self._dh2_to.append(dh2)
                self._hvm_to.append(
                    [
                        cfg.reference_gain_1m
                        * model.inverse_power_scalar(
                            d + cfg.gbs_height_m**2, cfg.pathloss_exponent_gv
                        )
                        for d in dh2
                    ]
                )
        self._start = [tuple(int(v) for v in c) for c in ref._start_cells]
        self._jammer_start = [float(v) for v in ref._jammer_start]
        self._reset_noise_plus = [float(v) for v in ref._reset_interference]
        self._first_view: tuple[np.ndarray, np.ndarray] | None = None
        self._cells: list[Any] = []  # the scalar state, set by reset()
        self._alt: list[float] = []
        self._reset_done = False

    # --- state views (delegated to the B = 1 store after syncing it) -------------------------
    def _sync(self) -> None:
        ref = self._ref
        ref.cells[0] = self._cells
        ref.altitude_m[0] = self._alt
        ref.energy_j[0] = self._energy
        ref.jammer_xy[0] = self._jxy
        ref.interference_w[0] = self._noise_plus
        ref.time_left_s[0] = self._time_left
        ref.slots[0] = self._slots
        ref.done[0] = self._done
        (
            ref._sum_slot_s[0],
            ref._sum_offload_uav[0],
            ref._count_offload_uav[0],
            ref._sum_offload_gv[0],
            ref._return[0],
        ) = self._acc

    def __getattr__(self, name: str):
        # cells, altitude_m, energy_j, u, jammer_xy, time_left_s, slots, done, uav_alive, gbs_xy,
        # start_cells, observed_gv_fading, episode_metrics, snapshot, trajectory_only_actions
        if name.startswith("_"):
            raise AttributeError(name)
        if self.__dict__.get("_reset_done", False):
            self._sync()
        return getattr(self.__dict__["_ref"], name)

    # --- episode -----------------------------------------------------------------------------
    def reset(self, seeds: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
        """Start one episode (``seeds`` has length 1).

        As cheap as a slot: the store's arrays are allocated once (the scalar state is written
        into them by ``_sync`` when they are read), the fading stream is drawn by a reseeded
        generator (``FadingStream``), each slot's gains are read when the slot runs, and the
        initial observation, which no seed changes unless the fading is observed
        (``block_csi``), is computed once and copied."""
        seeds = list(seeds)
        if len(seeds) != 1:
            raise UserInputError("seeds", f"needs exactly batch_size=1 seeds, got {len(seeds)}")
        ref, cfg = self._ref, self.cfg
        if not self._reset_done:
            ref._reset_state(seeds)
            self._u = ref.u.reshape(-1)  # a view: scalar writes update the store
            self._fgv = ref._fading_gv[0]
            self._fjam = ref._fading_jam[0]
        else:
            ref._fill_fading(0, seeds[0])
            self._u.fill(1.0)
        self._cells = [list(c) for c in self._start]
        self._alt = [float(cfg.initial_altitude_m)] * self.n_agents
        self._energy = [0.0] * self.n_agents
        self._jxy = list(self._jammer_start)
        self._noise_plus = list(self._reset_noise_plus)
        self._time_left = float(cfg.mission_time_s)
        self._slots = 0
        self._done = False
        self._acc = [0.0, 0.0, 0, 0.0, 0.0]
        self._reset_done = True
        if self._first_view is None or cfg.fading == "block_csi":
            obs, state = self._observe_fast(True)
            assert state is not None
            if cfg.fading != "block_csi":
                self._first_view = (obs.copy(), state.copy())
            return obs, state
        return self._first_view[0].copy(), self._first_view[1].copy()

    def step(self, actions: np.ndarray) -> StepResult:
        """One slot; ``actions`` [1, K, 7] proxies (``advance`` is the list-based core)."""
        a = np.asarray(actions, dtype=np.float64)
        if a.shape != (1, self.n_agents, self.action_dim):
            raise UserInputError(
                "actions", f"expected shape {(1, self.n_agents, self.action_dim)}, got {a.shape}"
            )
        _check_finite(a)
        obs, state, rewards, done, info = self.advance(a[0].tolist())
        assert state is not None
        return StepResult(
            obs,
            state,
            np.array([rewards], np.float32),
            np.array([done]),
            {key: np.array([value]) for key, value in info.items()},
        )

    def advance(  # noqa: C901 - one slot, top to bottom
        self, actions: list[list[float]], with_state: bool = True
    ) -> tuple[np.ndarray, np.ndarray | None, list[float], bool, dict]:
        """One slot from K lists of 7 proxy floats: (obs [1, K, obs_dim], state or None,
        rewards per agent, done, info of Python values). ``step`` wraps it in arrays."""
        if not self._reset_done:
            raise RuntimeError("call reset(seeds) before step()")
        cfg, ref, k_n = self.cfg, self._ref, self.n_agents
        if self._done:
            alive_now = [e < cfg.battery_j for e in self._energy]
            info = {
                "slot_s": 0.0,
                "discarded": False,
                "completed": False,
                "truncated": False,
                "uncertainty_reduction": [0.0] * k_n,
                "uav_alive": alive_now,
                "direction": [-1] * k_n,
            }
            return (*self._observe_fast(with_state), [0.0] * k_n, True, info)
        acts = [
            [0.0 if v != v else (1.0 if v > 1.0 else (-1.0 if v < -1.0 else v)) for v in row]
            for row in actions
        ]  # codec.sanitize on Python floats
        n, m = cfg.cells_per_side, cfg.gbs_count
        hmin, hmax, vz = cfg.altitude_min_m, cfg.altitude_max_m, cfg.max_vertical_speed_mps
        lam_min, hb = cfg.min_offload_fraction, cfg.gbs_height_m
        gbs = self._gbs
        si = min(self._slots, cfg.max_slots - 1)
        g_gv = self._fgv[si].tolist()  # [K][M] Python floats of this slot
        g_jam = self._fjam[si].tolist()
        a1, a2, el, en = cfg.los_a1, cfg.los_a2, cfg.eta_los_db, cfg.eta_nlos_db
        hb2 = hb**2
        inv_pow = model.inverse_power_scalar

        alive, nxt, move, new_alt, climb, heading = [], [], [], [], [], []
        bu, bv, off_u, off_v, lam_u, lam_v, h_u, h_vm, h_v = [], [], [], [], [], [], [], [], []
        moves_from, dh2_to, hvm_to, fs = self._moves_from, self._dh2_to, self._hvm_to, self._fs
        exp, atan2, sqrt, degrees = math.exp, math.atan2, math.sqrt, math.degrees
        unbiased, slope, dead = self._unbiased, codec.UNBIASED_SLOPE, codec.UNBIASED_DEAD
        for k in range(k_n):
            ub, vb, ul, vl, hx, hy, uz = acts[k]
            x, y = self._cells[k]
            if unbiased:  # codec.decode_direction_perimeter on floats
                ax, ay = abs(hx), abs(hy)
                top = ax if ax > ay else ay
                px, py = (0.0, 1.0) if top == 0.0 else (hx / top, hy / top)
                if ay >= ax:
                    t = px if py > 0.0 else 4.0 - px
                else:
                    t = 2.0 - py if px > 0.0 else 6.0 + py
                t = t + 8.0 if t < 0.0 else t
                best = math.inf
                for option in moves_from[x * n + y]:  # valid moves only (C2), compass order
                    gap = abs(t - option[0])
                    gap = min(gap, 8.0 - gap)
                    if gap < best:
                        best, chosen = gap, option
            else:
                best = -math.inf
                for option in moves_from[x * n + y]:  # valid moves only (C2), compass order
                    score = hx * option[1] + hy * option[2]
                    if score > best:
                        best, chosen = score, option
            d_i, _, _, cx, cy, mv = chosen
            heading.append(d_i)
            cx, cy = x + cx, y + cy
            alt = self._alt[k]
            ok = self._energy[k] < cfg.battery_j
            if ok:
                h_new = alt + uz * vz * mv
                h_new = hmin if h_new < hmin else (hmax if h_new > hmax else h_new)
            else:
                h_new = alt
            qu = int((ub + 1.0) * 0.5 * m)  # floor of a non-negative number
            qu = m - 1 if qu > m - 1 else qu
            qv = int((vb + 1.0) * 0.5 * m)
            qv = m - 1 if qv > m - 1 else qv
            if self._ranked is not None:  # Codec.gbs: bins are distance ranks from the cell
                ranks = self._ranked[cx * n + cy]
                qu, qv = ranks[qu], ranks[qv]
            if unbiased:  # Codec.offload: clip(0.6 (u + 1) - 0.1, 0, 1)
                lu = slope * (ul + 1.0) - dead
                lu = 0.0 if lu < 0.0 else (1.0 if lu > 1.0 else lu)
                lv = slope * (vl + 1.0) - dead
                lv = 0.0 if lv < 0.0 else (1.0 if lv > 1.0 else lv)
            else:
                lu, lv = (ul + 1.0) * 0.5, (vl + 1.0) * 0.5
            cell = cx * n + cy
            dh2, dz = dh2_to[cell][qu], h_new - hb
            theta = degrees(atan2(dz, sqrt(dh2)))
            p_los = 1.0 / (1.0 + a1 * exp(-a2 * (theta - a1)))
            kd = fs * sqrt(dh2 + dz * dz)
            hvm = hvm_to[cell][qv]
            alive.append(ok)
            nxt.append((cx, cy))
            move.append(mv)
            new_alt.append(h_new)
            climb.append(h_new - alt)
            bu.append(qu)
            bv.append(qv)
            off_u.append(lu)
            off_v.append(lv)
            lam_u.append(lu if ok and lu > lam_min else 0.0)
            lam_v.append(lv if lv > lam_min else 0.0)
            h_u.append(exp(((el - en) * p_los + en) * -model.LN10_OVER_10) / (kd * kd))
            h_vm.append(hvm)
            h_v.append(hvm * g_gv[k][qv])

        connections = [0] * m
        associated = [0] * m
        for k in range(k_n):
            connections[bu[k]] += lam_u[k] > 0
            connections[bv[k]] += lam_v[k] > 0
            associated[bu[k]] += alive[k]
            associated[bv[k]] += 1
        jxy = tuple(self._jxy)
        if cfg.jammer == "greedy":
            jxy = self._greedy_jammer(
                max(move), bu, bv, lam_u, lam_v, h_u, h_vm, connections, associated
            )
        noise_plus = []
        for q in range(m):
            interference = 0.0
            if self._jam_on:
                dx, dy = jxy[0] - gbs[q][0], jxy[1] - gbs[q][1]
                d2 = dx * dx + dy * dy + hb2
                interference = self._jam_gain * g_jam[q] * inv_pow(d2, cfg.pathloss_exponent_jammer)
            noise_plus.append(interference + cfg.noise_power_w)

        w, p_u, p_v = cfg.bandwidth_hz, cfg.uav_tx_power_w, cfg.gv_tx_power_w
        d_u, d_v = cfg.uav_task_bits, cfg.gv_task_bits
        tr_u, pair_s = [], []
        for k in range(k_n):
            loc_u = (1.0 - lam_u[k]) * ref._loc_u_s if alive[k] else 0.0
            loc_v = (1.0 - lam_v[k]) * ref._loc_v_s
            t_u = t_v = 0.0
            if lam_u[k] > 0:
                rate = (
                    w
                    / max(connections[bu[k]], 1)
                    * math.log2(1.0 + p_u * h_u[k] / noise_plus[bu[k]])
                )
                t_u = lam_u[k] * d_u / rate if rate > 0 else math.inf
            if lam_v[k] > 0:
                rate = (
                    w
                    / max(connections[bv[k]], 1)
                    * math.log2(1.0 + p_v * h_v[k] / noise_plus[bv[k]])
                )
                t_v = lam_v[k] * d_v / rate if rate > 0 else math.inf
            tr_u.append(t_u)
            pair_s.append(move[k] + max(loc_u, loc_v, t_u, t_v))
        slot_s = max(pair_s)

        zeros = [0.0] * k_n
        if slot_s > self._time_left:  # complete-or-discard (A8)
            charged = self._time_left
            rewards = [0.0 - cfg.delay_weight * charged] * k_n
            self._time_left = 0.0
            self._done = True
            self._acc[4] += sum(rewards)
            info = {
                "slot_s": charged,
                "discarded": True,
                "completed": False,
                "truncated": False,
                "uncertainty_reduction": [0.0] * k_n,
                "uav_alive": alive,
                "direction": [-1] * k_n,
            }
            return (*self._observe_fast(with_state), rewards, True, info)

        # search (eq. 5, A3) and reward (7)
        rho = cfg.detection_accuracy
        acc = []
        for k in range(k_n):
            if not alive[k]:
                acc.append(rho / 2.0)
            elif cfg.sensing == "S0":
                acc.append(rho)
            else:
                frac = (new_alt[k] - hmin) / (hmax - hmin)
                rho_uav = rho / (2.0 - rho) * (1.0 - cfg.altitude_accuracy_loss * frac)
                acc.append(1.0 - (1.0 - rho_uav) * (1.0 - rho / 2.0))
        cells = [c[1] * n + c[0] for c in nxt]  # row-major (y, x) index into u
        u = self._u
        shares = list(zeros)
        new_u = []
        for k in range(k_n):
            factor, count = 1.0, 0
            for j in range(k_n):
                if cells[j] == cells[k]:
                    factor *= 1.0 - acc[j]
                    count += 1
            u_cell = float(u[cells[k]])
            shares[k] = u_cell * (1.0 - factor) / count
            new_u.append(u_cell * factor)
        for k in range(k_n):
            u[cells[k]] = new_u[k]
        rewards = [shares[k] - cfg.delay_weight * slot_s for k in range(k_n)]

        for k in range(k_n):
            if alive[k]:
                self._energy[k] += (
                    ref._cruise_w * move[k]
                    + cfg.uav_weight_n * max(climb[k], 0.0)
                    + ref._hover_w * (slot_s - move[k])
                    + p_u * tr_u[k]
                    + ref._cpu_j * (1.0 - lam_u[k])
                )
        self._cells, self._alt, self._jxy = nxt, new_alt, list(jxy)
        self._noise_plus = noise_plus
        self._time_left -= slot_s
        self._slots += 1
        out_of_time = self._time_left <= 1e-9
        capped = self._slots >= cfg.max_slots
        self._done = out_of_time or capped
        acc_ = self._acc  # slot sum, UAV offload sum and count, GV offload sum, return
        acc_[0] += slot_s
        acc_[1] += sum(off_u[k] for k in range(k_n) if alive[k])
        acc_[2] += sum(alive)
        acc_[3] += sum(off_v)
        acc_[4] += sum(rewards)
        info = {
            "slot_s": slot_s,
            "discarded": False,
            "completed": True,
            "truncated": capped and not out_of_time,
            "uncertainty_reduction": shares,
            "uav_alive": alive,
            "direction": heading,
        }
        return (*self._observe_fast(with_state), rewards, self._done, info)

    def _greedy_jammer(self, tau, bu, bv, lam_u, lam_v, h_u, h_vm, connections, associated):
        """Scalar ``jammer.greedy_move`` for one episode (same candidates, objective, ties)."""
        cfg, gbs = self.cfg, self._gbs
        jx, jy = self._jxy
        step = cfg.jammer_speed_mps * tau
        area, hb2, noise = cfg.area_side_m, cfg.gbs_height_m**2, cfg.noise_power_w
        alpha_j, gain, jam_on = cfg.pathloss_exponent_jammer, self._jam_gain, self._jam_on
        inv_pow = model.inverse_power_scalar
        w, log1p, inf = cfg.bandwidth_hz, math.log1p, math.inf
        coeff = jammer._LN2 / w
        devices = []  # (signal, gbs, lambda D eps ln2 / W); UAVs first, then GVs (core's order)
        for k in range(len(bu)):
            if lam_u[k] > 0:
                q = bu[k]
                load = lam_u[k] * cfg.uav_task_bits * max(connections[q], 1) * coeff
                devices.append((cfg.uav_tx_power_w * h_u[k], q, load))
        for k in range(len(bv)):
            if lam_v[k] > 0:
                q = bv[k]
                load = lam_v[k] * cfg.gv_task_bits * max(connections[q], 1) * coeff
                devices.append((cfg.gv_tx_power_w * h_vm[k], q, load))
        hi, lo, best = -inf, inf, (jx, jy)
        if devices:
            cube = alpha_j == 3.0  # d^-3 = 1 / (d2 sqrt(d2)), as model.inverse_power does
            sqrt = math.sqrt
            scaled = self._scaled_offsets.get(step)
            if scaled is None:  # tau takes few values (straight / diagonal moves): cache
                scaled = [(step * ox, step * oy) for ox, oy in self._offsets]
                self._scaled_offsets[step] = scaled
            inside = step <= jx <= area - step and step <= jy <= area - step  # no clipping
            for sx, sy in scaled:
                cx, cy = jx + sx, jy + sy
                if not inside:
                    cx = 0.0 if cx < 0.0 else (area if cx > area else cx)
                    cy = 0.0 if cy < 0.0 else (area if cy > area else cy)
                if not jam_on:
                    noise_plus = [noise] * len(gbs)
                elif cube:
                    noise_plus = []
                    for gx, gy in gbs:
                        d2 = (cx - gx) * (cx - gx) + (cy - gy) * (cy - gy) + hb2
                        noise_plus.append(noise + gain * (1.0 / (d2 * sqrt(d2))))
                else:
                    noise_plus = [
                        noise
                        + gain
                        * inv_pow((cx - gx) * (cx - gx) + (cy - gy) * (cy - gy) + hb2, alpha_j)
                        for gx, gy in gbs
                    ]
                total = 0.0
                try:
                    for signal, q, load in devices:
                        total += load / log1p(signal / noise_plus[q])
                except ZeroDivisionError:  # a zero-rate link: infinite delay
                    total = inf
                if total > hi:
                    hi, best = total, (cx, cy)
                if total < lo:
                    lo = total
            if not (hi - lo) <= 1e-12 * max(abs(hi), 1e-300):
                return best
        # tie rule: full step toward the most associated GBS, then the nearest, then index
        dist = [math.sqrt((gx - jx) * (gx - jx) + (gy - jy) * (gy - jy)) for gx, gy in gbs]
        scale = 1e3 * (1.0 + max(dist))
        score = [associated[q] - dist[q] / scale for q in range(len(gbs))]
        q = score.index(max(score))
        d = dist[q]
        frac = 1.0 if d <= step else step / max(d, 1e-300)
        return (jx + frac * (gbs[q][0] - jx), jy + frac * (gbs[q][1] - jy))

    def global_state(self) -> np.ndarray:
        """[1, state_dim] global state of the current slot."""
        state = self._observe_fast(True)[1]
        assert state is not None
        return state

    def _observe_fast(self, with_state: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        """(obs [1, K, obs_dim], state [1, state_dim] or None) from the scalar state; same layout
        and values as ``BatchedSearchEnv._observe`` / ``_global_state``."""
        cfg, k_n, n, c = self.cfg, self.n_agents, self.cfg.cells_per_side, self.cfg.cells
        hmin, span = cfg.altitude_min_m, cfg.altitude_max_m - cfg.altitude_min_m
        feats, energy = [], []
        for k in range(k_n):
            x, y = self._cells[k]
            e = self._energy[k]
            h = (self._alt[k] - hmin) / span if e < cfg.battery_j else 0.0
            feats.append(((x + 0.5) / n, (y + 0.5) / n, h))
            energy.append(min(e / cfg.battery_j, 1.0))
        t_r = self._time_left / cfg.mission_time_s
        interference = fading = None
        if cfg.observe_interference:
            interference = [
                min(max((10.0 * math.log10(v) - self._ref._noise_db) / 50.0, 0.0), 1.0)
                for v in self._noise_plus
            ]
        if cfg.fading == "block_csi":
            g = self._fgv[min(self._slots, cfg.max_slots - 1)].tolist()
            fading = [[1.0 - math.exp(-v) for v in row] for row in g]
        rows = []
        for k in range(k_n):
            row = [t_r, *feats[k], energy[k]]
            if cfg.observe_other_pairs:
                for j in range(k_n):
                    if j != k:
                        row.extend(feats[j])
            if interference is not None:
                row.extend(interference)
            if fading is not None:
                row.extend(fading[k])
            rows.append(row)
        obs = np.empty((1, k_n, self.obs_dim), np.float32)
        obs[0, :, :c] = self._u
        at = self._ref._window_at
        obs[0, :, c:at] = rows
        if self.observation != "paper":  # BatchedSearchEnv._extras
            r = WINDOW // 2
            padded = np.full((n + 2 * r, n + 2 * r), WINDOW_OUTSIDE, np.float32)
            padded[r : r + n, r : r + n] = self._u.reshape(n, n)
            sectors = sector_weights(n) if self.observation == "sectors" else None
            for k in range(k_n):
                x, y = self._cells[k]
                obs[0, k, at : at + WINDOW * WINDOW] = padded[
                    y : y + WINDOW, x : x + WINDOW
                ].reshape(-1)
                if sectors is not None:
                    obs[0, k, at + WINDOW * WINDOW :] = sector_means(sectors[y * n + x], self._u)
        if not with_state:
            return obs, None
        tail = [t_r]
        for f in feats:
            tail.extend(f)
        tail.extend(energy)
        if interference is not None:
            tail.extend((self._jxy[0] / cfg.area_side_m, self._jxy[1] / cfg.area_side_m))
            tail.extend(interference)
        if fading is not None:
            for row in fading:
                tail.extend(row)
        state = np.empty((1, self.state_dim), np.float32)
        state[0, :c] = self._u
        at = self._ref._state_window_at
        state[0, c:at] = tail
        if self.observation != "paper":  # every pair's extras, as in the obs
            state[0, at:] = obs[0, :, self._ref._window_at :].reshape(-1)
        return obs, state
