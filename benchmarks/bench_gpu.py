"""Per-update cost on a device (a GPU when one is lent): one seed alone vs S seeds stacked, at
the quick and paper network sizes, and how far a seed's parameters drift between the stack and
alone on that device (issue 9 items 2 and 4).

Timing: wall time per update with the device synchronised at the ends of each block (min /
median over interleaved blocks). Deviation: a stack of ``--deviation-seeds`` seeds and the same
seeds alone, each fed the same transitions, ``--deviation-updates`` updates each; the largest
absolute difference of any network parameter (0.0 = bit-identical, as on CPU with one thread).

Usage: python benchmarks/bench_gpu.py --device cuda [--quick-only] [--seeds 10] [--repeats 3]
Writes benchmarks/results/update_<device>.{json,md}; ``uavsearch sweep --dry-run`` reads the
``rows`` of update_cuda.json as the GPU's per-update cost (uavsearch/cost.py).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
from pathlib import Path
from typing import Any

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_update import RESULTS, SPEC, time_interleaved  # noqa: E402  (same sizes; puts the repo on sys.path)
from reference_learners import random_transitions  # noqa: E402

from uavsearch.agents import (  # noqa: E402
    LearnerConfig,
    make_learner,
    make_stacked_learner,
    resolve_device,  # noqa: E402
)


def _sync(device: torch.device):
    """The device's synchronisation (nothing on CPU), for ``time_interleaved``."""
    if device.type == "cuda":
        return lambda: torch.cuda.synchronize(device)
    return lambda: None


def _filled(learner: Any, seeds: int | None) -> Any:
    t = random_transitions(SPEC, 2_000, seed=0)
    learner.store(**(t if seeds is None else {k: np.stack([v] * seeds) for k, v in t.items()}))
    return learner


