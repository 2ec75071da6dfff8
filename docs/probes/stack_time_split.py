"""Where the time of one seed alone and of a stack of seeds goes (issue 9's stacked-seeds goal).

Trains the bench workload of ``benchmarks/bench_train.py --stacked --recipe v3 --tuned``
(ma_sd3, quick, recipe v3 with the tuned settings, 85 episodes per seed) once for seed 0 alone
and once as one stack of seeds 0..S-1, each under cProfile with one torch thread, and prints per
run: the wall time, its split into learning updates, env steps, acting, storing and
evaluation (cumulative profile times; cProfile inflates them, the shares are what to read),
the cost per seed-update and per seed-step outside the updates, and how many seeds learned in
each stacked update call (seeds finish their episode budget at different env steps, so the
stack's last calls hold fewer seeds). A share of a one-seed run that stacking cannot shrink
bounds the ratio: with the non-update work made free, the stack still takes its updates.

    python docs/probes/stack_time_split.py [--seeds 10] [--episodes 85]
"""

from __future__ import annotations

import argparse
import collections
import cProfile
import pstats
import time

import numpy as np
import torch

from uavsearch import train
from uavsearch.agents import base

PARTS = {  # part -> (file suffix, function) whose cumulative time it is
    "updates": ("docs/probes/stack_time_split.py", "counting"),  # the learner's update, counted
    "env steps": ("env/core.py", "step"),
    "acting": ("uavsearch/stacked.py", "_act_train"),
    "storing": ("agents/base.py", "store"),
    "evaluation": ("uavsearch/stacked.py", "_evaluate"),
}


def profiled(cfgs: list[train.RunConfig]) -> tuple[float, dict[str, float], int]:
    """(wall s, cumulative s per part, env steps) of ``run_stack(cfgs)`` under cProfile."""
    profile = cProfile.Profile()
    t0 = time.perf_counter()
    profile.enable()
    out = train.run_stack(cfgs)
    profile.disable()
    wall = time.perf_counter() - t0
    table = pstats.Stats(profile).stats  # type: ignore[attr-defined]
    parts = dict.fromkeys(PARTS, 0.0)
    for (path, _, name), (_, _, _, cumulative, _) in table.items():
        for part, (suffix, function) in PARTS.items():
            if name == function and path.endswith(suffix):
                parts[part] += cumulative
    return wall, parts, sum(r.episodes[-1]["env_steps"] for r in out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--episodes", type=int, default=85)
    args = parser.parse_args()
    torch.set_num_threads(1)
    seeds_per_call: collections.Counter[int] = collections.Counter()
    update = base.StackedLearner.update

    def counting(self, seed_mask=None):  # the learner's own rule, counted
        learning = self.advance(seed_mask)
        if not learning.any():
            return [{} for _ in range(self.n_seeds)]
        seeds_per_call[int(np.sum(learning))] += 1
        with base.flush_denormals():
            return self.update_with(self.draw_plan(learning), learning)

    cfgs = [
        train.RunConfig.from_scale(
            "ma_sd3", "quick", s, budget=args.episodes, recipe="v3", tuned=True
        )
        for s in range(args.seeds)
    ]
    base.StackedLearner.update = counting  # type: ignore[method-assign]
    try:
        runs = {}
        for label, stack in (("seed 0 alone", cfgs[:1]), (f"{args.seeds} seeds stacked", cfgs)):
            seeds_per_call.clear()
            wall, parts, steps = profiled(stack)
            runs[label] = (wall, parts, steps, sum(k * n for k, n in seeds_per_call.items()))
            calls = dict(sorted(seeds_per_call.items()))
            print(f"{label}: {wall:.1f} s wall, {steps} env steps, update calls by seeds {calls}")
            for part, seconds in parts.items():
                print(f"  {part:10s} {seconds:7.1f} s  {100 * seconds / wall:5.1f} %")
    finally:
        base.StackedLearner.update = update  # type: ignore[method-assign]
    (wall1, parts1, steps1, updates1), (wall_s, parts_s, steps_s, updates_s) = runs.values()
    alone_update = parts1["updates"] / updates1
    stacked_update = parts_s["updates"] / updates_s
    alone_rest = (wall1 - parts1["updates"]) / steps1
    stacked_rest = (wall_s - parts_s["updates"]) / steps_s
    print(
        f"per seed-update: {1e3 * alone_update:.1f} ms alone, {1e3 * stacked_update:.1f} ms "
        f"stacked ({alone_update / stacked_update:.2f}x)"
    )
    print(
        f"per seed-step outside the updates: {1e3 * alone_rest:.2f} ms alone, "
        f"{1e3 * stacked_rest:.2f} ms stacked ({alone_rest / stacked_rest:.2f}x)"
    )
    sequential = wall1 * args.seeds  # seed 0 standing in for each of the sequential runs
    print(
        f"ratio (seed 0 x {args.seeds} / stack): {sequential / wall_s:.2f}x; with everything "
        f"but the updates free in the stack: {sequential / parts_s['updates']:.2f}x at most"
    )


if __name__ == "__main__":
    main()
