"""Time of one learning update (= one env step) of ma_sd3 / ma_td3, batched vs per-agent loop,
and one seed alone (S = 1) vs S = 10 seeds stacked (``make_stacked_learner``).

4 pairs (obs 105, state 117, action 7 per agent) at the ``quick`` and ``paper`` network sizes.
The baseline is tests/reference_learners.py: one nn.Linear stack per agent and network, a
Python loop over agents, SD3's K samples in one 3-D critic pass per agent (as the official SD3
code does). FLOPs per update are counted analytically (2 per multiply-add; backward = 2x the
forward of a trained layer) and compared with a 2048x2048 fp32 matmul measured in the same run.

Stacked seeds: one update of S seeds is one forward/backward and one optimiser step for all of
them; "per-seed cost" = stacked time / S, "stacked_seeds_ratio" = alone time / per-seed cost
(how many times more seed-updates per second the stack does than S sequential single-seed runs).

Usage: python benchmarks/bench_update.py [--quick-only] [--threads 1 2] [--stack-seeds 10]
Writes benchmarks/results/update.md and benchmarks/results/update.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from reference_learners import random_transitions, reference_for  # noqa: E402

from uavsearch.agents import (  # noqa: E402
    EnvSpec,
    LearnerConfig,
    make_learner,
    make_stacked_learner,
)
from uavsearch.runtime import keep_freed_memory  # noqa: E402

SPEC = EnvSpec(n_agents=4, obs_dim=105, state_dim=117, action_dim=7)
RESULTS = ROOT / "benchmarks" / "results"


# ---------------------------------------------------------------- analytic FLOPs
def mlp_macs(sizes: tuple[int, ...]) -> int:
    return sum(a * b for a, b in zip(sizes[:-1], sizes[1:], strict=True))


def update_flops(algorithm: str, cfg: LearnerConfig, spec: EnvSpec, batched: bool) -> float:
    """Multiply-add FLOPs (x2) of one learning update, as the implementation computes it."""
    n, o, ds, a = spec.n_agents, spec.obs_dim, spec.state_dim, spec.action_dim
    h, bm, s = cfg.hidden_sizes, cfg.batch_size, cfg.softmax_samples
    actor = mlp_macs((o, *h, a))
    critic_in = ds + n * a
    critic = mlp_macs((critic_in, *h, 1))
    critic_rest = mlp_macs((*h, 1))  # layers after the first
    train_critic = 3 * critic  # forward + backward (input and weight grads)
    # actor step: actor forward + backward, critic forward + input-grad backward; the batched
    # learner's split first layer runs the backward only along the own-action path
    train_actor = 3 * actor + (critic + critic_rest + a * h[0] if batched else 2 * critic)
    if algorithm == "ma_sd3":
        per_half = n * n * bm * actor  # every agent's target actor on every agent's batch
        if batched:  # first layer split: context once per row, own action once per sample
            per_half += 2 * n * (bm * critic_in * h[0] + bm * s * (a * h[0] + critic_rest))
        else:
            per_half += 2 * n * bm * s * critic
        per_half += n * bm * (train_critic + train_actor)
        macs = 2 * per_half
    elif algorithm == "ma_td3":  # actor step every 2nd update: amortised 1/2
        macs = n * n * bm * actor + 2 * n * bm * critic + 2 * n * bm * train_critic
        macs += n * bm * train_actor / cfg.policy_delay
    else:
        raise ValueError(algorithm)
    return 2.0 * macs


# ---------------------------------------------------------------- timing
def matmul_peak_gflops(size: int = 2048, repeats: int = 5) -> float:
    x = torch.randn(size, size)
    x @ x
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        x @ x
        best = min(best, time.perf_counter() - t)
    return 2 * size**3 / best / 1e9


def time_interleaved(
    steps: dict, updates: dict, repeats: int, sync=lambda: None
) -> dict[str, dict[str, float]]:
    """ms per update of each step function, wall and process CPU time (min / median over
    repeats); blocks alternate so both see the same machine load. ``sync`` runs before and
    after each block (a GPU's synchronisation: bench_gpu.py)."""
    for step in steps.values():
        for _ in range(3):
            step()
    wall: dict[str, list[float]] = {name: [] for name in steps}
    cpu: dict[str, list[float]] = {name: [] for name in steps}
    for _ in range(repeats):
        for name, step in steps.items():
            sync()
            t, c = time.perf_counter(), time.process_time()
            for _ in range(updates[name]):
                step()
            sync()
            wall[name].append((time.perf_counter() - t) / updates[name] * 1e3)
            cpu[name].append((time.process_time() - c) / updates[name] * 1e3)
    return {
        name: {
            "min_ms": min(wall[name]),
            "median_ms": statistics.median(wall[name]),
            "cpu_min_ms": min(cpu[name]),
            "cpu_median_ms": statistics.median(cpu[name]),
        }
        for name in steps
    }


def bench_one(algorithm: str, scale: str, updates: int, repeats: int) -> dict:
    cfg = LearnerConfig.from_scale(scale, warmup_steps=0, buffer_size=4_000)
    learner = make_learner(algorithm, SPEC, cfg, seed=0)
    learner.store(**random_transitions(SPEC, 2_000, seed=0))
    reference = reference_for(learner, loop_samples=False)
    times = time_interleaved(
        {
            "batched": lambda: learner.update_with(learner.draw_plan()),
            "reference": lambda: reference.update(learner.draw_plan()),
        },
        {"batched": updates, "reference": max(2, updates // 2)},
        repeats,
    )
    batched, plain = times["batched"], times["reference"]
    sample_loop = None
    if algorithm == "ma_sd3" and scale == "quick":  # context: a reference that also loops over K
        looping = reference_for(learner, loop_samples=True)
        sample_loop = time_interleaved(
            {"loop": lambda: looping.update(learner.draw_plan())},
            {"loop": max(2, updates // 4)},
            repeats,
        )["loop"]
    key = "cpu_min_ms" if torch.get_num_threads() == 1 else "min_ms"
    flops_b = update_flops(algorithm, cfg, SPEC, batched=True)
    flops_r = update_flops(algorithm, cfg, SPEC, batched=False)
    return {
        "algorithm": algorithm,
        "scale": scale,
        "hidden_sizes": list(cfg.hidden_sizes),
        "batch_size": cfg.batch_size,
        "softmax_samples": cfg.softmax_samples,
        "batched_ms": batched,
        "reference_ms": plain,
        "reference_sample_loop_ms": sample_loop,
        "speedup_median": plain["median_ms"] / batched["median_ms"],
        "speedup_cpu_median": plain["cpu_median_ms"] / batched["cpu_median_ms"],
        "batched_gflop": flops_b / 1e9,
        "reference_gflop": flops_r / 1e9,
        "batched_gflops_per_s": flops_b / (batched[key] * 1e-3) / 1e9,
        "reference_gflops_per_s": flops_r / (plain[key] * 1e-3) / 1e9,
    }


def bench_stacked(algorithm: str, scale: str, seeds: int, updates: int, repeats: int) -> dict:
    """ms per update: one seed alone vs ``seeds`` seeds stacked (same sizes, same data size)."""
    cfg = LearnerConfig.from_scale(scale, warmup_steps=0, buffer_size=4_000)
    alone = make_learner(algorithm, SPEC, cfg, seed=0)
    alone.store(**random_transitions(SPEC, 2_000, seed=0))
    stack = make_stacked_learner(algorithm, SPEC, cfg, seeds=list(range(seeds)))
    t = random_transitions(SPEC, 2_000, seed=0)
    stack.store(**{k: np.stack([v] * seeds) for k, v in t.items()})
    times = time_interleaved(
        {
            "alone": lambda: alone.update_with(alone.draw_plan()),
            "stacked": lambda: stack.update_with(stack.draw_plan()),
        },
        {"alone": updates, "stacked": max(2, updates // seeds)},
        repeats,
    )
    key = "cpu_median_ms" if torch.get_num_threads() == 1 else "median_ms"
    per_seed = times["stacked"][key] / seeds
    return {
        "algorithm": algorithm,
        "scale": scale,
        "seeds": seeds,
        "alone_ms": times["alone"],
        "stacked_ms": times["stacked"],
        "per_seed_ms": per_seed,
        "stacked_seeds_ratio": times["alone"][key] / per_seed,
        "timing_key": key,
    }


def machine_info() -> dict:
    return {
        "cpu_count": os.cpu_count(),
        "processor": platform.processor() or platform.machine(),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "numpy": np.__version__,
        "load_average_1min_at_start": os.getloadavg()[0],
        "keep_freed_memory": keep_freed_memory(),
    }


def to_markdown(results: dict) -> str:
    info = results["machine"]
    lines = [
        "## Learner update cost (`benchmarks/bench_update.py`)",
        "",
        "One learning update = one env step after warm-up; 4 pairs (obs 105, state 117, action 7). "
        f"Machine: {info['cpu_count']} cores ({info['processor']}), torch {info['torch']}, "
        f"numpy {info['numpy']}, Python {info['python']}. The machine is shared with the team: the "
        f"1-min load average was {info['load_average_1min_at_start']:.1f} at the start and "
        f"{info.get('load_average_1min_at_end', float('nan')):.1f} at the end, so wall times are "
        "inflated and noisy; with 1 thread the process CPU time is the better estimate of the "
        f"uncontended cost. min / median over {results['repeats']} interleaved repeats. Baseline: "
        "the per-agent reference of `tests/reference_learners.py` (nn.Linear per agent and "
        "network, a Python loop over agents, K samples in one 3-D critic pass per agent as in the "
        "official SD3 code), fed the same minibatch indices and noise. GFLOP/s = analytic FLOPs / "
        "min CPU time (1 thread) or min wall time (2 threads).",
        "",
        "| threads | algorithm | scale | hidden | batch | K | batched wall ms (min / med) | "
        "batched CPU ms (min / med) | per-agent wall ms (min / med) | per-agent CPU ms (min / med) "
        "| speed-up wall / CPU (med) | GFLOP per update | batched GFLOP/s | matmul peak GFLOP/s |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for run in results["runs"]:
        for r in run["rows"]:
            b, p = r["batched_ms"], r["reference_ms"]
            lines.append(
                f"| {run['threads']} | {r['algorithm']} | {r['scale']} | "
                f"{'-'.join(map(str, r['hidden_sizes']))} | {r['batch_size']} | "
                f"{r['softmax_samples'] if r['algorithm'] == 'ma_sd3' else '-'} | "
                f"{b['min_ms']:.2f} / {b['median_ms']:.2f} | "
                f"{b['cpu_min_ms']:.2f} / {b['cpu_median_ms']:.2f} | "
                f"{p['min_ms']:.2f} / {p['median_ms']:.2f} | "
                f"{p['cpu_min_ms']:.2f} / {p['cpu_median_ms']:.2f} | "
                f"{r['speedup_median']:.1f}x / {r['speedup_cpu_median']:.1f}x | "
                f"{r['batched_gflop']:.3f} | {r['batched_gflops_per_s']:.1f} | "
                f"{run['matmul_peak_gflops']:.0f} |"
            )
    quick = [
        r
        for run in results["runs"]
        if run["threads"] == 1
        for r in run["rows"]
        if r["scale"] == "quick"
    ]
    for run in results["runs"]:
        for r in run["rows"]:
            if r.get("reference_sample_loop_ms"):
                loop = r["reference_sample_loop_ms"]
                lines += [
                    "",
                    f"For context ({run['threads']} thread(s), ma_sd3 quick): a per-agent reference "
                    f"that also loops over the K={r['softmax_samples']} samples costs "
                    f"{loop['cpu_median_ms']:.1f} ms CPU per update (median), "
                    f"{loop['cpu_median_ms'] / r['batched_ms']['cpu_median_ms']:.1f}x the batched "
                    "learner; the goal below is judged against the stronger one-pass baseline.",
                ]
    stacked = [(run, r) for run in results["runs"] for r in run.get("stacked_rows", [])]
    if stacked:
        lines += [
            "",
            "### Seeds stacked (`make_stacked_learner`) vs one seed alone",
            "",
            "One update of S seeds is one forward/backward and one optimiser step for all of "
            "them (bit-for-bit the same numbers per seed as alone, tests/test_agents_stack.py). "
            "Per-seed cost = stacked / S; ratio = alone / per-seed cost = seed-updates per second "
            "of the stack over S sequential single-seed runs (median; CPU time with 1 thread).",
            "",
            "| threads | algorithm | scale | S | alone ms (min / med) | stacked ms (min / med) "
            "| per-seed ms | stacked_seeds_ratio | GFLOP/s alone / stacked | ceiling |",
            "|---|---|---|---|---|---|---|---|---|---|",
        ]
        ceilings = []
        stacked_rates: list[float] = []
        peak_quick = 0.0
        for run, r in stacked:
            k = "cpu_" if r["timing_key"].startswith("cpu") else ""
            al, st = r["alone_ms"], r["stacked_ms"]
            same = [
                x
                for x in run.get("rows", [])
                if (x["algorithm"], x["scale"]) == (r["algorithm"], r["scale"])
            ]
            rates = "-"
            ceiling = "-"
            peak = run.get("matmul_peak_gflops")
            if same and peak:
                gflop = same[0]["batched_gflop"]
                alone = gflop / (al[k + "min_ms"] / 1e3)
                together = r["seeds"] * gflop / (st[k + "min_ms"] / 1e3)
                rates = f"{alone:.1f} / {together:.1f}"
                ceiling = f"{peak / alone:.1f}x"
                ceilings.append((r, peak / alone))
                if r["scale"] == "quick":
                    stacked_rates.append(together)
                    peak_quick = peak
            lines.append(
                f"| {run['threads']} | {r['algorithm']} | {r['scale']} | {r['seeds']} | "
                f"{al[k + 'min_ms']:.2f} / {al[k + 'median_ms']:.2f} | "
                f"{st[k + 'min_ms']:.2f} / {st[k + 'median_ms']:.2f} | "
                f"{r['per_seed_ms']:.2f} | {r['stacked_seeds_ratio']:.1f}x | {rates} | {ceiling} |"
            )
        quick_ceilings = [(r, c) for r, c in ceilings if r["scale"] == "quick"]
        if quick_ceilings:
            best = max(c for _, c in quick_ceilings)
            stacked_best = max(stacked_rates)
            lines += [
                "",
                "GFLOP/s = analytic FLOPs of one update (`update_flops`) x seeds / min CPU time. "
                "ceiling = matmul peak GFLOP/s of this CPU / GFLOP/s of one seed alone: the "
                "largest speed-up any stacking of the same FLOPs can give here, even at peak "
                "efficiency ("
                + "; ".join(f"{r['algorithm']} quick: {c:.1f}x" for r, c in quick_ceilings)
                + f"). One quick seed's update runs at 1/{best:.1f} of peak or better, so on "
                f"this CPU stacked seeds cannot speed the updates up by more than {best:.1f}x"
                + (
                    ": the issue's 5x goal needs fewer FLOPs per update or a GPU."
                    if best < 5
                    else f". The stack reaches {stacked_best:.1f} GFLOP/s, "
                    f"{100 * stacked_best / peak_quick:.0f} % of the peak: its small batched "
                    "matmuls (64-wide layers) and elementwise ops run below the large-matmul peak."
                ),
            ]
    lines += ["", "Goals (1 thread, quick sizes, CPU time):"]
    for r in quick:
        ok = "met" if r["speedup_cpu_median"] >= 3 else "MISSED"
        lines.append(
            f"- {r['algorithm']}: batched vs per-agent loop {r['speedup_cpu_median']:.1f}x "
            f"(goal >= 3x: {ok}); {r['batched_ms']['cpu_median_ms']:.1f} ms CPU per update (median)."
        )
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--quick-only", action="store_true", help="skip the paper sizes")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--stack-seeds", type=int, default=10, help="S of the stacked rows")
    parser.add_argument("--no-reference", action="store_true", help="only the stacked rows")
    args = parser.parse_args()
    keep_freed_memory()  # as every training entry point does (uavsearch/runtime.py)
    results = {
        "machine": machine_info(),
        "repeats": args.repeats,
        "spec": SPEC.to_dict(),
        "runs": [],
    }
    scales = [("quick", 40)] + ([] if args.quick_only else [("paper", 4)])
    for threads in args.threads:
        torch.set_num_threads(threads)
        run = {
            "threads": threads,
            "matmul_peak_gflops": matmul_peak_gflops(),
            "rows": [],
            "stacked_rows": [],
        }
        for scale, updates in scales:
            for algorithm in ("ma_sd3", "ma_td3"):
                if not args.no_reference:
                    row = bench_one(algorithm, scale, updates, args.repeats)
                    print(
                        f"threads={threads} {algorithm} {scale}: batched {row['batched_ms']}, "
                        f"reference {row['reference_ms']}, x{row['speedup_cpu_median']:.1f} (CPU)",
                        flush=True,
                    )
                    run["rows"].append(row)
                stacked_updates = updates if scale == "quick" else 2
                srow = bench_stacked(
                    algorithm, scale, args.stack_seeds, stacked_updates, args.repeats
                )
                print(
                    f"threads={threads} {algorithm} {scale}: alone {srow['alone_ms']}, "
                    f"stacked S={args.stack_seeds} {srow['stacked_ms']}, "
                    f"ratio x{srow['stacked_seeds_ratio']:.1f}",
                    flush=True,
                )
                run["stacked_rows"].append(srow)
        results["runs"].append(run)
    results["machine"]["load_average_1min_at_end"] = os.getloadavg()[0]
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "update.json").write_text(json.dumps(results, indent=2))
    (RESULTS / "update.md").write_text(to_markdown(results))
    print(to_markdown(results))


if __name__ == "__main__":
    main()
