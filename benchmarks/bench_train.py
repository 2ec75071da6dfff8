"""Training-run benchmarks, one torch thread.

Default mode: seconds per training run at a scale (default ``quick``), one seed per algorithm.
Goal (C_train brief): at ``quick`` ~200 runs must fit in an hour on 2 cores, i.e. a learner run
should take ~15-30 s on one core (<= 36 s on average). Writes
``benchmarks/results/bench_train.md`` (Markdown section) and ``bench_train.json`` (raw numbers).

``--stacked``: issue 9's "10 seeds stacked >= 5x the env-steps/s (and updates/s) of 10
sequential single-seed runs of the same work", measured side by side in one run: the same
configs through ``train.run`` one after another and through one ``train.run_stack``; the rows
must be identical (checked). Writes ``train_stacked.json`` (key ``stacked_seeds_ratio``) and
``train_stacked.md``; ``--profile`` adds the stacked run's top functions (cProfile).

    python benchmarks/bench_train.py [--scale quick] [--algos ma_sd3,greedy,...] [--seed 0]
    python benchmarks/bench_train.py --stacked [--algos ma_sd3] [--seeds 10] [--episodes 120]
        [--threads 1[,2]] [--seq-threads 1] [--split 2] [--recipe v3 [--tuned]] [--repeats N]
        [--label L]

``--threads`` (a stack per entry) / ``--seq-threads`` set the torch threads of the stack and of
the sequential runs;
``--recipe``/``--tuned`` measure a learning recipe's workload (long episodes). Runs other than
the default write ``train_stacked_<threads>_<recipe>.{json,md}`` beside the default's files.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import math
import os
import platform
import pstats
import statistics
import time
from pathlib import Path

import numpy as np
import torch

from uavsearch import train
from uavsearch.provenance import git_revision
from uavsearch.runtime import keep_freed_memory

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
        "keep_freed_memory": keep_freed_memory(),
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


STACKED_GOAL = 5.0


def _updates(cfg: train.RunConfig, env_steps: int) -> int:
    """Learning updates a run of ``env_steps`` made: one update() per step, learning on every
    ``update_every``-th call once ``warmup_steps`` transitions are stored."""
    assert cfg.learner is not None
    calls = max(env_steps - cfg.learner.warmup_steps + 1, 0)
    return math.ceil(calls / cfg.learner.update_every)


def _same(a: list[dict], b: list[dict]) -> bool:
    def canon(rows: list[dict]) -> list[dict]:
        return [
            {
                k: ("nan" if isinstance(v, float) and math.isnan(v) else v)
                for k, v in r.items()
                if k != "wall_s"
            }
            for r in rows
        ]

    return canon(a) == canon(b)


def measure_stacked(
    algorithm: str,
    scale: str,
    seeds: int,
    episodes: int | None,
    profile: bool,
    *,
    threads: tuple[int, ...] = (1,),
    seq_threads: int = 1,
    recipe: str | None = None,
    tuned: bool = False,
    split: tuple[int, ...] = (),
) -> list[dict]:
    """Sequential runs once (``seq_threads`` torch threads), then the stack once per entry of
    ``threads``, then the seeds split into k stacks run at once in k processes (one thread
    each) per entry k of ``split``: one result each, all against the same sequential time."""
    cfgs = [
        train.RunConfig.from_scale(algorithm, scale, s, budget=episodes, recipe=recipe, tuned=tuned)
        for s in range(seeds)
    ]
    torch.set_num_threads(seq_threads)
    t0 = time.perf_counter()
    sequential = [train.run(c) for c in cfgs]
    seq_s = time.perf_counter() - t0
    out = []
    # (torch threads, processes): one stack per thread count, then each split of 1-thread stacks
    for n_threads, processes in (*((t, 1) for t in threads), *((1, k) for k in split)):
        profiler = cProfile.Profile() if profile and processes == 1 else None
        if processes > 1:
            stack, stack_s = run_split(cfgs, processes)
        else:
            torch.set_num_threads(n_threads)
            t0 = time.perf_counter()
            if profiler is not None:
                profiler.enable()
            stack = train.run_stack(cfgs)
            if profiler is not None:
                profiler.disable()
            stack_s = time.perf_counter() - t0
        steps = [r.episodes[-1]["env_steps"] for r in stack]
        updates = sum(_updates(c, n) for c, n in zip(cfgs, steps, strict=True))
        run = {
            "algorithm": algorithm,
            "scale": scale,
            "seeds": seeds,
            "episodes_per_seed": cfgs[0].budget,
            "recipe": recipe or "default",
            "tuned": tuned,
            "threads_stacked": n_threads,
            # the seeds split into this many stacks, one process (1 thread) each, run at once
            "processes": processes,
            "threads_sequential": seq_threads,
            "env_steps": sum(steps),
            "updates": updates,
            "sequential_s": seq_s,
            "stacked_s": stack_s,
            "sequential_env_steps_per_s": sum(steps) / seq_s,
            "stacked_env_steps_per_s": sum(steps) / stack_s,
            "sequential_updates_per_s": updates / seq_s,
            "stacked_updates_per_s": updates / stack_s,
            "stacked_seeds_ratio": seq_s / stack_s,
            "identical_rows": all(
                _same(a.episodes, b.episodes) for a, b in zip(sequential, stack, strict=True)
            ),
        }
        if profiler is not None:
            buf = io.StringIO()
            pstats.Stats(profiler, stream=buf).sort_stats("tottime").print_stats(25)
            run["profile_tottime_top25"] = buf.getvalue().splitlines()
        out.append(run)
    return out


def _run_part(cfgs: list[train.RunConfig]) -> list[train.RunResult]:
    """One process's share of a split stack (``--split``): one torch thread, one stack."""
    keep_freed_memory()
    torch.set_num_threads(1)
    return train.run_stack(cfgs)


