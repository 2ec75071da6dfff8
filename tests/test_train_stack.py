"""Stacked training (train.run_stack): a seed's rows depend on its seed alone (DESIGN.md 9).

Every comparison is exact (all columns except wall_s): seed s alone == seed s in a stack of 3;
an interrupted stack resumed == uninterrupted; a stack mixing a resumed seed and a fresh seed ==
each alone. Smoke-size configs with a 6-step warm-up, so learning updates happen.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
from learner_hooks import hook_learner, nan_actions

from uavsearch import stacked, train
from uavsearch.env import BatchedSearchEnv
from uavsearch.errors import DivergenceError, UserInputError
from uavsearch.train import RunConfig, run, run_stack

STACK_ALGOS = ("ma_sd3", "ma_td3", "ma_ddpg", "sd3_joint", "ma_sd3_tp", "random")
SEEDS = (0, 1, 2)


def cfg_for(algorithm: str, seed: int, **kw) -> RunConfig:
    kw.setdefault("budget", 4)
    kw.setdefault("eval_every", 2)
    kw.setdefault("eval_episodes", 2)
    kw.setdefault("checkpoint_every", 1)
    if algorithm not in train.BASELINES:
        kw.setdefault("warmup_steps", 6)
        kw.setdefault("batch_size", 4)
    return RunConfig.from_scale(algorithm, "smoke", seed, **kw)


def canon(rows: list[dict]) -> list[dict]:
    """Rows without wall_s, NaN made comparable."""
    out = []
    for r in rows:
        out.append(
            {
                k: ("nan" if isinstance(v, float) and math.isnan(v) else v)
                for k, v in r.items()
                if k != "wall_s"
            }
        )
    return out


def assert_same_result(a: train.RunResult, b: train.RunResult) -> None:
    assert a.config == b.config
    assert canon(a.episodes) == canon(b.episodes)
    assert canon(a.diagnostics) == canon(b.diagnostics)
    assert a.trajectories == b.trajectories
    assert a.maps == b.maps


@pytest.fixture(scope="module")
def alone() -> dict[tuple[str, int], train.RunResult]:
    """Every (algorithm, seed) trained alone, computed once for the module."""
    return {(a, s): run(cfg_for(a, s)) for a in STACK_ALGOS for s in SEEDS}


@pytest.mark.parametrize("algorithm", STACK_ALGOS)
def test_seed_alone_equals_seed_in_a_stack_of_three(alone, algorithm: str):
    results = run_stack([cfg_for(algorithm, s) for s in SEEDS])
    assert [r.config.seed for r in results] == list(SEEDS)
    for seed, res in zip(SEEDS, results, strict=True):
        assert_same_result(alone[(algorithm, seed)], res)
    if algorithm not in train.BASELINES:  # the seeds really trained, and differently
        assert results[0].episodes[-1]["env_steps"] > 6
        assert canon(results[0].episodes) != canon(results[1].episodes)


@pytest.mark.parametrize("algorithm", ["ma_sd3", "ma_td3", "random"])
def test_interrupted_stack_resumed_equals_uninterrupted(alone, tmp_path: Path, algorithm: str):
    cfgs = [cfg_for(algorithm, s) for s in SEEDS]
    seen: list[tuple[int, int]] = []

    def stop(p: train.Progress) -> None:
        seen.append((p.seed, p.done))
        if p.seed == 1 and p.done == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_stack(cfgs, checkpoint_dir=tmp_path, progress=stop)
    for cfg in cfgs:  # today's layout: one folder per cell
        assert (tmp_path / cfg.cell_id() / train.CHECKPOINT_NAME).is_file()
    assert not [p for p in tmp_path.rglob(".*")]  # no temp files left
    done: list[int] = []
    resumed = run_stack(
        cfgs, checkpoint_dir=tmp_path, on_seed_done=lambda r: done.append(r.config.seed)
    )
    assert resumed[1].resumed_from == 3  # checkpoint_every=1: the checkpoint after episode 3
    assert sorted(done) == list(SEEDS)
    for seed, res in zip(SEEDS, resumed, strict=True):
        assert_same_result(alone[(algorithm, seed)], res)


@pytest.mark.parametrize("algorithm", ["ma_sd3", "sd3_joint", "ma_sd3_tp"])
def test_stack_of_a_resumed_and_a_fresh_seed_equals_each_alone(
    alone, tmp_path: Path, algorithm: str
):
    part_done = cfg_for(algorithm, 0)

    def stop(p: train.Progress) -> None:
        if p.done == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run(part_done, checkpoint_dir=tmp_path / part_done.cell_id(), progress=stop)
    fresh = cfg_for(algorithm, 2)
    results = run_stack([fresh, part_done], checkpoint_dir=tmp_path)
    assert results[0].resumed_from is None and results[1].resumed_from == 2
    assert_same_result(alone[(algorithm, 2)], results[0])
    assert_same_result(alone[(algorithm, 0)], results[1])


def test_finished_seeds_are_reported_at_once_and_not_recomputed(alone, tmp_path: Path):
    cfgs = [cfg_for("ma_td3", s) for s in SEEDS[:2]]
    run_stack(cfgs[:1], checkpoint_dir=tmp_path)  # seed 0 finished, seed 1 fresh
    order: list[tuple[int, int]] = []

    def progress(p: train.Progress) -> None:
        order.append((p.seed, p.done))

    done: list[tuple[int, int]] = []
    results = run_stack(
        cfgs,
        checkpoint_dir=tmp_path,
        progress=progress,
        on_seed_done=lambda r: done.append((r.config.seed, len(order))),
    )
    assert done[0] == (0, 0)  # the finished seed first, before any training
    assert done[1][0] == 1 and {s for s, _ in order} == {1}
    assert_same_result(alone[("ma_td3", 0)], results[0])
    assert_same_result(alone[("ma_td3", 1)], results[1])


def test_on_seed_done_is_called_as_soon_as_that_seed_finishes():
    cfgs = [cfg_for("ma_ddpg", 0, budget=2), cfg_for("ma_ddpg", 1, budget=2)]
    cfgs.append(cfg_for("ma_ddpg", 2, budget=2))
    events: list[str] = []
    run_stack(
        cfgs,
        progress=lambda p: events.append(f"p{p.seed}:{p.done}"),
        on_seed_done=lambda r: events.append(f"done{r.config.seed}"),
    )
    for seed in (0, 1, 2):  # right after the seed's last progress report
        assert events[events.index(f"p{seed}:2") + 1] == f"done{seed}"


def _nan_rewards_for_row(monkeypatch, row: int, batch: int, from_step: int) -> None:
    """The training env (``batch`` rows) returns NaN rewards for ``row`` from ``from_step`` on."""
    real_step = BatchedSearchEnv.step
    calls = {"n": 0}

    def step(self, actions):
        out = real_step(self, actions)
        if self.batch_size == batch:
            calls["n"] += 1
            if calls["n"] >= from_step:
                out.rewards[row] = np.nan
        return out

    monkeypatch.setattr(BatchedSearchEnv, "step", step)


@pytest.mark.parametrize("algorithm", ["ma_sd3", "ma_td3"])
def test_a_diverged_seed_leaves_the_stack_and_the_others_finish_as_alone(
    alone, monkeypatch, algorithm: str
):
    """Seed 1's losses turn NaN mid-run: it stops there and nothing of it is handed on; seeds 0
    and 2 train on as they do alone, are handed to on_seed_done, then run_stack raises naming
    seed 1 only (DESIGN.md decision 9: a seed's outcome does not depend on its stack)."""
    _nan_rewards_for_row(monkeypatch, row=1, batch=len(SEEDS), from_step=9)
    cfgs = [cfg_for(algorithm, s) for s in SEEDS]
    done: dict[int, train.RunResult] = {}
    with pytest.raises(DivergenceError) as info:
        run_stack(cfgs, on_seed_done=lambda r: done.setdefault(r.config.seed, r))
    msg = str(info.value)
    assert f"{algorithm} seed 1 (cell {cfgs[1].cell_id()}" in msg and "is nan" in msg
    assert cfgs[0].cell_id() not in msg and cfgs[2].cell_id() not in msg
    assert sorted(done) == [0, 2]
    for seed in (0, 2):
        assert_same_result(alone[(algorithm, seed)], done[seed])


def test_a_policy_with_a_non_finite_action_diverges_and_is_not_written(
    alone, monkeypatch, tmp_path: Path
):
    """NaN weights after a seed's last update would show only in its actions: an evaluation
    action of seed 1 that is not finite stops seed 1 (never written, its checkpoint kept at
    the last good episode); the others are as alone."""
    nan_actions(monkeypatch, lambda seed, explore, steps: seed == 1 and not explore and steps > 0)
    cfgs = [cfg_for("ma_td3", s) for s in SEEDS]
    done: dict[int, train.RunResult] = {}
    with pytest.raises(DivergenceError, match="seed 1 .* evaluation action is not finite"):
        run_stack(
            cfgs, checkpoint_dir=tmp_path, on_seed_done=lambda r: done.setdefault(r.config.seed, r)
        )
    assert sorted(done) == [0, 2]
    for seed in (0, 2):
        assert_same_result(alone[("ma_td3", seed)], done[seed])
    kept = train.read_checkpoint(tmp_path / cfgs[1].cell_id() / train.CHECKPOINT_NAME, None)
    assert kept is not None and not kept["counters"]["finished"]
    assert kept["counters"]["train_episodes_done"] < cfgs[1].budget


@pytest.mark.parametrize("algorithm", ["ma_td3", "sd3_joint", "ma_sd3_tp"])
def test_a_training_action_divergence_resumes_from_the_last_good_checkpoint(
    alone, monkeypatch, tmp_path: Path, algorithm: str
):
    """Seed 1's training action turns NaN: the others finish as alone; rerun without the fault,
    seed 1 resumes from its checkpoint and ends as it does alone."""
    nan_actions(monkeypatch, lambda seed, explore, steps: seed == 1 and explore and steps > 3)
    cfgs = [cfg_for(algorithm, s) for s in SEEDS]
    done: dict[int, train.RunResult] = {}
    with pytest.raises(DivergenceError, match="seed 1 .*training action is not finite") as info:
        run_stack(
            cfgs, checkpoint_dir=tmp_path, on_seed_done=lambda r: done.setdefault(r.config.seed, r)
        )
    assert info.value.seeds == [1] and [r.config.seed for r in info.value.results] == [0, 2]
    for seed in (0, 2):
        assert_same_result(alone[(algorithm, seed)], done[seed])
    monkeypatch.undo()
    for seed, res in zip(SEEDS, run_stack(cfgs, checkpoint_dir=tmp_path), strict=True):
        assert_same_result(alone[(algorithm, seed)], res)


def test_every_seed_diverging_names_them_all_and_hands_on_nothing(monkeypatch):
    nan_actions(monkeypatch, lambda seed, explore, steps: explore and steps > 2)
    cfgs = [cfg_for("ma_td3", s) for s in SEEDS]
    done: list[int] = []
    with pytest.raises(DivergenceError) as info:
        run_stack(cfgs, on_seed_done=lambda r: done.append(r.config.seed))
    assert all(
        f"seed {s} (cell {c.cell_id()}" in str(info.value) for s, c in zip(SEEDS, cfgs, strict=True)
    )
    assert done == [] and info.value.seeds == list(SEEDS) and info.value.results == []


def test_a_divergence_at_the_first_evaluation_and_stop_on_divergence(alone, monkeypatch):
    """A NaN action in the evaluation before training: seed 1 stops there, the others are as
    alone; with ``stop_on_divergence`` (a tuning trial) the stack raises at once instead."""
    nan_actions(monkeypatch, lambda seed, explore, steps: seed == 1 and not explore)
    cfgs = [cfg_for("ma_td3", s) for s in SEEDS]
    done: dict[int, train.RunResult] = {}
    with pytest.raises(DivergenceError, match="seed 1 .*evaluation action is not finite"):
        run_stack(cfgs, on_seed_done=lambda r: done.setdefault(r.config.seed, r))
    for seed in (0, 2):
        assert_same_result(alone[("ma_td3", seed)], done[seed])
    progress: list[int] = []
    with pytest.raises(DivergenceError) as info:
        run_stack(cfgs, progress=lambda p: progress.append(p.seed), stop_on_divergence=True)
    assert progress == [] and info.value.seeds == [1]  # before any training episode


def test_nan_weights_of_one_seed_stop_only_that_seed(alone, monkeypatch):
    """Real NaN actor weights (not a wrapped output), put in after seed 1's third update."""
    state = {"updates": 0}

    def poison(learner, out, seed_mask):
        seeds = list(learner.seeds)
        if 1 in seeds and out[seeds.index(1)]:
            state["updates"] += 1
            if state["updates"] == 3:
                with torch.no_grad():
                    n = learner.n_agents  # members (role, seed, agent)
                    for w in learner.actor.weights:
                        w.view(-1, len(seeds), n, *w.shape[1:])[:, seeds.index(1)] = math.nan
        return out

    hook_learner(monkeypatch, update=poison)
    cfgs = [cfg_for("ma_td3", s) for s in SEEDS]
    done: dict[int, train.RunResult] = {}
    with pytest.raises(DivergenceError, match="seed 1 "):
        run_stack(cfgs, on_seed_done=lambda r: done.setdefault(r.config.seed, r))
    assert state["updates"] >= 3 and sorted(done) == [0, 2]
    for seed in (0, 2):
        assert_same_result(alone[("ma_td3", seed)], done[seed])


def test_the_env_refuses_non_finite_actions():
    env = BatchedSearchEnv(cfg_for("random", 0).scenario, 3)
    env.reset([0, 1, 2])
    actions = np.zeros((3, env.n_agents, env.action_dim))
    actions[2, 0, 4] = np.inf
    with pytest.raises(UserInputError, match=r"actions: must be finite .* batch row 2$"):
        env.step(actions)
    from uavsearch.env import FastSingleEnv

    single = FastSingleEnv(env.cfg)
    single.reset([0])
    with pytest.raises(UserInputError, match=r"actions: must be finite .* batch row 0$"):
        single.step(actions[2:])


def test_mixed_duplicate_or_empty_stacks_are_refused():
    with pytest.raises(UserInputError, match="differ only in seed"):
        run_stack([cfg_for("ma_sd3", 0), cfg_for("ma_sd3", 1, budget=3)])
    with pytest.raises(UserInputError, match="differ only in seed"):
        run_stack([cfg_for("ma_sd3", 0), cfg_for("ma_td3", 1)])
    with pytest.raises(UserInputError, match="once"):
        run_stack([cfg_for("ma_sd3", 0), cfg_for("ma_sd3", 0)])
    with pytest.raises(UserInputError, match="at least one"):
        run_stack([])
    a, b = cfg_for("ma_sd3", 0), cfg_for("ma_sd3", 5, checkpoint_every=3)
    assert a.stack_key() == b.stack_key() != cfg_for("ma_sd3", 0, budget=3).stack_key()


class SpyLearner:
    """Wraps the stack's learner and records the loop's calls."""

    def __init__(self, inner) -> None:
        self.inner = inner
        self.acts: list[tuple[int, int]] = []
        self.stores: list[tuple[np.ndarray, np.ndarray]] = []  # (done [S], active [S])
        self.updates: list[list[bool]] = []

    def __getattr__(self, name: str):
        return getattr(self.inner, name)

    def act(self, obs, state, explore, seed_mask=None):
        if explore:
            self.acts.append(np.asarray(obs).shape[:2])
        return self.inner.act(obs, state, explore=explore, seed_mask=seed_mask)

    def store(self, obs, state, actions, rewards, next_obs, next_state, done, active=None):
        self.stores.append((np.asarray(done)[:, 0].copy(), np.asarray(active)[:, 0].copy()))
        return self.inner.store(obs, state, actions, rewards, next_obs, next_state, done, active)

    def update(self, seed_mask=None):
        self.updates.append(np.asarray(seed_mask).tolist())
        return self.inner.update(seed_mask=seed_mask)


@pytest.fixture
def spy(monkeypatch) -> list[SpyLearner]:
    made: list[SpyLearner] = []
    real = stacked.make_stacked_learner

    def make(*args, **kwargs):
        made.append(SpyLearner(real(*args, **kwargs)))
        return made[-1]

    monkeypatch.setattr(stacked, "make_stacked_learner", make)
    return made


def test_one_act_store_update_call_per_iteration_for_the_whole_stack(spy):
    cfgs = [cfg_for("ma_sd3", s, budget=2) for s in SEEDS]
    results = run_stack(cfgs)
    steps = [r.episodes[-1]["env_steps"] for r in results]
    assert sorted(steps) == sorted(set(steps))  # the seeds finish one after another
    # a finished seed leaves the learner: the stack is rebuilt from the others' states
    assert [c.inner.seeds for c in spy] == [SEEDS, *_shrinking(SEEDS, steps)]
    iterations = 0
    trained = dict.fromkeys(SEEDS, 0)  # iterations in which a seed acted, stored and updated
    for calls in spy:
        assert len(calls.updates) == len(calls.stores) == len(calls.acts)
        assert set(calls.acts) == {(len(calls.inner.seeds), 1)}  # [S_live, B=1] per iteration
        iterations += len(calls.updates)
        masks = np.array(calls.updates).sum(0).tolist()
        active = np.array([a for _, a in calls.stores]).sum(0).tolist()
        assert masks == active
        for seed, n in zip(calls.inner.seeds, masks, strict=True):
            trained[seed] += n
    assert iterations == max(steps)
    assert [trained[s] for s in SEEDS] == steps


def _shrinking(seeds: tuple[int, ...], steps: list[int]) -> list[tuple[int, ...]]:
    """The learners' seeds after each finish (the last seed's finish ends the run)."""
    order = sorted(range(len(seeds)), key=lambda i: steps[i])
    return [tuple(seeds[i] for i in sorted(order[k:])) for k in range(1, len(seeds))]


def test_max_slots_truncation_is_not_stored_as_terminal(monkeypatch, spy):
    real_step = BatchedSearchEnv.step
    truncated = []

    def step(self, actions):
        out = real_step(self, actions)
        truncated.append(np.asarray(out.info["truncated"]).copy())
        return out

    monkeypatch.setattr(BatchedSearchEnv, "step", step)
    # a cap of 2 slots truncates the episodes that are not discarded first
    cfgs = [cfg_for("ma_td3", s, budget=3, max_slots=2) for s in SEEDS]
    run_stack(cfgs)
    train_trunc = [t for t in truncated if t.shape == (3,)]  # eval envs have 2 rows
    # the training env keeps its 3 rows; each learner stores the rows of its seeds
    stores = [
        (done, active, [SEEDS.index(seed) for seed in calls.inner.seeds])
        for calls in spy
        for done, active in calls.stores
    ]
    assert len(train_trunc) == len(stores)
    n_truncated = 0
    for (done, active, rows), trunc in zip(stores, train_trunc, strict=True):
        n_truncated += int((trunc[rows] & active).sum())
        assert not (done & trunc[rows]).any()
    assert n_truncated > 0


def test_diagnostics_rows_at_every_evaluation_point():
    res = run(cfg_for("ma_sd3", 0))
    evals = [r for r in res.episodes if r["phase"] == "eval"]
    points = sorted({(r["train_episodes_done"], r["env_steps"]) for r in evals})
    assert [(d["train_episodes_done"], d["env_steps"]) for d in res.diagnostics] == points
    assert [d["evaluation"] for d in res.diagnostics] == list(range(len(points)))
    for d in res.diagnostics:
        assert tuple(d) == train.DIAGNOSTIC_COLUMNS
        shares = [d[f"direction_share_{n}"] for n in ("N", "NE", "E", "SE", "S", "SW", "W", "NW")]
        assert sum(shares) == pytest.approx(1.0)
        assert 0.0 <= d["reversal_share"] <= 1.0 and 0.0 <= d["discard_rate"] <= 1.0
        assert 1.0 <= d["cells_per_pair"] <= d["slots"] + 2
        assert all(0.0 <= d[f"saturated_share_d{i}"] <= 1.0 for i in range(7))
        assert math.isfinite(d["q_t0"]) and math.isfinite(d["mc_return_t0"])
    assert math.isnan(res.diagnostics[0]["critic_loss"])  # before any update
    assert all(math.isfinite(d["critic_loss"]) for d in res.diagnostics[1:])
    final = evals[-2:]
    last = res.diagnostics[-1]
    assert last["slots"] == np.mean([r["slots"] for r in final])
    assert last["mean_offload_gv"] == np.mean([r["mean_offload_gv"] for r in final])


def test_diagnostics_of_a_baseline_and_of_the_trajectory_only_learner():
    base = run(cfg_for("greedy", 0)).diagnostics[-1]
    for name in ("q_t0", "mc_return_t0", "q_return_corr", "critic_loss", "actor_loss"):
        assert math.isnan(base[name])
    assert all(math.isnan(base[f"saturated_share_d{i}"]) for i in range(7))
    assert base["cells_per_pair"] > 1.0 and math.isfinite(base["direction_share_N"])
    tp = run(cfg_for("ma_sd3_tp", 0)).diagnostics[-1]
    assert all(math.isnan(tp[f"saturated_share_d{i}"]) for i in range(4))
    assert all(math.isfinite(tp[f"saturated_share_d{i}"]) for i in range(4, 7))


def test_eval_statistics_by_hand():
    """Directions, reversals, visited cells and the discounted return of a scripted episode."""
    env = BatchedSearchEnv(cfg_for("greedy", 0).scenario, 1)
    env.reset([1_000_000])
    env.cells[0] = [5, 5]  # every pair mid-grid, so the scripted moves stay inside
    stats = stacked._EvalStats(env, 7, gamma=0.5)

    class Step:
        def __init__(self, direction, rewards, discarded=False):
            self.info = {"direction": np.array([direction]), "discarded": np.array([discarded])}
            self.rewards = np.array([rewards], dtype=np.float32)

    running = np.array([True])
    k = env.n_agents
    moves = [[2] * k, [6] * k, [6] * k, [-1] * k]  # E, W (a reversal), W, no move (discarded)
    rewards = [1.0, 2.0, 4.0, -8.0]
    for i, (d, r) in enumerate(zip(moves, rewards, strict=True)):
        env.cells[0] += np.where(np.array(d)[:, None] >= 0, _delta(d), 0)
        action = np.zeros((1, k, 7))
        action[..., 0] = 1.0 if i == 0 else 0.5  # saturated in dim 0 once
        stats.add_step(running, action, Step(d, [r] * k, discarded=d[0] < 0), env)
    rows = slice(0, 1)
    shares = stats.direction_shares(rows)
    assert shares[2] == pytest.approx(1 / 3) and shares[6] == pytest.approx(2 / 3)
    assert stats.reversal_share(rows) == pytest.approx(1 / 2)  # W after E; W after W is not
    # start, start + E, back at start, start + W: 3 distinct cells
    assert stats.cells_per_pair(rows) == 3.0
    assert bool(stats.discarded[0])
    np.testing.assert_allclose(stats.returns[0], 1.0 + 0.5 * 2 + 0.25 * 4 - 0.125 * 8)
    np.testing.assert_allclose(stats.saturated_share(rows)[:2], [1 / 4, 0.0])
    assert env.cells[0, 0].tolist() == [4, 5]


def _delta(directions: list[int]) -> np.ndarray:
    from uavsearch.env import codec

    return codec.DIRECTIONS[np.array(directions)]


# ----------------------------------------------------------------------------- recipe in the loop

RECIPE_CASES = [
    ("ma_td3", {"codec": "unbiased", "observation": "egocentric", "warmup": "local_offload"}),
    ("ma_sd3", {"warmup": "heuristic"}),
    ("ma_sd3_tp", {"warmup": "heuristic", "codec": "unbiased"}),
]


@pytest.mark.parametrize(("algorithm", "recipe"), RECIPE_CASES)
def test_recipe_runs_are_seed_independent_in_a_stack(algorithm: str, recipe: dict):
    cfgs = [cfg_for(algorithm, s, budget=3, **recipe) for s in (0, 1)]
    together = run_stack(cfgs)
    for cfg, res in zip(cfgs, together, strict=True):
        assert_same_result(run(cfg), res)


def test_envs_get_the_learners_codec_and_observation(monkeypatch):
    made = []
    real_init = BatchedSearchEnv.__init__

    def init(self, scenario, batch_size, **kwargs):
        made.append((batch_size, kwargs.get("codec"), kwargs.get("observation")))
        real_init(self, scenario, batch_size, **kwargs)

    monkeypatch.setattr(BatchedSearchEnv, "__init__", init)
    run_stack([cfg_for("ma_ddpg", s, codec="unbiased", observation="egocentric") for s in (0, 1)])
    assert {b for b, _, _ in made} >= {2, 4}  # training env (2 seeds), a 2-seed eval env
    assert {(c, o) for _, c, o in made} == {("unbiased", "egocentric")}


class ActionSpy(SpyLearner):
    def __init__(self, inner) -> None:
        super().__init__(inner)
        self.actions: list[np.ndarray] = []

    def store(self, obs, state, actions, *args):
        self.actions.append(np.asarray(actions)[:, 0].copy())  # [S, N, A]
        return super().store(obs, state, actions, *args)


@pytest.fixture
def action_spy(monkeypatch) -> list[ActionSpy]:
    made: list[ActionSpy] = []
    real = stacked.make_stacked_learner

    def make(*args, **kwargs):
        made.append(ActionSpy(real(*args, **kwargs)))
        return made[-1]

    monkeypatch.setattr(stacked, "make_stacked_learner", make)
    return made


def test_local_offload_warmup_forces_the_offloading_proxies_to_minus_one(action_spy):
    warmup = 60
    run(cfg_for("ma_td3", 0, budget=30, warmup_steps=warmup, warmup="local_offload"))
    actions = np.concatenate(action_spy[0].actions)  # [steps, N, 7] of the one seed
    assert len(actions) > warmup + 20
    during, after = actions[:warmup], actions[warmup:]
    forced = during[..., 2:4] == -1.0
    assert 0.8 < forced.mean() < 0.97  # 0.9 per (agent, dim)
    assert not (during[..., [0, 1, 4, 5, 6]] == -1.0).any()  # uniform elsewhere
    assert (after[..., 2:4] == -1.0).mean() < 0.5  # the learner's own actions afterwards


def test_uniform_warmup_leaves_the_offloading_proxies_alone(action_spy):
    run(cfg_for("ma_td3", 0, budget=10, warmup_steps=30))
    during = np.concatenate(action_spy[0].actions)[:30]
    assert not (during[..., 2:4] == -1.0).any()


@pytest.mark.parametrize("algorithm", ["ma_sd3", "ma_sd3_tp"])
def test_heuristic_warmup_acts_with_greedy_local_plus_noise(action_spy, algorithm: str):
    """The first training episode replayed by hand: clip(greedy_local + N(0, 0.3)), the noise
    from the seed's warm-up generator; ma_sd3_tp keeps the rule's (hx, hy, z)."""
    from uavsearch.baselines import make_policy

    cfg = cfg_for(algorithm, 0, budget=2, warmup_steps=500, warmup="heuristic")
    res = run(cfg)
    stored = np.concatenate(action_spy[0].actions)  # [steps, N, A]
    env = BatchedSearchEnv(cfg.scenario, 1)
    env.reset([train.train_reset_seed(0, 0)])
    rule = make_policy("greedy_local", env, 0)
    rng = np.random.default_rng([0, stacked._WARMUP_STREAM])
    first_episode = res.episodes[[r["phase"] for r in res.episodes].index("train")]["env_steps"]
    for t in range(first_episode):
        proxies = rule.act(env)
        if algorithm == "ma_sd3_tp":
            proxies = proxies[..., 4:7]
        expected = np.clip(proxies[0] + rng.normal(0.0, 0.3, proxies[0].shape), -1.0, 1.0)
        np.testing.assert_allclose(stored[t], expected, rtol=0, atol=1e-6)  # float32 store
        executed = expected[None]
        if algorithm == "ma_sd3_tp":
            executed = env.trajectory_only_actions(executed)
        env.step(executed.astype(np.float32))
    assert bool(env.done[0])
    if algorithm == "ma_sd3":  # the rule's GV computes locally (proxy -1), uniform would be 0
        assert stored[:first_episode, :, 3].mean() < -0.75


def test_recipe_fields_at_their_defaults_keep_the_stored_cell_ids():
    """The committed quick results were written before the recipe fields existed: a config read
    back from a part (recipe fields filled with their paper-literal defaults) has the part's id."""
    import json

    committed = _committed_parts("ma_sd3")
    old = [
        (meta, cfg)
        for _, meta, cfg in committed
        if '"codec"'
        not in (meta["config"] if isinstance(meta["config"], str) else json.dumps(meta["config"]))
    ]
    if not old:
        pytest.skip("no part written before the recipe fields existed")
    meta, cfg = old[0]
    assert cfg.learner is not None and cfg.learner.codec == "landed"
    assert cfg.cell_id() == meta["cell_id"]
    recipe = RunConfig.from_scale("ma_sd3", cfg.scale, seed=cfg.seed, recipe="v1", tuned=False)
    plain = RunConfig.from_scale("ma_sd3", cfg.scale, seed=cfg.seed, recipe="paper", tuned=False)
    assert recipe.cell_id() != plain.cell_id() and recipe.config_hash() != plain.config_hash()
    one_field = RunConfig.from_scale(
        "ma_sd3", cfg.scale, seed=cfg.seed, tuned=False, codec="unbiased"
    )
    assert one_field.cell_id() != plain.cell_id()


def test_every_committed_part_keeps_its_cell_id():
    """A learner field added later must not move committed cells: the config stored in every
    committed quick part (recipe v2 ones included) validates back to the part's own cell id,
    so `uavsearch sweep` finds them finished instead of training them again."""
    committed = _committed_parts("*")
    for path, meta, cfg in committed:
        assert cfg.cell_id() == meta["cell_id"], path
    assert any(cfg.learner is not None for _, _, cfg in committed)


def _committed_parts(algorithm: str) -> list[tuple[str, dict, RunConfig]]:
    """(path, metadata, validated config) of every committed results/quick part of
    ``algorithm`` (a glob); skips the test when none is committed."""
    import glob
    import json

    import pyarrow.parquet as pq

    root = Path(__file__).resolve().parents[1] / "results/quick"
    out = []
    for path in sorted(glob.glob(str(root / f"algorithm={algorithm}/*.parquet"))):
        meta = json.loads(pq.read_schema(path).metadata[b"uavsearch"])
        raw = meta["config"]
        cfg = (
            RunConfig.model_validate_json(raw)
            if isinstance(raw, str)
            else RunConfig.model_validate(raw)
        )
        out.append((path, meta, cfg))
    if not out:
        pytest.skip("no committed results/quick")
    return out
