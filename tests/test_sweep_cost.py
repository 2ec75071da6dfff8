"""The dry run's cost model (uavsearch/cost.py): the documented formula on known numbers, and
"unknown" (naming what is missing) where a measurement is missing."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from test_results import make_result

from uavsearch import cost, results
from uavsearch.train import RunConfig


def _bench(tmp_path: Path, *, ratio: float | None = None, gpu: bool = False) -> cost.Measurements:
    bench = tmp_path / "bench"
    bench.mkdir(parents=True)
    (bench / "reproduce.json").write_text(json.dumps({"cell_seconds_by_algorithm": [
        {"algorithm": "ma_td3", "mean": 30.0}, {"algorithm": "greedy", "mean": 1.0}]}))  # fmt: skip
    rows = [
        {"algorithm": "ma_td3", "scale": "quick", "batched_ms": {"cpu_median_ms": 4.0}},
        {"algorithm": "ma_td3", "scale": "paper", "batched_ms": {"cpu_median_ms": 20.0}},
    ]
    if gpu:
        rows.append({"algorithm": "ma_td3", "scale": "paper", "device": "cuda",
                     "batched_ms": {"median_ms": 2.0}})  # fmt: skip
    (bench / "update.json").write_text(json.dumps({"runs": [{"threads": 1, "rows": rows}]}))
    if ratio is not None:
        (bench / "stack.json").write_text(json.dumps({"stacked_seeds_ratio": ratio}))
    reference = tmp_path / "ref"
    for algorithm in ("ma_td3", "greedy"):
        cfg = RunConfig.from_scale(
            algorithm, "quick", 0, budget=240, eval_every=20, eval_episodes=5
        )
        res = make_result(algorithm)
        res.config = cfg  # type: ignore[assignment]
        for row in res.episodes:
            row["cell_id"] = cfg.cell_id()
        res.trajectories, res.maps = [], []
        results.write_cell(reference, res)
    return cost.load_measurements(bench, reference)


def test_the_formula_on_known_numbers(tmp_path):
    m = _bench(tmp_path)
    quick = RunConfig.from_scale("ma_td3", "quick", 0, budget=480, eval_every=20, eval_episodes=5)
    every = quick.learner.update_every
    t, _ = cost.cell_seconds(quick, m)
    assert t == pytest.approx(30.0 * 480 / 240)  # same scale, same update_every: budget ratio
    paper = RunConfig.from_scale("ma_td3", "paper", 0)
    p_every, p_warmup = paper.learner.update_every, paper.learner.warmup_steps
    # another scale: the reference cell's updates and the rest scale apart (_split_reference).
    # Its 200 env steps never pass its warm-up (256): no updates, and a paper run of the same
    # episode lengths (200 / 240 steps per episode) never passes the paper warm-up either
    assert m.reference_steps["ma_td3"] == [200]
    t, _ = cost.cell_seconds(paper, m)
    assert t == pytest.approx(30.0 * paper.budget / 240)
    m.reference_steps["ma_td3"] = [4096]  # 3840 past warm-up: 1920 updates at 4 ms = 7.68 s
    t, _ = cost.cell_seconds(paper, m)
    steps = 4096 / 240 * paper.budget
    expected = (30.0 - 1920 * 4.0 / 1e3) * paper.budget / 240 + (steps - p_warmup) / p_every * 0.02
    assert t == pytest.approx(expected)
    m.reference_steps.clear()  # the reference's steps unknown: the whole cell scales
    t, _ = cost.cell_seconds(paper, m)
    ratio = (20.0 / p_every) / (4.0 / every)
    assert t == pytest.approx(30.0 * paper.budget / 240 * ratio)
    greedy = RunConfig.from_scale("greedy", "quick", 0, budget=240, eval_every=40, eval_episodes=10)
    t, _ = cost.cell_seconds(greedy, m)
    assert t == pytest.approx(1.0 * (7 * 10) / (13 * 5))  # evaluation episodes ratio


def _phases_part(warm: int, after: int, warmup: int = 256, episodes: int = 240) -> cost.PartCost:
    """A reference part whose episodes last ``warm`` steps until ``warmup`` steps are stored,
    then ``after`` steps."""
    curve, steps = [], 0
    for _ in range(episodes):
        steps += warm if steps < warmup else after
        curve.append(steps)
    return cost.PartCost(episodes, 30.0, 0.0, steps, 0.0, warmup, 1, (), tuple(curve))


def _key(**scenario: object) -> str:
    """The cost model's key of the paper preset's scenario with ``scenario`` changed."""
    from uavsearch.config import ScenarioConfig

    return cost._scenario(ScenarioConfig.from_preset("paper", **scenario).model_dump())


def test_paper_cells_count_their_warmup_at_the_uniform_action_episode_length(tmp_path):
    """A paper-scale cell's env steps: the paper warm-up (10,000 uniform-action steps) at the
    reference cells' steps per warm-up episode, then their steps per episode after warm-up.
    With 4-slot warm-up episodes, 2000 episodes never end a 10,000-step warm-up: no updates,
    where the reference's mean steps per episode counted thousands."""
    m = _bench(tmp_path)
    paper = RunConfig.from_scale("ma_td3", "paper", 0)
    warmup, every = paper.learner.warmup_steps, paper.learner.update_every
    assert (warmup, paper.budget) == (10_000, 2000)
    m.reference_rates["ma_td3"] = [(_key(), cost._phase_rates(_phases_part(4, 20)))]
    assert cost.predicted_env_steps(paper, m) == pytest.approx(8000)
    longer = RunConfig.from_scale("ma_td3", "paper", 0, budget=3000)
    assert cost.predicted_env_steps(longer, m) == pytest.approx(10_000 + 500 * 20)
    # the cost: the rest per env step of the reference cell (its updates taken out), the
    # cell's own updates past its warm-up at the paper-size update cost
    m.reference_steps["ma_td3"] = [4096]  # 3840 past warm-up: 1920 updates at 4 ms = 7.68 s
    rest_per_step = (30.0 - 1920 * 4.0 / 1e3) / 4096
    assert cost.cell_seconds(paper, m)[0] == pytest.approx(rest_per_step * 8000)
    expected = rest_per_step * 20_000 + 10_000 / every * 0.02
    assert cost.cell_seconds(longer, m)[0] == pytest.approx(expected)
    # a reference cell of the same scenario counts before the others: at P_J = 0 the
    # uniform-action episodes are long, the warm-up ends early and the cell trains
    m.reference_rates["ma_td3"].append(
        (_key(jammer_power_w=0.0), cost._phase_rates(_phases_part(40, 60)))
    )
    quiet = RunConfig.from_scale("ma_td3", "paper", 0, jammer_power_w=0.0)
    assert cost.predicted_env_steps(quiet, m) == pytest.approx(10_000 + (2000 - 250) * 60)
    assert cost.predicted_env_steps(paper, m) == pytest.approx(8000)
    # a scenario with no reference cell of its own: the median over all of them (of two, their
    # mean: 22 steps per warm-up episode, 40 after)
    other = RunConfig.from_scale("ma_td3", "paper", 0, pairs=2)
    assert cost.predicted_env_steps(other, m) == pytest.approx(10_000 + (2000 - 10_000 / 22) * 40)
    # warmup_lengths.json (benchmarks/warmup_lengths.py) gives the warm-up's episode length
    # of a scenario; the steps after warm-up stay the reference cells'
    m.warmup_lengths[(_key(), False)] = 8.0  # 1250 warm-up episodes, then 750 of 20 steps
    assert cost.predicted_env_steps(paper, m) == pytest.approx(10_000 + 750 * 20)
    # the key is the whole scenario: a jammer turned off is another scenario (its uniform-action
    # episodes last ~40 steps, not ~4), and the dry run says its warm-up length is unmeasured
    off = RunConfig.from_scale("ma_td3", "paper", 0, jammer="off")
    assert cost.predicted_env_steps(off, m) == pytest.approx(10_000 + (2000 - 10_000 / 22) * 40)
    assert cost.warmup_outlasts_budget([[paper], [off]], m) == (0, 2, 1)
    m.warmup_lengths[(_key(jammer="off"), False)] = 40.0
    assert cost.warmup_outlasts_budget([[paper], [off]], m) == (0, 2, 0)
    # a short budget: the measured scenario ends inside its warm-up; one whose warm-up length
    # is not measured is "not known", not counted as untrained (it was, and then trained)
    short = RunConfig.from_scale("ma_td3", "paper", 0, budget=20)
    unknown = RunConfig.from_scale("ma_td3", "paper", 0, budget=20, pairs=2)
    assert cost.warmup_outlasts_budget([[short], [unknown]], m) == (1, 2, 1)


