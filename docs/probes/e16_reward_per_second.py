"""Probe (E16, not a framework option): the learner sees reward per unit of time.

Stored training rewards r become r * tau_move / slot_s (tau_move = cell side / horizontal speed,
the straight move time; slot_s = the slot's charged duration), so a slot that takes longer earns
proportionally less; evaluation, metrics and the simulator are untouched. Otherwise = the
tuned recipe v3 MA-SD3 of sweeps/tuned/quick.toml. Usage: probe_time.py per_second=0|1 seeds=...
"""
import sys, time
import numpy as np
import torch
torch.set_num_threads(1)
from uavsearch import stacked, train as T
from _summary import summary  # docs/probes/_summary.py (run from this folder or with it on sys.path)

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
print(summary(res, per_second=per_second, seeds=seeds, wall=round(time.time() - t0)))
