"""How often did the old `tune` partway score mix episodes? (the bug fixed in 0e66539)

The old rule reported, when the slower of a trial's seeds evaluated at episode e, the mean of
each seed's *latest* evaluation, which for a faster seed could be from a later episode. This
replays that rule on the committed stacks of ``results/quick``: the seeds of every learner stack
of 2 or more seeds paired as (0, 1), (2, 3), each evaluation episode e > 0 (a multiple of
``eval_every``) timed by the later seed's eval row (``wall_s``, one clock per stack), and counted
as mixed if either seed's latest evaluation at that time is past e. Other seeds and settings
than the tuning trials' (seeds 100-101): an estimate of the frequency, not of ASHA's decisions.

    python docs/probes/asha_mixed_reports.py
"""

import collections
import json
from pathlib import Path

import pyarrow.parquet as pq

from uavsearch import results

ROOT = Path(__file__).resolve().parents[2] / "results" / "quick"


def main() -> None:
    stacks: dict[tuple, dict[int, tuple]] = collections.defaultdict(dict)
    for part in sorted(ROOT.glob("algorithm=*/part-*.parquet")):
        meta = results.read_metadata(part)
        cfg, learner = meta["config"], meta["config"].get("learner")
        seeds = tuple((meta.get("cell_meta") or {}).get("stack_seeds") or [])
        if not learner or len(seeds) < 2:
            continue
        recipe = "ranked codec (v3 recipes)" if learner.get("codec") == "ranked" else "other"
        table = pq.read_table(part, columns=["phase", "train_episodes_done", "wall_s"])
        rows = table.to_pandas()
        evals = rows[rows.phase == "eval"].groupby("train_episodes_done").wall_s.max()
        key = (cfg["algorithm"], recipe, seeds, json.dumps(cfg["scenario"], sort_keys=True),
               json.dumps(learner, sort_keys=True), cfg["budget"])  # fmt: skip
        stacks[key][cfg["seed"]] = (evals, cfg["eval_every"])
    counts: dict[tuple[str, str], list[int]] = collections.defaultdict(lambda: [0, 0])
    for key, by_seed in stacks.items():
        ordered = sorted(by_seed)
        for a, b in zip(ordered[::2], ordered[1::2], strict=False):
            (ea, every), (eb, _) = by_seed[a], by_seed[b]
            for e in sorted(set(ea.index) & set(eb.index)):
                if e == 0 or e % every:
                    continue
                t = max(ea[e], eb[e])
                latest = [max(x for x in ev.index if ev[x] <= t) for ev in (ea, eb)]
                counts[key[:2]][0] += 1
                counts[key[:2]][1] += any(x != e for x in latest)
    for (algorithm, recipe), (n, mixed) in sorted(counts.items()):
        print(f"{algorithm:10s} {recipe:26s} {mixed:3d} of {n:4d} reports mixed ({mixed / n:.1%})")


if __name__ == "__main__":
    main()
