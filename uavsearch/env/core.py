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

Fading (A12): per-episode ``np.random.Generator`` seeded from the reset seed draws the whole
episode's Exp(1) gains at reset (g^V per pair and GBS, g^J per GBS, per slot), so a batched run
equals B separate runs. ``blind``: g^V floored at g_min, not observed; ``block_csi``: the same
draws, observed before acting; ``mean``: g = 1.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from uavsearch.config import ScenarioConfig
from uavsearch.env import codec, jammer, model
from uavsearch.errors import UserInputError

_INTERFERENCE_RANGE_DB = 50.0  # normalisation of the observed interference-plus-noise


@dataclass
class StepResult:
    """Output of one ``BatchedSearchEnv.step``."""

    obs: np.ndarray  # [B, K, obs_dim] float32
    state: np.ndarray  # [B, state_dim] float32
    rewards: np.ndarray  # [B, K] float32
    done: np.ndarray  # [B] bool
    info: dict[str, np.ndarray] = field(default_factory=dict)


def link_gains(
    cfg: ScenarioConfig, pos_xy: np.ndarray, altitude_m: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Gains to every GBS: UAV (eq. 1) and GV without fading (beta_0 d^-alpha), each [B, K, M]."""
    gbs = np.asarray(cfg.gbs_positions_m, dtype=np.float64)
    dh2 = ((pos_xy[..., None, :] - gbs) ** 2).sum(-1)  # [B, K, M]
    dz = (altitude_m - cfg.gbs_height_m)[..., None]
    theta = np.degrees(np.arctan2(dz, np.sqrt(dh2)))
    p_los = model.los_probability(theta, cfg.los_a1, cfg.los_a2)
    h_uav = model.uav_channel_gain(
        np.sqrt(dh2 + dz**2),
        p_los,
        cfg.eta_los_db,
        cfg.eta_nlos_db,
        cfg.carrier_frequency_hz,
        cfg.speed_of_light_mps,
    )
    d2_gv = dh2 + cfg.gbs_height_m**2  # GV antenna at 0 m (A24)
    h_gv = cfg.reference_gain_1m * d2_gv ** (-0.5 * cfg.pathloss_exponent_gv)
    return h_uav, h_gv


class BatchedSearchEnv:
    """B independent episodes; see the module docstring for the slot semantics."""

    action_dim = codec.ACTION_DIM

    def __init__(self, scenario: ScenarioConfig, batch_size: int) -> None:
        if not isinstance(batch_size, int) or batch_size < 1:
            raise UserInputError("batch_size", f"must be an integer >= 1, got {batch_size!r}")
        self.cfg = cfg = scenario
        self.batch_size = batch_size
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
        self.state_dim = n * n + 1 + 4 * k
        self.state_dim += 2 + m if cfg.observe_interference else 0
        self.state_dim += k * m if cfg.fading == "block_csi" else 0
        self._others = np.array([[j for j in range(k) if j != i] for i in range(k)], dtype=int)
        self._reset_done = False

    # ------------------------------------------------------------------ reset
    def reset(self, seeds: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
        """Start B episodes; ``seeds`` (length B) seed each episode's fading generator."""
        seeds = list(seeds)
        if len(seeds) != self.batch_size:
            raise UserInputError(
                "seeds", f"needs exactly batch_size={self.batch_size} seeds, got {len(seeds)}"
            )
        cfg, b, k = self.cfg, self.batch_size, self.n_agents
        m, n, s = cfg.gbs_count, cfg.cells_per_side, cfg.max_slots
        self.cells = np.broadcast_to(self._start_cells, (b, k, 2)).copy()
        self.altitude_m = np.full((b, k), cfg.initial_altitude_m)
        self.energy_j = np.zeros((b, k))
        self.u = np.ones((b, n, n))
        self.time_left_s = np.full(b, cfg.mission_time_s)
        self.slots = np.zeros(b, dtype=np.int64)
        self.done = np.zeros(b, dtype=bool)
        self.jammer_xy = np.broadcast_to(np.asarray(cfg.jammer_start_m, float), (b, 2)).copy()
        self._fading_gv = np.ones((b, s, k, m))
        self._fading_jam = np.ones((b, s, m))
        if cfg.fading != "mean":
            for i, seed in enumerate(seeds):
                rng = np.random.default_rng(int(seed))
                self._fading_gv[i] = np.maximum(rng.exponential(size=(s, k, m)), cfg.fading_floor)
                self._fading_jam[i] = rng.exponential(size=(s, m))
        # "previous slot" interference at reset: jammer at its start, expected fading
        self.interference_w = (
            jammer.interference_w(self.jammer_xy, self._gbs_xy, cfg) + cfg.noise_power_w
        )
        self._sum_slot_s = np.zeros(b)
        self._sum_offload_uav = np.zeros(b)
        self._count_offload_uav = np.zeros(b)
        self._sum_offload_gv = np.zeros(b)
        self._return = np.zeros(b)
        self._reset_done = True
        return self._observe(), self._global_state()

    # ------------------------------------------------------------------ step
    def step(self, actions: np.ndarray) -> StepResult:
        """Advance every unfinished episode by one slot; ``actions`` [B, K, 7] proxies."""
        if not self._reset_done:
            raise RuntimeError("call reset(seeds) before step()")
        actions = np.asarray(actions, dtype=np.float64)
        if actions.shape != (self.batch_size, self.n_agents, self.action_dim):
            raise UserInputError(
                "actions",
                f"expected shape {(self.batch_size, self.n_agents, self.action_dim)}, "
                f"got {actions.shape}",
            )
        cfg = self.cfg
        b = self.batch_size
        rows = np.arange(b)
        active = ~self.done
        dec = codec.decode(actions, self.cells, self.altitude_m, cfg)
        alive = self.energy_j < cfg.battery_j  # participation at the start of the slot (A1)
        new_alt = np.where(alive, dec.next_altitude_m, self.altitude_m)
        climb = new_alt - self.altitude_m
        move_s = dec.move_s
        tau = move_s.max(1)
        slot_idx = np.minimum(self.slots, cfg.max_slots - 1)
        g_gv = self._fading_gv[rows, slot_idx]  # [B, K, M]
        g_jam = self._fading_jam[rows, slot_idx]  # [B, M]

        lam_min = cfg.min_offload_fraction
        lam_u = np.where(alive & (dec.offload_uav > lam_min), dec.offload_uav, 0.0)
        lam_v = np.where(dec.offload_gv > lam_min, dec.offload_gv, 0.0)
        pos_xy = (dec.next_cells + 0.5) * cfg.cell_side_m
        h_uav_all, h_gv_all = link_gains(cfg, pos_xy, new_alt)
        bu, bv = dec.gbs_uav[..., None], dec.gbs_gv[..., None]
        h_uav = np.take_along_axis(h_uav_all, bu, 2)[..., 0]
        h_gv_mean = np.take_along_axis(h_gv_all, bv, 2)[..., 0]
        h_gv = h_gv_mean * np.take_along_axis(g_gv, bv, 2)[..., 0]

        device_gbs = np.concatenate([dec.gbs_uav, dec.gbs_gv], axis=1)  # [B, 2K]
        sending = np.concatenate([lam_u > 0, lam_v > 0], axis=1)
        onehot = device_gbs[..., None] == np.arange(cfg.gbs_count)  # [B, 2K, M]
        connections = (onehot & sending[..., None]).sum(1)  # [B, M]
        if cfg.jammer == "greedy":
            associated = (onehot & np.concatenate([alive, np.ones_like(alive)], 1)[..., None]).sum(
                1
            )
            signal = np.concatenate([cfg.uav_tx_power_w * h_uav, cfg.gv_tx_power_w * h_gv_mean], 1)
            load = np.concatenate([lam_u * cfg.uav_task_bits, lam_v * cfg.gv_task_bits], 1)
            new_jammer = jammer.greedy_move(
                self.jammer_xy, tau, signal, device_gbs, load, connections, associated, cfg
            )
        else:
            new_jammer = self.jammer_xy
        interference = jammer.interference_w(new_jammer, self._gbs_xy, cfg, g_jam)  # [B, M]
        noise_plus = interference + cfg.noise_power_w
        eps = np.maximum(connections, 1)
        inu = np.take_along_axis(noise_plus, dec.gbs_uav, 1)
        inv = np.take_along_axis(noise_plus, dec.gbs_gv, 1)
        rate_u = (
            cfg.bandwidth_hz
            / np.take_along_axis(eps, dec.gbs_uav, 1)
            * np.log2(1.0 + cfg.uav_tx_power_w * h_uav / inu)
        )
        rate_v = (
            cfg.bandwidth_hz
            / np.take_along_axis(eps, dec.gbs_gv, 1)
            * np.log2(1.0 + cfg.gv_tx_power_w * h_gv / inv)
        )
        loc_u = np.where(alive, (1.0 - lam_u) * self._loc_u_s, 0.0)
        loc_v = (1.0 - lam_v) * self._loc_v_s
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

        # search (eq. 5) with co-location (A3)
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
        factor = np.where(same, 1.0 - acc[:, None, :], 1.0).prod(-1)
        u_flat = self.u.reshape(b, n * n)
        u_cell = np.take_along_axis(u_flat, cell, 1)
        share = u_cell * (1.0 - factor) / same.sum(-1)
        share = np.where(complete[:, None], share, 0.0)
        np.put_along_axis(u_flat, cell, np.where(complete[:, None], u_cell * factor, u_cell), 1)

        charged_s = np.where(complete, slot_s, np.where(discard, self.time_left_s, 0.0))
        rewards = share - cfg.delay_weight * charged_s[:, None]

        # commit completed slots
        c2 = complete[:, None]
        self.cells = np.where(c2[..., None], dec.next_cells, self.cells)
        self.altitude_m = np.where(c2, new_alt, self.altitude_m)
        self.energy_j = self.energy_j + np.where(c2, energy, 0.0)
        self.jammer_xy = np.where(c2, new_jammer, self.jammer_xy)
        self.interference_w = np.where(c2, noise_plus, self.interference_w)
        self.time_left_s = np.where(
            complete, self.time_left_s - slot_s, np.where(discard, 0.0, self.time_left_s)
        )
        self.slots = self.slots + complete
        self._sum_slot_s += np.where(complete, slot_s, 0.0)
        alive_c = alive & c2
        self._sum_offload_uav += np.where(alive_c, dec.offload_uav, 0.0).sum(1)
        self._count_offload_uav += alive_c.sum(1)
        self._sum_offload_gv += np.where(c2, dec.offload_gv, 0.0).sum(1)
        self._return += rewards.sum(1)
        self.done = (
            self.done
            | discard
            | (complete & ((self.time_left_s <= 1e-9) | (self.slots >= cfg.max_slots)))
        )
        info = {
            "slot_s": charged_s,
            "discarded": discard,
            "completed": complete,
            "uncertainty_reduction": share,
            "uav_alive": alive,
        }
        return StepResult(
            self._observe(),
            self._global_state(),
            rewards.astype(np.float32),
            self.done.copy(),
            info,
        )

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
        cfg, b, k = self.cfg, self.batch_size, self.n_agents
        pair = self._pair_features()
        energy = np.minimum(self.energy_j / cfg.battery_j, 1.0)[..., None]
        parts = [
            np.broadcast_to(self.u.reshape(b, 1, -1), (b, k, cfg.cells)),
            np.broadcast_to((self.time_left_s / cfg.mission_time_s)[:, None, None], (b, k, 1)),
            pair,
            energy,
        ]
        if cfg.observe_other_pairs:
            parts.append(pair[:, self._others].reshape(b, k, -1))
        if cfg.observe_interference:
            parts.append(
                np.broadcast_to(self._interference_feature()[:, None], (b, k, cfg.gbs_count))
            )
        if cfg.fading == "block_csi":
            parts.append(self._fading_feature())
        return np.concatenate(parts, axis=-1).astype(np.float32)

    def _global_state(self) -> np.ndarray:
        cfg, b = self.cfg, self.batch_size
        parts = [
            self.u.reshape(b, -1),
            (self.time_left_s / cfg.mission_time_s)[:, None],
            self._pair_features().reshape(b, -1),
            np.minimum(self.energy_j / cfg.battery_j, 1.0),
        ]
        if cfg.observe_interference:
            parts.append(self.jammer_xy / cfg.area_side_m)
            parts.append(self._interference_feature())
        if cfg.fading == "block_csi":
            parts.append(self._fading_feature().reshape(b, -1))
        return np.concatenate(parts, axis=-1).astype(np.float32)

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
        direction = codec.decode_direction(traj[..., 0:2], valid)
        nxt = (self.cells + codec.DIRECTIONS[direction] + 0.5) * self.cfg.cell_side_m
        nearest = np.argmin(((nxt[..., None, :] - self._gbs_xy) ** 2).sum(-1), axis=-1)
        assoc = codec.encode_association(nearest, self.cfg.gbs_count)
        half = np.zeros_like(assoc)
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