def test_the_reference_cells_are_scaled_to_the_current_code(tmp_path):
    """reference_costs.json (benchmarks/bench_reference.py): the reference cells retimed now;
    a paper-recipe learner cell costs its reference cell times the factor, at every scale."""
    m = _bench(tmp_path)
    quick = RunConfig.from_scale("ma_td3", "quick", 0, budget=480, eval_every=20, eval_episodes=5)
    before = cost.cell_seconds(quick, m)[0]
    (tmp_path / "bench" / "reference_costs.json").write_text(
        json.dumps({"factors": {"ma_td3": 0.25}, "cells": []})
    )
    scaled = cost.load_measurements(tmp_path / "bench", tmp_path / "ref")
    assert scaled.reference_factor == {"ma_td3": 0.25}
    assert cost.cell_seconds(quick, scaled)[0] == pytest.approx(before * 0.25)
    raw = cost.load_measurements(tmp_path / "bench", tmp_path / "ref", calibrate=False)
    assert raw.reference_factor == {} and cost.cell_seconds(quick, raw)[0] == before


def test_another_scale_counts_the_rest_at_the_measured_ms_per_env_step(tmp_path):
    """reference_costs.json's rest per env step (the retimed cells less their updates): a
    cell at another scale costs it per predicted env step plus its own updates."""
    m = _bench(tmp_path)
    m.reference_steps["ma_td3"] = [4096]
    m.reference_rates["ma_td3"] = [(_key(), cost._phase_rates(_phases_part(4, 20)))]
    m.reference_rest_ms["ma_td3"] = 3.0
    longer = RunConfig.from_scale("ma_td3", "paper", 0, budget=3000)  # 20,000 env steps
    every = longer.learner.update_every
    expected = (3.0 * 20_000 + 10_000 / every * 20.0) / 1e3
    assert cost.cell_seconds(longer, m)[0] == pytest.approx(expected)
    (tmp_path / "bench" / "reference_costs.json").write_text(
        json.dumps({"rest_ms_per_step": {"ma_td3": 3.0, "ma_ddpg": "x", "sd3_joint": "inf"}})
    )
    loaded = cost.load_measurements(tmp_path / "bench", tmp_path / "ref")
    assert loaded.reference_rest_ms == {"ma_td3": 3.0}  # bad values leave gaps


