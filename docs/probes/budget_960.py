"""Four times the quick training budget at the default cell (README "Known gaps").

Reads ``results/budget_960/`` (``sweeps/budget_960/convergence.toml``: quick, recipe v3 with the
tuned settings, the default scenario, 960 training episodes per run, reporting seeds 0-4) and,
for the same seeds at 240 episodes trained at the same training code,
``results/default_cell_seeds_head/``. Prints per learner the evaluation after 240, 480, 720 and
960 episodes (mean of each evaluation's 5 episodes, then mean over seeds with a 95 % bootstrap
interval), whether the 960-episode run's evaluation at 240 equals the 240-episode run's final
one (it should: nothing before episode 240 depends on the budget), 960 against 240 per learner
(paired over seeds), MA-SD3 against every other learner at 960, and the baselines.

    python docs/probes/budget_960.py
"""

from pathlib import Path

import numpy as np
from scipy import stats as sps

from uavsearch import results, stats

ROOT = Path(__file__).resolve().parents[2] / "results"
LEARNERS = ("ma_sd3", "ma_td3", "ma_ddpg", "sd3_joint", "ma_sd3_tp")
BASELINES = ("greedy_local", "greedy", "lawnmower", "random")
POINTS = (240, 480, 720, 960)


def per_seed(frame, algorithm: str, episodes: int | None = None) -> dict[int, float]:
    """Seed -> mean avg uncertainty of the evaluation after ``episodes`` (default: the last)."""
    evals = frame[(frame.algorithm == algorithm) & (frame.phase == "eval")]
    if episodes is None:
        episodes = int(evals.train_episodes_done.max())
    at = evals[evals.train_episodes_done == episodes]
    return at.groupby("seed").avg_uncertainty.mean().to_dict()


def fmt(by_seed: dict[int, float]) -> str:
    ci = stats.mean_ci(list(by_seed.values()))
    return f"{ci.estimate:.3f} [{ci.low:.3f}, {ci.high:.3f}]"


def main() -> None:
    long = results.load(ROOT / "budget_960")
    short = results.load(ROOT / "default_cell_seeds_head")
    short = short[short.seed.isin(range(5))]
    print("learner | " + " | ".join(f"after {e}" for e in POINTS) + " | 960 vs 240")
    at = {}
    for a in LEARNERS:
        if a not in set(long.algorithm):
            print(f"{a}: not in results/budget_960")
            continue
        at[a] = {e: per_seed(long, a, e) for e in POINTS}
        seeds = sorted(at[a][960])
        x240 = np.array([at[a][240][s] for s in seeds])
        x960 = np.array([at[a][960][s] for s in seeds])
        test = stats.paired_test(x960, x240)
        print(f"{a} | " + " | ".join(fmt(at[a][e]) for e in POINTS)
              + f" | {_lower(x960.mean(), x240.mean())}, paired t on log U "
              f"p = {test.t_p_value:.3f}, per seed 240 -> 960: "
              + ", ".join(f"{u:.3f}->{v:.3f}" for u, v in zip(x240, x960, strict=True)))
        if a in set(short.algorithm):
            ref = per_seed(short, a)
            same = all(ref[s] == at[a][240][s] for s in seeds if s in ref)
            print(f"  the 960-episode run's evaluation at 240 equals the 240-episode run's "
                  f"final one on every seed: {same}")
    for b in BASELINES:
        if b in set(long.algorithm):
            print(f"{b}: {fmt(per_seed(long, b))}")
    if "ma_sd3" in at:
        a = np.array(list(at["ma_sd3"][960].values()))
        for other in LEARNERS[1:]:
            if other in at:
                b = np.array(list(at[other][960].values()))
                p = sps.mannwhitneyu(a, b).pvalue
                print(f"at 960: ma_sd3 {a.mean():.3f} vs {other} {b.mean():.3f} "
                      f"({_lower(a.mean(), b.mean())}), Mann-Whitney p = {p:.3f}")


def _lower(x: float, ref: float) -> str:
    """'15.1% lower' or '4.0% higher' (x against ref)."""
    change = 1 - x / ref
    return f"{abs(change):.1%} {'lower' if change >= 0 else 'higher'}"


if __name__ == "__main__":
    main()
