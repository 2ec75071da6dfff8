"""PettingZoo ``ParallelEnv`` over the B = 1 fast path ``core.FastSingleEnv``.

Agents ``pair_0..pair_{K-1}``; observation spaces ``Box(0, 1, (obs_dim,))``, action spaces
``Box(-1, 1, (7,))`` (proxy actions, codec.py); ``state()`` is the global state for centralized
critics. All agents end together: a termination when the mission time runs out
(complete-or-discard, A8), a truncation (``truncations`` True, ``terminations`` False) when the
N_max slot cap ends the episode first. ``codec=`` and ``observation=`` select the proxy codec and
the observation encoding (``BatchedSearchEnv``); infos carry ``slot_s`` and ``direction``. ``render_mode="rgb_array"`` draws the uncertainty map (dark = uncertain), the pairs
(green; light green once the UAV battery is exhausted), the GBSs (blue) and the jammer (red) into
an RGB ``uint8`` array with numpy only.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from uavsearch.config import ScenarioConfig
from uavsearch.env.core import BatchedSearchEnv, FastSingleEnv
from uavsearch.errors import UserInputError

_CELL_PX = 24
_MASK64 = (1 << 64) - 1


def _splitmix64(x: int) -> int:
    """SplitMix64 finaliser: a cheap bijective mix of a 64-bit integer."""
    x = (x + 0x9E3779B97F4A7C15) & _MASK64
    x = ((x ^ (x >> 30)) * 0xBF58476D1CE4E5B9) & _MASK64
    x = ((x ^ (x >> 27)) * 0x94D049BB133111EB) & _MASK64
    return x ^ (x >> 31)


class SearchParallelEnv(ParallelEnv):
    """The UAV-GV search as a PettingZoo parallel environment (one episode at a time)."""

    metadata = {"render_modes": ["rgb_array"], "name": "uavsearch_v0", "is_parallelizable": True}

    def __init__(
        self,
        scenario: ScenarioConfig | None = None,
        render_mode: str | None = None,
        *,
        codec: str = "landed",
        observation: str = "paper",
    ):
        if render_mode not in (None, "rgb_array"):
            raise UserInputError("render_mode", f"must be None or 'rgb_array', got {render_mode!r}")
        self.scenario = scenario if scenario is not None else ScenarioConfig()
        self.render_mode = render_mode
        self.core = FastSingleEnv(self.scenario, codec=codec, observation=observation)
        k = self.core.n_agents
        self.possible_agents = [f"pair_{i}" for i in range(k)]
        self.agents: list[str] = []
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        obs_space = spaces.Box(0.0, 1.0, (self.core.obs_dim,), np.float32)
        act_space = spaces.Box(-1.0, 1.0, (self.core.action_dim,), np.float32)
        self.observation_spaces = {a: obs_space for a in self.possible_agents}
        self.action_spaces = {a: act_space for a in self.possible_agents}
        self.state_space = spaces.Box(0.0, 1.0, (self.core.state_dim,), np.float32)
        entropy = np.random.SeedSequence().entropy
        assert isinstance(entropy, int)
        self._seed_base = entropy & _MASK64  # until the first reset(seed)
        self._unseeded = 0
        self._zero = [0.0] * self.core.action_dim
        self._state: np.ndarray | None = np.zeros(self.core.state_dim, np.float32)

    def observation_space(self, agent: str) -> spaces.Box:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Box:
        return self.action_spaces[agent]

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict]]:
        """New episode; ``seed`` seeds it and the seeds of later unseeded resets."""
        if seed is not None:
            if isinstance(seed, bool) or not isinstance(seed, int | np.integer):
                # int(1.5) would run seed 1's episode under another name
                raise UserInputError("seed", f"must be an integer, got {seed!r}")
            self._seed_base, self._unseeded = int(seed) & _MASK64, 0
            episode_seed = int(seed)
        else:  # a deterministic, well-mixed successor of the last explicit seed
            self._unseeded += 1
            episode_seed = _splitmix64(self._seed_base ^ (self._unseeded << 32)) >> 33
        obs, state = self.core.reset([episode_seed])
        self.agents = list(self.possible_agents)
        self._state = state[0]
        return self._obs_dict(obs[0]), {a: {} for a in self.agents}

    def step(self, actions: dict[str, np.ndarray]) -> tuple[dict, dict, dict, dict, dict]:
        """One slot for all pairs: every agent acts (all live until the episode ends)."""
        if not self.agents:
            raise RuntimeError("episode is over: call reset()")
        rows: list[list[float]] = [self._zero] * len(self.possible_agents)
        for agent, action in actions.items():
            index = self._index.get(agent)
            if index is None:
                raise UserInputError(
                    "actions",
                    f"unknown agent {agent!r}; the agents are {', '.join(self.possible_agents)}",
                )
            row = action.tolist() if isinstance(action, np.ndarray) else list(action)
            if len(row) != self.core.action_dim:
                raise UserInputError(
                    "actions", f"{agent}: expected {self.core.action_dim} values, got {len(row)}"
                )
            try:
                finite = all(map(math.isfinite, row))
            except TypeError:
                finite = None
            if not finite:  # a NaN would otherwise step silently (a diverged policy unnoticed)
                kind = "numbers" if finite is None else "finite (no NaN or inf)"
                raise UserInputError(
                    "actions",
                    f"{agent}: the {self.core.action_dim} values must be {kind}, got {row}",
                )
            rows[index] = row
        missing = [a for a in self.agents if a not in actions]
        if missing:  # a silent default action would hide a policy that skips agents
            raise UserInputError(
                "actions",
                f"no action for {', '.join(missing)}; every agent acts in every step "
                f"(the agents: {', '.join(self.agents)})",
            )
        obs, _, rewards, done, info = self.core.advance(rows, with_state=False)
        self._state = None  # built on demand by state()
        agents = self.agents
        slot_s, direction, truncated = info["slot_s"], info["direction"], info["truncated"]
        result = (
            {a: obs[0, i] for i, a in enumerate(agents)},
            {a: rewards[i] for i, a in enumerate(agents)},
            dict.fromkeys(agents, done and not truncated),
            dict.fromkeys(agents, truncated),
            {a: {"slot_s": slot_s, "direction": direction[i]} for i, a in enumerate(agents)},
        )
        if done:
            self.agents = []
        return result

    def _obs_dict(self, obs: np.ndarray) -> dict[str, np.ndarray]:
        return {a: obs[self._index[a]] for a in self.agents}

    def state(self) -> np.ndarray:
        """Global state [state_dim] float32 (core.py documents the layout)."""
        if self._state is None:
            self._state = self.core.global_state()[0]
        return self._state

    def episode_metrics(self) -> dict[str, float]:
        """``BatchedSearchEnv.episode_metrics()`` of the current episode."""
        return {k: float(v[0]) for k, v in self.core.episode_metrics().items()}

    def render(self) -> np.ndarray | None:
        """RGB array [N*24, N*24, 3] uint8 (row 0 = north edge), or None without a render mode."""
        if self.render_mode is None:
            return None
        return render_rgb(self.core, 0)

    def close(self) -> None:
        pass


def _block(img: np.ndarray, x_m: float, y_m: float, cfg: ScenarioConfig, half: int, rgb) -> None:
    px = _CELL_PX * cfg.cells_per_side
    cx = int(round(x_m / cfg.area_side_m * (px - 1)))
    cy = int(round((1.0 - y_m / cfg.area_side_m) * (px - 1)))
    img[max(cy - half, 0) : cy + half + 1, max(cx - half, 0) : cx + half + 1] = rgb


def render_rgb(core: BatchedSearchEnv | FastSingleEnv, episode: int = 0) -> np.ndarray:
    """Draw episode ``episode`` of a batched env as an RGB uint8 image (north up)."""
    cfg = core.cfg
    snap = core.snapshot()
    u = snap["uncertainty"][episode][::-1]  # row 0 = largest y (north)
    gray = (255.0 * (1.0 - u)).astype(np.uint8)
    img = np.repeat(np.repeat(gray, _CELL_PX, axis=0), _CELL_PX, axis=1)
    img = np.stack([img] * 3, axis=-1)
    img[::_CELL_PX, :] = 128
    img[:, ::_CELL_PX] = 128
    for gx, gy in cfg.gbs_positions_m:
        _block(img, gx, gy, cfg, 5, (40, 90, 255))
    alive = core.uav_alive[episode]
    for k, (x, y, _z) in enumerate(snap["pairs_xyz"][episode]):
        _block(img, x, y, cfg, 6, (0, 180, 0) if alive[k] else (150, 230, 150))
    jx, jy = snap["jammer_xy"][episode]
    _block(img, jx, jy, cfg, 4, (230, 30, 30))
    return img