def test_a_baseline_without_a_timed_cell_is_costed_from_its_parts_at_any_scale(tmp_path):
    """A baseline's episode costs the same at every scale (the scale only sets how many run):
    without a reproduce.json time, its committed quick parts cost its paper cells too."""
    m = _bench(tmp_path)
    del m.cell_s["greedy"]
    (part,) = m.recipe_cells[("greedy", "quick", "")]
    paper = RunConfig.from_scale("greedy", "paper", 0)
    t, why = cost.cell_seconds(paper, m)
    assert why == "" and t == pytest.approx(part.per_episode * cost._eval_episodes(
        paper.model_dump()))  # fmt: skip
    m.recipe_cells.clear()
    assert cost.cell_seconds(paper, m)[0] is None


def test_wall_time_is_the_larger_of_share_and_longest_stack(tmp_path):
    m = _bench(tmp_path)
    cfgs = [RunConfig.from_scale("ma_td3", "quick", s, budget=240, eval_every=20,
                                 eval_episodes=5) for s in range(3)]  # fmt: skip
    stacks = [[c] for c in cfgs]
    assert cost.estimate(stacks, m, workers=2).seconds == pytest.approx(45.0)  # 90 s / 2
    assert cost.estimate(stacks, m, workers=8).seconds == pytest.approx(30.0)  # longest
    assert cost.estimate([cfgs], m, workers=1).seconds == pytest.approx(90.0)  # no gain known
    m_fast = _bench(tmp_path / "fast", ratio=3.0)
    assert cost.estimate([cfgs], m_fast, workers=1).seconds == pytest.approx(30.0)
    # one stack on 2 workers is split as the sweep splits it (sweep.fill_workers): without a
    # stacking gain into single seeds (90 s / 2), with a gain of 3 into seeds 0-1 (20 s) and 2
    # (30 s, the longest; splitting 0-1 as well would cost 90 s / 2)
    assert cost.estimate([cfgs], m, workers=2).seconds == pytest.approx(45.0)
    assert cost.estimate([cfgs], m_fast, workers=2).seconds == pytest.approx(30.0)


