"""Per-seed cost of one learning update against the stack size S, at the sweeps' settings.

The sweeps stack the seeds of one cell (5 reporting seeds per point). Issue 9 also allows stacks
of several cells of the same shape, i.e. S = 10-30. This measures whether that would pay: the
CPU time of one stacked update of S seeds (quick sizes, recipe v3 with the tuned settings, the
configs the recipe reproduction trains), per seed, for S = 1 .. 30. With ``--compile`` it also
times ``torch.compile`` of the update at one S (the optimiser steps and the replay gather run
eagerly: the fused Adam does not compile).

Usage: python benchmarks/bench_stack_size.py [--sizes 1 2 5 10 15 20 30] [--compile 10] [--report]
Writes benchmarks/results/update_stack_size.{json,md}.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))
sys.path.insert(0, str(ROOT / "tests"))

from bench_update import SPEC, machine_info, time_interleaved  # noqa: E402
from reference_learners import random_transitions  # noqa: E402

from uavsearch.agents import TRAJECTORY_ACTION_DIM, EnvSpec, make_stacked_learner  # noqa: E402
from uavsearch.runtime import keep_freed_memory  # noqa: E402
from uavsearch.train import RunConfig  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results"
ALGORITHMS = ("ma_sd3", "ma_td3", "ma_ddpg", "sd3_joint", "ma_sd3_tp")
GOAL_S = 3600  # issue 9: the quick reproduction within 60 minutes on 2 cores
SWEEP_STACK = 5  # seeds per point of the recipe reproduction = the sweeps' stack size


def _spec(algorithm: str) -> EnvSpec:
    if algorithm == "ma_sd3_tp":
        return EnvSpec(SPEC.n_agents, SPEC.obs_dim, SPEC.state_dim, TRAJECTORY_ACTION_DIM)
    return SPEC


def _stack(algorithm: str, seeds: int):
    """A stack of ``seeds`` seeds at the recipe reproduction's settings, 2000 stored rows each."""
    cfg = RunConfig.from_scale(algorithm, "quick", 0, recipe="v3", tuned=True).learner
    cfg = cfg.model_copy(update={"warmup_steps": 0, "buffer_size": 4_000})
    spec = _spec(algorithm)
    stack = make_stacked_learner(algorithm, spec, cfg, seeds=list(range(seeds)))
    rows = random_transitions(spec, 2_000, seed=0)
    stack.store(**{k: np.stack([v] * seeds) for k, v in rows.items()})
    return stack, cfg


