"""Would longest-first ordering shorten the recipe reproduction? (README, issue 9's time goal.)

Costs every stack of ``reproduce all --sweeps sweeps/recipe_v3_tuned`` from an empty folder with
the dry run's cost model, then simulates list scheduling on 2 workers (a free worker takes the
next stack) in the sweeps' order and longest first.

    python docs/probes/stack_order.py
"""

import heapq
from pathlib import Path

from uavsearch import cost, sweep
from uavsearch.cli.figure_cmds import reproduce_cells

ROOT = Path(__file__).resolve().parents[2]


def makespan(seconds, workers=2):
    free = [0.0] * workers
    for s in seconds:
        heapq.heappush(free, heapq.heappop(free) + s)
    return max(free)


def main():
    cells, _ = reproduce_cells("all", "quick", ROOT / "sweeps" / "recipe_v3_tuned")
    stacks = sweep._jobs(list(cells.values()), "cpu")
    m = cost.load_measurements()
    secs = [cost.estimate([st], m, workers=1).seconds for st in stacks]
    print(f"{len(stacks)} stacks; sum / 2 = {sum(secs) / 120:.1f} min, longest {max(secs) / 60:.1f} min")
    print(f"sweeps' order: {makespan(secs) / 60:.1f} min")
    print(f"longest first: {makespan(sorted(secs, reverse=True)) / 60:.1f} min")


if __name__ == "__main__":
    main()