def test_missing_numbers_are_unknown_not_invented(tmp_path):
    m = _bench(tmp_path)
    paper = RunConfig.from_scale("ma_td3", "paper", 0)
    est = cost.estimate([[paper]], m, workers=1, device="cuda")
    assert est.seconds is None and "update cost at paper on cuda for ma_td3;" in est.why
    assert "bench_gpu.py --device cuda" in est.why
    # several algorithms short of one measurement: named once, together
    why = cost._join_missing([cost._MissingUpdate(a, "paper", "cuda") for a in
                              ("ma_td3", "ma_ddpg")] + ["no cell time"])  # fmt: skip
    assert why.startswith("no measured update cost at paper on cuda for ma_td3, ma_ddpg; run ")
    assert why.endswith("; no cell time") and why.count("no measured update cost") == 1
    assert cost.estimate([[paper]], _bench(tmp_path / "g", gpu=True), workers=1,
                         device="cuda").seconds is not None  # fmt: skip
    sd3 = RunConfig.from_scale("ma_sd3", "quick", 0)
    est = cost.estimate([[sd3]], m, workers=2)
    assert est.seconds is None and "ma_sd3" in est.why
    lines = cost.cost_lines([[sd3]], cores=2, nodes=3, m=m)
    assert any("3-node cluster (6 cores): unknown" in line for line in lines)
    assert cost.format_duration(None) == "unknown" and cost.format_duration(3725) == "1h02m"
    assert [cost.format_duration(s) for s in (0, 0.2, 0.6, 59.4)] == ["0s", "<1s", "1s", "59s"]


def test_the_committed_benchmarks_give_a_quick_estimate():
    m = cost.load_measurements()
    if not m.cell_s:
        pytest.skip("no benchmarks/results/reproduce.json in this checkout")
    cfg = RunConfig.from_scale("ma_td3", "quick", 0)
    t, why = cost.cell_seconds(cfg, m)
    assert t is not None and t > 0, why


def test_stack_gain_from_the_stacked_update_benchmark(tmp_path):
    m = _bench(tmp_path)
    m.stacked[("ma_td3", "quick")] = (10, 1.9)  # as update.json stacked_rows gives it
    cfgs = [RunConfig.from_scale("ma_td3", "quick", s, budget=240, eval_every=20,
                                 eval_episodes=5) for s in range(12)]  # fmt: skip
    assert cost.stack_gain(cfgs[:1], m) == 1.0
    assert cost.stack_gain(cfgs[:4], m) == pytest.approx(1 + 0.9 * 3 / 9)
    assert cost.stack_gain(cfgs[:10], m) == pytest.approx(1.9)
    assert cost.stack_gain(cfgs, m) == pytest.approx(1.9)  # never extrapolated above S
    assert cost.estimate([cfgs[:10]], m, workers=1).seconds == pytest.approx(300 / 1.9)
    paper = [RunConfig.from_scale("ma_td3", "paper", s) for s in range(2)]
    assert cost.stack_gain(paper, m) is None  # not measured at paper: no gain assumed
    est = cost.estimate([paper], m, workers=1)
    assert est.no_stack_gain == "ma_td3 at paper"
    one = cost.cell_seconds(paper[0], m)[0]
    assert one is not None and est.seconds == pytest.approx(2 * one)


def test_committed_update_benchmark_has_stacked_rows():
    m = cost.load_measurements()
    if not m.stacked:
        pytest.skip("no stacked_rows in benchmarks/results/update.json")
    assert all(seeds > 1 and ratio > 0 for seeds, ratio in m.stacked.values())


def _write_part(reference: Path, cfg: RunConfig, wall_s: float, train: int, **cell_meta) -> None:
    res = make_result(cfg.algorithm, train=train, evals=2)
    res.config = cfg  # type: ignore[assignment]
    for row in res.episodes:
        row["cell_id"], row["wall_s"] = cfg.cell_id(), wall_s
    res.trajectories, res.maps = [], []
    results.write_cell(reference, res, cell_meta=cell_meta or None)


