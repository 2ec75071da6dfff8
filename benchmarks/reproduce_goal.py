"""Issue 9's reproduction goal, checked from the committed results (no training).

Goal: ``reproduce all --scale quick`` trains every learner run for >= 4x the env steps per run
of the quick reproduction when the issue was filed (the paper-literal specs in ``sweeps/``),
with >= 5 seeds per point, and finishes within 60 minutes on 2 cores.

Reads the parts of both reproductions in ``results/quick`` (the paper-literal one, ``sweeps/``,
and the recipe one, ``sweeps/recipe_v3_tuned/``; their cells from the same spec union that
``uavsearch reproduce all`` runs) and writes, per learner: median env steps per run in each,
their ratio, seeds per point, and the training wall time the recipe cells took (the sum over
stacks of a stack's wall time, the last of its parts' ``wall_s``), beside the dry run's
estimate for the whole recipe reproduction from an empty folder on this machine. With
``--floor-results`` (default ``results/steps_floor``, read if there): the same reproduction under
a floor of training env steps (``--floor-sweeps``, default ``sweeps/steps_floor``), the runs
measured so far and their fewest env steps, the stacks as they ran (by the launch and stack
seeds each part records) with their summed wall time, and its dry-run estimate. Writes
``benchmarks/results/reproduce_goal.{json,md}``.

    python benchmarks/reproduce_goal.py [--results results/quick] [--floor-results results/steps_floor]
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

from uavsearch import cost, provenance, results
from uavsearch.cli.figure_cmds import reproduce_cells
from uavsearch.sweep import group_stacks, stack_key

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "benchmarks" / "results"
GOAL_STEPS, GOAL_SEEDS, GOAL_S, CORES = 4.0, 5, 3600.0, 2


def _per_cell(frame, cell_ids: set[str]) -> dict[str, tuple[int, float]]:
    """cell id -> (env steps of the run, wall s of its last row) for the cells with parts."""
    rows = (
        frame[frame.cell_id.isin(cell_ids)]
        .groupby("cell_id")
        .agg(steps=("env_steps", "max"), wall=("wall_s", "max"))
    )
    return {cid: (int(r.steps), float(r.wall)) for cid, r in rows.iterrows()}


def measure(results_dir: Path) -> dict:
    frame = results.load(results_dir)
    paper, _ = reproduce_cells("all", "quick", ROOT / "sweeps")
    recipe, _ = reproduce_cells("all", "quick", ROOT / "sweeps" / "recipe_v3_tuned")
    done_paper = _per_cell(frame, set(paper))
    done_recipe = _per_cell(frame, set(recipe))
    learners = sorted({c.algorithm for c in recipe.values() if not c.is_baseline})
    rows = []
    for algorithm in learners:
        mine = [c for c in recipe.values() if c.algorithm == algorithm]
        before = [
            done_paper[i][0]
            for i, c in paper.items()
            if c.algorithm == algorithm and i in done_paper
        ]
        after = [done_recipe[c.cell_id()][0] for c in mine if c.cell_id() in done_recipe]
        stacks = group_stacks(mine)
        walls = [
            max(done_recipe[c.cell_id()][1] for c in stack)
            for stack in stacks
            if all(c.cell_id() in done_recipe for c in stack)
        ]
        ratio = statistics.median(after) / statistics.median(before) if before and after else None
        rows.append(
            {
                "algorithm": algorithm,
                "runs_before": len(before),
                "steps_per_run_before": statistics.median(before) if before else None,
                "runs_after": len(after),
                "steps_per_run_after": statistics.median(after) if after else None,
                "steps_ratio": ratio,
                "seeds_per_point": min(len(s) for s in stacks),
                "stacks": len(stacks),
                "stacks_measured": len(walls),
                "training_wall_s": sum(walls),
            }
        )
    stacks = group_stacks(list(recipe.values()))
    m = cost.committed_measurements()  # read once, for this and measure_floor
    est = cost.estimate(stacks, m, workers=CORES)
    baseline_wall = sum(
        max(done_recipe[c.cell_id()][1] for c in stack)
        for stack in stacks
        if stack[0].is_baseline and all(c.cell_id() in done_recipe for c in stack)
    )
    measured = sum(r["training_wall_s"] for r in rows) + baseline_wall
    return {
        "results_dir": str(results_dir),
        "cells": len(recipe),
        "learners": rows,
        "min_steps_ratio": min((r["steps_ratio"] for r in rows if r["steps_ratio"]), default=None),
        "min_seeds_per_point": min(r["seeds_per_point"] for r in rows),
        "measured_stack_wall_s": measured,
        "measured_on_2_cores_s": measured / CORES,
        "dry_run_estimate_s": est.seconds,
    }


def measure_floor(results_dir: Path, sweeps_dir: Path, before: dict[str, float]) -> dict:
    """The reproduction under a floor of env steps (``sweeps/steps_floor``): per learner, the
    runs measured so far and their fewest env steps against the filed median; the dry run's
    estimate of the whole of it from an empty folder."""
    frame = results.load(results_dir)
    cells, _ = reproduce_cells("all", "quick", sweeps_dir)
    done = _per_cell(frame, set(cells))
    rows = []
    for algorithm in sorted({c.algorithm for c in cells.values() if not c.is_baseline}):
        mine = [i for i, c in cells.items() if c.algorithm == algorithm]
        steps = [done[i][0] for i in mine if i in done]
        floor = {cells[i].min_env_steps for i in mine}
        least = min(steps) if steps else None
        rows.append(
            {
                "algorithm": algorithm,
                "min_env_steps": sorted(f for f in floor if f is not None),
                "runs": len(mine),
                "runs_measured": len(steps),
                "min_steps_per_run": least,
                "min_steps_ratio": None if least is None else least / before[algorithm],
            }
        )
    stacks = group_stacks(list(cells.values()))
    est = cost.estimate(stacks, cost.committed_measurements(), workers=CORES)
    ran = ran_stacks(results_dir, cells, done)
    return {
        "results_dir": provenance.checkout_path(results_dir) or str(results_dir),
        "sweeps_dir": provenance.checkout_path(sweeps_dir) or str(sweeps_dir),
        "cells": len(cells),
        "cells_measured": len(done),
        "learners": rows,
        "min_seeds_per_point": min(len(s) for s in stacks),
        "stacks_ran": len(ran),
        "measured_stack_wall_s": sum(ran.values()),
        "measured_on_2_cores_s": sum(ran.values()) / CORES,
        "dry_run_estimate_s": est.seconds,
    }


def ran_stacks(results_dir: Path, cells: dict, done: dict) -> dict[tuple, float]:
    """The stacks as they ran -> wall s: the cells of one stack key that one launch trained
    together (``cell_meta``: launch, stack_seeds); its wall is the last of its parts' wall_s."""
    walls: dict[tuple, float] = {}
    for part in Path(results_dir).glob("algorithm=*/part-*.parquet"):
        meta = results.read_metadata(part)
        cell_id = meta["cell_id"]
        if cell_id not in cells or cell_id not in done:
            continue
        ran = meta.get("cell_meta", {})
        key = (
            stack_key(cells[cell_id]),
            ran.get("launch"),
            tuple(ran.get("stack_seeds") or [cells[cell_id].seed]),
        )
        walls[key] = max(walls.get(key, 0.0), done[cell_id][1])
    return walls


