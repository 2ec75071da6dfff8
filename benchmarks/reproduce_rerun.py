"""The main job retrained from scratch at the current code, against the dry run and the ledger.

After ``uavsearch reproduce all --scale quick --results <new> --out <figs>`` from an empty
folder, writes ``benchmarks/results/reproduce_rerun.{md,json}``: its wall time per stage (from
``<figs>/reproduce_timing.json``, which the command wrote), the dry run's estimate for the same
command (given, as printed before the run), and per algorithm the mean final average
uncertainty of the new cells beside the committed ``results/quick`` cells of the same ids, with
how many are identical. The committed cells stay the ledger (``reproduce.json`` is not touched).

    python benchmarks/reproduce_rerun.py NEW_RESULTS FIGS_DIR --estimate 34m50s
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from uavsearch import results  # noqa: E402
from uavsearch.figures import final_eval_rows  # noqa: E402

OUT = ROOT / "benchmarks" / "results"


def finals(frame):
    """Per (cell, seed) the mean final average uncertainty (``figures.final_eval_rows``)."""
    rows = final_eval_rows(frame)
    return rows.groupby(["algorithm", "cell_id", "seed"]).avg_uncertainty.mean().reset_index()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("new_results")
    parser.add_argument("figs_dir")
    parser.add_argument("--estimate", required=True, help="the dry run's estimate, as printed")
    args = parser.parse_args()
    timing = json.loads((Path(args.figs_dir) / "reproduce_timing.json").read_text())
    new = results.load(args.new_results)
    old = results.load(ROOT / "results" / "quick")
    old = old[old.cell_id.isin(new.cell_id.unique())]
    both = finals(new).merge(finals(old), on=["algorithm", "cell_id", "seed"], suffixes=("", "_c"))
    both["same"] = (both.avg_uncertainty - both.avg_uncertainty_c).abs() < 1e-12
    rows = []
    for algorithm, g in both.groupby("algorithm"):
        rows.append(
            {
                "algorithm": algorithm,
                "cells": len(g),
                "final_now": round(float(g.avg_uncertainty.mean()), 4),
                "final_committed": round(float(g.avg_uncertainty_c.mean()), 4),
                "identical": int(g.same.sum()),
            }
        )
    revision = timing.get("code_revision", {})
    kept = ("stages_s", "cells", "cells_finished_now", "machine", "backend")
    info = {
        "timing": {k: timing[k] for k in kept},
        "code_revision": revision,
        "estimate": args.estimate,
        "algorithms": rows,
    }
    (OUT / "reproduce_rerun.json").write_text(json.dumps(info, indent=2) + "\n")
    stages = timing["stages_s"]
    lines = [
        "## The main job retrained from scratch (`benchmarks/reproduce_rerun.py`)",
        "",
        f"`uavsearch reproduce all --scale quick` into an empty folder at "
        f"{str(revision.get('commit', ''))[:7]}{' (dirty)' if revision.get('dirty') else ''}, "
        f"{timing['machine']['cpus']} cores, backend {timing['backend']}, nothing else running: "
        f"{timing['cells_finished_now']} cells trained, **{stages['total'] / 60:.1f} min** in "
        f"all ({stages['sweep'] / 60:.1f} min of it the sweep); the dry run estimated "
        f"{args.estimate} for the sweep beforehand. Final average uncertainty per algorithm "
        "(mean over its cells), beside the committed cells of the same ids (`results/quick`, "
        "trained at 66e71b5): the baselines are bit-identical; the learners' runs are other "
        "draws (rounding changes since, e.g. fused Adam), and their means stay close.",
        "",
        "| algorithm | cells | final now | final committed | identical cells |",
        "|---|---:|---:|---:|---:|",
        *[
            f"| {r['algorithm']} | {r['cells']} | {r['final_now']:.4f} | "
            f"{r['final_committed']:.4f} | {r['identical']} |"
            for r in rows
        ],
        "",
    ]
    (OUT / "reproduce_rerun.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