def test_a_recipe_cell_is_costed_from_parts_of_its_own_recipe(tmp_path):
    """Recipe runs fly far longer episodes than the reference cells: the reference formula
    would underestimate them (recipe_v2: 4m49s estimated, 16.5 min measured)."""
    _bench(tmp_path, ratio=3.0)
    v3 = RunConfig.from_scale("ma_td3", "quick", 0, recipe="v3", budget=240, eval_every=20)
    m = cost.load_measurements(tmp_path / "bench", tmp_path / "ref")
    t, _ = cost.cell_seconds(v3, m)
    assert t == pytest.approx(30.0)  # no part of recipe v3 yet: the reference formula...
    assert not cost.recipe_measured(v3, m)
    lines = cost.cost_lines([[v3]], cores=2, nodes=1, m=m)
    assert any("recipe of ma_td3" in line and "underestimate" in line for line in lines)
    # ...until a part of that recipe is committed: 90 s of a 2-seed stack (gain 3) over 3
    # training episodes = 45 s per episode alone
    _write_part(tmp_path / "ref", v3, wall_s=90.0, train=3, stack_seeds=[0, 1])
    m = cost.load_measurements(tmp_path / "bench", tmp_path / "ref")
    assert cost.recipe_measured(v3, m)
    t, _ = cost.cell_seconds(v3, m)
    assert t == pytest.approx(45.0 * 240)
    slower = v3.model_copy(update={"learner": v3.learner.model_copy(update={"update_every": 1})})
    assert cost.cell_seconds(slower, m)[0] == pytest.approx(45.0 * 240 * v3.learner.update_every)
    plain = RunConfig.from_scale("ma_td3", "quick", 0, budget=240, eval_every=20)
    assert cost.cell_seconds(plain, m)[0] == pytest.approx(30.0)  # paper recipe: reference
    # the paper recipe at another scale (its own warm-up steps) is the reference's recipe too
    assert cost.recipe_measured(RunConfig.from_scale("ma_td3", "paper", 0), m)
    # tuned values of the penalty and the cloning weight cost what their recipe costs...
    tuned = v3.model_copy(
        update={
            "learner": v3.learner.model_copy(
                update={"actor_preact_penalty": 1.3e-4, "actor_bc_weight": 74.0, "gamma": 0.9}
            )
        }
    )
    assert cost.recipe_measured(tuned, m)
    assert cost.cell_seconds(tuned, m)[0] == pytest.approx(45.0 * 240)
    # ...switching cloning off is another recipe
    no_bc = v3.model_copy(update={"learner": v3.learner.model_copy(update={"actor_bc_weight": 0})})
    assert not cost.recipe_measured(no_bc, m)


def test_recipe_costs_are_scaled_by_the_stacks_retimed_now(tmp_path):
    """stack_costs.json (benchmarks/bench_stacks.py): committed cells' stack retimed at the
    current code; its per-episode cost over the committed parts' scales that recipe's costs."""
    _bench(tmp_path, ratio=3.0)
    v3 = RunConfig.from_scale("ma_td3", "quick", 0, recipe="v3", budget=240, eval_every=20)
    seed1 = v3.model_copy(update={"seed": 1})
    for cfg in (v3, seed1):  # a 2-seed stack: 90 s over 3 episodes, 45 s per episode alone
        _write_part(tmp_path / "ref", cfg, wall_s=90.0, train=3, stack_seeds=[0, 1])
    row = {"algorithm": "ma_td3", "scale": "quick", "seeds": 2, "train_episodes": 3,
           "recipe_signature": cost.recipe_signature(v3.learner.model_dump(mode="json")),
           "cell_ids": [v3.cell_id(), seed1.cell_id()], "wall_s": 30.0}  # fmt: skip
    (tmp_path / "bench" / "stack_costs.json").write_text(json.dumps({"stacks": [row]}))
    m = cost.load_measurements(tmp_path / "bench", tmp_path / "ref")
    assert m.calibration == {("ma_td3", "quick", row["recipe_signature"]): pytest.approx(1 / 3)}
    assert cost.cell_seconds(v3, m)[0] == pytest.approx(15.0 * 240)
    lines = cost.cost_lines([[v3, seed1]], cores=2, nodes=1, m=m)
    assert any("stack_costs.json: ma_td3 x0.33" in line for line in lines)
    plain = RunConfig.from_scale("ma_td3", "quick", 0, budget=240, eval_every=20)
    assert cost.cell_seconds(plain, m)[0] == pytest.approx(30.0)  # another recipe: unscaled
    assert not any("stack_costs" in line for line in cost.cost_lines([[plain]], cores=2,
                                                                     nodes=1, m=m))  # fmt: skip
    raw = cost.load_measurements(tmp_path / "bench", tmp_path / "ref", calibrate=False)
    assert cost.cell_seconds(v3, raw)[0] == pytest.approx(45.0 * 240) and not raw.calibration
    # a committed cell of longer episodes (K = 2 here) is costed from its own parts, other cells
    # of the recipe from the median over the recipe's parts (45, 45, 180 s per episode)
    k2 = RunConfig.from_scale("ma_td3", "quick", 0, recipe="v3", budget=240, eval_every=20,
                              pairs=2)  # fmt: skip
    _write_part(tmp_path / "ref", k2, wall_s=360.0, train=3, stack_seeds=[0, 1])
    raw = cost.load_measurements(tmp_path / "bench", tmp_path / "ref", calibrate=False)
    assert cost.cell_seconds(k2.model_copy(update={"seed": 7}), raw)[0] == pytest.approx(180 * 240)
    k6 = RunConfig.from_scale("ma_td3", "quick", 0, recipe="v3", budget=240, eval_every=20,
                              pairs=6)  # fmt: skip
    assert cost.cell_seconds(k6, raw)[0] == pytest.approx(45.0 * 240)
    # a retimed cell without a committed part: no factor
    row["cell_ids"] = [v3.cell_id(), "0" * 16]
    (tmp_path / "bench" / "stack_costs.json").write_text(json.dumps({"stacks": [row]}))
    assert not cost.load_measurements(tmp_path / "bench", tmp_path / "ref").calibration