def markdown(info: dict) -> str:
    def num(x, fmt="{:,.0f}"):
        return "-" if x is None else fmt.format(x)

    lines = [
        "## Reproduction goal of issue 9 (`benchmarks/reproduce_goal.py`, from committed results)",
        "",
        "Goal: `reproduce all --scale quick` trains every learner run for >= 4x the env steps per "
        "run of the quick reproduction when the issue was filed (the paper-literal `sweeps/`), "
        "with >= 5 seeds per point, within 60 min on 2 cores. Measured on the recipe "
        f"reproduction (`--sweeps sweeps/recipe_v3_tuned`, {info['cells']} cells) in "
        f"`{info['results_dir']}`. Env steps: median over a learner's runs. Training wall: "
        "the sum of its stacks' wall times (each stack on one core; the committed stacks ran "
        "on several hosts and commits, some beside other jobs).",
        "",
        "| learner | steps/run before | steps/run recipe | ratio | seeds/point | stacks "
        "| training wall s (one core) |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for r in info["learners"]:
        lines.append(
            f"| {r['algorithm']} | {num(r['steps_per_run_before'])} "
            f"| {num(r['steps_per_run_after'])} | {num(r['steps_ratio'], '{:.2f}x')} "
            f"| {r['seeds_per_point']} | {r['stacks_measured']}/{r['stacks']} "
            f"| {num(r['training_wall_s'])} |"
        )
    ratio, seeds = info["min_steps_ratio"], info["min_seeds_per_point"]
    on2, est = info["measured_on_2_cores_s"], info["dry_run_estimate_s"]
    verdict = [
        f"steps >= {GOAL_STEPS:g}x: {'met' if ratio and ratio >= GOAL_STEPS else 'MISSED'} "
        f"(smallest {num(ratio, '{:.2f}x')})",
        f"seeds >= {GOAL_SEEDS}: {'met' if seeds >= GOAL_SEEDS else 'MISSED'} ({seeds})",
        f"<= 60 min on 2 cores: {'met' if est is not None and est <= GOAL_S else 'MISSED'} "
        f"(measured stacks, learners and baselines, / 2 cores: "
        f"{cost.format_duration(on2)}; `reproduce all --dry-run` from an empty folder: "
        f"{cost.format_duration(est)})",
    ]
    lines += ["", *(f"- {v}" for v in verdict)]
    floor = info.get("floor")
    if floor:
        lines += [
            "",
            f"With a floor of training env steps (`--sweeps {floor['sweeps_dir']}`, "
            f"{floor['cells']} cells; the runs measured so far in `{floor['results_dir']}`; "
            "steps: the fewest of any measured run):",
            "",
            "| learner | floor | runs measured | fewest steps/run | x steps/run before |",
            "|---|---:|---:|---:|---:|",
        ]
        for r in floor["learners"]:
            lines.append(
                f"| {r['algorithm']} | {', '.join(f'{f:,}' for f in r['min_env_steps']) or '-'} "
                f"| {r['runs_measured']}/{r['runs']} | {num(r['min_steps_per_run'])} "
                f"| {num(r['min_steps_ratio'], '{:.2f}x')} |"
            )
        measured = [r for r in floor["learners"] if r["min_steps_ratio"] is not None]
        least = min((r["min_steps_ratio"] for r in measured), default=None)
        every = len(measured) == len(floor["learners"])
        complete = floor.get("cells_measured") == floor["cells"]
        ran = (
            f"all {floor['cells']} cells measured, in {floor['stacks_ran']} stacks: their walls "
            f"/ 2 cores {cost.format_duration(floor['measured_on_2_cores_s'])}"
            if complete
            else "not run in full"
        )
        lines += [
            "",
            f"- seeds >= {GOAL_SEEDS}: "
            f"{'met' if floor['min_seeds_per_point'] >= GOAL_SEEDS else 'MISSED'} "
            f"({floor['min_seeds_per_point']})",
            f"- steps >= {GOAL_STEPS:g}x on every measured run: "
            f"{'met' if every and least is not None and least >= GOAL_STEPS else 'MISSED'} "
            f"(smallest {num(least, '{:.2f}x')}; "
            f"{sum(r['runs_measured'] for r in floor['learners'])} of "
            f"{sum(r['runs'] for r in floor['learners'])} runs measured)",
            f"- <= 60 min on 2 cores: "
            f"{'met' if (floor['dry_run_estimate_s'] or GOAL_S + 1) <= GOAL_S else 'MISSED'} "
            f"(`reproduce all --sweeps {floor['sweeps_dir']} --dry-run` from an empty folder: "
            f"{cost.format_duration(floor['dry_run_estimate_s'])}; {ran})",
        ]
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--results", type=Path, default=ROOT / "results" / "quick")
    parser.add_argument("--floor-results", type=Path, default=ROOT / "results" / "steps_floor")
    parser.add_argument("--floor-sweeps", type=Path, default=ROOT / "sweeps" / "steps_floor")
    args = parser.parse_args()
    info = measure(args.results)
    info["results_dir"] = provenance.checkout_path(args.results) or str(args.results)
    if args.floor_results.is_dir():
        before = {r["algorithm"]: r["steps_per_run_before"] for r in info["learners"]}
        info["floor"] = measure_floor(args.floor_results, args.floor_sweeps, before)
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "reproduce_goal.json").write_text(json.dumps(info, indent=2) + "\n")
    text = markdown(info)
    (OUT / "reproduce_goal.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
