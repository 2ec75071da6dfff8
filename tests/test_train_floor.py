"""``RunConfig.min_env_steps``: a floor of training env steps on top of the episode budget.

A run trains ``budget`` episodes and then whole episodes more until its cumulative training env
steps reach the floor; evaluations stay every ``eval_every`` episodes and once at its end. The
rows of a seed still depend on its seed alone (alone == in a stack, resumed == uninterrupted),
the results check counts the rows the floor took, and the cost model costs the episodes it takes.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from test_train_stack import assert_same_result, canon, cfg_for
from typer.testing import CliRunner

from uavsearch import cost, results, train
from uavsearch.cli import app
from uavsearch.errors import UserInputError
from uavsearch.spec import spec_from_dict
from uavsearch.train import RunConfig, run, run_stack

SEEDS = (0, 1, 2)
FLOOR = 40  # smoke episodes of a random-ish policy last ~1-8 steps: ~10 episodes past budget 2


def floor_cfg(algorithm: str, seed: int, **kw) -> RunConfig:
    kw.setdefault("budget", 2)
    kw.setdefault("min_env_steps", FLOOR)
    return cfg_for(algorithm, seed, **kw)


def train_rows(res: train.RunResult) -> list[dict]:
    return [r for r in res.episodes if r["phase"] == "train"]


def eval_points(res: train.RunResult) -> list[int]:
    return sorted({r["train_episodes_done"] for r in res.episodes if r["phase"] == "eval"})


@pytest.fixture(scope="module")
def alone() -> dict[tuple[str, int], train.RunResult]:
    return {(a, s): run(floor_cfg(a, s)) for a in ("ma_td3", "ma_sd3_tp") for s in SEEDS}


def test_a_run_trains_past_its_budget_until_the_floor(alone):
    for (algorithm, seed), res in alone.items():
        rows = train_rows(res)
        steps = [r["env_steps"] for r in rows]
        assert len(rows) > 2, (algorithm, seed)  # the floor, not the budget, ended the run
        assert steps[-1] >= FLOOR > steps[-2]  # ... at the first episode that reached it
        assert [r["episode"] for r in rows] == list(range(len(rows)))
        last = len(rows)
        every = res.config.eval_every
        assert eval_points(res) == sorted({0, *range(every, last + 1, every), last})
        assert res.trajectories and res.maps  # recorded at the final evaluation
    assert len({len(train_rows(r)) for r in alone.values()}) > 1  # seeds end at other episodes


def test_a_floor_the_budget_already_reaches_changes_no_row_but_the_cell_id():
    plain = run(cfg_for("ma_td3", 0))
    reached = train_rows(plain)[-1]["env_steps"]
    floored = run(cfg_for("ma_td3", 0, min_env_steps=reached))
    assert floored.config.cell_id() != plain.config.cell_id()

    def strip(rows: list[dict]) -> list[dict]:
        return [{k: v for k, v in r.items() if k != "cell_id"} for r in canon(rows)]

    assert strip(floored.episodes) == strip(plain.episodes)


@pytest.mark.parametrize("algorithm", ["ma_td3", "ma_sd3_tp"])
def test_seed_alone_equals_seed_in_a_stack_under_a_floor(alone, algorithm: str):
    stacked = run_stack([floor_cfg(algorithm, s) for s in SEEDS])
    for seed, res in zip(SEEDS, stacked, strict=True):
        assert_same_result(alone[(algorithm, seed)], res)


def test_an_interrupted_floor_run_resumes_to_the_same_rows(alone, tmp_path: Path):
    cfgs = [floor_cfg("ma_td3", s) for s in SEEDS]

    def stop(p: train.Progress) -> None:
        if p.seed == 1 and p.done == 4:  # past the budget of 2, before the floor
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_stack(cfgs, checkpoint_dir=tmp_path, progress=stop)
    resumed = run_stack(cfgs, checkpoint_dir=tmp_path)
    assert resumed[1].resumed_from == 4
    for seed, res in zip(SEEDS, resumed, strict=True):
        assert_same_result(alone[("ma_td3", seed)], res)


def test_progress_total_follows_the_floor_past_the_budget():
    seen: list[tuple[int, int]] = []
    res = run(floor_cfg("ma_td3", 0), progress=lambda p: seen.append((p.done, p.total)))
    last = len(train_rows(res))
    assert seen[0] == (1, 2) and seen[1] == (2, 3)  # budget 2; then one more episode is due
    assert seen[-1] == (last, last)
    assert all(total == done + 1 for done, total in seen[1:-1])


def test_the_results_check_counts_the_rows_the_floor_took(alone, tmp_path: Path):
    res = alone[("ma_td3", 0)]
    path = results.write_cell(tmp_path, res)
    assert results.scan(tmp_path).finished == {res.config.cell_id()}
    config = res.config.model_dump(mode="json")
    steps = [r["env_steps"] for r in train_rows(res)]
    e = len(steps)
    evals = (1 + e // 2 + (1 if e % 2 else 0)) * 2
    assert results.expected_episode_rows(config, steps) == (e, evals)
    assert results.expected_episode_rows(config) is None  # not knowable without the steps
    short = steps[:-1]  # a part cut one episode before the floor: one more is implied
    assert results.expected_episode_rows(config, short)[0] == e
    more = {**config, "min_env_steps": steps[-1] + 1}
    assert results.expected_episode_rows(more, steps)[0] == e + 1
    assert path.is_file()
    greedy = RunConfig.from_scale("greedy", "smoke", 0, budget=2, eval_every=2, eval_episodes=2)
    baseline = {**greedy.model_dump(mode="json"), "min_env_steps": FLOOR}  # dropped or not
    assert results.expected_episode_rows(baseline) == (0, 2 * 2)  # trains nothing: no floor


def test_a_floor_run_stopped_short_of_the_floor_is_damaged(alone, tmp_path: Path):
    res = alone[("ma_td3", 1)]
    cut = [r for r in res.episodes if r["phase"] == "eval" or r["episode"] < 2]
    short = train.RunResult(**{**vars(res), "episodes": cut})
    results.write_cell(tmp_path, short)
    damaged = results.scan(tmp_path).damaged
    assert list(damaged) == [res.config.cell_id()]
    assert "its RunConfig implies" in next(iter(damaged.values()))


@pytest.mark.parametrize("damage", ["drop a middle train row", "duplicate a train row"])
def test_a_floor_part_missing_or_repeating_a_middle_row_is_damaged(alone, tmp_path, damage):
    """Under a floor the expected train count comes from the rows' own env steps, so a part
    that lost (or repeated) a middle row could still tally: the episodes must be 0..n-1."""
    res = alone[("ma_td3", 0)]
    rows = list(res.episodes)
    middle = next(i for i, r in enumerate(rows) if r["phase"] == "train" and r["episode"] == 3)
    if damage.startswith("drop"):
        del rows[middle]
    else:
        rows.insert(middle, dict(rows[middle]))
    results.write_cell(tmp_path, train.RunResult(**{**vars(res), "episodes": rows}))
    damaged = results.scan(tmp_path).damaged
    assert list(damaged) == [res.config.cell_id()]
    assert "not episodes 0.." in next(iter(damaged.values()))


def test_a_part_with_null_env_steps_is_damaged_not_a_traceback(alone, tmp_path: Path):
    res = alone[("ma_td3", 2)]
    rows = [dict(r) for r in res.episodes]
    next(r for r in rows if r["phase"] == "train")["env_steps"] = None
    results.write_cell(tmp_path, train.RunResult(**{**vars(res), "episodes": rows}))
    damaged = results.scan(tmp_path).damaged
    assert "without an episode number or env steps" in damaged[res.config.cell_id()]


def test_baselines_drop_the_floor_and_gym_tasks_refuse_it():
    plain = RunConfig.from_scale("greedy", "smoke", 0)
    floored = RunConfig.from_scale("greedy", "smoke", 0, min_env_steps=100)
    assert floored.min_env_steps is None and floored.cell_id() == plain.cell_id()
    with pytest.raises(UserInputError, match="min_env_steps"):
        RunConfig.from_scale("td3", "smoke", 0, task="gym:Pendulum-v1", min_env_steps=100)
    for bad in (0, -5):
        with pytest.raises(UserInputError, match="min_env_steps"):
            RunConfig.from_scale("ma_td3", "smoke", 0, min_env_steps=bad)
    no_floor = RunConfig.from_scale("ma_td3", "smoke", 0)
    assert "min_env_steps" not in no_floor._identity(set())  # old cells keep their ids


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--algo", "greedy", "--min-env-steps", "50"], "learners only"),
        (["--algo", "td3", "--task", "gym:Pendulum-v1", "--min-env-steps", "50"], "--steps"),
        (["--algo", "ma_td3", "--min-env-steps", "0"], "must be >= 1"),
    ],
)
def test_cli_refuses_a_bad_floor_and_writes_nothing(tmp_path: Path, args, message):
    out = tmp_path / "res"
    done = CliRunner().invoke(app, ["train", *args, "--scale", "smoke", "--results", str(out)])
    assert done.exit_code != 0
    assert "min-env-steps" in done.output and message in done.output
    assert "Traceback" not in done.output
    assert not out.exists()


def test_a_spec_scale_may_set_the_floor_and_refuses_a_bad_one():
    body = {
        "name": "floor",
        "algorithms": ["ma_td3", "greedy"],
        "seeds": 1,
        "scales": {"smoke": {"run": {"budget": 2, "min_env_steps": 30}}},
    }
    cells = spec_from_dict(body, "floor").cells("smoke")
    by_algo = {c.algorithm: c for c in cells}
    assert by_algo["ma_td3"].min_env_steps == 30
    assert by_algo["greedy"].min_env_steps is None
    body["scales"]["smoke"]["run"]["min_env_steps"] = 0
    with pytest.raises(UserInputError, match="min_env_steps"):
        spec_from_dict(body, "floor")


def test_part_cost_counts_the_episodes_a_floor_takes():
    rows = [(e, float(e + 1), 10 * (e + 1)) for e in range(60)]  # 10 steps per episode
    part = cost.part_cost(rows, 60.0, 1.0, {"warmup_steps": 0})
    assert part.episodes_for(30) == 30
    assert part.episodes_for(30, 100) == 30  # reached before the budget
    assert part.episodes_for(30, 455) == 46  # within the part: the first episode at 460
    assert part.episodes_for(30, 700) == 70  # beyond it, at the late 10 steps per episode
    assert part.seconds(part.episodes_for(30, 455)) == pytest.approx(46.0)
    short = cost.PartCost(10, 10.0, steps=50)  # no curve, no late rate: the mean
    assert short.episodes_for(5, 40) == 8 and short.episodes_for(5, 80) == 16
    assert math.isclose(short.seconds(16), 16.0)
    # 30 episodes of 20 steps, then 30 of 2: a late rate of 2 steps per episode
    slow = [(e, float(e + 1), 20 * (e + 1) if e < 30 else 600 + 2 * (e - 29)) for e in range(60)]
    tail = cost.part_cost(slow, 60.0, 1.0, {"warmup_steps": 0})
    assert tail.late_steps == pytest.approx(2.0) and tail.steps == 660
    assert tail.episodes_for(100, 500) == 100  # the part already reaches it: the budget
    assert tail.episodes_for(100, 800) == 130  # 660 + 2 per episode past the part's 60
    nocurve = cost.PartCost(60, 60.0, late_s=1.0, steps=660, late_steps=2.0)
    assert nocurve.episodes_for(10, 300) == 28  # within the part: its mean 11 steps/episode


def test_the_dry_run_costs_a_floor_from_the_committed_parts():
    m = cost.committed_measurements()
    plain = RunConfig.from_scale("ma_sd3_tp", "quick", 0, recipe="v3", tuned=True)
    floored = RunConfig.from_scale(
        "ma_sd3_tp", "quick", 0, recipe="v3", tuned=True, min_env_steps=16_728
    )
    base, why = cost.cell_seconds(plain, m)
    more, why_more = cost.cell_seconds(floored, m)
    assert base is not None, why  # results/quick commits this recipe cell's parts
    assert more is not None, why_more
    assert more > 3 * base  # its ~7-step episodes: ~9x the episodes, updates past warm-up


def test_a_floor_sweep_and_its_convergence_figure(tmp_path: Path):
    """Serial sweep of a spec with run.min_env_steps, then the figure: every cell finished (the
    results check counts the floor's episodes), and the caption says the runs end apart."""
    from uavsearch import figures, sweep
    from uavsearch.spec import load_spec

    path = tmp_path / "sweeps" / "convergence.toml"
    path.parent.mkdir()
    path.write_text(
        'name = "convergence"\nalgorithms = ["ma_td3", "greedy"]\nseeds = 3\n'
        "[scenario]\npairs = 2\n[scales.smoke]\nrun.budget = 4\nrun.min_env_steps = 60\n"
        "run.eval_every = 2\nrun.eval_episodes = 2\n"
    )
    root = tmp_path / "res"
    summary = sweep.run_sweep(load_spec(path), "smoke", root, backend="serial", progress=False)
    assert summary.ok
    assert len(results.scan(root).finished) == 6 and not results.scan(root).damaged
    again = sweep.run_sweep(load_spec(path), "smoke", root, backend="serial", progress=False)
    assert again.ok  # nothing recomputed: the floor's parts read back as finished
    fig = figures.render("convergence", root, tmp_path / "figs", path, "smoke")
    ends = fig.data["final_episodes"]["ma_td3"]
    assert ends[0] >= 4 and ends[1] > 4
    table = results.load(root)
    train_steps = table[table["phase"] == "train"].groupby("seed")["env_steps"].max()
    assert (train_steps >= 60).all()
    assert "a floor of training env steps" in json.loads(fig.manifest.read_text())["caption"]
    by_steps = figures.render(
        "convergence", root, tmp_path / "steps", path, "smoke", x_axis="env-steps"
    )
    series = by_steps.data["series"][0]
    step = by_steps.data["env_step_grid"]
    assert by_steps.data["x_axis"] == "train_env_steps" and series["x"][0] == 0
    assert all(x % step == 0 for x in series["x"]) and series["x"][-1] >= 60
    assert (
        "training env steps (at every multiple"
        in json.loads(by_steps.manifest.read_text())["caption"]
    )
