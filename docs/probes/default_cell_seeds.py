"""The default cell with more reporting seeds, from the committed parts (README "Known gaps").

Reads ``results/default_cell_seeds_head/`` (trained at the current training code),
``results/default_cell_seeds_faf3c7c/`` (trained at faf3c7c, the commit of the committed recipe
cells) and the committed seeds 0-4 in ``results/quick/``; prints each learner's final average
uncertainty per seed (last evaluation, mean of its episodes), the learner-vs-learner tests at
the current code over the common seeds, and the current code against faf3c7c per learner.
The cells: quick, recipe v3 with the tuned settings, the default scenario, 240 episodes.

    python docs/probes/default_cell_seeds.py
"""

from pathlib import Path

import numpy as np
from scipy import stats

from uavsearch import figures, results
from uavsearch.train import RunConfig

ROOT = Path(__file__).resolve().parents[2] / "results"
LEARNERS = ("ma_sd3", "ma_td3", "ma_ddpg")


def finals(folder: Path, algorithm: str, seeds=None) -> dict[int, float]:
    ids = None
    if seeds is not None:
        ids = {RunConfig.from_scale(algorithm, "quick", s, recipe="v3", tuned=True).cell_id()
               for s in seeds}
    frame = results.load(folder, include=ids)
    last = figures.final_eval_rows(frame[frame.algorithm == algorithm])
    return last.groupby("seed").avg_uncertainty.mean().to_dict()


def describe(name: str, by_seed: dict[int, float]) -> None:
    x = np.array(list(by_seed.values()))
    seeds = sorted(by_seed)
    print(f"  {name}: seeds {seeds[0]}-{seeds[-1]} (n={len(x)}) mean {x.mean():.3f} median "
          f"{np.median(x):.3f} above 0.09: {(x > 0.09).sum()} max {x.max():.3f}")


def main() -> None:
    head = {a: finals(ROOT / "default_cell_seeds_head", a) for a in LEARNERS}
    old = {}
    for a in LEARNERS:
        old[a] = finals(ROOT / "quick", a, seeds=range(5))
        if a != "ma_sd3":
            old[a].update(finals(ROOT / "default_cell_seeds_faf3c7c", a))
    for a in LEARNERS:
        print(a)
        describe("now", head[a])
        describe("faf3c7c (0-4 committed)", old[a])
        common = sorted(set(head[a]) & set(old[a]))
        if len(common) > 5:
            p = stats.mannwhitneyu([head[a][s] for s in common], [old[a][s] for s in common])
            print(f"  now vs faf3c7c over seeds {common[0]}-{common[-1]}: Mann-Whitney "
                  f"p = {p.pvalue:.3f}")
            for lo, hi in ((0, 14), (15, 29)):  # the finding (0-14), then its replication
                part = [s for s in common if lo <= s <= hi]
                if len(part) > 5:
                    x = [head[a][s] for s in part]
                    y = [old[a][s] for s in part]
                    p = stats.mannwhitneyu(x, y)
                    print(f"    seeds {lo}-{hi}: now {np.mean(x):.3f} vs faf3c7c "
                          f"{np.mean(y):.3f}, Mann-Whitney p = {p.pvalue:.3f}")
    for other in LEARNERS[1:]:
        common = sorted(set(head["ma_sd3"]) & set(head[other]))
        halves = [(common[0], common[-1])]
        if common[-1] >= 29:  # seeds 0-14 (the finding), 15-29 (its replication), 0-29
            halves = [(0, 14), (15, 29), (0, 29)]
        for lo, hi in halves:
            part = [s for s in common if lo <= s <= hi]
            a = np.array([head["ma_sd3"][s] for s in part])
            b = np.array([head[other][s] for s in part])
            print(f"now, ma_sd3 vs {other}, seeds {lo}-{hi}: {a.mean():.3f} vs "
                  f"{b.mean():.3f} ({1 - a.mean() / b.mean():.1%} lower), Mann-Whitney "
                  f"p = {stats.mannwhitneyu(a, b).pvalue:.4f}, paired t on log U "
                  f"p = {stats.ttest_rel(np.log(a), np.log(b)).pvalue:.4f}")


if __name__ == "__main__":
    main()
