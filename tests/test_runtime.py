"""uavsearch.runtime: freed tensor memory stays in the process instead of being faulted in again
on every update (the effect and its timing: BENCHMARKS.md, benchmarks/bench_update.py)."""

from __future__ import annotations

import os
import platform
import subprocess
import sys
from pathlib import Path

import pytest

from uavsearch import runtime

TESTS = Path(__file__).resolve().parent

CHILD = """
import resource, statistics, sys
import numpy as np, torch
from uavsearch.runtime import keep_freed_memory
applied = keep_freed_memory()
torch.set_num_threads(1)
from reference_learners import random_transitions
from uavsearch.agents import EnvSpec, LearnerConfig, make_stacked_learner
spec = EnvSpec(n_agents=4, obs_dim=105, state_dim=117, action_dim=7)
cfg = LearnerConfig.from_scale("quick", warmup_steps=0, buffer_size=4000)
stack = make_stacked_learner("ma_sd3", spec, cfg, seeds=list(range(10)))
t = random_transitions(spec, 2000, seed=0)
stack.store(**{k: np.stack([v] * 10) for k, v in t.items()})
for _ in range(3):
    stack.update_with(stack.draw_plan())
faults = []
for _ in range(9):
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    stack.update_with(stack.draw_plan())
    faults.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
print(applied, statistics.median(faults))
"""

glibc = pytest.mark.skipif(
    platform.system() != "Linux" or platform.libc_ver()[0] != "glibc", reason="glibc mallopt"
)


def _faults_per_update(setting: str) -> tuple[bool, float]:
    env = {
        **os.environ,
        "UAVSEARCH_KEEP_FREED_MEMORY": setting,
        "PYTHONPATH": os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH", "")]),
    }
    out = subprocess.run(
        [sys.executable, "-c", CHILD], env=env, capture_output=True, text=True, check=True
    ).stdout.split()
    return out[0] == "True", float(out[1])


@glibc
def test_stacked_updates_stop_faulting_memory_in():
    """10 MA-SD3 seeds stacked, quick sizes, median minor page faults over 9 updates: measured
    ~6 000 with glibc's defaults (the freed temporaries are unmapped or trimmed, then faulted in
    again by the next update), 0-1 with the memory kept. The median, not the mean: with the
    memory kept an occasional update still grows the heap (bursts of 300-2 000 faults, more often
    under load; a CI run's mean was 454 against 2 975)."""
    applied, kept = _faults_per_update("1")
    default_applied, default = _faults_per_update("0")
    assert applied and not default_applied
    assert kept * 10 < default, (kept, default)


def test_opt_out_leaves_the_allocator_alone(monkeypatch):
    monkeypatch.setenv("UAVSEARCH_KEEP_FREED_MEMORY", "0")
    runtime.keep_freed_memory.cache_clear()
    try:
        assert runtime.keep_freed_memory() is False
    finally:
        runtime.keep_freed_memory.cache_clear()
