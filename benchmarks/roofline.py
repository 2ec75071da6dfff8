"""A lower bound on the quick reproduction's training time on this CPU: its update FLOPs at peak.

Issue 9 asks for ``reproduce all --scale quick`` with every learner run at >= 4x the filed env
steps, >= 5 seeds per point, in <= 60 min on 2 cores. This bounds what any implementation of
the same arithmetic could reach here, whatever its stacking or overheads:

- FLOPs of one learning update of each learner, per seed, counted by
  ``torch.utils.flop_counter.FlopCounterMode`` on one real update of the learner the train loop
  builds for the cell (its recipe, observation, codec, pair count; stacked over 2 seeds, halved;
  the mean of two updates, so TD3's delayed actor step counts once every two;
  gemm padding of narrow layers turned off, so only the FLOPs the maths needs are counted; the
  one-column critic outputs, elementwise work, the optimiser and the env are not counted);
- updates per run = ceil((env steps - warm-up steps) / update_every), the learner's own rule,
  with the env steps each run took where ``results/`` has its part and otherwise the fewest the
  spec allows (the floor, or nothing for a spec without one: a lower bound);
- the matmul peak of one core (a 2048 x 2048 fp32 matmul, best of 5, the largest of this run and
  ``benchmarks/results/update.json``), on both cores at once.

The bound leaves out the actor pre-training steps, acting, evaluation and the env: the real time
is larger. Usage: python benchmarks/roofline.py. Writes benchmarks/results/roofline.{md,json}.
"""

from __future__ import annotations

import json
import math
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))
sys.path.insert(0, str(ROOT / "tests"))

from bench_update import matmul_peak_gflops  # noqa: E402
from reference_learners import random_transitions  # noqa: E402

from uavsearch import results, stacked  # noqa: E402
from uavsearch.agents import networks  # noqa: E402
from uavsearch.spec import load_spec  # noqa: E402

OUT = ROOT / "benchmarks" / "results"
GOAL_MIN = 60.0
CORES = 2
REPRODUCTIONS = {  # spec folder -> the results folder holding its measured runs
    "sweeps/steps_floor": "results/steps_floor",
    "sweeps/recipe_v3_tuned": "results/quick",
}
FIGURES = ("convergence", "accuracy", "pairs", "jammer", "beta")


def update_gflop(cfg) -> float:
    """GFLOP of one learning update of one seed of ``cfg``'s learner (see the module doc)."""
    cfgs = [cfg, cfg.model_copy(update={"seed": cfg.seed + 1})]
    stack = stacked._Stack(cfgs, [None, None])
    learner = stack.learner
    t = random_transitions(stack._spec, 512, seed=0, action_dim=stack.action_dim)
    learner.store(**{k: np.stack([v, v]) for k, v in t.items()})
    narrow, networks.NARROW = networks.NARROW, 0  # no zero-padded gemm columns
    try:  # two updates: TD3's actor steps every 2nd one (policy_delay), the others every one
        with FlopCounterMode(display=False) as counter:
            for _ in range(2):
                learner.update_with(learner.draw_plan())
    finally:
        networks.NARROW = narrow
    return counter.get_total_flops() / (2 * 2) / 1e9


def run_steps(results_dir: Path) -> dict[tuple[str, int], int]:
    """(cell id, seed) -> training env steps of each measured run."""
    if not results_dir.exists():
        return {}
    frame = results.load(results_dir)
    train = frame[(frame.phase == "train") & frame.env_steps.notna()]
    steps = train.groupby(["cell_id", "seed"]).env_steps.max()
    return {(str(c), int(s)): int(v) for (c, s), v in steps.items()}


