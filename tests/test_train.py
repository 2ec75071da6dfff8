"""The training loop: rows of every algorithm, gym tasks, resume, determinism, divergence."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from uavsearch import results, stacked, train
from uavsearch.agents import SD3Learner
from uavsearch.config import ScenarioConfig
from uavsearch.env import BatchedSearchEnv, simulate
from uavsearch.errors import DivergenceError, UserInputError
from uavsearch.train import RunConfig, run

ENV_ALGOS = train.ENV_ALGORITHMS


def without_wall(rows: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]


def same_rows(a: list[dict], b: list[dict]) -> bool:
    """Equal rows (NaN == NaN), wall_s ignored."""
    if len(a) != len(b):
        return False
    for ra, rb in zip(without_wall(a), without_wall(b), strict=True):
        if ra.keys() != rb.keys():
            return False
        for k in ra:
            x, y = ra[k], rb[k]
            if isinstance(x, float) and isinstance(y, float) and math.isnan(x) and math.isnan(y):
                continue
            if x != y:
                return False
    return True


def learning_cfg(algorithm: str = "ma_sd3", **kw) -> RunConfig:
    """A tiny config that gets past warm-up, so updates (and their RNG/optimizer) matter."""
    kw.setdefault("budget", 5)
    kw.setdefault("eval_every", 2)
    return RunConfig.from_scale(algorithm, "smoke", 3, warmup_steps=6, batch_size=4, **kw)


def test_schema_versions_agree():
    assert train.SCHEMA_VERSION == results.SCHEMA_VERSION


@pytest.mark.parametrize("algorithm", ENV_ALGOS)
def test_smoke_run_of_every_algorithm_gives_all_rows_and_columns(algorithm: str):
    cfg = RunConfig.from_scale(algorithm, "smoke", 0, budget=3, eval_every=2, eval_episodes=2)
    res = run(cfg)
    n_train = 0 if algorithm in train.BASELINES else 3
    # evaluations after 0, 2 and 3 (the end) training episodes, 2 episodes each
    assert sum(r["phase"] == "train" for r in res.episodes) == n_train
    evals = [r for r in res.episodes if r["phase"] == "eval"]
    assert len(evals) == 3 * 2
    assert [r["train_episodes_done"] for r in evals] == [0, 0, 2, 2, 3, 3]
    assert [r["eval_seed"] for r in evals] == [1_000_000, 1_000_001] * 3
    assert [r["episode"] for r in evals] == list(range(6))
    for row in res.episodes:
        assert set(row) == set(results.EPISODE_SCHEMA.names)
        assert row["cell_id"] == cfg.cell_id() and row["algorithm"] == algorithm
        assert 0.0 < row["avg_uncertainty"] <= 1.0
        assert row["slots"] >= 0 and math.isfinite(row["episode_return"])
        assert row["pairs"] == 4 and row["detection_accuracy"] == 0.6
        assert row["preset"] == "paper"
    beta = res.episodes[0]["softmax_beta"]
    assert (beta == 1.0) if algorithm in train.SD3_FAMILY else math.isnan(beta)
    train_rows = [r for r in res.episodes if r["phase"] == "train"]
    assert [r["episode"] for r in train_rows] == list(range(n_train))
    steps = np.diff([0] + [r["env_steps"] for r in train_rows])
    slots = np.array([r["slots"] for r in train_rows], dtype=int)
    assert np.all((steps == slots) | (steps == slots + 1))  # + a discarded last slot
    assert res.maps and len(res.maps) == 100 and res.trajectories
    # the whole result is writable and reads back
    assert len(results._table(res.episodes, results.EPISODE_SCHEMA, "e")) == len(res.episodes)


def test_written_cell_round_trips(tmp_path: Path):
    res = run(RunConfig.from_scale("greedy", "smoke", 1))
    results.write_cell(tmp_path, res)
    df = results.load(tmp_path)
    assert len(df) == len(res.episodes)
    assert results.finished_cells(tmp_path) == {res.config.cell_id()}
    assert len(results.load_maps(tmp_path)) == 100


def test_batched_eval_equals_single_episode_simulation():
    scenario = ScenarioConfig.from_preset("paper", pairs=3)
    cfg = RunConfig(
        algorithm="greedy",
        scenario=scenario,
        scale="smoke",
        budget=1,
        eval_every=1,
        eval_episodes=3,
    )
    evals = [r for r in run(cfg).episodes if r["phase"] == "eval"][:3]
    for row in evals:
        ref = simulate("greedy", scenario, row["eval_seed"])
        assert row["avg_uncertainty"] == pytest.approx(ref["avg_uncertainty"], abs=1e-12)
        assert row["episode_return"] == pytest.approx(ref["episode_return"], abs=1e-9)
        assert row["slots"] == ref["slots"]


def test_trajectory_and_map_of_the_final_first_eval_episode():
    cfg = RunConfig.from_scale("lawnmower", "smoke", 0)
    res = run(cfg)
    final = [r for r in res.episodes if r["phase"] == "eval"][-cfg.eval_episodes]
    assert final["eval_seed"] == 1_000_000
    slots = {r["slot"] for r in res.trajectories}
    assert slots == set(range(final["slots"] + 1))  # the start position plus one per slot
    per_slot = [r for r in res.trajectories if r["slot"] == 0]
    assert [r["entity"] for r in per_slot] == ["pair"] * 4 + ["jammer"]
    env = BatchedSearchEnv(cfg.scenario, 1)
    env.reset([1_000_000])
    start = env.snapshot()["pairs_xyz"][0]
    got = np.array([[r["x_m"], r["y_m"], r["z_m"]] for r in per_slot[:4]])
    np.testing.assert_allclose(got, start)
    jam = per_slot[4]
    assert (jam["x_m"], jam["y_m"], jam["z_m"]) == (0.0, 0.0, 0.0)
    mean_u = np.mean([m["uncertainty"] for m in res.maps])
    assert mean_u == pytest.approx(final["avg_uncertainty"], abs=1e-12)
    assert {(m["ix"], m["iy"]) for m in res.maps} == {(x, y) for x in range(10) for y in range(10)}


def test_same_config_same_rows():
    cfg = learning_cfg("ma_sd3")
    a, b = run(cfg), run(cfg)
    assert a.episodes[-1]["env_steps"] > 6  # learning updates happened
    assert same_rows(a.episodes, b.episodes)
    assert a.trajectories == b.trajectories and a.maps == b.maps
    other = run(learning_cfg("ma_sd3", eval_episodes=2).model_copy(update={"seed": 4}))
    assert not same_rows(a.episodes, other.episodes)


@pytest.mark.parametrize("algorithm", ["ma_sd3", "ma_td3", "sd3_joint", "ma_sd3_tp"])
def test_resume_after_interrupt_equals_uninterrupted(tmp_path: Path, algorithm: str):
    cfg = learning_cfg(algorithm, checkpoint_every=2)
    full = run(cfg)

    def stop_after_three(p: train.Progress) -> None:
        if p.done == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run(cfg, checkpoint_dir=tmp_path, progress=stop_after_three)
    assert (tmp_path / train.CHECKPOINT_NAME).is_file()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]
    resumed = run(cfg, checkpoint_dir=tmp_path)
    assert resumed.resumed_from == 2  # the checkpoint after episode 2
    assert same_rows(full.episodes, resumed.episodes)
    assert full.trajectories == resumed.trajectories and full.maps == resumed.maps


def test_a_resumed_run_records_the_code_that_trained_each_part(tmp_path: Path):
    """A checkpoint carries the revisions that trained it; a run resumed by other code records
    both (the part's ``git`` is only the writer's), a run under the same code one."""
    from uavsearch import provenance

    cfg = learning_cfg("ma_td3", checkpoint_every=2)
    here = dict(zip(("revision", "dirty"), provenance.git_revision_cached(), strict=True))
    assert run(cfg).trained_by == [{**here, "from_train_episode": 0}]

    def stop_after_three(p: train.Progress) -> None:
        if p.done == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run(cfg, checkpoint_dir=tmp_path, progress=stop_after_three)
    path = tmp_path / train.CHECKPOINT_NAME
    payload = torch.load(path, weights_only=False)
    assert payload["trained_by"] == [{**here, "from_train_episode": 0}]
    payload["trained_by"] = [{"revision": "0ld", "dirty": False, "from_train_episode": 0}]
    torch.save(payload, path)
    resumed = run(cfg, checkpoint_dir=tmp_path)
    assert resumed.trained_by == [
        {"revision": "0ld", "dirty": False, "from_train_episode": 0},
        {**here, "from_train_episode": 2},
    ]
    part = results.write_cell(tmp_path / "res", resumed)
    assert results.read_metadata(part)["trained_by"] == resumed.trained_by
    assert json.loads(results.cells(tmp_path / "res")["trained_by"][0]) == resumed.trained_by


def test_a_gym_run_resumed_by_other_code_records_it_for_its_cut_last_episode(
    tmp_path: Path, monkeypatch
):
    """A gym budget is env steps: the code that trained only the last, budget-cut episode
    (no episode completed) was left out of trained_by."""
    from uavsearch import provenance

    cfg = RunConfig.from_scale(
        "td3", "smoke", 0, "gym:Pendulum-v1", budget=350, eval_every=350, checkpoint_every=1
    )
    monkeypatch.setattr(provenance, "git_revision_cached", lambda: ("AAAA", False))
    episode = train._GymLoop._train_episode
    calls = []

    def stop_at_the_second(self):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return episode(self)

    monkeypatch.setattr(train._GymLoop, "_train_episode", stop_at_the_second)
    with pytest.raises(KeyboardInterrupt):
        run(cfg, checkpoint_dir=tmp_path)
    monkeypatch.setattr(train._GymLoop, "_train_episode", episode)
    monkeypatch.setattr(provenance, "git_revision_cached", lambda: ("BBBB", False))
    resumed = run(cfg, checkpoint_dir=tmp_path)
    assert [e["revision"] for e in resumed.trained_by] == ["AAAA", "BBBB"]


def test_finished_checkpoint_returns_without_recomputing(tmp_path: Path, monkeypatch):
    cfg = RunConfig.from_scale("ma_td3", "smoke", 0)
    first = run(cfg, checkpoint_dir=tmp_path)

    def fail(*args, **kwargs):
        raise AssertionError("recomputed")

    monkeypatch.setattr(stacked._Stack, "_run_learner", fail)
    monkeypatch.setattr(stacked._Stack, "_evaluate_group", fail)
    again = run(cfg, checkpoint_dir=tmp_path)
    assert same_rows(again.episodes, first.episodes) and again.maps == first.maps


def test_checkpoint_of_another_run_is_refused(tmp_path: Path):
    run(RunConfig.from_scale("ma_td3", "smoke", 0), checkpoint_dir=tmp_path)
    with pytest.raises(UserInputError, match="checkpoint_dir") as info:
        run(RunConfig.from_scale("ma_td3", "smoke", 1), checkpoint_dir=tmp_path)
    assert "one folder per run" in str(info.value)
    (tmp_path / train.CHECKPOINT_NAME).write_bytes(b"junk")
    with pytest.raises(UserInputError, match="not a readable checkpoint"):
        run(RunConfig.from_scale("ma_td3", "smoke", 0), checkpoint_dir=tmp_path)


def test_divergence_names_the_run_and_step(monkeypatch):
    """NaN rewards from step 9 on: the learner's own finite check fires, the loop names the run."""
    real_step = BatchedSearchEnv.step
    calls = {"n": 0}

    def nan_step(self, actions):
        out = real_step(self, actions)
        if self.batch_size == 1:  # the training env
            calls["n"] += 1
            if calls["n"] >= 9:
                out.rewards[:] = np.nan
        return out

    monkeypatch.setattr(BatchedSearchEnv, "step", nan_step)
    cfg = learning_cfg("ma_sd3", budget=20)
    with pytest.raises(DivergenceError) as info:
        run(cfg)
    msg = str(info.value)
    assert "ma_sd3" in msg and "seed 3" in msg and cfg.cell_id() in msg
    assert "at env step" in msg
    step = int(msg.split("at env step ")[1].split(":")[0])
    assert step >= 9


