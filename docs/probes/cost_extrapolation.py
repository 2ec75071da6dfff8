"""How the cost model extrapolates a learner's cost to a longer budget, checked on measured runs.

The dry run costs a learner cell from committed 240-episode parts. ``results/budget_960/`` holds
960-episode stacks (5 seeds each, quick, recipe v3 with the tuned settings, the default cell),
so their first 240 episodes are a 240-episode part and the rest says what the extrapolation
should have given. This cuts every 960-episode part at 240 training episodes, builds its
``cost.PartCost`` from that cut alone, and predicts the stack's wall time at 480, 720 and 960
episodes two ways:

- ``mean``: the cut's mean seconds per episode times the budget (the model before this probe);
- ``late``: ``PartCost.seconds``: the cut's total plus its second half's seconds per episode for
  each further episode, plus the updates of the steps past warm-up that the cut never reached
  (at the cost of one update of the whole 5-seed stack, ``benchmarks/results/update_stack_size.json``).

Both run in the stack's own wall-clock units (no stacking gain enters: the stack is the same
one), on the same host, the same run: what is left is the extrapolation, and whatever load the
host had later in the run. The stack's wall time at episode e is the latest of its seeds' rows.

Then the dry run's own estimate of each stack (``cost.estimate`` on the committed benchmarks and
``results/quick``, as ``uavsearch sweep sweeps/budget_960/convergence.toml --dry-run`` costs it)
at 240 and 960 episodes, with the mean rule and the late rule, against the measured stacks.

    python docs/probes/cost_extrapolation.py

``tests/test_sweep_cost.py`` asserts on :func:`predict` at 960 episodes.
"""

import json
from dataclasses import replace
from pathlib import Path

from uavsearch import cost, results

ROOT = Path(__file__).resolve().parents[2]
FOLDER = ROOT / "results" / "budget_960"
LEARNERS = ("ma_sd3", "ma_td3", "ma_ddpg", "sd3_joint", "ma_sd3_tp")
CUT, POINTS, STACK = 240, (480, 720, 960), 5


def stack_update_ms() -> dict[str, float]:
    """Algorithm -> CPU ms of one update of a whole 5-seed stack (bench_stack_size.py): the
    parts here are in the stack's own wall time, and each update steps every seed of it."""
    data = json.loads((ROOT / "benchmarks" / "results" / "update_stack_size.json").read_text())
    return {
        run["algorithm"]: next(r["cpu_median_ms"] for r in run["rows"] if r["seeds"] == STACK)
        for run in data["runs"]
    }


def predict(
    algorithm: str, budgets: tuple[int, ...] = POINTS
) -> list[tuple[int, float, float, float]]:
    """Per budget: (budget, measured stack wall s, mean-rule s, late-rule s), each from the
    latest of the stack's 5 seeds, the rules from each part cut at ``CUT`` episodes."""
    update_ms = stack_update_ms()[algorithm]
    parts = sorted((FOLDER / f"algorithm={algorithm}").glob("part-*.parquet"))
    assert len(parts) == STACK, f"{algorithm}: {len(parts)} parts"
    runs = []
    for part in parts:
        rows, _ = cost.part_rows(part)
        learner = results.read_metadata(part)["config"]["learner"]
        runs.append((rows, cost.part_cost(rows[:CUT], rows[CUT - 1][1], 1.0, learner)))
    return [
        (
            budget,
            max(rows[budget - 1][1] for rows, _ in runs),
            max(cut.per_episode * budget for _, cut in runs),
            max(cut.seconds(budget, update_ms) for _, cut in runs),
        )
        for budget in budgets
    ]


def main() -> None:
    print(f"stack wall time (min) at each budget, predicted from its first {CUT} episodes")
    print("learner     budget  measured   mean (x low)   late (x low)")
    for algorithm in LEARNERS:
        for budget, measured, mean, late in predict(algorithm):
            print(
                f"{algorithm:11s} {budget:6d}  {measured / 60:8.1f}   {mean / 60:6.1f} "
                f"({measured / mean:.2f}x)  {late / 60:6.1f} ({measured / late:.2f}x)"
            )
    dry_run()


def estimate(m: cost.Measurements, algorithm: str, budget: int, late: bool) -> float:
    """The dry run's seconds for a 5-seed stack of ``algorithm`` at ``budget`` episodes
    (``late=False``: every part's late rate dropped, i.e. the mean rule)."""
    from uavsearch.train import RunConfig

    stack = [
        RunConfig.from_scale(algorithm, "quick", s, recipe="v3", tuned=True, budget=budget)
        for s in range(STACK)
    ]
    if not late:
        m = cost.Measurements(**m.__dict__)
        m.same_cell_costs = {
            k: [replace(p, late_s=0.0) for p in v] for k, v in m.same_cell_costs.items()
        }
        m.recipe_cells = {k: [replace(p, late_s=0.0) for p in v] for k, v in m.recipe_cells.items()}
    seconds = cost.estimate([stack], m, workers=1).seconds
    assert seconds is not None, algorithm
    return seconds


def dry_run() -> None:
    """The dry run's estimate of each 5-seed stack (from the committed benchmarks and
    ``results/quick``) at 240 and 960 episodes against the measured stack, with the mean rule
    (every part's late rate dropped) and the late rule."""
    m = cost.load_measurements()
    print("\ndry-run estimate of each 5-seed stack (min) against the measured stack")
    print("learner     est 240  meas 240 (x)   est 960 mean (x)   est 960 late (x)   meas 960")
    for algorithm in LEARNERS:
        measured = {b: wall for b, wall, _, _ in predict(algorithm, (CUT, 960))}
        e240, mean960, late960 = (
            estimate(m, algorithm, b, late) for b, late in ((CUT, True), (960, False), (960, True))
        )
        print(
            f"{algorithm:11s} {e240 / 60:7.1f}  {measured[CUT] / 60:8.1f} "
            f"({measured[CUT] / e240:.2f}x)  {mean960 / 60:8.1f} ({measured[960] / mean960:.2f}x)"
            f"      {late960 / 60:6.1f} ({measured[960] / late960:.2f}x)     "
            f"{measured[960] / 60:6.1f}"
        )


if __name__ == "__main__":
    main()
