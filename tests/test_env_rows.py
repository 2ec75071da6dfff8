"""Per-row resets, bitwise row independence, the ``direction`` / ``truncated`` info keys and the
egocentric observation of the batched core."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uavsearch.config import ScenarioConfig
from uavsearch.env import BatchedSearchEnv, codec
from uavsearch.env.core import WINDOW_OUTSIDE, FastSingleEnv
from uavsearch.errors import UserInputError

PAPER = ScenarioConfig()
QUIET = ScenarioConfig.from_preset("paper", fading="mean", jammer="off")
E, W = 2, 6


def _episode_actions(rng: np.random.Generator, k: int, local_prob: float, steps: int):
    """[steps, 1, K, 7] proxies; offloading proxies at -1 (local) with ``local_prob``."""
    a = rng.uniform(-1, 1, size=(steps, 1, k, 7))
    local = rng.random((steps, 1, k, 2)) < local_prob
    a[..., 2:4] = np.where(local, -1.0, a[..., 2:4])
    return a


def _record(out, i):
    return (
        out.obs[i].copy(),
        out.state[i].copy(),
        out.rewards[i].copy(),
        bool(out.done[i]),
        {key: np.array(value[i]) for key, value in out.info.items()},
    )


def _run_stacked(cfg, batch, schedule_seed, options, max_steps=400):
    """Rows run episodes back to back; a finished row waits 0-2 steps (frozen) before its next
    reset, and now and then a row is reset mid-episode. Returns per-episode traces."""
    rng = np.random.default_rng(schedule_seed)
    env = BatchedSearchEnv(cfg, batch, **options)
    k = cfg.pairs
    next_seed = iter(range(schedule_seed * 1000, schedule_seed * 1000 + 10**6))
    episodes = []  # dicts: seed, actions (list), trace (list of step records), metrics
    current = [None] * batch
    wait = [0] * batch

    def start(rows, as_mask=False):
        seeds = [next(next_seed) for _ in rows]
        if as_mask:  # the same reset given as a bool mask
            obs, state = env.reset_rows(np.isin(np.arange(batch), rows), seeds)
        else:
            obs, state = env.reset_rows(rows, seeds)
        for i, seed in zip(rows, seeds, strict=True):
            plan = _episode_actions(rng, k, float(rng.uniform(0.5, 1.0)), max_steps)
            ep = {"seed": seed, "plan": plan, "t": 0, "first": (obs[i].copy(), state[i].copy())}
            ep["trace"], ep["metrics"] = [], None
            episodes.append(ep)
            current[i] = ep

    start(list(range(batch)))
    paths = set()
    for _ in range(max_steps):
        running = int((~env.done).sum())
        paths.add("masked" if running >= 0.9 * batch else "subset")
        actions = np.zeros((batch, k, 7))
        for i, ep in enumerate(current):
            actions[i] = ep["plan"][ep["t"], 0]
        out = env.step(actions)
        metrics = env.episode_metrics()
        due = []
        for i, ep in enumerate(current):
            ep["trace"].append(_record(out, i))
            ep["t"] += 1
            if out.done[i] and ep["metrics"] is None:
                ep["metrics"] = {name: np.array(v[i]) for name, v in metrics.items()}
                wait[i] = int(rng.integers(0, 3))
            if ep["metrics"] is not None:
                if wait[i] == 0:
                    due.append(i)
                wait[i] -= 1
            elif rng.random() < 0.01:  # abandon a running episode now and then
                due.append(i)
        if len(episodes) >= 4 * batch:
            break
        if due:
            start(due, as_mask=rng.random() < 0.5)
    assert paths == {"masked", "subset"}
    return episodes


def _assert_same_as_alone(cfg, ep, options):
    single = BatchedSearchEnv(cfg, 1, **options)
    obs, state = single.reset([ep["seed"]])
    np.testing.assert_array_equal(obs[0], ep["first"][0])
    np.testing.assert_array_equal(state[0], ep["first"][1])
    for t, (r_obs, r_state, r_rew, r_done, r_info) in enumerate(ep["trace"]):
        out = single.step(ep["plan"][t])
        np.testing.assert_array_equal(out.obs[0], r_obs)
        np.testing.assert_array_equal(out.state[0], r_state)
        np.testing.assert_array_equal(out.rewards[0], r_rew)
        assert bool(out.done[0]) == r_done
        assert set(out.info) == set(r_info)
        for key, value in out.info.items():
            np.testing.assert_array_equal(value[0], r_info[key], err_msg=key)
    if ep["metrics"] is not None:
        for name, value in single.episode_metrics().items():
            np.testing.assert_array_equal(value[0], ep["metrics"][name], err_msg=name)


@pytest.mark.parametrize(
    ("preset", "overrides", "options", "batch"),
    [
        ("paper", {}, {}, 5),
        ("extended", {}, {"codec": "unbiased", "observation": "egocentric"}, 7),
        ("paper", {"pairs": 3, "jammer": "static"}, {"codec": "unbiased"}, 4),
        ("paper", {}, {"codec": "ranked", "observation": "sectors"}, 4),
        ("extended", {"observe_other_pairs": True, "fading": "mean"}, {}, 3),
    ],
)
def test_row_episode_is_bitwise_the_episode_alone(preset, overrides, options, batch):
    cfg = ScenarioConfig.from_preset(preset, **overrides)
    episodes = _run_stacked(cfg, batch, schedule_seed=batch, options=options)
    assert sum(ep["metrics"] is not None for ep in episodes) >= batch
    for ep in episodes:
        _assert_same_as_alone(cfg, ep, options)


def test_reset_rows_leaves_other_rows_alone_and_resets_metrics():
    env = BatchedSearchEnv(QUIET, 3)
    env.reset([0, 1, 2])
    a = np.zeros((3, 4, 7))
    a[..., 4:6] = codec.encode_direction(np.array([E, W, E, W]))
    for _ in range(3):
        env.step(a)
    before = {name: np.array(getattr(env, name)) for name in ("cells", "u", "time_left_s")}
    metrics = env.episode_metrics()
    obs, state = env.reset_rows([1], [7])
    assert obs.shape == (3, 4, env.obs_dim) and state.shape == (3, env.state_dim)
    fresh = BatchedSearchEnv(QUIET, 1)
    f_obs, f_state = fresh.reset([7])
    np.testing.assert_array_equal(obs[1], f_obs[0])
    np.testing.assert_array_equal(state[1], f_state[0])
    for name, value in before.items():
        np.testing.assert_array_equal(getattr(env, name)[[0, 2]], value[[0, 2]])
    after = env.episode_metrics()
    for name, value in fresh.episode_metrics().items():
        np.testing.assert_array_equal(after[name][1], value[0], err_msg=name)
        np.testing.assert_array_equal(after[name][[0, 2]], metrics[name][[0, 2]], err_msg=name)
    assert env.slots.tolist() == [3, 0, 3]
    # bool mask with a length-B seed list (entries of unselected rows are ignored)
    env.reset_rows(np.array([True, False, True]), [5, 99, 6])
    assert env.slots.tolist() == [0, 0, 0]
    other = BatchedSearchEnv(QUIET, 2)
    np.testing.assert_array_equal(env.observe()[0][[0, 2]], other.reset([5, 6])[0])


def test_reset_rows_bad_input():
    env = BatchedSearchEnv(PAPER, 3)
    with pytest.raises(RuntimeError):
        env.reset_rows([0], [1])
    env.reset_rows([2, 0, 1], [3, 1, 2])  # every row: allowed before reset
    np.testing.assert_array_equal(env.observe()[1], BatchedSearchEnv(PAPER, 3).reset([1, 2, 3])[1])
    with pytest.raises(UserInputError, match="rows"):
        env.reset_rows([3], [0])
    with pytest.raises(UserInputError, match="rows"):
        env.reset_rows([1, 1], [0, 0])
    with pytest.raises(UserInputError, match="rows"):
        env.reset_rows(np.array([True, False]), [0])
    with pytest.raises(UserInputError, match="seeds"):
        env.reset_rows([0, 1], [0])
    with pytest.raises(UserInputError, match="rows"):
        env.reset_rows(np.array([0.5]), [0])


# --- info keys ----------------------------------------------------------------------------
def test_direction_and_truncated_info():
    cfg = QUIET.model_copy(update={"max_slots": 3})
    env = BatchedSearchEnv(cfg, 2)
    env.reset([0, 1])
    a = np.zeros((2, 4, 7))
    a[..., 0:4] = -1.0
    a[..., 4:6] = codec.encode_direction(np.array([E, W, 1, 4]))  # E, W, NE, S
    out = env.step(a)
    # pair 1 starts at (9, 9): W is valid; pair 3 at (9, 0): S is invalid -> nearest valid
    dec = codec.decode(a, np.broadcast_to(env.start_cells, (2, 4, 2)), np.full((2, 4), 75.0), cfg)
    np.testing.assert_array_equal(out.info["direction"], dec.direction)
    assert out.info["direction"].dtype == np.int64
    assert not out.info["truncated"].any()
    env.step(a)
    out = env.step(a)
    assert out.done.all() and out.info["truncated"].all()  # ended by the cap of 3 slots
    out = env.step(a)  # frozen rows: no move, not truncated again
    assert (out.info["direction"] == -1).all() and not out.info["truncated"].any()


def test_discarded_and_timed_out_slots_are_not_truncated():
    env = BatchedSearchEnv(QUIET.model_copy(update={"battery_j": 1e9}), 1)
    env.reset([0])
    a = np.zeros((1, 4, 7))
    a[..., 0:4] = -1.0  # everything local: slot = 4/3 + 3 s
    out = None
    while not env.done[0]:
        a[..., 4:6] = codec.encode_direction(
            np.array([E, W, E, W] if env.slots[0] % 2 else [W, E, W, E])
        )
        out = env.step(a)
        assert not out.info["truncated"][0]
    assert out.info["discarded"][0] and (out.info["direction"] == -1).all()
    # time runs out exactly at the cap: a terminal, not a truncation
    slot = 20 / 15 + 3.0
    n = math.floor(240 / slot)
    cfg = QUIET.model_copy(
        update={"battery_j": 1e9, "mission_time_s": n * slot + 1e-10, "max_slots": n}
    )
    env = BatchedSearchEnv(cfg, 1)
    env.reset([0])
    while not env.done[0]:
        a[..., 4:6] = codec.encode_direction(
            np.array([E, W, E, W] if env.slots[0] % 2 else [W, E, W, E])
        )
        out = env.step(a)
    assert env.slots[0] == n and out.info["completed"][0]
    assert env.time_left_s[0] <= 1e-9 and not out.info["truncated"][0]


def test_fast_single_env_info_keys_match():
    cfg = QUIET.model_copy(update={"max_slots": 4})
    ref, fast = BatchedSearchEnv(cfg, 1), FastSingleEnv(cfg)
    ref.reset([3])
    fast.reset([3])
    rng = np.random.default_rng(0)
    for _ in range(6):
        a = rng.uniform(-1, 1, (1, 4, 7))
        a[..., 2:4] = -1.0
        r, f = ref.step(a), fast.step(a)
        for key in ("direction", "truncated", "completed", "discarded"):
            np.testing.assert_array_equal(f.info[key], r.info[key], err_msg=key)
            assert f.info[key].dtype == r.info[key].dtype, key


# --- egocentric observation ---------------------------------------------------------------
def test_egocentric_window_by_hand():
    env = BatchedSearchEnv(QUIET, 1, observation="egocentric")
    plain = BatchedSearchEnv(QUIET, 1)
    assert env.obs_dim == plain.obs_dim + 25 == 130
    assert env.state_dim == plain.state_dim + 4 * 25  # every pair's window for the critics
    obs, state = env.reset([0])
    np.testing.assert_array_equal(obs[..., :105], plain.reset([0])[0])
    np.testing.assert_array_equal(state[:, : plain.state_dim], plain.observe()[1])
    np.testing.assert_array_equal(state[0, plain.state_dim :], obs[0, :, 105:].reshape(-1))
    a = np.zeros((1, 4, 7))
    a[..., 0:4] = -1.0
    a[..., 4:6] = codec.encode_direction(np.array([E, W, E, W]))
    env.step(a)
    env.u[0] = np.arange(100).reshape(10, 10) / 100.0  # u[iy, ix] = (10 iy + ix) / 100
    obs = env.observe()[0]
    window = obs[0, :, 105:].reshape(4, 5, 5)  # [pair, dy + 2, dx + 2]
    # pair 0 moved from (0, 0) to (1, 0): rows y = -2..2, columns x = -1..3
    expect = np.full((5, 5), WINDOW_OUTSIDE, np.float32)
    for r, y in enumerate(range(-2, 3)):
        for c, x in enumerate(range(-1, 4)):
            if 0 <= x < 10 and 0 <= y < 10:
                expect[r, c] = np.float32((10 * y + x) / 100.0)
    np.testing.assert_array_equal(window[0], expect)
    assert window[0, 2, 2] == np.float32(0.01)  # the centre is the pair's own cell (1, 0)
    # pair 1 moved from (9, 9) to (8, 9)
    assert window[1, 2, 2] == np.float32(0.98) and window[1, 4, 4] == WINDOW_OUTSIDE
    fast = FastSingleEnv(QUIET, observation="egocentric")
    fast.reset([0])
    fast.step(a)
    fast.u[0] = env.u[0]
    fast_obs, fast_state = fast._observe_fast()
    np.testing.assert_array_equal(fast_obs, obs)
    state = env.observe()[1]
    np.testing.assert_array_equal(fast_state, state)
    # the state's windows are the observation's, pair by pair
    np.testing.assert_array_equal(state[0, plain.state_dim :], window.reshape(-1))


def test_sector_means_by_hand():
    """``sectors``: the window, then per compass direction the 1/distance-weighted mean u of
    the cells nearest that bearing; empty sectors (at a border) read 0."""
    from uavsearch.env.core import sector_weights

    env = BatchedSearchEnv(QUIET, 1, observation="sectors")
    ego = BatchedSearchEnv(QUIET, 1, observation="egocentric")
    assert env.obs_dim == ego.obs_dim + 8 and env.state_dim == ego.state_dim + 4 * 8
    obs, state = env.reset([0])
    np.testing.assert_array_equal(obs[..., :130], ego.reset([0])[0])
    env.u[0] = np.arange(100).reshape(10, 10) / 100.0
    obs, state = env.observe()
    sectors = obs[0, :, 130:]  # [pair, 8] in N, NE, E, SE, S, SW, W, NW order
    # pair 0 sits at (0, 0): nothing lies S, SW, W, NW, SE of it
    assert np.all(sectors[0, [3, 4, 5, 6, 7]] == 0.0)
    # by hand: cells (x, y) whose bearing from (0, 0) is nearest north: y > 0, x / y < tan(22.5)
    num = den = 0.0
    for y in range(10):
        for x in range(10):
            if (x, y) != (0, 0) and math.degrees(math.atan2(x, y)) < 22.5:
                w = 1.0 / max(x, y)
                num, den = num + w * (10 * y + x) / 100.0, den + w
    assert sectors[0, 0] == pytest.approx(num / den, rel=1e-6)
    w = sector_weights(10)
    np.testing.assert_allclose(w.sum(-1)[0], [1, 1, 1, 0, 0, 0, 0, 0], rtol=1e-6)
    assert np.all((w > 0).sum(1) <= 1)  # every cell in at most one sector of a position
    assert np.all((w > 0).sum((1, 2)) == 99)  # ... and every other cell in one
    extras = state[0, -4 * 33 :].reshape(4, 33)  # per pair, for the critics: window, sectors
    np.testing.assert_array_equal(extras, obs[0, :, 105:])
    np.testing.assert_array_equal(extras[:, 25:], sectors)
    fast = FastSingleEnv(QUIET, observation="sectors")
    fast.reset([0])
    fast.u[0] = env.u[0]
    fast_obs, fast_state = fast._observe_fast()
    np.testing.assert_array_equal(fast_obs, obs)
    np.testing.assert_array_equal(fast_state, state)


def test_egocentric_needs_a_known_name():
    with pytest.raises(UserInputError, match="observation"):
        BatchedSearchEnv(PAPER, 1, observation="ego")
    with pytest.raises(UserInputError, match="codec"):
        BatchedSearchEnv(PAPER, 1, codec="fair")


# --- cheap resets: same episodes as before --------------------------------------------------
def test_fading_stream_is_default_rng():
    from uavsearch.env.core import FadingStream

    stream = FadingStream()
    out = np.empty(1800)
    for seed in [0, 1, 7, 2**31 - 1, 2**32 + 5, 2**63 + 11, 10**30, np.int64(42)]:
        stream.fill(seed, out)
        np.testing.assert_array_equal(
            out, np.random.default_rng(int(seed)).standard_exponential(1800)
        )


@pytest.mark.parametrize(
    ("preset", "observation"),
    [("paper", "egocentric"), ("extended", "egocentric"), ("paper", "sectors")],
)
def test_reused_fast_env_equals_a_fresh_one(preset, observation):
    """FastSingleEnv reuses its store and its first observation across resets."""
    cfg = ScenarioConfig.from_preset(preset)
    reused = FastSingleEnv(cfg, observation=observation)
    rng = np.random.default_rng(3)
    for seed in (5, 6, 5, 123456789):
        fresh = FastSingleEnv(cfg, observation=observation)
        ref = BatchedSearchEnv(cfg, 1, observation=observation)
        first = [reused.reset([seed]), fresh.reset([seed]), ref.reset([seed])]
        for other in first[1:]:
            np.testing.assert_array_equal(first[0][0], other[0])
            np.testing.assert_array_equal(first[0][1], other[1])
        first[0][0][:] = -1.0  # a caller scribbling on the returned arrays changes nothing
        while not fresh.done[0]:
            a = _episode_actions(rng, cfg.pairs, 0.9, 1)[0]
            x, y, z = reused.step(a), fresh.step(a), ref.step(a)
            np.testing.assert_array_equal(x.obs, y.obs)
            np.testing.assert_array_equal(x.rewards, y.rewards)
            np.testing.assert_allclose(x.obs, z.obs, rtol=1e-6, atol=1e-7)
        for key, value in fresh.episode_metrics().items():
            np.testing.assert_array_equal(reused.episode_metrics()[key], value, err_msg=key)


def test_seeds_must_be_non_negative_integers():
    for env in (BatchedSearchEnv(PAPER, 1), FastSingleEnv(PAPER)):
        for bad in (-3, 1.5, "7", True):
            with pytest.raises(UserInputError, match="seeds"):
                env.reset([bad])
    env = BatchedSearchEnv(PAPER, 2)
    env.reset([0, 1])
    with pytest.raises(UserInputError, match="seeds"):
        env.reset_rows([1], [-1])