class _Wrapped:
    """The stack's learner with ``update`` / ``store`` replaceable by a test."""

    def __init__(self, inner, update=None, store=None) -> None:
        self.inner, self._update, self._store = inner, update, store

    def __getattr__(self, name: str):
        return getattr(self.inner, name)

    def update(self, seed_mask=None):
        out = self.inner.update(seed_mask=seed_mask)
        return out if self._update is None else self._update(out)

    def store(self, *args):
        if self._store is not None:
            self._store(*args)
        return self.inner.store(*args)


def _wrap_learner(monkeypatch, **hooks) -> None:
    real = stacked.make_stacked_learner
    monkeypatch.setattr(
        stacked, "make_stacked_learner", lambda *a, **k: _Wrapped(real(*a, **k), **hooks)
    )


@pytest.mark.parametrize("seed_index", [None, 1])
def test_divergence_from_update_is_reraised(monkeypatch, seed_index):
    def boom(stats):
        # the first learning update (env step 6 of the first seed to learn); named: seed 4's
        if (seed_index is None and any(stats)) or (len(stats) > 1 and stats[1]):
            exc = DivergenceError("critic_loss is nan")
            if seed_index is not None:
                exc.seed_index = seed_index
            raise exc
        return stats

    _wrap_learner(monkeypatch, update=boom)
    if seed_index is None:
        with pytest.raises(DivergenceError, match=r"diverged at env step 6: critic_loss is nan"):
            run(learning_cfg("ma_sd3"))
        return
    cfgs = [learning_cfg("ma_sd3").model_copy(update={"seed": s}) for s in (3, 4)]
    done: list[int] = []
    with pytest.raises(DivergenceError) as info:
        train.run_stack(cfgs, on_seed_done=lambda r: done.append(r.config.seed))
    msg = str(info.value)
    assert "seed 4 " in msg and cfgs[1].cell_id() in msg and cfgs[0].cell_id() not in msg
    assert done == [3]  # the seed it did not name trained to its end