def run_split(cfgs: list[train.RunConfig], processes: int) -> tuple[list[train.RunResult], float]:
    """The seeds split into ``processes`` stacks as a sweep splits them (``sweep.fill_workers``,
    seed rule), one spawned one-thread process each, all at once; wall seconds from the first
    start to the last finish, process start-up included. Results in ``cfgs`` order (the shares
    are consecutive)."""
    import multiprocessing

    from uavsearch.sweep import fill_workers

    shares = fill_workers([cfgs], processes)
    t0 = time.perf_counter()
    with multiprocessing.get_context("spawn").Pool(processes) as pool:
        done = pool.map(_run_part, shares)
    wall = time.perf_counter() - t0
    return [r for results in done for r in results], wall


def stacked_markdown(runs: list[dict], info: dict, tag: str = "train_stacked") -> str:
    flags = tag.removeprefix("train_stacked").replace("_", " ").strip()
    lines = [
        "## Stacked seeds vs sequential runs (benchmarks/bench_train.py --stacked"
        + (f"; {flags}" if flags else "")
        + ")",
        "",
        f"{_commit(info)}Machine: {info['cpu_count']} cores, torch {info['torch']}, "
        f"numpy {info['numpy']}, 1-min load average before/after "
        f"{_loads(info)} (the cores are shared, so both sides are slowed by other jobs). "
        "The same configs run one after another through "
        "`train.run` and together through one `train.run_stack`, side by side in one process; "
        "the rows were checked identical (column `same rows`). Work = env steps and learning "
        "updates summed over seeds. Goal (issue 9): ratio >= 5 for 10 seeds at quick sizes. "
        "threads seq / stacked: torch threads of the sequential runs and of the stack (with "
        "more than one thread the stack's reductions may run in another order, so its rows may "
        "differ in the last bits from the single-thread runs: column `same rows`).",
        "",
        "| algorithm | recipe | threads seq / stacked | seeds | episodes/seed | env steps "
        "| updates | sequential s | stacked s | steps/s seq | steps/s stacked | updates/s seq "
        "| updates/s stacked | ratio | same rows |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    repeated = any(r.get("repeat", 0) > 0 for r in runs)
    if repeated:  # which repeat a row is, first
        lines[-2] = "| repeat " + lines[-2]
        lines[-1] = "|---" + lines[-1]
    for r in runs:
        recipe = r.get("recipe", "default") + (" (tuned)" if r.get("tuned") else "")
        threads = f"{r.get('threads_sequential', 1)} / {r.get('threads_stacked', 1)}"
        if r.get("processes", 1) > 1:
            threads += f" ({r['processes']} stacks, a process each)"
        lines.append(
            (f"| {r.get('repeat', 0) + 1} " if repeated else "")
            + f"| {r['algorithm']} | {recipe} | {threads} | {r['seeds']} "
            f"| {r['episodes_per_seed']} | {r['env_steps']} "
            f"| {r['updates']} | {r['sequential_s']:.1f} | {r['stacked_s']:.1f} "
            f"| {r['sequential_env_steps_per_s']:.0f} | {r['stacked_env_steps_per_s']:.0f} "
            f"| {r['sequential_updates_per_s']:.0f} | {r['stacked_updates_per_s']:.0f} "
            f"| **{r['stacked_seeds_ratio']:.2f}x** | {r['identical_rows']} |"
        )
    if any(r.get("processes", 1) > 1 for r in runs):
        lines[2] += (
            " Rows with `K stacks, a process each`: the seeds split into K stacks of consecutive"
            " seeds, run at once in K spawned processes of one torch thread each, as a sweep's K"
            " concurrent trials run them (process start-up included; each seed's rows are still"
            " checked against its sequential run)."
        )
    worst = min(r["stacked_seeds_ratio"] for r in runs)
    verdict = "meets" if worst >= STACKED_GOAL else "MISSES"
    lines += ["", f"Smallest ratio {worst:.2f}x: {verdict} the >= {STACKED_GOAL:.0f}x goal."]
    if len(runs) > 1:
        best = max(runs, key=lambda r: r["stacked_seeds_ratio"])
        lines[-1] += f" Largest {best['stacked_seeds_ratio']:.2f}x ({best['algorithm']}, " + (
            f"{best['seeds']} seeds as {best['processes']} stacks in "
            f"{best['processes']} processes at once, 1 thread each)."
            if best.get("processes", 1) > 1
            else f"{best.get('threads_stacked', 1)} threads in the stack)."
        )
    by_algorithm = best_by_algorithm(runs)
    repeats = max(len(r["ratios"]) for r in by_algorithm.values())
    if len(by_algorithm) > 1 or repeats > 1:
        over = f"the median of {repeats} repeats" if repeats > 1 else "in this run"
        lines += [
            "",
            f"Per learner, its best way of stacking ({over}): "
            + "; ".join(
                f"{a} {r['stacked_seeds_ratio']:.2f}x"
                + (
                    f" ({', '.join(f'{x:.2f}' for x in r['ratios'])})"
                    if len(r["ratios"]) > 1
                    else ""
                )
                + f" {'reaches' if r['stacked_seeds_ratio'] >= STACKED_GOAL else 'below'} "
                f"{STACKED_GOAL:.0f}x"
                for a, r in by_algorithm.items()
            )
            + ".",
        ]
    return "\n".join(lines) + "\n"


def best_by_algorithm(runs: list[dict]) -> dict[str, dict]:
    """Each algorithm's best way of stacking (threads, processes), by its median ratio over
    the repeats (``--repeats``), in the order the algorithms ran: ``{"stacked_seeds_ratio":
    median, "ratios": [each repeat's], "threads_stacked", "processes"}``."""
    ratios: dict[tuple[str, int, int], list[float]] = {}
    for r in runs:
        key = (r["algorithm"], r.get("threads_stacked", 1), r.get("processes", 1))
        ratios.setdefault(key, []).append(r["stacked_seeds_ratio"])
    best: dict[str, dict] = {}
    for (a, threads, processes), values in ratios.items():
        row = {
            "stacked_seeds_ratio": statistics.median(values),
            "ratios": values,
            "threads_stacked": threads,
            "processes": processes,
        }
        if a not in best or row["stacked_seeds_ratio"] > best[a]["stacked_seeds_ratio"]:
            best[a] = row
    return best


def _commit(info: dict) -> str:
    """'Commit abc1234 (uncommitted changes). ' from ``info['git']``, '' when not recorded."""
    git = info.get("git") or {}
    if not git.get("revision"):
        return ""
    dirty = " (uncommitted changes" + (f": {git['note']}" if git.get("note") else "") + ")"
    return f"Commit {git['revision'][:7]}{dirty if git.get('dirty') else ''}. "


def _loads(info: dict) -> str:
    loads = info.get("load_average_1m_before_after")
    return "not recorded" if not loads else " / ".join(f"{x:.1f}" for x in loads)


def stacked_tag(args: argparse.Namespace) -> str:
    """Result file stem: ``train_stacked`` for the default measurement (1 thread, the learner
    preset's recipe), else with the threads and recipe that differ, so that runs sit side by
    side in ``benchmarks/results``."""
    parts = ["train_stacked"]
    if (args.threads, args.seq_threads) != ((1,), 1):
        parts.append(f"threads{args.seq_threads}-" + "+".join(map(str, args.threads)))
    if args.split:
        parts.append("split" + "+".join(map(str, args.split)))
    if args.recipe:
        parts.append(args.recipe + ("_tuned" if args.tuned else ""))
    if args.label:
        parts.append(args.label)
    return "_".join(parts)


def main_stacked(args: argparse.Namespace) -> None:
    runs = []
    load_before = os.getloadavg()
    # the code measured: results written into --out do not count as a change of it
    revision, dirty = git_revision(ignore=[args.out])
    rounds = [(rep, a) for rep in range(args.repeats) for a in args.algos.split(",")]
    for rep, algorithm in rounds:  # round-robin: the host's drift spreads over the learners
        measured = measure_stacked(
            algorithm,
            args.scale,
            args.seeds,
            args.episodes,
            args.profile,
            threads=args.threads,
            seq_threads=args.seq_threads,
            recipe=args.recipe,
            tuned=args.tuned,
            split=args.split,
        )
        for r in measured:
            r["repeat"] = rep
            print(
                f"{algorithm:10s} sequential {r['sequential_s']:7.1f} s  stacked "
                f"({r['threads_stacked']} threads, {r['processes']} process(es)) "
                f"{r['stacked_s']:7.1f} s  ratio "
                f"{r['stacked_seeds_ratio']:.2f}x  same rows {r['identical_rows']}",
                flush=True,
            )
            for line in r.get("profile_tottime_top25", [])[:45]:
                print(line)
        runs += measured
    info = machine()
    info["load_average_1m_before_after"] = [load_before[0], os.getloadavg()[0]]
    info["git"] = {"revision": revision, "dirty": dirty}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    payload = {
        "machine": info,
        "scale": args.scale,
        "runs": runs,
    }
    # the key the cost model reads is one process's stack (a trial has its own CPUs); the split
    # runs use several processes at once, so they get a key of their own
    one = [r["stacked_seeds_ratio"] for r in runs if r.get("processes", 1) == 1]
    split = [r["stacked_seeds_ratio"] for r in runs if r.get("processes", 1) > 1]
    if one:
        payload["stacked_seeds_ratio"] = min(one)
    if split:
        payload["split_stacked_seeds_ratio"] = max(split)
    payload["best_stacked_seeds_ratio_by_algorithm"] = {
        a: r["stacked_seeds_ratio"] for a, r in best_by_algorithm(runs).items()
    }
    tag = stacked_tag(args)
    (out / f"{tag}.json").write_text(json.dumps(payload, indent=2) + "\n")
    (out / f"{tag}.md").write_text(stacked_markdown(runs, info, tag))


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
    parser.add_argument("--stacked", action="store_true", help="stacked vs sequential seeds")
    parser.add_argument("--seeds", type=int, default=10, help="--stacked: seeds 0..N-1")
    parser.add_argument(
        "--episodes", type=int, default=120, help="--stacked: training episodes per seed"
    )
    parser.add_argument("--profile", action="store_true", help="--stacked: cProfile the stack")
    parser.add_argument(
        "--threads",
        type=lambda text: tuple(int(t) for t in text.split(",")),
        default=(1,),
        help="--stacked: torch threads of the stack, comma-separated (one stack each)",
    )
    parser.add_argument(
        "--seq-threads", type=int, default=1, help="--stacked: torch threads of the sequential runs"
    )
    parser.add_argument(
        "--split",
        type=lambda text: tuple(int(t) for t in text.split(",")),
        default=(),
        help="--stacked: also the seeds as K stacks in K processes at once (1 thread each), "
        "comma-separated K (e.g. 2: one stack per core)",
    )
    parser.add_argument("--recipe", default=None, help="--stacked: learning recipe (e.g. v3)")
    parser.add_argument(
        "--tuned", action="store_true", help="--stacked: with the committed tuned settings"
    )
    parser.add_argument(
        "--repeats",
        type=int,
        default=1,
        help="--stacked: measure every learner this many times, round-robin (medians reported)",
    )
    parser.add_argument(
        "--label",
        default="",
        help="--stacked: appended to the result files' stem (e.g. a repeat of the same options)",
    )
    args = parser.parse_args()
    if args.label and not args.label.replace("-", "").isalnum():
        parser.error(f"--label: letters, digits and '-' only, got {args.label!r}")
    if args.repeats < 1:
        parser.error(f"--repeats: must be >= 1, got {args.repeats}")
    if any(k < 1 or k > args.seeds for k in args.split):
        parser.error(f"--split: each K must be in 1..{args.seeds} (the seeds), got {args.split}")
    keep_freed_memory()  # as every training entry point does (uavsearch/runtime.py)
    if args.stacked:
        if args.algos == parser.get_default("algos"):
            args.algos = "ma_sd3"
        main_stacked(args)
        return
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
