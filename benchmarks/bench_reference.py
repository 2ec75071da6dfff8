"""The cost model's reference cells retimed at the current code, and a paper-scale check.

``uavsearch/cost.py`` costs a paper-recipe learner cell from its *reference cell*: the mean
cell of the committed quick reproduction (``reproduce.json``, timed at 66e71b5 on an older
host). The code has become faster since (batched resets, stacked learners, fused Adam), so
this benchmark trains each learner's paper-literal default cell (quick scale, seeds 0-2, each
seed alone with ``uavsearch train --threads 1``, two processes at a time as a 2-core sweep
runs them) and records its wall time beside the committed parts' (``wall_s`` of the same
cells). The cost model scales each learner's reference cell by the median ratio now /
committed per env step, and counts the rest of a cell at another scale (all but its updates)
at the retimed cells' rest per env step (``reference_costs.json``).

``--paper-check`` also trains seed 0 of each learner's paper-literal default cell at paper
scale (2000 episodes, 256-256-128 networks, the paper warm-up of 10,000 env steps) and records
its wall time, env steps and updates beside the dry run's estimate: the out-of-sample check
of the cost model at another scale.

    python benchmarks/bench_reference.py [--algos ma_sd3,ma_td3] [--workers 2] [--paper-check]
    python benchmarks/bench_reference.py --report   # rewrite the files, estimates recomputed

Writes ``benchmarks/results/reference_costs.{json,md}``. About 4 minutes on 2 cores, with
``--paper-check`` about 15.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bench_stacks import time_train  # noqa: E402

from uavsearch import cost, results  # noqa: E402
from uavsearch.provenance import git_revision  # noqa: E402
from uavsearch.train import MULTI_AGENT_LEARNERS, RunConfig  # noqa: E402

OUT = ROOT / "benchmarks" / "results"
SEEDS = (0, 1, 2)
PAPER_SEED = 0


def train_one(cfg: RunConfig, scratch: Path) -> dict:
    """``uavsearch train`` for one cell in its own process: its part's wall time (the largest
    ``wall_s``, as the committed parts record it), the process's, its env steps and its
    updates (counted from its env steps: one per ``update_every`` past the warm-up)."""
    folder = scratch / f"{cfg.algorithm}-{cfg.scale}-{cfg.seed}"
    process_s = time_train([
        "--algo", cfg.algorithm, "--scale", cfg.scale, "--seed", str(cfg.seed),
        "--results", str(folder),
    ])  # fmt: skip
    part = folder / f"algorithm={cfg.algorithm}" / f"part-{cfg.cell_id()}.parquet"
    rows, wall = cost.part_rows(part, "train")
    steps = int(rows[-1][2]) if rows else 0
    updates = int(cost.updates_past_warmup(cfg.learner, steps))
    return {"wall_s": wall, "process_s": process_s, "env_steps": steps, "updates": updates}


def committed(cfg: RunConfig) -> tuple[float | None, int, str]:
    """The committed part's wall time of this cell, its training env steps and the commit
    that wrote it."""
    part = cost.REFERENCE_RESULTS / f"algorithm={cfg.algorithm}" / f"part-{cfg.cell_id()}.parquet"
    if not part.is_file():
        return None, 0, ""
    rows, wall = cost.part_rows(part, "train")
    revision = (results.read_metadata(part).get("git") or {}).get("revision", "")
    return (float(wall) or None), int(rows[-1][2]) if rows else 0, str(revision)[:7]


def measure(algorithms: list[str], workers: int, paper_check: bool) -> dict:
    jobs = [RunConfig.from_scale(a, "quick", s) for a in algorithms for s in SEEDS]
    if paper_check:  # first, the longest (MA-SD3-TP's warm-up ends inside its budget) first
        paper = [RunConfig.from_scale(a, "paper", PAPER_SEED) for a in algorithms]
        jobs = sorted(paper, key=lambda c: c.algorithm != "ma_sd3_tp") + jobs
    with (
        tempfile.TemporaryDirectory(prefix="bench-reference-") as scratch,
        ThreadPoolExecutor(max_workers=workers) as pool,
    ):
        timed = list(pool.map(lambda c: train_one(c, Path(scratch)), jobs))
    rows, paper = [], []
    for cfg, run in zip(jobs, timed, strict=True):
        if cfg.scale == "paper":
            paper.append({"algorithm": cfg.algorithm, "cell_id": cfg.cell_id(), **run})
            continue
        before, before_steps, revision = committed(cfg)
        rows.append(
            {
                "algorithm": cfg.algorithm,
                "seed": cfg.seed,
                "cell_id": cfg.cell_id(),
                **run,
                "committed_wall_s": before,
                "committed_env_steps": before_steps,
                "committed_revision": revision,
            }
        )
    add_ratios(rows)
    revision, dirty = git_revision(ignore=[OUT])
    return {
        "revision": {"revision": revision, "dirty": dirty},
        "machine": {
            "cpus": os.cpu_count(),
            "platform": platform.platform(),
            "python": platform.python_version(),
            "load_average_start": os.getloadavg()[0],
        },
        "concurrent_processes": workers,
        "cells": rows,
        "paper_check": paper,
    }


def add_ratios(rows: list[dict]) -> None:
    """Per retimed cell: its cost per env step now over the committed part's (a cell's runs
    at two commits are two draws of its episode lengths, so the whole cell's ratio would mix
    the code's speed with its episodes: MA-TD3 seed 0 now runs 4,338 env steps), and the rest
    of its time per env step once its updates, at the update benchmark's cost of one update
    alone, are taken out: what ``cost._split_reference`` counts per env step of a cell at
    another scale."""
    m = cost.load_measurements(calibrate=False)
    for row in rows:
        cfg = RunConfig.from_scale(row["algorithm"], "quick", row["seed"])
        if "committed_env_steps" not in row:  # a file written before the column
            row["committed_wall_s"], row["committed_env_steps"], _ = committed(cfg)
        before, steps = row.get("committed_wall_s"), row.get("committed_env_steps")
        row["ratio_to_committed"] = (
            (row["wall_s"] / row["env_steps"]) / (before / steps) if before and steps else None
        )
        u = m.update_ms.get((row["algorithm"], "quick", "cpu"))
        if u is None or not row["env_steps"]:
            row["rest_ms_per_step"] = None
            continue
        updates = cost.updates_past_warmup(cfg.learner, row["env_steps"])
        row["rest_ms_per_step"] = (
            max(0.0, row["wall_s"] - updates * u / 1e3) / row["env_steps"] * 1e3
        )


def _per_learner(info: dict, key: str) -> dict[str, float]:
    by: dict[str, list[float]] = {}
    for row in info["cells"]:
        if row.get(key) is not None:
            by.setdefault(row["algorithm"], []).append(float(row[key]))
    return {a: statistics.median(v) for a, v in by.items()}


def factors(info: dict) -> dict[str, float]:
    """Per learner: the median ratio now / committed (per env step) over its seeds."""
    return _per_learner(info, "ratio_to_committed")


def add_estimates(info: dict) -> None:
    """The dry run's estimate of each paper-check cell, with this file's factors and without
    (what the dry run printed before them), and the estimated env steps."""
    calibrated = cost.load_measurements()
    raw = cost.load_measurements(calibrate=False)
    for row in info.get("paper_check", []):
        cfg = RunConfig.from_scale(row["algorithm"], "paper", PAPER_SEED)
        row["estimate_s"] = cost.cell_seconds(cfg, calibrated)[0]
        row["uncalibrated_estimate_s"] = cost.cell_seconds(cfg, raw)[0]
        row["estimated_env_steps"] = cost.predicted_env_steps(cfg, calibrated)


def _num(value: float | None, fmt: str = ".1f") -> str:
    return "-" if value is None else format(value, fmt)


def markdown(info: dict) -> str:
    rev = info["revision"]
    lines = [
        "## The cost model's reference cells retimed (`benchmarks/bench_reference.py`)",
        "",
        f"Commit {str(rev.get('revision', ''))[:7]}{' (dirty)' if rev.get('dirty') else ''}, "
        f"{info['machine']['cpus']} cores, {info['concurrent_processes']} processes at a time, "
        "one torch thread each (1-min load average "
        f"{info['machine'].get('load_average_start', float('nan')):.1f} at the start). Each "
        "learner's paper-literal default cell at quick scale (240 episodes), every seed alone, "
        "beside the committed part of the same cell (`results/quick`; a cell's runs at two "
        "commits are two draws of its episode lengths, hence the ratio per env step). `sweep "
        "--dry-run` scales each learner's reference cell (`reproduce.json`) by the median "
        "ratio, and counts all but the updates of a cell at another scale at the median rest "
        "per env step.",
        "",
        "| learner | seed | now s | env steps | committed s (commit) | committed env steps "
        "| now / committed per env step | rest ms per env step |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in info["cells"]:
        lines.append(
            f"| {r['algorithm']} | {r['seed']} | {r['wall_s']:.1f} | {r['env_steps']:,} | "
            f"{_num(r['committed_wall_s'])} ({r['committed_revision']}) | "
            f"{r.get('committed_env_steps') or 0:,} | {_num(r['ratio_to_committed'], '.2f')} | "
            f"{_num(r.get('rest_ms_per_step'), '.2f')} |"
        )
    ratios, rest = factors(info), info.get("rest_ms_per_step") or {}
    if ratios:
        lines += [
            "",
            "Median now / committed per env step, per learner (the factor): "
            + ", ".join(f"{a} {v:.2f}" for a, v in ratios.items())
            + "; the rest (all but the updates at `update.json`'s cost of one update alone) "
            "per env step, ms: " + ", ".join(f"{a} {v:.2f}" for a, v in rest.items()) + ".",
        ]
    if info.get("paper_check"):
        lines += [
            "",
            f"Paper scale, seed {PAPER_SEED} of each learner's paper-literal default cell (2000 "
            "episodes, 256-256-128 networks, warm-up 10,000 env steps), timed the same way, "
            "beside the dry run's estimate (the cell's predicted env steps: its warm-up at "
            "`warmup_lengths.json`'s uniform-action episode length, then the reference cells' "
            "steps per episode after warm-up; its updates at `update_costs.json`'s cost of one "
            "paper-size update alone, the rest per env step above), and the estimate without "
            "this file (the old reference cell's time split, unscaled):",
            "",
            "| learner | wall s | env steps | updates | estimated env steps | estimate s "
            "| estimate / wall | without this file s |",
            "|---|---:|---:|---:|---:|---:|---:|---:|",
        ]
        for r in info["paper_check"]:
            est = r.get("estimate_s")
            ratio = None if est is None else est / r["wall_s"]
            lines.append(
                f"| {r['algorithm']} | {r['wall_s']:.1f} | {r['env_steps']:,} | "
                f"{r['updates']:,} | {_num(r.get('estimated_env_steps'), ',.0f')} | "
                f"{_num(est)} | {_num(ratio, '.2f')} | {_num(r.get('uncalibrated_estimate_s'))} |"
            )
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algos", default=",".join(MULTI_AGENT_LEARNERS))
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--paper-check", action="store_true", help="also time seed 0 at paper")
    parser.add_argument(
        "--report", action="store_true", help="no training: rewrite the files from the JSON, "
        "the dry run's estimates recomputed with the current cost model",
    )  # fmt: skip
    args = parser.parse_args()
    path = OUT / "reference_costs.json"
    if args.report:
        info = json.loads(path.read_text())
        add_ratios(info["cells"])  # with the current update benchmark
    else:
        algorithms = [a for a in args.algos.split(",") if a]
        info = measure(algorithms, args.workers, args.paper_check)
    info["factors"] = factors(info)
    info["rest_ms_per_step"] = _per_learner(info, "rest_ms_per_step")
    OUT.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(info, indent=2) + "\n")  # the factors first: the estimates read them
    add_estimates(info)
    path.write_text(json.dumps(info, indent=2) + "\n")
    text = markdown(info)
    (OUT / "reference_costs.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