def test_trajectory_only_learner_stores_three_values_and_env_gets_seven(monkeypatch):
    stored, executed = [], []
    real_step = BatchedSearchEnv.step

    def spy_store(obs, state, actions, *args):
        stored.append(np.asarray(actions).shape)

    def spy_step(self, actions):
        executed.append(np.asarray(actions).shape)
        return real_step(self, actions)

    _wrap_learner(monkeypatch, store=spy_store)
    monkeypatch.setattr(BatchedSearchEnv, "step", spy_step)
    run(RunConfig.from_scale("ma_sd3_tp", "smoke", 0, budget=1))
    assert set(stored) == {(1, 1, 4, 3)}  # [S, B, N, 3]
    assert {s[1:] for s in executed} == {(4, 7)}


# ----------------------------------------------------------------------------- gym


def test_gym_pendulum_smoke_rows_and_done_semantics(monkeypatch):
    dones = []
    real_store = SD3Learner.store

    def spy_store(self, obs, state, act, rewards, next_obs, next_state, done, **kw):
        dones.append(bool(np.asarray(done)[0]))
        return real_store(self, obs, state, act, rewards, next_obs, next_state, done, **kw)

    monkeypatch.setattr(SD3Learner, "store", spy_store)
    cfg = RunConfig.from_scale("sd3", "smoke", 0, task="gym:Pendulum-v1")
    assert (cfg.budget, cfg.eval_every, cfg.eval_episodes) == (300, 150, 1)
    res = run(cfg)
    assert len(dones) == 300 and not any(dones)  # Pendulum only truncates: never done=1
    train_rows = [r for r in res.episodes if r["phase"] == "train"]
    eval_rows = [r for r in res.episodes if r["phase"] == "eval"]
    assert len(train_rows) == 1 and train_rows[0]["slots"] == 200  # the cut 2nd episode: no row
    assert [r["env_steps"] for r in eval_rows] == [0, 150, 300]
    assert all(r["slots"] == 200 for r in eval_rows)
    for row in res.episodes:
        assert set(row) == set(results.EPISODE_SCHEMA.names)
        assert math.isnan(row["avg_uncertainty"]) and math.isnan(row["detection_accuracy"])
        assert row["pairs"] == -1 and row["task"] == "gym:Pendulum-v1"
        assert -16.3 * 200 <= row["episode_return"] <= 0.0
    assert res.trajectories == [] and res.maps == []
    assert same_rows(res.episodes, run(cfg).episodes)


