"""Shared by the probe drivers: one JSON line per probe run (final evaluation per seed, the mean
curve over seeds and the last evaluation's diagnostics)."""
import collections
import json

import numpy as np


def summary(res, **head) -> str:
    """``res``: ``train.run_stack`` results; ``head``: keys put first (the probe's settings)."""
    finals, diag = [], []
    for r in res:
        ev = [e for e in r.episodes if e["phase"] == "eval"]
        end = max(e["train_episodes_done"] for e in ev)
        f = [e for e in ev if e["train_episodes_done"] == end]
        finals.append(sum(e["avg_uncertainty"] for e in f) / len(f))
        d = r.diagnostics[-1]
        dg = sum(d.get(f"direction_share_{x}", 0.0) for x in ("NE", "SE", "SW", "NW"))
        diag.append({"slots": round(d["slots"], 1), "slot_s": round(240.0 / d["slots"], 2),
                     "diagonal": round(dg, 3), "reversal": round(d["reversal_share"], 3),
                     "cells_per_slot": round(d["cells_per_slot"], 3),
                     "lam_u": round(d["mean_offload_uav"], 3), "lam_v": round(d["mean_offload_gv"], 3)})
    curve = collections.defaultdict(list)
    for r in res:
        for e in r.episodes:
            if e["phase"] == "eval":
                curve[e["train_episodes_done"]].append(e["avg_uncertainty"])
    return json.dumps({**head, "finals": [round(x, 4) for x in finals],
                       "mean": round(float(np.mean(finals)), 4),
                       "curve": {k: round(float(np.mean(v)), 3) for k, v in sorted(curve.items())},
                       "diag": diag})
