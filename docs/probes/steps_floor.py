"""A floor of 16 728 training env steps per run at the default cell (README "A floor of env steps").

Reads ``results/steps_floor/`` (``sweeps/steps_floor/convergence.toml``: quick, recipe v3 with the
tuned settings, the default scenario, 240 training episodes and then on until 16 728 env steps,
reporting seeds 0-9) and, for the same seeds at 240 episodes, ``results/default_cell_seeds_head/``
(SD3 joint and MA-SD3-TP: the evaluation after 240 episodes in ``results/budget_960/``).
Prints per learner: the training episodes and env steps its runs took, the steps against the
quick reproduction's median steps per run when issue 9 was filed
(``benchmarks/results/reproduce_goal.json``), its stack's wall time, whether its evaluation after
240 episodes equals the 240-episode run's final one (it should: nothing before episode 240
depends on the floor), and its final evaluation against the 240-episode runs (paired over seeds);
then MA-SD3 against each learner under the floor, and the baselines.

    python docs/probes/steps_floor.py
"""

import json
from pathlib import Path

import numpy as np
from budget_960 import BASELINES, LEARNERS, fmt, per_seed
from scipy import stats as sps

from uavsearch import results, stats
from uavsearch.spec import load_spec

ROOT = Path(__file__).resolve().parents[2]
BEFORE = ROOT / "benchmarks" / "results" / "reproduce_goal.json"
SPEC = ROOT / "sweeps" / "steps_floor" / "convergence.toml"


def final_per_seed(frame, algorithm: str) -> dict[int, float]:
    """Seed -> mean avg uncertainty of its own last evaluation (seeds end at other episodes)."""
    evals = frame[(frame.algorithm == algorithm) & (frame.phase == "eval")]
    last = evals.groupby("seed").train_episodes_done.transform("max")
    return evals[evals.train_episodes_done == last].groupby("seed").avg_uncertainty.mean().to_dict()


def main() -> None:
    # the default cell only: results/steps_floor also holds the sweeps' other grid points
    cells = {c.cell_id() for c in load_spec(SPEC).cells("quick")}
    floor = results.load(ROOT / "results" / "steps_floor")
    floor = floor[floor.cell_id.isin(cells)]
    short = results.load(ROOT / "results" / "default_cell_seeds_head")
    short = short[short.seed.isin(set(floor.seed))]
    long = results.load(ROOT / "results" / "budget_960")
    before = {r["algorithm"]: r["steps_per_run_before"] for r in json.loads(BEFORE.read_text())["learners"]}
    finals = {}
    for a in LEARNERS:
        rows = floor[(floor.algorithm == a) & (floor.phase == "train")]
        if rows.empty:
            print(f"{a}: not in results/steps_floor")
            continue
        by_seed = rows.groupby("seed").agg(episodes=("episode", "size"), steps=("env_steps", "max"))
        wall = floor[floor.algorithm == a].wall_s.max()
        print(f"{a}: episodes {by_seed.episodes.min()}-{by_seed.episodes.max()}, env steps "
              f"{by_seed.steps.min():,}-{by_seed.steps.max():,} (median {int(by_seed.steps.median()):,}); "
              f"x the filed reproduction's {before[a]:,.0f}: min {by_seed.steps.min() / before[a]:.2f}x; "
              f"stack wall {wall / 60:.1f} min")
        finals[a] = final_per_seed(floor, a)
        # the 240-episode runs: default_cell_seeds_head, else the evaluation after 240 episodes
        # of results/budget_960 (bit-identical to a 240-episode run up to there)
        ref_rows, where, end = short, "default_cell_seeds_head", None
        if a not in set(short.algorithm):
            ref_rows, where, end = long, "budget_960 at 240", 240
        if a in set(ref_rows.algorithm):
            ref, at240 = per_seed(ref_rows, a, end), per_seed(floor, a, 240)
            seeds = sorted(set(finals[a]) & set(ref))  # paired over the seeds both have
            same = all(ref[s] == at240[s] for s in seeds)
            x240 = np.array([ref[s] for s in seeds])
            xf = np.array([finals[a][s] for s in seeds])
            test = stats.paired_test(xf, x240)
            print(f"  final {fmt(finals[a])} vs 240 episodes (seeds {seeds[0]}-{seeds[-1]}) "
                  f"{fmt({s: ref[s] for s in seeds})}: {1 - xf.mean() / x240.mean():+.1%} "
                  f"lower, paired t on log U p = {test.t_p_value:.3f}; evaluation at 240 equals the "
                  f"240-episode run's final one ({where}) on every seed: {same}")
    for b in BASELINES:
        if b in set(floor.algorithm):
            print(f"{b}: {fmt(per_seed(floor, b))}")
    if "ma_sd3" in finals:
        x = np.array(list(finals["ma_sd3"].values()))
        for other in LEARNERS[1:]:
            if other in finals:
                y = np.array(list(finals[other].values()))
                p = sps.mannwhitneyu(x, y).pvalue
                print(f"under the floor: ma_sd3 {x.mean():.3f} vs {other} {y.mean():.3f} "
                      f"({1 - x.mean() / y.mean():+.1%} lower), Mann-Whitney p = {p:.3f}")


if __name__ == "__main__":
    main()