def bench(algorithm: str, scale: str, seeds: int, updates: int, repeats: int, device) -> dict:
    cfg = LearnerConfig.from_scale(scale, warmup_steps=0, buffer_size=4_000)
    alone = _filled(make_learner(algorithm, SPEC, cfg, seed=0, device=device.type), None)
    stack = _filled(
        make_stacked_learner(algorithm, SPEC, cfg, seeds=list(range(seeds)), device=device.type),
        seeds,
    )
    times = time_interleaved(
        {
            "alone": lambda: alone.update_with(alone.draw_plan()),
            "stacked": lambda: stack.update_with(stack.draw_plan()),
        },
        {"alone": updates, "stacked": max(2, updates // seeds)},
        repeats,
        _sync(device),
    )
    # wall time only: process CPU time says nothing about a GPU (cost.py prefers a CPU key)
    times = {n: {k: t[k] for k in ("min_ms", "median_ms")} for n, t in times.items()}
    per_seed = times["stacked"]["median_ms"] / seeds
    return {
        "algorithm": algorithm,
        "scale": scale,
        "device": device.type,
        "seeds": seeds,
        "batched_ms": times["alone"],  # one seed, batched over agents (cost.py's name)
        "alone_ms": times["alone"],
        "stacked_ms": times["stacked"],
        "per_seed_ms": per_seed,
        "stacked_seeds_ratio": times["alone"]["median_ms"] / per_seed,
    }


def _max_abs(a: Any, b: Any) -> float:
    if isinstance(a, torch.Tensor):
        return float((a.double() - b.double()).abs().max()) if a.numel() else 0.0
    if isinstance(a, dict):
        return max((_max_abs(a[k], b[k]) for k in a), default=0.0)
    return 0.0


def deviation(algorithm: str, scale: str, seeds: int, updates: int, device) -> float:
    """Largest |parameter difference| between seed s in a stack and seed s alone."""
    cfg = LearnerConfig.from_scale(scale, warmup_steps=0, buffer_size=4_000)
    stack = _filled(
        make_stacked_learner(algorithm, SPEC, cfg, seeds=list(range(seeds)), device=device.type),
        seeds,
    )
    alone = [
        _filled(make_learner(algorithm, SPEC, cfg, seed=s, device=device.type), None)
        for s in range(seeds)
    ]
    for _ in range(updates):
        stack.update()
        for learner in alone:
            learner.update()
    return max(
        _max_abs(stack.seed_state_dict(i)["networks"], alone[i].state_dict()["networks"])
        for i in range(seeds)
    )


def markdown(results: dict) -> str:
    info = results["machine"]
    lines = [
        f"## Learner update cost on `{results['device']}` (`benchmarks/bench_gpu.py`)",
        "",
        f"Device: {info['device_name']}; torch {info['torch']}. Wall ms per update, the device "
        f"synchronised around each block (min / median over {results['repeats']} blocks). "
        "Stack-vs-alone deviation: the largest |parameter difference| of a seed after "
        f"{results['deviation_updates']} updates in a stack of {results['deviation_seeds']} and "
        "alone (0 = bit-identical).",
        "",
        "| algorithm | scale | S | alone ms (min / med) | stacked ms (min / med) | per-seed ms "
        "| stacked_seeds_ratio | max stack-vs-alone deviation |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in results["runs"][0]["stacked_rows"]:
        a, s = r["alone_ms"], r["stacked_ms"]
        lines.append(
            f"| {r['algorithm']} | {r['scale']} | {r['seeds']} | {a['min_ms']:.2f} / "
            f"{a['median_ms']:.2f} | {s['min_ms']:.2f} / {s['median_ms']:.2f} | "
            f"{r['per_seed_ms']:.2f} | {r['stacked_seeds_ratio']:.1f}x | "
            f"{r['max_stack_deviation']:.3g} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cuda", help="cuda (default), cpu or auto")
    parser.add_argument("--quick-only", action="store_true", help="skip the paper sizes")
    parser.add_argument("--algos", nargs="+", default=["ma_sd3", "ma_td3"])
    parser.add_argument("--seeds", type=int, default=10, help="S of the stacked rows")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--deviation-seeds", type=int, default=3)
    parser.add_argument("--deviation-updates", type=int, default=20)
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    device = resolve_device(args.device)
    torch.set_num_threads(1)
    name = (
        torch.cuda.get_device_name(device)
        if device.type == "cuda"
        else platform.processor() or platform.machine()
    )
    results: dict[str, Any] = {
        "device": device.type,
        "machine": {"device_name": name, "torch": torch.__version__, "cpu_count": os.cpu_count()},
        "repeats": args.repeats,
        "deviation_seeds": args.deviation_seeds,
        "deviation_updates": args.deviation_updates,
        "runs": [{"threads": 1, "rows": [], "stacked_rows": []}],
    }
    run = results["runs"][0]
    scales = [("quick", 40)] + ([] if args.quick_only else [("paper", 10)])
    args.out.mkdir(parents=True, exist_ok=True)
    for scale, updates in scales:
        for algorithm in args.algos:
            row = bench(algorithm, scale, args.seeds, updates, args.repeats, device)
            row["max_stack_deviation"] = deviation(
                algorithm, scale, args.deviation_seeds, args.deviation_updates, device
            )
            print(
                f"{device.type} {algorithm} {scale}: alone {row['alone_ms']['median_ms']:.2f} ms, "
                f"stacked S={args.seeds} {row['stacked_ms']['median_ms']:.2f} ms "
                f"(x{row['stacked_seeds_ratio']:.1f}), deviation {row['max_stack_deviation']:.3g}",
                flush=True,
            )
            # rows: one seed's cost as uavsearch/cost.py reads it; stacked_rows: everything
            keys = ("algorithm", "scale", "device", "batched_ms")
            run["rows"].append({k: row[k] for k in keys})
            run["stacked_rows"].append(row)
            # after every row: a run stopped at its time limit keeps what it measured
            (args.out / f"update_{device.type}.json").write_text(json.dumps(results, indent=2))
            (args.out / f"update_{device.type}.md").write_text(markdown(results))
    return results


if __name__ == "__main__":
    main()
