"""The figure grids with a floor of 16 728 training env steps per run, against equal episodes.

For each grid spec of ``sweeps/steps_floor/`` (accuracy, pairs, jammer; quick, recipe v3 with
the tuned settings, reporting seeds 0-4), reads its cells in ``results/steps_floor/`` and the
same cells without the floor (``sweeps/recipe_v3_tuned/``, 240 training episodes) in
``results/quick/``, both through ``figures.final_evaluation`` (the numbers every figure plots).
Prints per grid point and learner: the mean final average uncertainty under the floor and at
240 episodes (paired over seeds: paired t on log U); then, per point, MA-SD3 against MA-TD3
under both budgets (paired t on log U, Holm over the points of a grid within each budget); and
the fewest env steps any run under the floor took. Points whose cells are not all there yet are
skipped and named. The 240-episode cells were trained at older commits (their parts say which):
a seed's run there and under the floor are two draws, compared as distributions.

    python docs/probes/steps_floor_sweeps.py
"""

from pathlib import Path

import numpy as np

from uavsearch import figures, results, stats
from uavsearch.spec import load_spec

ROOT = Path(__file__).resolve().parents[2]
GRIDS = {"accuracy": "detection_accuracy", "pairs": "pairs", "jammer": "jammer_power_w"}
LEARNERS = ("ma_sd3", "ma_td3", "ma_ddpg", "sd3_joint", "ma_sd3_tp")


def finals(results_dir: Path, spec: Path) -> dict[tuple[str, float], dict[int, float]]:
    """(algorithm, axis value) -> seed -> final average uncertainty (cells present only)."""
    table = figures.final_evaluation(results_dir, spec, "quick", allow_missing=True)
    axis = GRIDS[spec.stem]
    out: dict[tuple[str, float], dict[int, float]] = {}
    for (algorithm, value), rows in table.groupby(["algorithm", axis]):
        out[(str(algorithm), float(value))] = dict(
            zip(rows.seed, rows.avg_uncertainty, strict=True)
        )
    return out


def main() -> None:
    floor_dir, equal_dir = ROOT / "results" / "steps_floor", ROOT / "results" / "quick"
    train = results.load(floor_dir)
    train = train[train.phase == "train"]
    for name, axis in GRIDS.items():
        spec = ROOT / "sweeps" / "steps_floor" / f"{name}.toml"
        floor = finals(floor_dir, spec)
        equal = finals(equal_dir, ROOT / "sweeps" / "recipe_v3_tuned" / f"{name}.toml")
        values = [float(v) for v in load_spec(spec).grid_for("quick")[axis]]
        print(f"\n== {name} ({axis}); final avg uncertainty, seeds 0-4: floor / 240 episodes")
        duels: dict[str, list[tuple[float, float, float, float]]] = {"floor": [], "equal": []}
        for value in values:
            cells = [(a, value) in floor and len(floor[(a, value)]) == 5 for a in LEARNERS]
            if not all(cells):
                missing = [a for a, ok in zip(LEARNERS, cells, strict=True) if not ok]
                print(f"{axis} = {value:g}: not all there yet ({', '.join(missing)})")
                continue
            parts = []
            for a in LEARNERS:
                f, e = floor[(a, value)], equal.get((a, value), {})
                seeds = sorted(set(f) & set(e))
                text = f"{a} {np.mean(list(f.values())):.3f}"
                if len(seeds) >= 2:
                    test = stats.paired_test([f[s] for s in seeds], [e[s] for s in seeds])
                    text += f" / {np.mean([e[s] for s in seeds]):.3f} (p = {test.t_p_value:.2f})"
                parts.append(text)
            print(f"{axis} = {value:g}: " + "; ".join(parts))
            for budget, table in (("floor", floor), ("equal", equal)):
                sd3, td3 = table.get(("ma_sd3", value), {}), table.get(("ma_td3", value), {})
                seeds = sorted(set(sd3) & set(td3))
                if len(seeds) >= 2:
                    x, y = [sd3[s] for s in seeds], [td3[s] for s in seeds]
                    test = stats.paired_test(x, y)
                    duels[budget].append((value, np.mean(x), np.mean(y), test.t_p_value))
        for budget, rows in duels.items():
            if not rows:
                continue
            adjusted = stats.holm([r[3] for r in rows])
            text = "; ".join(
                f"{v:g}: {x:.3f} vs {y:.3f} ({1 - x / y:+.0%}, Holm p = {p:.2f})"
                for (v, x, y, _), p in zip(rows, adjusted, strict=True)
            )
            label = "under the floor" if budget == "floor" else "at 240 episodes"
            print(f"MA-SD3 vs MA-TD3 {label}: {text}")
    cells = set()
    for name in GRIDS:
        spec = ROOT / "sweeps" / "steps_floor" / f"{name}.toml"
        cells |= {c.cell_id() for c in load_spec(spec).cells("quick") if c.learner}
    runs = train[train.cell_id.isin(cells)].groupby(["cell_id", "seed"]).env_steps.max()
    print(f"\nfloor runs of these grids: {len(runs)}, fewest env steps {runs.min():,}")


if __name__ == "__main__":
    main()
