"""Wall time of one sweep stack per learner at the current code: the dry run's calibration.

``sweep --dry-run`` costs a recipe's cells from the committed parts of that recipe, which were
written at older commits, on other hosts, beside other jobs. This benchmark trains, for every
multi-agent learner, the default cell's stack of 5 seeds (quick scale, recipe v3 with the tuned
settings: the cells of ``sweeps/recipe_v3_tuned/convergence.toml``) with ``uavsearch train
--seeds 0-4 --threads 1``, two stacks at a time as a 2-core sweep runs them, and records each
stack's wall time beside the committed parts' time for the same cells. ``uavsearch/cost.py``
scales a recipe's committed costs by the ratio (``stack_costs.json``).

    python benchmarks/bench_stacks.py [--algos ma_sd3,ma_td3] [--workers 2] [--report] [--validate]

Writes ``benchmarks/results/stack_costs.{json,md}``. About 13 minutes on 2 cores.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pyarrow.parquet as pq

from uavsearch import cost, results
from uavsearch.provenance import git_revision
from uavsearch.train import MULTI_AGENT_LEARNERS, RunConfig

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "benchmarks" / "results"
SEEDS = (0, 1, 2, 3, 4)
RECIPE = "v3"


#: out-of-sample checks (``--validate``): stacks of other cells, whose factor is not measured
VALIDATION = (("ma_td3", {"jammer_power_w": 0.0}), ("ma_ddpg", {"jammer_power_w": 0.0}))


def cells(algorithm: str, **scenario: float) -> list[RunConfig]:
    return [
        RunConfig.from_scale(algorithm, "quick", s, recipe=RECIPE, tuned=True, **scenario)
        for s in SEEDS
    ]


def committed_wall(configs: list[RunConfig], reference: Path) -> tuple[float | None, str]:
    """The stack's wall time in the committed parts of these cells (the last seed's
    ``wall_s``) and the commit that wrote them; None when a part is missing."""
    walls, revisions = [], set()
    for cfg in configs:
        part = reference / f"algorithm={cfg.algorithm}" / f"part-{cfg.cell_id()}.parquet"
        if not part.is_file():
            return None, ""
        walls.append(max(pq.read_table(part, columns=["wall_s"]).column("wall_s").to_pylist()))
        revision = (results.read_metadata(part).get("git") or {}).get("revision", "")
        revisions.add(str(revision)[:7])
    return max(walls), ",".join(sorted(revisions))


def time_train(options: list[str]) -> float:
    """Wall seconds of ``uavsearch train OPTIONS --threads 1 --quiet`` in its own process (one
    torch and OpenMP thread, as a sweep trial of one CPU trains)."""
    command = [sys.executable, "-m", "uavsearch", "train", *options, "--threads", "1", "--quiet"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    t0 = time.perf_counter()
    subprocess.run(command, check=True, env=env, stdout=subprocess.DEVNULL, cwd=ROOT)
    return time.perf_counter() - t0


def train_stack(algorithm: str, scratch: Path, scenario: dict[str, float] | None = None) -> float:
    """Wall seconds of ``uavsearch train`` for the 5-seed stack (a process per stack)."""
    options = [f"--{k.replace('_', '-')}={v}" for k, v in (scenario or {}).items()]
    return time_train([
        "--algo", algorithm, "--scale", "quick", "--seeds", f"{SEEDS[0]}-{SEEDS[-1]}",
        "--recipe", RECIPE, "--tuned", "--results", str(scratch / f"{algorithm}-{len(options)}"),
        *options,
    ])  # fmt: skip


def measure(algorithms: list[str], workers: int) -> dict:
    reference = cost.REFERENCE_RESULTS
    with (
        tempfile.TemporaryDirectory(prefix="bench-stacks-") as scratch,
        ThreadPoolExecutor(max_workers=workers) as pool,
    ):
        timed = pool.map(lambda a: train_stack(a, Path(scratch)), algorithms)
        walls = dict(zip(algorithms, timed, strict=True))
    rows = []
    for algorithm in algorithms:
        configs = cells(algorithm)
        before, revision = committed_wall(configs, reference)
        rows.append(
            {
                "algorithm": algorithm,
                "scale": "quick",
                "recipe_signature": cost.recipe_signature(configs[0].learner.to_dict()),
                "cell_ids": [c.cell_id() for c in configs],
                "seeds": len(configs),
                "train_episodes": configs[0].budget,
                "wall_s": walls[algorithm],
                "committed_wall_s": before,
                "committed_revision": revision,
                "ratio_to_committed": None if before is None else walls[algorithm] / before,
            }
        )
    add_estimates(rows)
    revision, dirty = git_revision(ignore=[OUT])
    return {
        "revision": {"revision": revision, "dirty": dirty},
        "machine": {
            "cpus": os.cpu_count(),
            "platform": platform.platform(),
            "python": platform.python_version(),
        },
        "concurrent_stacks": workers,
        "stacks": rows,
    }


def validate(workers: int) -> list[dict]:
    """Stacks of other cells than the calibrated ones, timed as in :func:`measure`, beside the
    dry run's estimates with and without the calibration."""
    with (
        tempfile.TemporaryDirectory(prefix="bench-stacks-") as scratch,
        ThreadPoolExecutor(max_workers=workers) as pool,
    ):
        timed = list(pool.map(lambda v: train_stack(v[0], Path(scratch), v[1]), VALIDATION))
    calibrated, raw = cost.load_measurements(), cost.load_measurements(calibrate=False)
    rows = []
    for (algorithm, scenario), wall in zip(VALIDATION, timed, strict=True):
        configs = cells(algorithm, **scenario)
        before, revision = committed_wall(configs, cost.REFERENCE_RESULTS)
        rows.append(
            {
                "algorithm": algorithm,
                "scenario": scenario,
                "wall_s": wall,
                "committed_wall_s": before,
                "committed_revision": revision,
                "estimate_s": cost.estimate([configs], calibrated, workers=1).seconds,
                "uncalibrated_estimate_s": cost.estimate([configs], raw, workers=1).seconds,
            }
        )
    return rows


