"""Probe (E16, not a framework option): the learner sees reward per unit of time.

Stored training rewards r become r * tau_move / slot_s (tau_move = cell side / horizontal speed,
the straight move time; slot_s = the slot's charged duration), so a slot that takes longer earns
proportionally less; evaluation, metrics and the simulator are untouched. Otherwise = the
tuned recipe v3 MA-SD3 of sweeps/tuned/quick.toml. Usage: probe_time.py per_second=0|1 seeds=...
"""
import json, sys, time, collections
import numpy as np
import torch
torch.set_num_threads(1)
from uavsearch import stacked, train as T

V = dict(a.split("=", 1) for a in sys.argv[1:])
per_second = V.pop("per_second", "1") == "1"
seeds = [int(s) for s in V.pop("seeds", "100,101,102,103,104").split(",")]
algo = V.pop("algo", "ma_sd3"); scale = V.pop("scale", "quick")
orig_init = stacked._Stack.__init__

def patched_init(self, *a, **k):
    orig_init(self, *a, **k)
    env = self.train_env
    if env is None or not per_second:
        return
    tau = env.cfg.cell_side_m / env.cfg.horizontal_speed_mps
    step0 = env.step
    def step(actions):
        out = step0(actions)
        slot = np.asarray(out.info["slot_s"], dtype=np.float64)
        factor = np.where(slot > 1e-9, tau / np.maximum(slot, 1e-9), 1.0)
        out.rewards = (out.rewards * factor[:, None]).astype(out.rewards.dtype)
        return out
    env.step = step
stacked._Stack.__init__ = patched_init

cfgs = [T.RunConfig.from_scale(algo, scale, seed=s, recipe="v3", tuned=scale == "quick") for s in seeds]
t0 = time.time()
res = T.run_stack(cfgs)
finals, diag = [], []
for r in res:
    ev = [e for e in r.episodes if e["phase"] == "eval"]
    end = max(e["train_episodes_done"] for e in ev)
    f = [e for e in ev if e["train_episodes_done"] == end]
    finals.append(sum(e["avg_uncertainty"] for e in f) / len(f))
    d = r.diagnostics[-1]
    dg = sum(d.get(f"direction_share_{x}", 0.0) for x in ("NE", "SE", "SW", "NW"))
    diag.append({"slots": round(d["slots"], 1), "slot_s": round(240.0 / d["slots"], 2), "diagonal": round(dg, 3),
                 "reversal": round(d["reversal_share"], 3), "cells_per_slot": round(d["cells_per_slot"], 3),
                 "lam_u": round(d["mean_offload_uav"], 3), "lam_v": round(d["mean_offload_gv"], 3)})
curve = collections.defaultdict(list)
for r in res:
    for e in r.episodes:
        if e["phase"] == "eval":
            curve[e["train_episodes_done"]].append(e["avg_uncertainty"])
print(json.dumps({"per_second": per_second, "seeds": seeds, "wall": round(time.time() - t0),
                  "finals": [round(x, 4) for x in finals], "mean": round(float(np.mean(finals)), 4),
                  "curve": {k: round(float(np.mean(v)), 3) for k, v in sorted(curve.items())}, "diag": diag}))
