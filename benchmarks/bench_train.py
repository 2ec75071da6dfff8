"""Seconds per training run at a scale (default ``quick``), one seed per algorithm, one thread.

Goal (C_train brief): at ``quick`` ~200 runs must fit in an hour on 2 cores, i.e. a learner run
should take ~15-30 s on one core (<= 36 s on average). Writes
``benchmarks/results/bench_train.md`` (Markdown section) and ``bench_train.json`` (raw numbers).

    python benchmarks/bench_train.py [--scale quick] [--algos ma_sd3,greedy,...] [--seed 0]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np
import torch

from uavsearch import train

GOAL_S = (15.0, 30.0)
HOUR_BUDGET_S = 3600.0 * 2 / 200  # 200 runs per hour on 2 cores -> 36 s per run on average
GYM_TASK = "gym:Pendulum-v1"


def measure(algorithm: str, scale: str, seed: int) -> dict:
    task = GYM_TASK if algorithm in train.GYM_LEARNERS else "uavsearch"
    cfg = train.RunConfig.from_scale(algorithm, scale, seed, task)
    t0 = time.perf_counter()
    res = train.run(cfg)
    wall = time.perf_counter() - t0
    rows = res.episodes
    metric = "episode_return" if cfg.is_gym else "avg_uncertainty"
    train_rows = [r for r in rows if r["phase"] == "train"]
    evals = [r for r in rows if r["phase"] == "eval"]
    last_key = max(r["env_steps"] for r in evals)
    final = [r[metric] for r in evals if r["env_steps"] == last_key]
    first = [r[metric] for r in evals if r["env_steps"] == 0 and r["train_episodes_done"] == 0]
    env_steps = max((r["env_steps"] for r in rows), default=0)
    return {
        "algorithm": algorithm,
        "task": task,
        "scale": scale,
        "seed": seed,
        "budget": cfg.budget,
        "budget_unit": "steps" if cfg.is_gym else "episodes",
        "warmup_steps": None if cfg.learner is None else cfg.learner.warmup_steps,
        "wall_s": wall,
        "train_episodes": len(train_rows),
        "eval_episodes": len(evals),
        "env_steps": env_steps,
        "steps_per_s": env_steps / wall if wall > 0 else float("nan"),
        "mean_train_slots": float(np.mean([r["slots"] for r in train_rows]))
        if train_rows
        else None,
        "metric": metric,
        "first_eval_mean": float(np.mean(first)) if first else None,
        "final_eval_mean": float(np.mean(final)),
    }


def machine() -> dict:
    return {
        "cpu_count": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "numpy": np.__version__,
    }


def markdown(scale: str, runs: list[dict], info: dict) -> str:
    learners = [r for r in runs if r["warmup_steps"] is not None and r["task"] == "uavsearch"]
    lines = [
        f"## Training runs at scale `{scale}` (benchmarks/bench_train.py)",
        "",
        f"Machine: {info['cpu_count']} cores, torch {info['torch']} ({info['torch_threads']} "
        f"thread), numpy {info['numpy']}, {info['platform']}. One seed per algorithm, serial; "
        "the cores were shared with other jobs, so wall times are upper bounds.",
        "",
        "| algorithm | task | budget | env steps | steps/s | wall s | first eval | final eval |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in runs:
        lines.append(
            f"| {r['algorithm']} | {r['task']} | {r['budget']} {r['budget_unit']} | "
            f"{r['env_steps']} | {r['steps_per_s']:.0f} | {r['wall_s']:.1f} | "
            f"{_num(r['first_eval_mean'])} | {_num(r['final_eval_mean'])} |"
        )
    lines.append("")
    lines.append(
        "first/final eval: mean over the evaluation episodes of avg_uncertainty (uavsearch, "
        "lower is better) or episode_return (gym), before training and at the end."
    )
    if learners and scale == "quick":
        mean_s = statistics.mean(r["wall_s"] for r in learners)
        worst = max(learners, key=lambda r: r["wall_s"])
        verdict = "meets" if mean_s <= HOUR_BUDGET_S else "MISSES"
        lines += [
            "",
            f"Goal: ~200 quick runs per hour on 2 cores (<= {HOUR_BUDGET_S:.0f} s per run on "
            f"average; target {GOAL_S[0]:.0f}-{GOAL_S[1]:.0f} s). uavsearch learners: mean "
            f"{mean_s:.1f} s, slowest {worst['algorithm']} {worst['wall_s']:.1f} s: {verdict} "
            "the goal.",
        ]
    return "\n".join(lines) + "\n"


def _num(x: float | None) -> str:
    return "-" if x is None else f"{x:.4g}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--scale", default="quick", choices=list(train.SCALES))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--algos",
        default=",".join(train.ENV_ALGORITHMS + train.GYM_LEARNERS),
        help="comma-separated; sd3/td3/ddpg run on Pendulum-v1",
    )
    parser.add_argument("--out", default=str(Path(__file__).parent / "results"))
    args = parser.parse_args()
    torch.set_num_threads(1)
    runs = []
    for algorithm in args.algos.split(","):
        r = measure(algorithm, args.scale, args.seed)
        print(
            f"{algorithm:10s} {r['wall_s']:7.1f} s  {r['env_steps']:6d} steps  "
            f"final {r['metric']} {r['final_eval_mean']:.4g}",
            flush=True,
        )
        runs.append(r)
    info = machine()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench_train.json").write_text(
        json.dumps({"machine": info, "scale": args.scale, "runs": runs}, indent=2) + "\n"
    )
    (out / "bench_train.md").write_text(markdown(args.scale, runs, info))


if __name__ == "__main__":
    main()