def test_gym_action_rescaling_to_box_bounds():
    loop = train._GymLoop(RunConfig.from_scale("td3", "smoke", 0, task="gym:Pendulum-v1"))
    np.testing.assert_allclose(loop._to_env(np.array([[[-1.0]]])), [-2.0])
    np.testing.assert_allclose(loop._to_env(np.array([[[0.5]]])), [1.0])
    np.testing.assert_allclose(loop._to_env(np.array([[[3.0]]])), [2.0])  # clipped


def test_gym_resume_equals_uninterrupted(tmp_path: Path):
    cfg = RunConfig.from_scale(
        "td3",
        "smoke",
        2,
        task="gym:Pendulum-v1",
        budget=450,
        eval_every=250,
        checkpoint_every=1,
        warmup_steps=50,
        batch_size=8,
    )
    full = run(cfg)

    def stop(p: train.Progress) -> None:
        if p.train_episodes_done == 1:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run(cfg, checkpoint_dir=tmp_path, progress=stop)
    resumed = run(cfg, checkpoint_dir=tmp_path)
    assert resumed.resumed_from == 1
    assert same_rows(full.episodes, resumed.episodes)


def test_discrete_gym_task_is_refused():
    with pytest.raises(UserInputError, match="Discrete action space"):
        run(RunConfig.from_scale("td3", "smoke", 0, task="gym:CartPole-v1"))


