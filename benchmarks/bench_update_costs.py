"""CPU cost of one learning update of every learner, alone and stacked, at quick and paper sizes.

``bench_update.py`` times ma_sd3 and ma_td3 against their per-agent references. The dry run's
cost model (``uavsearch/cost.py``) also needs ma_ddpg, sd3_joint and ma_sd3_tp: a cell at
another scale than its measured reference cell is costed by the ratio of the update costs at
the two scales, so without them ``reproduce all --scale paper --dry-run`` cannot estimate its
learner cells. This measures, with one torch thread, the CPU milliseconds of one update of one
seed alone and of ``--stack-seeds`` seeds stacked (the paper scale's 10 seeds per point), for
every learner at the paper-literal settings of each scale (``LearnerConfig.from_scale``, as the
paper-literal reproduction trains them), all in one interleaved run.

Writes ``benchmarks/results/update_costs.{json,md}`` in ``update.json``'s layout (``runs`` ->
``rows`` with ``batched_ms``, ``stacked_rows`` with ``stacked_seeds_ratio``); the cost model
reads it under ``update.json`` (whose ma_sd3 / ma_td3 rows take precedence).

Usage: python benchmarks/bench_update_costs.py [--scales quick paper] [--stack-seeds 10]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))
sys.path.insert(0, str(ROOT / "tests"))

from bench_update import SPEC, machine_info, time_interleaved  # noqa: E402
from reference_learners import random_transitions  # noqa: E402

from uavsearch.agents import (  # noqa: E402
    TRAJECTORY_ACTION_DIM,
    EnvSpec,
    LearnerConfig,
    make_stacked_learner,
)
from uavsearch.runtime import keep_freed_memory  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results"
ALGORITHMS = ("ma_sd3", "ma_td3", "ma_ddpg", "sd3_joint", "ma_sd3_tp")
#: updates per timed block: one seed alone / the stack, per scale
UPDATES = {"quick": (40, 8), "paper": (4, 2)}


def _spec(algorithm: str) -> EnvSpec:
    if algorithm == "ma_sd3_tp":  # MA-SD3 on the trajectory part of the action only
        return EnvSpec(SPEC.n_agents, SPEC.obs_dim, SPEC.state_dim, TRAJECTORY_ACTION_DIM)
    return SPEC


def _learner(algorithm: str, scale: str, seeds: int):
    """A stack of ``seeds`` seeds at the scale's paper-literal settings, 2000 stored rows each."""
    cfg = LearnerConfig.from_scale(scale, warmup_steps=0, buffer_size=4_000)
    spec = _spec(algorithm)
    stack = make_stacked_learner(algorithm, spec, cfg, seeds=list(range(seeds)))
    rows = random_transitions(spec, 2_000, seed=0)
    stack.store(**{k: np.stack([v] * seeds) for k, v in rows.items()})
    return stack, cfg


def bench(algorithm: str, scale: str, seeds: int, repeats: int) -> tuple[dict, dict]:
    """(row, stacked row) in ``update.json``'s layout."""
    alone, cfg = _learner(algorithm, scale, 1)
    stack, _ = _learner(algorithm, scale, seeds)
    n_alone, n_stack = UPDATES[scale]
    times = time_interleaved(
        {
            "alone": lambda: alone.update_with(alone.draw_plan()),
            "stacked": lambda: stack.update_with(stack.draw_plan()),
        },
        {"alone": n_alone, "stacked": n_stack},
        repeats,
    )
    per_seed = times["stacked"]["cpu_median_ms"] / seeds
    row = {
        "algorithm": algorithm,
        "scale": scale,
        "device": "cpu",
        "hidden_sizes": list(cfg.hidden_sizes),
        "batch_size": cfg.batch_size,
        "softmax_samples": cfg.softmax_samples,
        "update_every": cfg.update_every,
        "batched_ms": times["alone"],
    }
    stacked = {
        "algorithm": algorithm,
        "scale": scale,
        "device": "cpu",
        "seeds": seeds,
        "alone_ms": times["alone"],
        "stacked_ms": times["stacked"],
        "per_seed_ms": per_seed,
        "stacked_seeds_ratio": times["alone"]["cpu_median_ms"] / per_seed,
        "timing_key": "cpu_median_ms",
    }
    return row, stacked


