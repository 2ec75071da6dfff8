"""Probes E17/E18 (not framework options; docs/recipe_tuning.md), tuned v3 MA-SD3, quick, tuning
seeds 100-104. Usage: e17_e18_smdp_discount_gamma.py mode=smdp [ref=2.069] | mode=gamma value=0.97
mode=smdp: the stored 'done' becomes 1 - (1-d) gamma^(slot_s/tau_ref - 1), so the critic's target is
  r + gamma^(slot_s/tau_ref) (1-d) V' (semi-Markov discount: a longer slot discounts the future more);
  tau_ref = ref seconds (default 240/116, greedy_local's mean slot at the default cell).
mode=gamma: gamma overridden (value=...), nothing else changed.
"""
import sys, time
import numpy as np
import torch
torch.set_num_threads(1)
from uavsearch import stacked, train as T
from _summary import summary  # docs/probes/_summary.py (run from this folder or with it on sys.path)

V = dict(a.split("=", 1) for a in sys.argv[1:])
mode = V.pop("mode", "smdp")
seeds = [int(s) for s in V.pop("seeds", "100,101,102,103,104").split(",")]
tau_ref = float(V.pop("ref", str(240.0 / 116.0)))
value = float(V.pop("value", "0.97"))
orig_init = stacked._Stack.__init__

def patched_init(self, *a, **k):
    orig_init(self, *a, **k)
    env, learner = self.train_env, self.learner
    if env is None or mode != "smdp":
        return
    gamma = self.gamma
    last = {}
    step0 = env.step
    def step(actions):
        out = step0(actions)
        last["slot"] = np.asarray(out.info["slot_s"], dtype=np.float64)
        return out
    env.step = step
    store0 = learner.store
    def store(obs, state, actions, rewards, next_obs, next_state, done, active=None):
        d = np.asarray(done, dtype=np.float64)
        extra = gamma ** (last["slot"] / tau_ref - 1.0)  # [S]
        d2 = 1.0 - (1.0 - d) * extra[:, None]
        return store0(obs, state, actions, rewards, next_obs, next_state, d2.astype(np.float32), active)
    learner.store = store
stacked._Stack.__init__ = patched_init

cfgs = []
for s in seeds:
    c = T.RunConfig.from_scale("ma_sd3", "quick", seed=s, recipe="v3", tuned=True)
    if mode == "gamma":
        c = c.model_copy(update={"learner": c.learner.model_copy(update={"gamma": value})})
    cfgs.append(c)
print("gamma", cfgs[0].learner.gamma, "mode", mode, flush=True)
t0 = time.time()
res = T.run_stack(cfgs)
print(summary(res, mode=mode, value=value, ref=tau_ref, seeds=seeds, wall=round(time.time() - t0)))
