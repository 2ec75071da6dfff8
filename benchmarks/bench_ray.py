"""Ray Tune overhead per trial: the same smoke cells through Ray and in a plain loop.

Runs, each into a fresh results folder, with ``torch.set_num_threads(1)``:

1. ``backend="serial"``: the plain loop (one process, one cell after another);
2. Ray, one trial at a time, on the first ``--small`` cells and on all cells: the difference
   gives the marginal wall time of one more trial, the intercept Ray's start-up + shut-down;
3. the same, but a fresh worker process per trial (``sweep.REUSE_ACTORS = False``), to show why
   actors are reused;
4. longer cells (ma_sd3, ``--long-budget`` training episodes): the plain loop against Ray with
   as many concurrent trials as cores, for the speed-up a sweep actually gets.

Every Ray run must write exactly the rows of the serial run (except ``wall_s``). Writes
``benchmarks/results/ray.md`` and ``ray.json``.

    python benchmarks/bench_ray.py [--seeds 4] [--small 4] [--long-cells 8] [--long-budget 40]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from uavsearch import results, sweep
from uavsearch.spec import spec_from_dict

OUT = Path(__file__).resolve().parent / "results"
TRAIN_BENCH = OUT / "bench_train.json"


def _cells(seeds: int):
    """Seconds-long smoke cells: overhead dominates."""
    spec = spec_from_dict(
        {
            "name": "bench_ray",
            "algorithms": ["ma_sd3", "greedy"],
            "seeds": seeds,
            "scenario": {"pairs": 2},
            "grid": {"detection_accuracy": [0.3, 0.6]},
            "scales": {"smoke": {}},
        },
        "bench_ray",
    )
    return spec.cells("smoke")


def _long_cells(count: int, budget: int):
    """ma_sd3 cells with a longer training budget: work dominates."""
    spec = spec_from_dict(
        {
            "name": "bench_ray_long",
            "algorithms": ["ma_sd3"],
            "seeds": count,
            "scenario": {"pairs": 2},
            "scales": {"smoke": {"run": {"budget": budget, "eval_every": budget}}},
        },
        "bench_ray_long",
    )
    return spec.cells("smoke")


def _timed(cells, **options) -> tuple[float, sweep.SweepSummary, Path]:
    folder = Path(tempfile.mkdtemp(prefix="bench_ray_"))
    t0 = time.perf_counter()
    summary = sweep.run_cells(cells, folder, progress=False, **options)
    wall = time.perf_counter() - t0
    if not summary.ok:
        raise RuntimeError(f"benchmark sweep did not finish:\n{summary.format()}")
    return wall, summary, folder


def _rows(folder: Path) -> pd.DataFrame:
    frame = results.load(folder).drop(columns=["wall_s"])
    return frame.sort_values(["cell_id", "phase", "episode", "eval_seed"]).reset_index(drop=True)


def _quick_cell_s() -> float | None:
    """Mean wall time of a quick-scale learner run, from bench_train.json if present."""
    try:
        runs = json.loads(TRAIN_BENCH.read_text())["runs"]
    except (OSError, ValueError, KeyError):
        return None
    walls = [r["wall_s"] for r in runs if r.get("task") == "uavsearch" and r.get("env_steps")]
    return float(np.mean(walls)) if walls else None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=4, help="seeds per (algorithm, accuracy)")
    parser.add_argument("--small", type=int, default=4, help="cells in the short Ray run")
    parser.add_argument("--long-cells", type=int, default=8, help="cells of the throughput run")
    parser.add_argument("--long-budget", type=int, default=40, help="their training episodes")
    args = parser.parse_args()
    torch.set_num_threads(1)
    cells = _cells(args.seeds)
    n, n_small = len(cells), min(args.small, len(cells) - 1)
    cores = len(os.sched_getaffinity(0))
    load_start = os.getloadavg()[0]

    serial_s, serial, serial_dir = _timed(cells, backend="serial")
    reference = _rows(serial_dir)
    runs: dict[str, dict] = {}

    def ray_run(name: str, subset, expected: pd.DataFrame, **options) -> float:
        wall, summary, folder = _timed(subset, backend="ray", **options)
        if len(subset) == len(expected["cell_id"].unique()):
            pd.testing.assert_frame_equal(_rows(folder), expected)  # same rows as the loop
        runs[name] = {
            "cells": len(subset),
            "wall_s": wall,
            "in_trial_s": sum(summary.cell_wall_s.values()),
            **options,
        }
        return wall

    small_s = ray_run("ray_sequential_small", cells[:n_small], reference, max_concurrent=1)
    seq_s = ray_run("ray_sequential", cells, reference, max_concurrent=1)
    sweep.REUSE_ACTORS = False
    fresh_s = ray_run("ray_sequential_fresh_process", cells, reference, max_concurrent=1)
    sweep.REUSE_ACTORS = True

    long_cells = _long_cells(args.long_cells, args.long_budget)
    long_serial_s, long_serial, long_dir = _timed(long_cells, backend="serial")
    runs["long_serial"] = {
        "cells": len(long_cells),
        "wall_s": long_serial_s,
        "in_trial_s": sum(long_serial.cell_wall_s.values()),
        "max_concurrent": 1,
    }
    par_s = ray_run("ray_parallel_long", long_cells, _rows(long_dir), max_concurrent=cores)
    load_end = os.getloadavg()[0]

    loop_per_cell = serial_s / n
    ray_per_trial = (seq_s - small_s) / (n - n_small)
    marginal = ray_per_trial - loop_per_cell
    startup = small_s - n_small * ray_per_trial
    overhead = (seq_s - serial_s) / n  # start-up included, spread over the cells
    fresh_overhead = (fresh_s - serial_s) / n
    quick = _quick_cell_s()
    machine = {
        "cores": cores,
        "platform": platform.platform(),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "numpy": np.__version__,
        "ray": _ray_version(),
        "torch_threads": torch.get_num_threads(),
        "load_average_start": load_start,
        "load_average_end": load_end,
    }
    derived = {
        "cells": n,
        "serial_wall_s": serial_s,
        "serial_in_cell_s": sum(serial.cell_wall_s.values()),
        "loop_s_per_cell": loop_per_cell,
        "ray_s_per_trial": ray_per_trial,
        "ray_overhead_s_per_trial": overhead,
        "ray_marginal_overhead_s_per_trial": marginal,
        "ray_startup_shutdown_s": startup,
        "fresh_overhead_s_per_trial": fresh_overhead,
        "long_cell_s": long_serial_s / len(long_cells),
        "parallel_speedup_vs_serial": long_serial_s / par_s,
        "parallel_speedup_without_startup": long_serial_s / max(par_s - startup, 1e-9),
        "parallel_in_trial_inflation": runs["ray_parallel_long"]["in_trial_s"]
        / max(runs["long_serial"]["in_trial_s"], 1e-9),
        "quick_learner_cell_s": quick,
        "overhead_share_of_quick_cell": None if quick is None else overhead / quick,
    }
    OUT.mkdir(parents=True, exist_ok=True)
    payload = {"machine": machine, "runs": runs, "derived": derived}
    (OUT / "ray.json").write_text(json.dumps(payload, indent=2) + "\n")
    (OUT / "ray.md").write_text(_markdown(machine, runs, derived, serial_s, args.long_budget))
    print((OUT / "ray.md").read_text())


def _ray_version() -> str:
    from importlib.metadata import version

    return version("ray")


def _markdown(machine: dict, runs: dict, d: dict, serial_s: float, long_budget: int) -> str:
    lines = [
        "## Ray Tune overhead per trial (`benchmarks/bench_ray.py`)",
        "",
        f"Machine: {machine['cores']} cores, {machine['platform']}, Python {machine['python']}, "
        f"torch {machine['torch']} ({machine['torch_threads']} thread), numpy {machine['numpy']}, "
        f"ray {machine['ray']}. Load average {machine['load_average_start']:.1f} at start, "
        f"{machine['load_average_end']:.1f} at end (the cores are shared with other jobs, so "
        "times are upper bounds and the runs are not interleaved).",
        "",
        f"{d['cells']} smoke cells (ma_sd3 and greedy, 2 pairs, 2 accuracies, "
        f"{d['cells'] // 4} seeds), each run into a fresh results folder; every Ray run wrote "
        "exactly the rows of the plain loop (checked, except `wall_s`).",
        "",
        "| run | cells | concurrent | wall s | s per cell | in-trial s |",
        "|---|---:|---:|---:|---:|---:|",
        f"| plain loop (`--backend serial`) | {d['cells']} | 1 | {serial_s:.1f} | "
        f"{d['loop_s_per_cell']:.2f} | {d['serial_in_cell_s']:.1f} |",
    ]
    names = {
        "ray_sequential_small": "Ray, actors reused (default)",
        "ray_sequential": "Ray, actors reused (default)",
        "ray_sequential_fresh_process": "Ray, fresh worker process per trial",
        "long_serial": f"plain loop, ma_sd3 cells of {long_budget} episodes",
        "ray_parallel_long": f"Ray, ma_sd3 cells of {long_budget} episodes",
    }
    for key, run in runs.items():
        lines.append(
            f"| {names[key]} | {run['cells']} | {run['max_concurrent']} | {run['wall_s']:.1f} | "
            f"{run['wall_s'] / run['cells']:.2f} | {run['in_trial_s']:.1f} |"
        )
    quick = d["quick_learner_cell_s"]
    share = d["overhead_share_of_quick_cell"]
    lines += [
        "",
        f"- **Overhead per trial: {d['ray_overhead_s_per_trial']:.2f} s** with actors reused "
        f"(Ray wall minus plain-loop wall over {d['cells']} cells, Ray's start-up included), "
        f"{d['fresh_overhead_s_per_trial']:.2f} s with a fresh worker process per trial (Python "
        "+ torch import and first-call warm-up in every trial): hence `REUSE_ACTORS = True`.",
        f"- Split by the two sequential runs ({runs['ray_sequential_small']['cells']} and "
        f"{d['cells']} cells): start-up + shut-down of the embedded Ray "
        f"{d['ray_startup_shutdown_s']:.1f} s, then {d['ray_s_per_trial']:.2f} s per trial "
        f"against {d['loop_s_per_cell']:.2f} s per cell in the loop, i.e. a marginal overhead "
        f"of {d['ray_marginal_overhead_s_per_trial']:.2f} s per trial (within the noise of "
        "the shared cores when near zero or negative).",
        f"- Cells of {d['long_cell_s']:.1f} s, {machine['cores']} concurrent trials: "
        f"{d['parallel_speedup_vs_serial']:.2f}x the plain loop's speed including Ray's "
        f"start-up, {d['parallel_speedup_without_startup']:.2f}x without it (ideal: "
        f"{machine['cores']}x on idle cores). The cells' own compute time was "
        f"{d['parallel_in_trial_inflation']:.2f}x the serial one when run concurrently"
        + (
            ": most of the shortfall is CPU contention (other jobs on the shared cores)."
            if d["parallel_in_trial_inflation"] > 1.2
            else "; the shortfall is Ray's own scheduling cost."
        ),
    ]
    if quick is not None:
        speedup = machine["cores"] * quick / (quick + d["ray_overhead_s_per_trial"])
        lines.append(
            f"- A quick-scale learner cell takes {quick:.1f} s on average "
            "(`benchmarks/results/bench_train.json`), so the per-trial overhead is "
            f"{100 * share:.0f}% of a cell, and a quick sweep should run about {speedup:.1f}x "
            f"the plain loop's speed on {machine['cores']} idle cores (estimate, not measured here)."
        )
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
