"""How long a learner's warm-up episodes last: env steps per uniform-action episode, per scenario.

A learner acts uniformly in [-1, 1] until ``warmup_steps`` transitions are stored (the paper
scale: 10,000), so how many episodes its warm-up takes, and whether it ends within the budget at
all, depends on how long uniform-action episodes last: under the greedy jammer the offloading
proxies send tasks into jammed channels and most episodes end after 2-4 slots, without a jammer
they last ~40. ``uavsearch/cost.py`` counts a cell's warm-up at these lengths
(:func:`uavsearch.cost.predicted_env_steps`).

Every scenario of the reproduction's sweeps (and of the spec files given) at every scale,
``--episodes`` episodes each with the ``random`` baseline's uniform proxies (the warm-up's
action distribution) on the batched core, env seeds 0.. (deterministic). Nothing is timed.
Writes ``benchmarks/results/warmup_lengths.{json,md}``; under a minute.

    python benchmarks/warmup_lengths.py [SPEC.toml ...] [--episodes 400]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from uavsearch import cost  # noqa: E402
from uavsearch.baselines import make_policy  # noqa: E402
from uavsearch.cli.figure_cmds import reproduce_cells  # noqa: E402
from uavsearch.config import ScenarioConfig  # noqa: E402
from uavsearch.env import BatchedSearchEnv  # noqa: E402
from uavsearch.provenance import git_revision  # noqa: E402
from uavsearch.spec import load_spec  # noqa: E402

OUT = ROOT / "benchmarks" / "results"
PAPER_WARMUP = 10_000
TP_DIMS = (4, 5, 6)  # MA-SD3-TP's (hx, hy, z): proxy dims 4..6


def steps_per_episode(scenario: ScenarioConfig, episodes: int, trajectory_only: bool) -> float:
    """Mean env steps (step calls) per episode of uniform proxies, seeds 0..episodes-1;
    ``trajectory_only``: MA-SD3-TP's warm-up (uniform trajectory proxies, its fixed nearest-GBS
    association and offloading 0.5)."""
    env = BatchedSearchEnv(scenario, batch_size=episodes)
    policy = make_policy("random", env, 0)
    seeds = list(range(episodes))
    env.reset(seeds)
    policy.reset(seeds)
    steps = np.zeros(episodes, dtype=np.int64)
    while not env.done.all():
        steps += ~env.done
        proxies = policy.act(env)
        if trajectory_only:
            proxies = env.trajectory_only_actions(proxies[..., list(TP_DIMS)])
        env.step(proxies)
    return float(steps.mean())


def scenarios(specs: list[Path]) -> dict[cost.Scenario, ScenarioConfig]:
    """Every scenario of the reproduction's sweeps and of ``specs``, at every scale."""
    configs = []
    for scale in ("smoke", "quick", "paper"):
        configs += list(reproduce_cells("all", scale, ROOT / "sweeps")[0].values())
        for path in specs:
            spec = load_spec(path)
            if scale in spec.scales:
                configs += spec.cells(scale)
    found: dict[cost.Scenario, ScenarioConfig] = {}
    for cfg in configs:
        key = None if cfg.scenario is None else cost._scenario(cfg.scenario.model_dump())
        if key is not None:
            found.setdefault(key, cfg.scenario)
    return dict(sorted(found.items()))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("specs", nargs="*", type=Path, help="further spec files")
    parser.add_argument("--episodes", type=int, default=400)
    args = parser.parse_args()
    rows = []
    defaults = ScenarioConfig().model_dump(mode="json")
    for scenario in scenarios(args.specs).values():
        uniform, tp = (steps_per_episode(scenario, args.episodes, t) for t in (False, True))
        full = scenario.model_dump(mode="json")
        rows.append(
            {
                "scenario": full,
                "differs": {k: v for k, v in full.items() if v != defaults[k]},
                "env_steps_per_episode": round(uniform, 4),
                "trajectory_only_env_steps_per_episode": round(tp, 4),
                "episodes": args.episodes,
            }
        )
    revision, dirty = git_revision(ignore=[OUT])
    info = {"revision": {"revision": revision, "dirty": dirty}, "rows": rows}
    (OUT / "warmup_lengths.json").write_text(json.dumps(info, indent=2) + "\n")
    lines = [
        "## Warm-up episode lengths (`benchmarks/warmup_lengths.py`)",
        "",
        f"Env steps per episode of uniform proxies in [-1, 1] (a learner's warm-up; MA-SD3-TP: "
        "uniform trajectory proxies, nearest-GBS association, offloading 0.5), "
        f"{args.episodes} episodes per scenario (env seeds 0..{args.episodes - 1}), every "
        "scenario of the reproduction's sweeps; and the episodes a paper-scale warm-up of "
        f"{PAPER_WARMUP:,} env steps takes (the paper budget is 2000 episodes: more means a "
        "paper-literal learner at paper scale never updates).",
        "",
        "| scenario (fields off the default) | env steps / episode | paper warm-up episodes "
        "| MA-SD3-TP: env steps / episode | paper warm-up episodes |",
        "|---|---:|---:|---:|---:|",
    ]
    for r in rows:
        uniform, tp = r["env_steps_per_episode"], r["trajectory_only_env_steps_per_episode"]
        differs = ", ".join(f"{k} = {v}" for k, v in r["differs"].items()) or "default"
        lines.append(
            f"| {differs} | {uniform:.2f} | {PAPER_WARMUP / uniform:,.0f} | {tp:.2f} | "
            f"{PAPER_WARMUP / tp:,.0f} |"
        )
    text = "\n".join(lines) + "\n"
    (OUT / "warmup_lengths.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