def bound(spec_dir: str, results_dir: str, flops: dict) -> dict:
    """The update-FLOP bound of one reproduction (every figure spec of ``spec_dir``)."""
    cells = {}
    for figure in FIGURES:
        path = ROOT / spec_dir / f"{figure}.toml"
        if path.exists():
            cells.update({c.cell_id(): c for c in load_spec(path).cells("quick") if c.learner})
    measured = run_steps(ROOT / results_dir)
    per = defaultdict(lambda: {"runs": 0, "measured": 0, "updates": 0, "gflop": 0.0})
    for cell_id, cfg in cells.items():
        key = (cfg.algorithm, cfg.scenario.pairs, cfg.learner.model_dump_json())
        if key not in flops:
            flops[key] = update_gflop(cfg)
        steps = measured.get((cell_id, cfg.seed))
        row = per[cfg.algorithm]
        row["runs"] += 1
        if steps is None:
            steps = cfg.min_env_steps or 0
        else:
            row["measured"] += 1
        updates = max(0, math.ceil((steps - cfg.learner.warmup_steps) / cfg.learner.update_every))
        row["updates"] += updates
        row["gflop"] += updates * flops[key]
    return dict(per)


def main() -> None:
    torch.set_num_threads(1)
    committed = json.loads((OUT / "update.json").read_text())
    peak_committed = max(
        r["matmul_peak_gflops"] for r in committed["runs"] if r.get("threads") == 1
    )
    peak_now = matmul_peak_gflops()
    peak = max(peak_now, peak_committed)
    flops: dict = {}
    report = {
        "goal_minutes": GOAL_MIN,
        "cores": CORES,
        "matmul_peak_gflops_per_core": peak,
        "matmul_peak_gflops_this_run": peak_now,
        "matmul_peak_gflops_committed": peak_committed,
        "torch": torch.__version__,
        "reproductions": {},
    }
    for spec_dir, results_dir in REPRODUCTIONS.items():
        per = bound(spec_dir, results_dir, flops)
        total = sum(r["gflop"] for r in per.values())
        minutes = total / (CORES * peak) / 60
        report["reproductions"][spec_dir] = {
            "results": results_dir,
            "learners": per,
            "update_gflop": total,
            "bound_minutes": minutes,
        }
    report["update_gflop_per_seed"] = {
        f"{a} K={k}": v for (a, k, _), v in sorted(flops.items(), key=lambda kv: kv[0][:2])
    }
    (OUT / "roofline.json").write_text(json.dumps(report, indent=2, sort_keys=True) + "\n")
    text = to_markdown(report)
    (OUT / "roofline.md").write_text(text)
    print(text)


def to_markdown(report: dict) -> str:
    peak = report["matmul_peak_gflops_per_core"]
    lines = [
        "## The reproduction's update FLOPs at the matmul peak (`benchmarks/roofline.py`)",
        "",
        "A lower bound on the training time of `reproduce all --scale quick` on this machine, "
        f"for any implementation of the same arithmetic: its learning updates' FLOPs on {CORES} "
        f"cores at {peak:.0f} GFLOP/s each (a 2048 x 2048 fp32 matmul, the best measured "
        f"here: {report['matmul_peak_gflops_this_run']:.0f} this run, "
        f"{report['matmul_peak_gflops_committed']:.0f} in `update.json`). Pre-training, acting, "
        "evaluation, the env and every non-matmul op are left out, so the real time is larger. "
        "Env steps per run: the measured run's where the results folder has it, else the fewest "
        "the spec allows.",
        "",
    ]
    for spec_dir, r in report["reproductions"].items():
        lines += [
            f"### `{spec_dir}` (runs measured in `{r['results']}`)",
            "",
            "| learner | runs | runs measured | updates | TFLOP | minutes at peak on 2 cores |",
            "|---|---:|---:|---:|---:|---:|",
        ]
        for a, row in sorted(r["learners"].items()):
            minutes = row["gflop"] / (CORES * peak) / 60
            lines.append(
                f"| {a} | {row['runs']} | {row['measured']} | {row['updates']:,} | "
                f"{row['gflop'] / 1e3:.1f} | {minutes:.1f} |"
            )
        verdict = "below" if r["bound_minutes"] <= GOAL_MIN else "ABOVE"
        lines += [
            "",
            f"Bound: **{r['bound_minutes']:.1f} min** ({r['update_gflop'] / 1e3:.1f} TFLOP), "
            f"{verdict} the {GOAL_MIN:.0f}-minute goal.",
            "",
        ]
    lines += ["GFLOP per update and seed (as counted):", ""]
    lines += [f"- {k}: {v:.3f}" for k, v in report["update_gflop_per_seed"].items()]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