def test_a_stack_costs_its_slowest_seeds_wall(tmp_path):
    """Each seed's clock stops at its own last row; the stack (and so each of its seeds'
    alone-equivalent cost) runs until its last seed ends. Another stack of the same cell, or a
    seed trained alone, is not pooled into it."""
    _bench(tmp_path, ratio=3.0)
    v3 = RunConfig.from_scale("ma_td3", "quick", 0, recipe="v3", budget=240, eval_every=20)
    seeds = [v3.model_copy(update={"seed": s}) for s in range(4)]
    for cfg, wall in zip(seeds[:3], (60.0, 90.0, 72.0), strict=True):
        _write_part(tmp_path / "ref", cfg, wall_s=wall, train=3, stack_seeds=[0, 1, 2])
    _write_part(tmp_path / "ref", seeds[3], wall_s=30.0, train=3)  # alone: its own wall
    m = cost.load_measurements(tmp_path / "bench", tmp_path / "ref", calibrate=False)
    gain = cost._gain("ma_td3", "quick", 3, m)
    stacked = 90.0 * gain / 3 / 3  # s per episode alone, from the slowest seed
    costs = [m.part_costs[c.cell_id()] for c in seeds]
    assert costs == pytest.approx([stacked] * 3 + [10.0])
    # the cell's cost: the median of its four parts (the stack's three, then the lone seed)
    assert cost.cell_seconds(seeds[0], m)[0] == pytest.approx(240 * stacked)
    assert cost._median([1.0, 2.0, 4.0, 10.0]) == 3.0  # an even count: the middle two's mean


def test_an_untimed_baseline_is_costed_from_its_parts(tmp_path):
    _bench(tmp_path)
    gl = RunConfig.from_scale("greedy_local", "quick", 0, budget=240, eval_every=40)
    m = cost.load_measurements(tmp_path / "bench", tmp_path / "ref")
    assert cost.cell_seconds(gl, m)[0] is None  # not in reproduce.json, no part
    # 2 evaluation episodes; a stack of 2 seeds records the stack's 8 s in each seed's part
    _write_part(tmp_path / "ref", gl, wall_s=8.0, train=0, stack_seeds=[0, 1])
    m = cost.load_measurements(tmp_path / "bench", tmp_path / "ref")
    t, _ = cost.cell_seconds(gl, m)
    assert t == pytest.approx(2.0 * cost._eval_episodes(gl.model_dump()))


def test_bench_gpu_rows_feed_the_gpu_estimate(tmp_path, monkeypatch):
    """benchmarks/bench_gpu.py (run here with --device cpu: the same code path but for the
    synchronisation) writes rows the cost model reads from update_cuda.json; the stack-vs-alone
    deviation is 0 on CPU with one thread and would show a real difference."""
    bench_gpu = _bench_module("bench_gpu", monkeypatch)
    out = tmp_path / "bench"
    res = bench_gpu.main(["--device", "cpu", "--quick-only", "--algos", "ma_td3", "--seeds", "2",
                          "--repeats", "1", "--deviation-seeds", "2", "--deviation-updates", "2",
                          "--out", str(out)])  # fmt: skip
    row, full = res["runs"][0]["rows"][0], res["runs"][0]["stacked_rows"][0]
    assert full["max_stack_deviation"] == 0.0 and row["batched_ms"]["median_ms"] > 0
    assert (out / "update_cpu.md").read_text().count("| ma_td3 | quick | 2 |") == 1
    a = {"w": torch.zeros(3)}
    assert bench_gpu._max_abs(a, {"w": torch.tensor([0.0, 0.5, -2.0])}) == 2.0
    # as if measured on a GPU: the dry run's GPU estimate reads it
    text = (out / "update_cpu.json").read_text().replace('"device": "cpu"', '"device": "cuda"')
    (out / "update_cuda.json").write_text(text)
    m = cost.load_measurements(out, tmp_path / "no-reference")
    assert m.update_ms[("ma_td3", "quick", "cuda")] == row["batched_ms"]["median_ms"]
    assert ("ma_td3", "quick") not in m.stacked  # a GPU's stacking gain is not the CPU's
    assert str(out / "update_cuda.json") in m.sources


