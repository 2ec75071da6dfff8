"""Environment throughput: our PettingZoo env (B = 1) and batched core (B = 256) vs MPE.

Measured in one process, interleaved in rounds so that machine load hits every candidate alike:
- MPE ``simple_spread_v3`` from ``mpe2`` (N = 4 agents, continuous actions, default 25-cycle
  episodes), random actions;
- our ``parallel_env()`` (paper preset, 4 pairs), with uniform random proxies and with replayed
  greedy-baseline proxies (realistic offloading, ~50-slot episodes);
- the numpy core ``BatchedSearchEnv`` at B = 1 (the reference path the fast path replaces);
- the batched core at B = 256, env-steps/s = B * steps/s (and, separately, only the episodes
  still running).
Resets are included in every timing. Goals (issues): parallel env >= 5x MPE env-steps/s with
greedy proxies and with uniform random proxies (whose episodes end after ~3 slots, so resets
weigh), batched B = 256 >= 100x; a reset costs no more than about two steps (measured
separately: microseconds per reset and per step of the PettingZoo env, the fast path and the
batched core). Writes ``benchmarks/results/env.md`` and ``env.json``.

    python benchmarks/bench_env.py [--rounds 5] [--steps 1500]
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import os
import platform
import pstats
import statistics
import time
from pathlib import Path

import numpy as np
import torch

from uavsearch.baselines import make_policy
from uavsearch.config import ScenarioConfig
from uavsearch.env import BatchedSearchEnv, parallel_env

RESULTS = Path(__file__).resolve().parent / "results"
GOAL_PARALLEL, GOAL_BATCHED = 5.0, 100.0
BATCH = 256


def greedy_episodes(cfg: ScenarioConfig, batch: int, first_seed: int = 0) -> np.ndarray:
    """[T, B, K, 7] greedy-baseline proxies of B episodes (seeds first_seed..); replaying them
    after ``reset`` with the same seeds reproduces those episodes exactly."""
    env = BatchedSearchEnv(cfg, batch)
    seeds = list(range(first_seed, first_seed + batch))
    policy = make_policy("greedy", env, 0)
    env.reset(seeds)
    policy.reset(seeds)
    actions = []
    while not env.done.all():
        actions.append(policy.act(env))
        env.step(actions[-1])
    return np.asarray(actions)


def time_parallel(env, episodes: list[tuple[int, list[dict]]], steps: int) -> float:
    """Env-steps per second of a PettingZoo parallel env replaying seeded episodes (resets
    included)."""
    done = 0
    t0 = time.perf_counter()
    while done < steps:
        for seed, actions in episodes:
            env.reset(seed=seed)
            for a in actions:
                if not env.agents:
                    break
                env.step(a)
                done += 1
            if done >= steps:
                break
    return done / (time.perf_counter() - t0)


def time_batched(env: BatchedSearchEnv, actions: np.ndarray, calls: int) -> tuple[float, float]:
    """(B * steps/s, running-episode env-steps/s) of the batched core replaying ``actions``
    [T, B, K, 7] from ``reset(0..B-1)``, resets included."""
    seeds = list(range(env.batch_size))
    active = 0
    made = 0
    t0 = time.perf_counter()
    while made < calls:
        env.reset(seeds)
        for a in actions:
            if env.done.all() or made >= calls:
                break
            active += int((~env.done).sum())
            env.step(a)
            made += 1
    wall = time.perf_counter() - t0
    return env.batch_size * made / wall, active / wall


def profile_parallel(env, episodes: list[tuple[int, list[dict]]], steps: int = 1000) -> str:
    """Top entries of a cProfile of the parallel env's step."""
    prof = cProfile.Profile()
    prof.enable()
    time_parallel(env, episodes, steps)
    prof.disable()
    out = io.StringIO()
    pstats.Stats(prof, stream=out).sort_stats("tottime").print_stats(6)
    lines = [ln for ln in out.getvalue().splitlines() if ln.strip()]
    start = next(i for i, ln in enumerate(lines) if ln.lstrip().startswith("ncalls"))
    return "\n".join(lines[start : start + 7])