# ----------------------------------------------------------------------------- config


def test_cell_id_is_stable_and_covers_what_changes_results():
    a = RunConfig.from_scale("ma_sd3", "quick", 0)
    direct = RunConfig(
        algorithm="ma_sd3",
        scenario=ScenarioConfig(),
        scale="quick",
        seed=0,
        budget=a.budget,
        eval_every=a.eval_every,
        eval_episodes=a.eval_episodes,
    )
    assert direct.learner == a.learner  # filled from the scale preset
    assert a.cell_id() == direct.cell_id()
    assert len(a.cell_id()) == 16 and int(a.cell_id(), 16) >= 0
    assert a.cell_id() == a.model_copy(update={"device": "auto", "checkpoint_every": 7}).cell_id()
    changed = [
        RunConfig.from_scale("ma_sd3", "quick", 1),
        RunConfig.from_scale("ma_td3", "quick", 0),
        RunConfig.from_scale("ma_sd3", "quick", 0, pairs=3),
        RunConfig.from_scale("ma_sd3", "quick", 0, softmax_beta=10.0),
        RunConfig.from_scale("ma_sd3", "quick", 0, budget=7),
        RunConfig.from_scale("ma_sd3", "quick", 0, preset="extended"),
    ]
    ids = {c.cell_id() for c in changed} | {a.cell_id()}
    assert len(ids) == len(changed) + 1
    # round trip through JSON (how sweeps and Parquet metadata carry it)
    assert RunConfig.model_validate_json(a.model_dump_json()).cell_id() == a.cell_id()


def test_baselines_carry_no_learner_and_gym_no_scenario():
    g = RunConfig.from_scale("greedy", "quick", 0, softmax_beta=5.0)
    assert g.learner is None
    assert g.cell_id() == RunConfig.from_scale("greedy", "quick", 0).cell_id()
    p = RunConfig.from_scale("sd3", "quick", 0, task="gym:Pendulum-v1")
    assert p.scenario is None and p.budget == train.SCALES["quick"].gym_steps