def test_the_committed_reproduction_goal_file_matches_the_committed_results():
    """benchmarks/reproduce_goal.py recomputes issue 9's reproduction goal from results/quick
    (and, under the floor of env steps, from results/steps_floor): the committed
    reproduce_goal.json must be what the committed results give."""
    import importlib.util

    root = Path(__file__).resolve().parents[1]
    spec = importlib.util.spec_from_file_location(
        "reproduce_goal", root / "benchmarks" / "reproduce_goal.py"
    )
    goal = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(goal)
    info = goal.measure(root / "results" / "quick")
    committed = json.loads((root / "benchmarks" / "results" / "reproduce_goal.json").read_text())
    info["results_dir"] = committed["results_dir"]
    before = {r["algorithm"]: r["steps_per_run_before"] for r in info["learners"]}
    floor = goal.measure_floor(root / "results" / "steps_floor", root / "sweeps" / "steps_floor",
                               before)  # fmt: skip
    info["floor"] = {**floor, "results_dir": committed["floor"]["results_dir"],
                     "sweeps_dir": committed["floor"]["sweeps_dir"]}  # fmt: skip
    assert json.loads(json.dumps(info)) == committed
    assert min(r["min_steps_ratio"] for r in floor["learners"]) >= 4.0  # every measured run
    learners = {"ma_sd3", "ma_td3", "ma_ddpg", "sd3_joint", "ma_sd3_tp"}
    assert {r["algorithm"] for r in info["learners"]} == learners
    assert info["min_seeds_per_point"] == 5
    on_time = info["dry_run_estimate_s"] <= goal.GOAL_S
    assert ("<= 60 min on 2 cores: met" in goal.markdown(info)) == on_time


def test_a_longer_budget_is_costed_at_the_late_rate_plus_the_updates_past_warmup():
    """Early episodes are cheap (no updates before warm-up, short episodes), so a budget beyond a
    part's is costed at its second half's rate, not its mean (results/budget_960: the mean rate
    was 1.37-1.81x low at 4x the budget; docs/probes/cost_extrapolation.py)."""
    learner = {"warmup_steps": 100, "update_every": 2}
    # 40 episodes of 10 steps: 1 s each for the first 20, 3 s each for the last 20
    walls = [1.0 * (e + 1) if e < 20 else 20.0 + 3.0 * (e - 19) for e in range(40)]
    rows = [(e, w, 10 * (e + 1)) for e, w in enumerate(walls)]
    part = cost.part_cost(rows, total_s=85.0, scale=0.5, learner=learner)
    assert part.per_episode == pytest.approx(85.0 * 0.5 / 40)
    assert part.late_s == pytest.approx(1.5) and part.late_steps == pytest.approx(10.0)
    # within the part: its own curve (20 s after episode 20, x 0.5) plus its final evaluation
    # (85 s total - 80 s at its last episode, x 0.5); the mean would say 21.25 s
    assert part.seconds(20) == pytest.approx(20 * 0.5 + (85.0 - 80.0) * 0.5)
    assert part.seconds(40) == pytest.approx(42.5)
    assert part.seconds(100) == pytest.approx(42.5 + 60 * 1.5)  # warm-up passed: no update term
    # a part still in warm-up at its end (4,000 steps, 400 stored): the updates of the steps past
    # it are added at the measured cost of one update (here 20 ms)
    cold = cost.part_cost(rows, 85.0, 0.5, {"warmup_steps": 4_000, "update_every": 2})
    past = 400 + 560 * 10 - 4_000
    assert cold.seconds(600, update_ms=20.0) == pytest.approx(42.5 + 560 * 1.5 + past / 2 * 0.02)
    assert cold.seconds(600) == pytest.approx(42.5 + 560 * 1.5)  # cost unknown: not added
    # too short a part to have a late rate (or none measured): the mean, as before
    short = cost.part_cost(rows[:3], 9.0, 1.0, learner)
    assert short.late_s == 0 and short.seconds(240) == pytest.approx(3.0 * 240)
    # a clock that runs backwards (not one cumulative run): no curve, the mean within the part
    back = cost.part_cost([(e, 40.0 - w, s) for e, w, s in rows], 85.0, 0.5, learner)
    assert back.curve == () and back.seconds(20) == pytest.approx(back.per_episode * 20)


