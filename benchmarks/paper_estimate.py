"""The paper-scale reproduction's estimated cost, from the measured costs (issue 9's cost model).

``uavsearch reproduce all --scale paper`` (the paper-literal specs in ``sweeps/``: 2000 training
episodes, 256-256-128 networks, K = 50 softmax samples, 10 seeds per point) from an empty
results folder, costed by ``uavsearch/cost.py`` exactly as its ``--dry-run`` costs it: per
learner the cells, the stacks, the summed stack seconds on one CPU, and the wall time on this
machine (2 cores), on clusters of N such machines, and on one GPU where a GPU cost was measured.
Nothing is run. Writes ``benchmarks/results/paper_estimate.{json,md}``.

    python benchmarks/paper_estimate.py [--nodes 4 16 64] [--target all]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from uavsearch import cost  # noqa: E402
from uavsearch.cli.figure_cmds import reproduce_cells  # noqa: E402
from uavsearch.sweep import group_stacks  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results"


def _duration(seconds: float | None) -> str:
    if seconds is None:
        return "unknown"
    if seconds >= 86_400:
        return f"{seconds / 86_400:.1f} days"
    if seconds >= 3_600:
        return f"{seconds / 3_600:.1f} h"
    return f"{seconds / 60:.1f} min"


def _in_checkout(path: str) -> str:
    """A source path relative to the checkout (the same record from any clone)."""
    try:
        return Path(path).resolve().relative_to(ROOT).as_posix()
    except ValueError:
        return path


def estimate(target: str, scale: str, cores: int, nodes: list[int]) -> dict:
    m = cost.committed_measurements()
    cells, spec_files = reproduce_cells(target, scale, ROOT / "sweeps")
    stacks = group_stacks(list(cells.values()))
    by_algorithm: dict[str, list] = {}
    for stack in stacks:
        by_algorithm.setdefault(stack[0].algorithm, []).append(stack)
    learners = []
    for algorithm, group in by_algorithm.items():
        seconds = [cost.stack_seconds(stack, m) for stack in group]
        known = [s for s in seconds if s is not None]
        untrained, _, _ = cost.warmup_outlasts_budget(group, m)
        updates = 0.0
        for stack in group:
            cfg = stack[0]
            steps = cost.predicted_env_steps(cfg, m)
            if steps is not None and cfg.learner is not None:
                updates += cost.updates_past_warmup(cfg.learner, steps) * len(stack)
        learners.append(
            {
                "algorithm": algorithm,
                "cells": sum(len(s) for s in group),
                "stacks": len(group),
                "one_cpu_s": sum(known) if len(known) == len(seconds) else None,
                "longest_stack_s": max(known) if known else None,
                "cells_inside_warmup": untrained if group[0][0].learner is not None else None,
                "updates": round(updates) if group[0][0].learner is not None else None,
            }
        )
    walls = {}
    for n in [1, *nodes]:
        est = cost.estimate(stacks, m, workers=cores * n)
        walls[str(n)] = {"seconds": est.seconds, "why": est.why, "workers": cores * n}
    gpu = cost.estimate(stacks, m, workers=1, device="cuda")
    gains = {a: m.stacked[(a, scale)][1] for a in by_algorithm if (a, scale) in m.stacked}
    steps = {a: statistics.median(v) for a, v in m.reference_steps.items() if a in by_algorithm}
    return {
        "target": target,
        "scale": scale,
        "specs": [str(p.relative_to(ROOT)) for p in spec_files.values()],
        "cells": len(cells),
        "stacks": len(stacks),
        "cores_per_node": cores,
        "learners": learners,
        "cpu_nodes": walls,
        "gpu": {"seconds": gpu.seconds, "why": gpu.why},
        "stacking_gains": gains,
        "reference_env_steps": steps,
        "reference_budget": {a: int(m.reference[a]["budget"]) for a in steps},
        "sources": sorted({_in_checkout(s) for s in m.sources}),
    }


def to_markdown(r: dict) -> str:
    gains = sorted(r["stacking_gains"].values())
    gain_text = f"{gains[0]:.2f}-{gains[-1]:.2f}x" if gains else "none measured"
    steps = ", ".join(f"{a} {s:,.0f}" for a, s in sorted(r["reference_env_steps"].items()))
    budgets = sorted(set(r["reference_budget"].values()))
    lines = [
        "## The paper-scale reproduction's estimated cost (`benchmarks/paper_estimate.py`)",
        "",
        f"`uavsearch reproduce {r['target']} --scale {r['scale']}` from an empty results folder "
        f"({', '.join(r['specs'])}): {r['cells']:,} cells in {r['stacks']:,} stacks of 10 seeds, "
        "costed by `uavsearch/cost.py` as its `--dry-run` costs them (nothing run). A learner "
        "cell: the measured quick cell of `reproduce.json` (retimed at the current code: "
        "`reference_costs.json`) split into its updates and the rest; the rest scales with the "
        "env steps, the updates are counted for the paper run: its env steps are the paper "
        "warm-up of 10,000 uniform-action steps at its scenario's steps per uniform-action "
        "episode (`warmup_lengths.md`: ~2,600 episodes of 3.9 steps at the default cell, longer "
        "than the 2000-episode budget), then the quick cell's steps per episode after its "
        "warm-up, one update per step past the warm-up, at the measured paper-size update cost "
        "(`update.json`, `update_costs.json`, measured with 4 pairs for every K); stacks over "
        f"their measured stacking gain at paper sizes ({gain_text}). After warm-up it assumes "
        f"the paper-literal learners' quick-scale episode lengths (all reference cells: env "
        f"steps per {', '.join(map(str, budgets))} episodes {steps}) hold at paper sizes. "
        "Baselines: their measured cost per evaluation episode. **Most paper-literal learner "
        "cells never end their warm-up within 2000 episodes** (column 'inside warm-up': they "
        "train no update and report an untrained policy); the cost is in the cells that do "
        "(K <= 2, P_J <= 0.05 W; MA-SD3-TP, whose warm-up episodes run longer, at most cells).",
        "",
        "| algorithm | cells | stacks | inside warm-up | updates (all cells) "
        "| one CPU (sum of stacks) | longest stack |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for row in r["learners"]:
        inside = "-" if row.get("cells_inside_warmup") is None else f"{row['cells_inside_warmup']}"
        updates = "-" if row.get("updates") is None else f"{row['updates']:,}"
        lines.append(
            f"| {row['algorithm']} | {row['cells']} | {row['stacks']} | {inside} | {updates} | "
            f"{_duration(row['one_cpu_s'])} | {_duration(row['longest_stack_s'])} |"
        )
    lines += ["", "| where | parallel trials | estimated wall |", "|---|---:|---:|"]
    for n, w in r["cpu_nodes"].items():
        where = "this machine" if n == "1" else f"{n} nodes of this machine"
        text = _duration(w["seconds"]) if w["seconds"] is not None else f"unknown ({w['why']})"
        lines.append(f"| {where} ({r['cores_per_node']} cores each) | {w['workers']} | {text} |")
    gpu = r["gpu"]
    gpu_text = _duration(gpu["seconds"]) if gpu["seconds"] is not None else f"unknown: {gpu['why']}"
    lines += ["", f"One GPU (stacks one after another): {gpu_text}.", ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--target", default="all")
    parser.add_argument("--nodes", type=int, nargs="+", default=[4, 16, 64])
    parser.add_argument("--cores", type=int, default=cost.available_cores())
    parser.add_argument("--out", default=str(RESULTS))
    args = parser.parse_args(argv)
    result = estimate(args.target, "paper", args.cores, args.nodes)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "paper_estimate.json").write_text(json.dumps(result, indent=2) + "\n")
    (out / "paper_estimate.md").write_text(to_markdown(result))
    print(to_markdown(result))
    return result


if __name__ == "__main__":
    main()
