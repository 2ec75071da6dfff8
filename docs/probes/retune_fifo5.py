"""A repeatable re-tune and its reporting runs (docs/recipe_tuning.md, "A repeatable re-tune").

Reads the FIFO search with five tuning seeds (``docs/probes/tune_recheck/quick_fifo5_*.toml``:
every trial's point and final score), the reporting cells trained with its choices
(``results/retune_fifo5/``: quick, recipe v3, default cell, seeds 0-14, 240 episodes) and the
cells of the committed tuned settings on the same seeds at the current training code
(``results/default_cell_seeds_head/``); prints the search table, each learner's final average
uncertainty per seed with its mean and 95 % CI, and MA-SD3 against each other learner (relative
reduction with its paired-bootstrap CI, paired t on log U, Holm over the comparisons).

    python docs/probes/retune_fifo5.py
"""

import tomllib
from pathlib import Path

from uavsearch import figures, results, stats

REPO = Path(__file__).resolve().parents[2]
SEARCH = sorted((REPO / "docs" / "probes" / "tune_recheck").glob("quick_fifo5_*.toml"))[-1]
NEW = REPO / "results" / "retune_fifo5"
OLD = REPO / "results" / "default_cell_seeds_head"
LEARNERS = ("ma_sd3", "ma_td3", "ma_ddpg", "sd3_joint")
SEEDS = range(15)


def finals(folder: Path, algorithm: str) -> dict[int, float]:
    """Seed -> final average uncertainty (last evaluation, mean of its episodes)."""
    frame = results.load(folder)
    frame = frame[(frame.algorithm == algorithm) & frame.seed.isin(SEEDS)]
    if frame.empty:
        return {}
    last = figures.final_eval_rows(frame)
    return last.groupby("seed").avg_uncertainty.mean().to_dict()


def main() -> None:
    search = tomllib.loads(SEARCH.read_text())
    print(f"search: {SEARCH.relative_to(REPO)} (seeds {search['meta']['tuning_seeds']})")
    for algorithm in LEARNERS:
        table = search[algorithm]["result"]["table"]
        scores = ", ".join(
            f"lr {row['actor_lr']:.2g}/{row['critic_lr']:.2g} -> {row['eval_avg_uncertainty']:.4f}"
            for row in table
        )
        print(f"  {algorithm}: {scores}")
    print("reporting seeds 0-14, default cell (new choice | committed tuned settings, same code)")
    new = {a: finals(NEW, a) for a in LEARNERS}
    old = {a: finals(OLD, a) for a in LEARNERS}
    for algorithm in LEARNERS:
        for name, by_seed in (("new", new[algorithm]), ("committed", old[algorithm])):
            if not by_seed:
                continue
            values = [by_seed[s] for s in sorted(by_seed)]
            ci = stats.mean_ci(values)
            text = " ".join(f"{v:.3f}" for v in values)
            print(
                f"  {algorithm} {name}: {text}  mean {ci.estimate:.3f} [{ci.low:.3f}, {ci.high:.3f}]"
            )
    # each learner: the new choice against the committed settings, same seeds and code
    for algorithm in LEARNERS:
        common = sorted(set(new[algorithm]) & set(old[algorithm]))
        if len(common) >= 2:
            a = [new[algorithm][s] for s in common]
            b = [old[algorithm][s] for s in common]
            red, test = stats.relative_reduction(a, b), stats.paired_test(a, b)
            print(
                f"  {algorithm} new vs committed settings: {100 * red.estimate:.1f} % "
                f"[{100 * red.low:.1f}, {100 * red.high:.1f}] lower, paired t on log U "
                f"p = {test.t_p_value:.3f}, n = {test.n_pairs}"
            )
    # MA-SD3 against each learner, every learner with the new search's choice
    tests = []
    for other in LEARNERS[1:]:
        common = sorted(set(new["ma_sd3"]) & set(new[other]))
        if len(common) < 2:
            continue
        a = [new["ma_sd3"][s] for s in common]
        b = [new[other][s] for s in common]
        tests.append((other, stats.relative_reduction(a, b), stats.paired_test(a, b)))
    adjusted = stats.holm([t.t_p_value for _, _, t in tests]) if tests else []
    for (other, red, test), p_holm in zip(tests, adjusted, strict=True):
        print(
            f"  MA-SD3 vs {other}: {100 * red.estimate:.1f} % [{100 * red.low:.1f}, "
            f"{100 * red.high:.1f}] lower, paired t on log U p = {test.t_p_value:.3f} "
            f"(Holm {p_holm:.3f}), n = {test.n_pairs}"
        )


if __name__ == "__main__":
    main()