def test_the_committed_budget_960_stacks_are_predicted_closer_by_the_late_rate():
    """The probe's numbers (docs/probes/cost_extrapolation.py), from the committed
    results/budget_960 parts: from each stack's first 240 episodes, the late rule lands nearer
    the measured 960-episode wall than the mean rule for every learner."""
    import importlib.util

    path = Path(__file__).resolve().parents[1] / "docs" / "probes" / "cost_extrapolation.py"
    spec = importlib.util.spec_from_file_location("cost_extrapolation", path)
    assert spec is not None and spec.loader is not None
    probe = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(probe)
    for algorithm in ("ma_sd3", "ma_td3", "ma_ddpg", "sd3_joint", "ma_sd3_tp"):
        ((_, measured, mean, late),) = probe.predict(algorithm, (960,))
        assert abs(late / measured - 1) < abs(mean / measured - 1), algorithm
        assert 0.65 < late / measured < 1.0, (algorithm, late / measured)  # 0.71-0.96 measured


def test_the_calibration_scales_the_parts_clock_not_the_updates_added_past_its_warmup():
    """stack_costs.json rescales committed parts' clocks to the current code; the updates a
    longer run adds past the warm-up the part never left are costed at update_stack_size.json's
    cost, measured at the current code already (MA-SD3-TP under a floor of env steps: scaling
    both estimated its stack at 4.0 min)."""
    cfg = RunConfig.from_scale("ma_td3", "quick", 0, recipe="v3", budget=100, eval_every=20)
    every = cfg.learner.update_every
    rows = [(e, 1.0 * (e + 1), 10 * (e + 1)) for e in range(40)]  # 1 s and 10 steps an episode
    part = cost.part_cost(rows, 40.0, 1.0, {"warmup_steps": 500, "update_every": every})
    clock, updates = part.seconds_parts(100, update_ms=10.0)
    assert clock == pytest.approx(40.0 + 60 * 1.0)
    assert updates == pytest.approx((400 + 60 * 10 - 500) / every * 0.010)
    assert part.seconds(100, update_ms=10.0) == pytest.approx(clock + updates)
    key = cost._recipe_key(cfg)
    m = cost.Measurements(
        recipe_cells={key: [part]},
        calibration={key: 0.5},
        recipe_update_ms={("ma_td3", "quick"): 10.0},
    )
    assert cost.cell_seconds(cfg, m)[0] == pytest.approx(clock * 0.5 + updates)


def _bench_module(name: str, monkeypatch):
    """benchmarks/<name>.py as a module (it prepends the repo, benchmarks/ and tests/)."""
    import importlib.util
    import sys

    monkeypatch.setattr(sys, "path", list(sys.path))
    path = Path(__file__).resolve().parents[1] / "benchmarks" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, name, module)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("algorithm", ["ma_sd3", "ma_td3"])
def test_roofline_counts_the_update_flops_of_the_analytic_formula(monkeypatch, algorithm):
    """benchmarks/roofline.py counts one real update's matmul FLOPs; at the sizes of
    bench_update's analytic formula (4 pairs, the paper observation) it finds the same work,
    less the one-column outputs it leaves out (a lower bound), and no padded columns."""
    roofline = _bench_module("roofline", monkeypatch)
    bench_update = _bench_module("bench_update", monkeypatch)
    cfg = RunConfig.from_scale(algorithm, "quick", 0)
    counted = roofline.update_gflop(cfg)
    analytic = bench_update.update_flops(algorithm, cfg.learner, bench_update.SPEC, True)
    assert 0.9 * analytic / 1e9 < counted <= analytic / 1e9


def test_the_committed_paper_estimate_is_what_the_committed_measurements_give():
    """benchmarks/paper_estimate.py costs the paper-scale reproduction from the committed
    benchmarks and results: the committed paper_estimate.json must be what they give."""
    import importlib.util

    root = Path(__file__).resolve().parents[1]
    spec = importlib.util.spec_from_file_location(
        "paper_estimate", root / "benchmarks" / "paper_estimate.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    committed = json.loads((root / "benchmarks" / "results" / "paper_estimate.json").read_text())
    nodes = [int(n) for n in committed["cpu_nodes"] if n != "1"]
    info = module.estimate("all", "paper", committed["cores_per_node"], nodes)
    assert json.loads(json.dumps(info)) == committed
    assert all(row["one_cpu_s"] is not None for row in info["learners"])  # every cell costed
    assert info["cpu_nodes"]["1"]["seconds"] is not None