def bench_sizes(algorithm: str, sizes: list[int], repeats: int) -> dict:
    steps, updates = {}, {}
    cfg = None
    for s in sizes:
        stack, cfg = _stack(algorithm, s)
        steps[s] = lambda stack=stack: stack.update_with(stack.draw_plan())
        updates[s] = max(3, 60 // s)
    times = time_interleaved(steps, updates, repeats)
    alone = times[sizes[0]]["cpu_median_ms"] / sizes[0]
    rows = [
        {
            "seeds": s,
            "cpu_median_ms": t["cpu_median_ms"],
            "cpu_min_ms": t["cpu_min_ms"],
            "per_seed_ms": t["cpu_median_ms"] / s,
            "ratio_vs_first": alone / (t["cpu_median_ms"] / s),
        }
        for s, t in times.items()
    ]
    assert cfg is not None
    return {
        "algorithm": algorithm,
        "hidden_sizes": list(cfg.hidden_sizes),
        "batch_size": cfg.batch_size,
        "softmax_samples": cfg.softmax_samples,
        "rows": rows,
    }


def bench_compile(algorithm: str, seeds: int, updates: int = 30) -> dict:
    """Eager vs ``torch.compile`` of one stacked update (optimiser steps and gather eager); the
    first call compiles into an empty cache folder (a cold start)."""
    os.environ["TORCHINDUCTOR_CACHE_DIR"] = tempfile.mkdtemp(prefix="bench-inductor-")
    stack, _ = _stack(algorithm, seeds)

    def cpu_ms(fn) -> float:
        for _ in range(3):
            fn()
        c = time.process_time()
        for _ in range(updates):
            fn()
        return (time.process_time() - c) / updates * 1e3

    eager = cpu_ms(lambda: stack.update_with(stack.draw_plan()))
    for opt in stack.optimizers.values():
        opt.step = torch._dynamo.disable(opt.step)
    stack.replay.gather = torch._dynamo.disable(stack.replay.gather)
    compiled = torch.compile(stack.update_with)
    t = time.perf_counter()
    compiled(stack.draw_plan())
    first = time.perf_counter() - t
    return {
        "algorithm": algorithm,
        "seeds": seeds,
        "eager_cpu_ms": eager,
        "compiled_cpu_ms": cpu_ms(lambda: compiled(stack.draw_plan())),
        "first_call_s": first,
    }


def to_markdown(results: dict) -> str:
    info = results["machine"]
    sizes = [r["seeds"] for r in results["runs"][0]["rows"]]
    lines = [
        "## Update cost against the stack size (`benchmarks/bench_stack_size.py`)",
        "",
        f"Machine: {info['cpu_count']} cores, torch {info['torch']} (1 thread), numpy "
        f"{info['numpy']}; 1-min load average {info['load_average_1min_at_start']:.1f} at the "
        f"start, {info['load_average_1min_at_end']:.1f} at the end. CPU ms of one stacked update "
        "of S seeds (median over "
        f"{results['repeats']} interleaved repeats), quick sizes, recipe v3 with the tuned "
        "settings (the recipe reproduction's learners), 2000 stored rows per seed. Per-seed = "
        f"stacked / S; x S={sizes[0]} = per-seed cost at S={sizes[0]} / per-seed cost.",
        "",
        "| algorithm | " + " | ".join(f"S={s} per-seed ms (x)" for s in sizes) + " |",
        "|---|" + "---:|" * len(sizes),
    ]
    gains = []
    for run in results["runs"]:
        cells = [f"{r['per_seed_ms']:.2f} ({r['ratio_vs_first']:.2f}x)" for r in run["rows"]]
        lines.append(f"| {run['algorithm']} | " + " | ".join(cells) + " |")
        by_s = {r["seeds"]: r["per_seed_ms"] for r in run["rows"]}
        if SWEEP_STACK in by_s:
            best = min(by_s, key=by_s.get)
            gains.append((run["algorithm"], best, 1 - by_s[best] / by_s[SWEEP_STACK]))
    if gains:
        lines += [
            "",
            f"Against the sweeps' stacks of S={SWEEP_STACK} (the seeds of one cell), the cheapest "
            "stack size saves on the update: "
            + "; ".join(f"{a} {100 * g:.0f} % (S={s})" for a, s, g in gains)
            + ". Stacks of several same-shape cells (issue 9 item 3's option) could save at most "
            "that much of a stack's time (all of it updates).",
        ]
        walls = results.get("reproduction_training_wall_s") or {}
        weighted = [(walls[a], g) for a, _, g in gains if a in walls]
        if weighted:
            total = sum(w for w, _ in weighted)
            bound = sum(w * g for w, g in weighted) / total
            text = (
                f"Weighted by each learner's training wall in the recipe reproduction "
                f"(`reproduce_goal.json`, {total / 3600:.1f} h of one core), that bounds the "
                f"saving on the reproduction's learner training at {100 * bound:.0f} %"
            )
            estimate = results.get("reproduction_dry_run_s")
            if estimate:  # training is nearly all of a reproduction
                best = estimate * (1 - bound)
                verdict = "within" if best <= GOAL_S else "still above"
                text += (
                    f": the dry run's {estimate / 60:.0f} min from an empty folder would become "
                    f"{best / 60:.0f} min at best, {verdict} the {GOAL_S // 60} min goal"
                )
            lines += ["", text + "."]
    for row in results.get("compile", []):
        lines += [
            "",
            f"`torch.compile` of one {row['algorithm']} update, S={row['seeds']} (the fused Adam "
            f"and the replay gather eager): {row['compiled_cpu_ms']:.1f} ms CPU against "
            f"{row['eager_cpu_ms']:.1f} ms eager ({row['eager_cpu_ms'] / row['compiled_cpu_ms']:.2f}x)"
            f", first call (compiling, cold cache) {row['first_call_s']:.0f} s.",
        ]
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[1, 2, 5, 10, 15, 20, 30])
    parser.add_argument("--algorithms", nargs="+", default=list(ALGORITHMS))
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument(
        "--compile", type=int, default=None, metavar="S", help="also time torch.compile at S"
    )
    parser.add_argument(
        "--report", action="store_true", help="rewrite the report from the saved JSON only"
    )
    args = parser.parse_args()
    keep_freed_memory()
    torch.set_num_threads(1)
    if args.report:  # the saved measurements, with the current reproduction goal
        results = json.loads((RESULTS / "update_stack_size.json").read_text())
        _write(_with_reproduction(results))
        return
    results = {"machine": machine_info(), "repeats": args.repeats, "runs": [], "compile": []}
    _with_reproduction(results)
    for algorithm in args.algorithms:
        run = bench_sizes(algorithm, args.sizes, args.repeats)
        print(
            algorithm, [(r["seeds"], round(r["per_seed_ms"], 2)) for r in run["rows"]], flush=True
        )
        results["runs"].append(run)
    if args.compile:
        for algorithm in ("ma_sd3", "ma_td3"):
            row = bench_compile(algorithm, args.compile)
            print(row, flush=True)
            results["compile"].append(row)
    results["machine"]["load_average_1min_at_end"] = os.getloadavg()[0]
    _write(results)


def _with_reproduction(results: dict) -> dict:
    """``results`` with each learner's training wall and the dry-run estimate of the recipe
    reproduction (``reproduce_goal.json``), which the report weighs the savings by."""
    goal = RESULTS / "reproduce_goal.json"
    if goal.is_file():
        data = json.loads(goal.read_text())
        results["reproduction_training_wall_s"] = {
            r["algorithm"]: r["training_wall_s"] for r in data["learners"]
        }
        results["reproduction_dry_run_s"] = data.get("dry_run_estimate_s")
    return results


def _write(results: dict) -> None:
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "update_stack_size.json").write_text(json.dumps(results, indent=2))
    (RESULTS / "update_stack_size.md").write_text(to_markdown(results))
    print(to_markdown(results))


if __name__ == "__main__":
    main()