def test_preset_column():
    assert train.infer_preset(ScenarioConfig.from_preset("extended", pairs=2)) == "extended"
    assert train.infer_preset(ScenarioConfig.from_preset("paper", jammer_power_w=0.3)) == "paper"
    assert train.infer_preset(ScenarioConfig(delay_weight=0.1)) == "custom"


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"algorithm": "ma_ppo"}, "algorithm"),
        ({"algorithm": "td3"}, "algorithm"),  # single-agent learner on the env
        ({"algorithm": "ma_sd3", "task": "gym:Pendulum-v1"}, "algorithm"),
        ({"algorithm": "sd3", "task": "gym:NoSuchEnv-v9"}, "task"),
        ({"algorithm": "sd3", "task": "atari"}, "task"),
        ({"algorithm": "ma_sd3", "scale": "huge"}, "scale"),
        ({"algorithm": "ma_sd3", "pairs": 0}, "pairs"),
        ({"algorithm": "ma_sd3", "detection_accuracy": 1.5}, "detection_accuracy"),
        ({"algorithm": "ma_sd3", "softmax_beta": -1.0}, "learner:softmax_beta"),
        ({"algorithm": "ma_sd3", "no_such_knob": 1}, "no_such_knob"),
        ({"algorithm": "sd3", "task": "gym:Pendulum-v1", "pairs": 2}, "pairs"),
        ({"algorithm": "ma_sd3", "device": "tpu"}, "device"),
        ({"algorithm": "ma_sd3", "eval_episodes": 0}, "eval_episodes"),
    ],
)
def test_bad_settings_raise_user_input_error_naming_the_field(kwargs: dict, field: str):
    kwargs = dict(kwargs)
    algorithm = kwargs.pop("algorithm")
    scale = kwargs.pop("scale", "smoke")
    with pytest.raises(UserInputError) as info:
        RunConfig.from_scale(algorithm, scale, 0, **kwargs)
    assert info.value.field == field, str(info.value)


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**31 - 1), st.integers(0, 10**7))
def test_train_reset_seeds_never_collide_with_eval_seeds(seed: int, episode: int):
    s = train.train_reset_seed(seed, episode)
    assert s >= 1 << 24 > train.EVAL_SEED_BASE + 10_000
    assert s == train.train_reset_seed(seed, episode)
    assert 0 <= s < 2**31


def test_checkpoint_encoding_round_trips_numpy_through_weights_only_load(tmp_path: Path):
    import torch

    state = {
        "a": np.arange(6, dtype=np.int64).reshape(2, 3),
        "b": [np.float32(1.5), (np.array([True, False]), None)],
        "c": {"nested": np.linspace(0, 1, 4)},
    }
    torch.save(train._encode(state), tmp_path / "x.pt")
    back = train._decode(torch.load(tmp_path / "x.pt", weights_only=True))
    np.testing.assert_array_equal(back["a"], state["a"])
    assert back["a"].dtype == np.int64 and back["c"]["nested"].dtype == np.float64
    assert back["b"][0] == 1.5 and isinstance(back["b"][1], tuple)
    np.testing.assert_array_equal(back["b"][1][0], [True, False])


@pytest.mark.slow
def test_quick_ma_sd3_run_lowers_uncertainty_below_its_untrained_policy():
    """Learning check (~20-30 s): a quick-scale MA-SD3 run beats its own untrained policy."""
    res = run(RunConfig.from_scale("ma_sd3", "quick", 0))
    evals = [r for r in res.episodes if r["phase"] == "eval"]
    first = np.mean([r["avg_uncertainty"] for r in evals if r["train_episodes_done"] == 0])
    final_done = res.config.budget
    final = np.mean([r["avg_uncertainty"] for r in evals if r["train_episodes_done"] == final_done])
    assert final < first - 0.1, (first, final)


def test_gym_env_that_cannot_be_made_is_a_user_error(monkeypatch):
    import gymnasium

    def missing_extra(env_id, **kwargs):
        raise gymnasium.error.DependencyNotInstalled("box2d is not installed")

    monkeypatch.setattr(gymnasium, "make", missing_extra)
    with pytest.raises(UserInputError, match="cannot make Gymnasium env 'Pendulum-v1'.*box2d"):
        run(RunConfig.from_scale("td3", "smoke", 0, task="gym:Pendulum-v1"))
