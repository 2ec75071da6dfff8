"""Write the `reproduce` section of BENCHMARKS.md from a real `uavsearch reproduce` run.

Usage: python benchmarks/reproduce_report.py figures/reproduce_timing.json results/quick

Reads the per-stage wall times that `uavsearch reproduce` wrote and the per-cell training wall
time recorded in the Parquet rows (`wall_s` of a cell's last row), and writes
`benchmarks/results/reproduce.md` and `reproduce.json`. Run it right after the run that trained
the cells: a later re-run skips finished cells and records only the figure stages.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from uavsearch import results

OUT = Path(__file__).resolve().parent / "results"


def main(timing_path: str, results_dir: str) -> None:
    timing = json.loads(Path(timing_path).read_text())
    frame = results.load(results_dir)
    per_cell = frame.groupby(["algorithm", "cell_id"]).wall_s.max().reset_index()
    by_algo = per_cell.groupby("algorithm").wall_s.agg(["count", "mean", "sum"]).sort_values("sum")
    stages = timing["stages_s"]
    lines = [
        f"## One-command reproduction (`uavsearch reproduce {timing['target']} --scale {timing['scale']}`)",
        "",
        f"Machine: {timing['machine']['cpus']} cores, {timing['machine']['platform']}, Python "
        f"{timing['machine']['python']}; backend {timing['backend']}. Cells: {timing['cells']} "
        f"({timing['cells_finished_now']} trained in this run, {timing['cells_skipped']} already "
        f"done, {len(timing['cells_failed'])} failed). The cores were shared with other jobs "
        "during the run, so the times are upper bounds.",
        "",
        "| stage | wall s |",
        "|---|---:|",
        *[f"| {name} | {seconds:.1f} |" for name, seconds in stages.items()],
        "",
        f"Total: {stages['total'] / 60:.1f} min (goal: within 60 min at quick scale on this "
        f"2-core machine: {'met' if stages['total'] <= 3600 else 'MISSED'}).",
        "",
        "Training wall time per cell (from the rows' `wall_s`; cells ran 2 at a time):",
        "",
        "| algorithm | cells | mean s per cell | total s |",
        "|---|---:|---:|---:|",
        *[
            f"| {algo} | {row['count']:.0f} | {row['mean']:.1f} | {row['sum']:.0f} |"
            for algo, row in by_algo.iterrows()
        ],
        "",
    ]
    OUT.mkdir(exist_ok=True)
    (OUT / "reproduce.md").write_text("\n".join(lines))
    payload = {
        "timing": timing,
        "cell_seconds_by_algorithm": by_algo.reset_index().to_dict("records"),
    }
    (OUT / "reproduce.json").write_text(json.dumps(payload, indent=2, sort_keys=True) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main(*sys.argv[1:3])