def step_costs(cfg: ScenarioConfig, actions: np.ndarray) -> dict[str, float]:
    """Microseconds per batched step (all episodes running) by batch size and jammer mode."""
    out = {}
    for batch, mode in ((16, "greedy"), (64, "greedy"), (256, "greedy"), (256, "static")):
        env = BatchedSearchEnv(cfg.model_copy(update={"jammer": mode}), batch)
        env.reset(list(range(batch)))
        a = actions[0, :batch]
        best = float("inf")
        for _ in range(5):
            t0 = time.perf_counter()
            for _ in range(10):
                env.done[:] = False
                env.time_left_s[:] = cfg.mission_time_s
                env.slots[:] = 0
                env.step(a)
            best = min(best, (time.perf_counter() - t0) / 10 * 1e6)
        out[f"B={batch}, jammer={mode}"] = best
    return out


def reset_step_costs(cfg: ScenarioConfig, greedy_eps, random_eps, n: int = 2000) -> dict:
    """Microseconds per reset and per step (best of 5 batches of ``n``), same process."""
    from uavsearch.env.core import FastSingleEnv

    def best(fn) -> float:
        return min(fn() for _ in range(5))

    ours = parallel_env()

    def pz_reset() -> float:
        t0 = time.perf_counter()
        for i in range(n):
            ours.reset(seed=i)
        return (time.perf_counter() - t0) / n * 1e6

    def pz_step(episodes) -> float:
        """Steps only: resets happen outside the timed region."""
        total, made = 0.0, 0
        while made < n:
            for seed, actions in episodes:
                ours.reset(seed=seed)
                t0 = time.perf_counter()
                for a in actions:
                    if not ours.agents:
                        break
                    ours.step(a)
                    made += 1
                total += time.perf_counter() - t0
                if made >= n:
                    break
        return total / made * 1e6

    fast = FastSingleEnv(cfg)

    def fast_reset() -> float:
        t0 = time.perf_counter()
        for i in range(n):
            fast.reset([i])
        return (time.perf_counter() - t0) / n * 1e6

    core1 = BatchedSearchEnv(cfg, 1)

    def core1_reset() -> float:
        t0 = time.perf_counter()
        for i in range(n // 4):
            core1.reset([i])
        return (time.perf_counter() - t0) / (n // 4) * 1e6

    big = BatchedSearchEnv(cfg, BATCH)
    big.reset(list(range(BATCH)))

    def row_reset() -> float:
        t0 = time.perf_counter()
        for i in range(n // 4):
            big.reset_rows([i % BATCH], [i])
        return (time.perf_counter() - t0) / (n // 4) * 1e6

    out = {
        "parallel_reset_us": best(pz_reset),
        "parallel_step_random_us": best(lambda: pz_step(random_eps)),
        "parallel_step_greedy_us": best(lambda: pz_step(greedy_eps)),
        "fast_single_reset_us": best(fast_reset),
        "core_b1_reset_us": best(core1_reset),
        f"core_b{BATCH}_reset_rows_one_row_us": best(row_reset),
    }
    out["parallel_reset_over_step_random"] = (
        out["parallel_reset_us"] / out["parallel_step_random_us"]
    )
    out["parallel_reset_over_step_greedy"] = (
        out["parallel_reset_us"] / out["parallel_step_greedy_us"]
    )
    return out


def time_core_b1(env: BatchedSearchEnv, recorded: np.ndarray, steps: int) -> float:
    """Env-steps/s of the numpy core at B = 1 replaying the recorded greedy episodes."""
    done = 0
    t0 = time.perf_counter()
    while done < steps:
        for j in range(recorded.shape[1]):
            env.reset([100 + j])
            for t in range(recorded.shape[0]):
                if env.done[0] or done >= steps:
                    break
                env.step(recorded[t, j : j + 1])
                done += 1
    return done / (time.perf_counter() - t0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--steps", type=int, default=1500, help="B = 1 steps per round")
    parser.add_argument("--calls", type=int, default=120, help="B = 256 steps per round")
    args = parser.parse_args()
    torch.set_num_threads(1)
    from mpe2 import simple_spread_v3

    cfg = ScenarioConfig()
    rng = np.random.default_rng(0)
    k = cfg.pairs
    agents = [f"pair_{i}" for i in range(k)]
    recorded = greedy_episodes(cfg, 16, first_seed=100)  # [T, 16, K, 7]
    greedy_eps = []
    for j in range(recorded.shape[1]):
        steps = [
            {a: recorded[t, j, i].astype(np.float32) for i, a in enumerate(agents)}
            for t in range(recorded.shape[0])
        ]
        greedy_eps.append((100 + j, steps))
    random_eps = [
        (j, [{a: rng.uniform(-1, 1, 7).astype(np.float32) for a in agents} for _ in range(200)])
        for j in range(16)
    ]
    pools = {"random": random_eps, "greedy": greedy_eps}
    batched_pool = {
        "random": rng.uniform(-1, 1, (200, BATCH, k, 7)),
        "greedy": greedy_episodes(cfg, BATCH),
    }
    mpe = simple_spread_v3.parallel_env(N=4, continuous_actions=True)
    mpe.reset(seed=0)
    mpe_eps = [
        (j, [{a: mpe.action_space(a).sample() for a in mpe.possible_agents} for _ in range(25)])
        for j in range(16)
    ]
    ours = parallel_env()
    core1 = BatchedSearchEnv(cfg, 1)
    batched = BatchedSearchEnv(cfg, BATCH)

    load_start = os.getloadavg()
    rounds = []
    for _ in range(args.rounds):
        row = {"mpe": time_parallel(mpe, mpe_eps, args.steps)}
        for name, pool in pools.items():
            row[f"parallel_{name}"] = time_parallel(ours, pool, args.steps)
        row["core_b1_greedy"] = time_core_b1(core1, recorded, args.steps // 3)
        for name, pool in batched_pool.items():
            row[f"batched_{name}"], row[f"batched_{name}_active"] = time_batched(
                batched, pool, args.calls
            )
        rounds.append(row)
    load_end = os.getloadavg()

    def med(key: str) -> float:
        return statistics.median(r[key] for r in rounds)

    def ratio(key: str) -> float:
        return statistics.median(r[key] / r["mpe"] for r in rounds)

    summary = {key: med(key) for key in rounds[0]}
    ratios = {key: ratio(key) for key in rounds[0] if key != "mpe"}
    profile = profile_parallel(ours, pools["greedy"])
    profile = profile.replace(str(Path(__file__).resolve().parent.parent) + "/", "")
    costs = step_costs(cfg, batched_pool["greedy"])
    reset_costs = reset_step_costs(cfg, pools["greedy"], pools["random"])
    mean_slots = float(np.mean([len(a) for _, a in greedy_eps]))
    machine = {
        "cpu_count": os.cpu_count(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "loadavg_start": load_start,
        "loadavg_end": load_end,
    }
    ok_par = ratios["parallel_greedy"] >= GOAL_PARALLEL
    ok_rand = ratios["parallel_random"] >= GOAL_PARALLEL
    ok_reset = reset_costs["parallel_reset_over_step_random"] <= 2.0
    ok_bat = ratios["batched_greedy"] >= GOAL_BATCHED
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "env.json").write_text(
        json.dumps(
            {
                "machine": machine,
                "rounds": rounds,
                "median_steps_per_s": summary,
                "step_cost_us": costs,
                "reset_vs_step_us": reset_costs,
                "median_ratio_vs_mpe": ratios,
                "goals": {"parallel": GOAL_PARALLEL, "batched": GOAL_BATCHED},
            },
            indent=2,
        )
    )
    labels = {
        "mpe": "MPE simple_spread_v3 (N=4, continuous), random actions",
        "parallel_random": "PettingZoo env (parallel_env, K=4), uniform random actions, resets "
        "included",
        "parallel_greedy": "uavsearch parallel_env (K=4), replayed greedy episodes",
        "core_b1_greedy": "numpy core BatchedSearchEnv B=1 (no fast path), greedy proxies",
        "batched_random": f"batched core B={BATCH}, uniform random proxies (B x steps/s)",
        "batched_random_active": f"batched core B={BATCH}, random, running episodes only",
        "batched_greedy": f"batched core B={BATCH}, greedy proxies (B x steps/s)",
        "batched_greedy_active": f"batched core B={BATCH}, greedy, running episodes only",
    }
    lines = [
        "## Environment throughput (`benchmarks/bench_env.py`)",
        "",
        f"Machine: {machine['cpu_count']} cores, {machine['platform']}, Python "
        f"{machine['python']}, numpy {machine['numpy']}, torch {machine['torch']} "
        f"(1 thread). Load average {load_start[0]:.1f} at start, {load_end[0]:.1f} at end "
        "(the machine is shared; rounds are interleaved so load hits all candidates alike).",
        f"Medians over {args.rounds} rounds; resets included; ratio = median over rounds of "
        "(candidate / MPE in the same round).",
        "",
        "| candidate | env-steps/s | x MPE | x MPE, min-max over rounds |",
        "|---|---:|---:|---:|",
    ]
    for key, label in labels.items():
        if key == "mpe":
            x, spread = "1.0", "-"
        else:
            per_round = [r[key] / r["mpe"] for r in rounds]
            x, spread = f"{ratios[key]:.1f}", f"{min(per_round):.1f}-{max(per_round):.1f}"
        lines.append(f"| {label} | {summary[key]:,.0f} | {x} | {spread} |")
    lines += [
        "",
        f"- Goal parallel env >= {GOAL_PARALLEL:.0f}x MPE (greedy proxies): "
        f"{'met' if ok_par else 'MISSED'} ({ratios['parallel_greedy']:.1f}x).",
        f"- Goal PettingZoo env with uniform random actions, resets included, >= "
        f"{GOAL_PARALLEL:.0f}x MPE simple_spread: {'met' if ok_rand else 'MISSED'} "
        f"({ratios['parallel_random']:.1f}x).",
        f"- Goal a reset costs <= ~2 steps: {'met' if ok_reset else 'MISSED'} (PettingZoo reset "
        f"{reset_costs['parallel_reset_us']:.0f} us = "
        f"{reset_costs['parallel_reset_over_step_random']:.2f} x a random-action step "
        f"({reset_costs['parallel_step_random_us']:.0f} us), "
        f"{reset_costs['parallel_reset_over_step_greedy']:.2f} x a greedy step "
        f"({reset_costs['parallel_step_greedy_us']:.0f} us)).",
        f"- Goal batched B={BATCH} >= {GOAL_BATCHED:.0f}x MPE (greedy proxies): "
        f"{'met' if ok_bat else 'MISSED'} ({ratios['batched_greedy']:.1f}x).",
        "- Greedy rows replay recorded greedy-baseline episodes with their own seeds, so they "
        "reproduce those episodes exactly (realistic actions, full-length episodes of "
        f"~{mean_slots:.0f} slots). Uniform random proxies offload at random through jammed, "
        "faded links, so their episodes end after ~4 slots (3 completed, then a discarded one) "
        "and a reset comes every ~4 steps; a random-action step costs more than a greedy one "
        "because all 8 devices offload and the greedy jammer evaluates 17 x 8 rates.",
        "- The B=1 PettingZoo env runs `core.FastSingleEnv`, a scalar twin of the batched step "
        "(same formulas and order of operations, checked against the numpy core in "
        "`tests/test_env_core.py`); the numpy core at B=1 is shown for comparison.",
        "",
        "Reset and step cost (best of 5 batches, microseconds): "
        + ", ".join(f"{key}: {value:,.2f}" for key, value in reset_costs.items())
        + ". A reset draws the episode's fading stream (the same stream as "
        "`np.random.default_rng(seed)`, from one reseeded PCG64) and copies the first "
        "observation; the store's arrays are reused.",
        "",
        "Batched step cost (best of 5, all episodes running, microseconds): "
        + ", ".join(f"{key}: {value:,.0f}" for key, value in costs.items())
        + ". A step has a fixed numpy-call cost plus a per-episode cost; the greedy jammer's "
        "17 candidates x 8 devices rate evaluations are the largest single part.",
        "",
        "cProfile of the parallel env step (greedy proxies, top entries by own time):",
        "",
        "```",
        profile,
        "```",
        "",
    ]
    (RESULTS / "env.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