def add_estimates(rows: list[dict]) -> None:
    """The dry run's estimate of each stack without the calibration (what it would print)."""
    m = cost.load_measurements(calibrate=False)
    for row in rows:
        estimate = cost.estimate([cells(row["algorithm"])], m, workers=1)
        row["uncalibrated_estimate_s"] = estimate.seconds


def markdown(info: dict) -> str:
    rev = info["revision"]
    lines = [
        "## One sweep stack per learner, now vs the committed parts (`benchmarks/bench_stacks.py`)",
        "",
        f"Commit {str(rev.get('revision', ''))[:7]}{' (dirty)' if rev.get('dirty') else ''}, "
        f"{info['machine']['cpus']} cores, {info['concurrent_stacks']} stacks at a time (as a "
        "2-core sweep runs them), one torch thread each. Each stack: the default cell's 5 seeds "
        "(quick, recipe v3 tuned, 240 episodes). `sweep --dry-run` scales each learner's "
        "recipe costs from the committed parts by the ratio now / committed.",
        "",
        "| learner | now s | committed s (commit) | now / committed | dry run before s |",
        "|---|---:|---:|---:|---:|",
    ]
    for r in info["stacks"]:
        before = "-" if r["committed_wall_s"] is None else f"{r['committed_wall_s']:.1f}"
        ratio = "-" if r["ratio_to_committed"] is None else f"{r['ratio_to_committed']:.2f}"
        est = r["uncalibrated_estimate_s"]
        lines.append(
            f"| {r['algorithm']} | {r['wall_s']:.1f} | {before} ({r['committed_revision']}) "
            f"| {ratio} | {'-' if est is None else f'{est:.1f}'} |"
        )
    ratios = [r["ratio_to_committed"] for r in info["stacks"] if r["ratio_to_committed"]]
    if ratios:
        lines += [
            "",
            f"Median now / committed: {statistics.median(ratios):.2f} (the committed parts ran "
            "at older commits, on other hosts, some beside other jobs).",
        ]
    if info.get("validation"):
        lines += [
            "",
            "Out of sample (`--validate`: cells whose ratio was not measured, timed the same "
            "way): the dry run's estimate with and without the calibration.",
            "",
            "| learner | cell | now s | committed s | estimate s | estimate / now "
            "| uncalibrated s |",
            "|---|---|---:|---:|---:|---:|---:|",
        ]
        for r in info["validation"]:
            cell = ", ".join(f"{k}={v}" for k, v in r["scenario"].items())
            est, raw = r["estimate_s"], r["uncalibrated_estimate_s"]
            lines.append(
                f"| {r['algorithm']} | {cell} | {r['wall_s']:.1f} | {r['committed_wall_s']:.1f} "
                f"| {est:.1f} | {est / r['wall_s']:.2f} | {raw:.1f} |"
            )
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algos", default=",".join(MULTI_AGENT_LEARNERS))
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument(
        "--report", action="store_true", help="no training: rewrite the files from the JSON, "
        "the dry run's estimates recomputed with the current cost model",
    )  # fmt: skip
    parser.add_argument(
        "--validate", action="store_true", help="time the VALIDATION stacks (other cells) and "
        "add them, with the dry run's estimates, to the existing files",
    )  # fmt: skip
    args = parser.parse_args()
    algorithms = [a for a in args.algos.split(",") if a]
    if args.report or args.validate:
        info = json.loads((OUT / "stack_costs.json").read_text())
        add_estimates(info["stacks"])
    else:
        info = measure(algorithms, args.workers)
    if args.validate:
        info["validation"] = validate(args.workers)
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "stack_costs.json").write_text(json.dumps(info, indent=2) + "\n")
    text = markdown(info)
    (OUT / "stack_costs.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