def to_markdown(results: dict) -> str:
    info = results["machine"]
    run = results["runs"][0]
    lines = [
        "## Update cost of every learner, alone and stacked (`benchmarks/bench_update_costs.py`)",
        "",
        f"Machine: {info['cpu_count']} cores ({info['processor']}), torch {info['torch']}, "
        f"numpy {info['numpy']}, 1 torch thread; 1-min load average "
        f"{info['load_average_1min_at_start']:.1f} at the start, "
        f"{info.get('load_average_1min_at_end', float('nan')):.1f} at the end. CPU ms of one "
        "update (median / min over "
        f"{results['repeats']} interleaved repeats) at each scale's paper-literal settings, 4 "
        "pairs, 2000 stored rows per seed; stacked: per-seed cost of one update of "
        f"{results['stack_seeds']} seeds stacked. The dry run's cost model reads these rows "
        "where `update.json` has none (ma_ddpg, sd3_joint, ma_sd3_tp).",
        "",
        "| algorithm | scale | hidden | batch | K | alone CPU ms (med / min) | stacked per-seed ms "
        "| stacked_seeds_ratio |",
        "|---|---|---|---|---|---|---:|---:|",
    ]
    for row, srow in zip(run["rows"], run["stacked_rows"], strict=True):
        t = row["batched_ms"]
        sd3 = row["algorithm"] in ("ma_sd3", "sd3_joint", "ma_sd3_tp")
        lines.append(
            f"| {row['algorithm']} | {row['scale']} | {'-'.join(map(str, row['hidden_sizes']))} "
            f"| {row['batch_size']} | {row['softmax_samples'] if sd3 else '-'} | "
            f"{t['cpu_median_ms']:.2f} / {t['cpu_min_ms']:.2f} | {srow['per_seed_ms']:.2f} | "
            f"{srow['stacked_seeds_ratio']:.2f}x |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scales", nargs="+", default=["quick", "paper"], choices=list(UPDATES))
    parser.add_argument("--algos", default=",".join(ALGORITHMS))
    parser.add_argument("--stack-seeds", type=int, default=10)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", default=str(RESULTS))
    args = parser.parse_args(argv)
    if args.stack_seeds < 2:
        parser.error(f"--stack-seeds: must be >= 2, got {args.stack_seeds}")
    keep_freed_memory()  # as every training entry point does (uavsearch/runtime.py)
    torch.set_num_threads(1)
    results: dict = {
        "machine": machine_info(),
        "repeats": args.repeats,
        "stack_seeds": args.stack_seeds,
        "spec": SPEC.to_dict(),
        "runs": [{"threads": 1, "rows": [], "stacked_rows": []}],
    }
    for scale in args.scales:
        for algorithm in args.algos.split(","):
            row, srow = bench(algorithm, scale, args.stack_seeds, args.repeats)
            results["runs"][0]["rows"].append(row)
            results["runs"][0]["stacked_rows"].append(srow)
            print(
                f"{algorithm:10s} {scale:6s} alone {row['batched_ms']['cpu_median_ms']:8.2f} ms, "
                f"stacked per seed {srow['per_seed_ms']:8.2f} ms "
                f"({srow['stacked_seeds_ratio']:.2f}x)",
                flush=True,
            )
    results["machine"]["load_average_1min_at_end"] = os.getloadavg()[0]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "update_costs.json").write_text(json.dumps(results, indent=2) + "\n")
    (out / "update_costs.md").write_text(to_markdown(results))
    return results


if __name__ == "__main__":
    main()
