"""On a CUDA GPU (skipped without one): every learner acts and updates there; a stack of seeds
gives each seed the rows it gives alone, and a resumed stack the rows of an uninterrupted one
(the largest differences printed: exact on CPU, reported on a GPU); a sweep's parts record the
device. Run by benchmarks/gpu_check.sh.

``UAVSEARCH_TEST_DEVICE=cpu`` runs the same checks on the CPU (to check the tests themselves on
a machine without a GPU)."""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pytest
import torch
from reference_learners import random_transitions
from test_agents_stack import GYM_SPEC, MA_SPEC
from test_train_stack import STACK_ALGOS, cfg_for

from uavsearch import results, sweep, train
from uavsearch.agents import LEARNERS, TRAJECTORY_ACTION_DIM, LearnerConfig, make_learner
from uavsearch.spec import load_spec

DEVICE = os.environ.get("UAVSEARCH_TEST_DEVICE", "cuda")
pytestmark = pytest.mark.skipif(
    DEVICE == "cuda" and not torch.cuda.is_available(), reason="needs a CUDA GPU"
)


def _cuda(algorithm: str, seed: int, **kw) -> train.RunConfig:
    return cfg_for(algorithm, seed, **kw).model_copy(update={"device": DEVICE})


def _largest_difference(a: list[dict], b: list[dict]) -> float:
    """Largest |difference| of any numeric column (wall_s aside); a NaN on one side only, or a
    differing non-numeric value, counts as infinite."""
    worst = 0.0
    for x, y in zip(a, b, strict=True):
        for k, v in x.items():
            w = y[k]
            if k == "wall_s":
                continue
            if isinstance(v, bool) or not isinstance(v, int | float):
                worst = worst if v == w else math.inf
            elif math.isnan(v) or math.isnan(w):
                worst = worst if math.isnan(v) and math.isnan(w) else math.inf
            else:
                worst = max(worst, abs(v - w))
    return worst


def _check(differences: dict[str, float]) -> None:
    """Print every difference; exact on CPU, reported only on a GPU (cuBLAS may pick other
    kernels for other batch counts, and a first difference grows chaotically)."""
    for name, worst in differences.items():
        print(f"{name}: largest difference {worst:.3g}")
    if DEVICE == "cpu":
        assert all(v == 0.0 for v in differences.values()), differences


@pytest.mark.parametrize("algorithm", LEARNERS)
def test_every_learner_acts_and_updates_on_the_device(algorithm: str):
    spec = GYM_SPEC if algorithm in ("sd3", "td3", "ddpg") else MA_SPEC
    cfg = LearnerConfig.from_scale("smoke", warmup_steps=0, batch_size=8, buffer_size=200)
    learner = make_learner(algorithm, spec, cfg, seed=0, device=DEVICE)
    t = random_transitions(spec, 50, seed=0)
    if algorithm == "ma_sd3_tp":
        shape = (50, spec.n_agents, TRAJECTORY_ACTION_DIM)
        t["actions"] = np.random.default_rng(0).uniform(-1, 1, shape).astype(np.float32)
    learner.store(**t)
    stats = [learner.update() for _ in range(5)]
    assert learner.learn_steps == 5 and all(stats)
    assert all(math.isfinite(v) for s in stats for v in s.values())
    a = learner.act(t["obs"][:2], t["state"][:2], explore=True)
    assert a.shape[0] == 2 and np.isfinite(a).all()


@pytest.mark.parametrize("algorithm", STACK_ALGOS)
def test_stack_vs_alone_on_the_device(algorithm: str):
    alone = [train.run(_cuda(algorithm, s)) for s in (0, 1, 2)]
    stack = train.run_stack([_cuda(algorithm, s) for s in (0, 1, 2)])
    for a, b in zip(alone, stack, strict=True):
        assert len(a.episodes) == len(b.episodes)
    _check(
        {
            f"{algorithm} seed {a.config.seed} stack vs alone": _largest_difference(
                a.episodes, b.episodes
            )
            for a, b in zip(alone, stack, strict=True)
        }
    )


def test_the_same_stack_twice_gives_the_same_rows_on_the_device():
    """Reproducible on one device: the same stack run twice writes the same rows. Asserted on
    a GPU too (a read-through found no atomic-add backward in the update, and cuBLAS should
    pick the same kernels for the same shapes): this is the check that says whether it holds."""
    cfgs = [_cuda("ma_sd3", s) for s in (0, 1)]
    first, second = train.run_stack(cfgs), train.run_stack(cfgs)
    differences = {
        f"ma_sd3 seed {a.config.seed} run twice": _largest_difference(a.episodes, b.episodes)
        for a, b in zip(first, second, strict=True)
    }
    for name, worst in differences.items():
        print(f"{name}: largest difference {worst:.3g}")
    assert all(v == 0.0 for v in differences.values()), differences


def test_checkpoint_resumes_on_the_gpu(tmp_path: Path):
    cfgs = [_cuda("ma_sd3", s) for s in (0, 1)]
    whole = train.run_stack(cfgs)

    def stop(p: train.Progress) -> None:
        if p.seed == 1 and p.done == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train.run_stack(cfgs, checkpoint_dir=tmp_path, progress=stop)
    resumed = train.run_stack(cfgs, checkpoint_dir=tmp_path)
    assert resumed[1].resumed_from == 3
    _check(
        {
            f"ma_sd3 seed {a.config.seed} resumed vs whole": _largest_difference(
                a.episodes, b.episodes
            )
            for a, b in zip(whole, resumed, strict=True)
        }
    )


def test_a_gpu_sweep_records_the_device(tmp_path: Path):
    path = tmp_path / "gpu.toml"
    path.write_text(
        'name = "gpu"\nalgorithms = ["ma_td3"]\nseeds = 2\n[scenario]\npairs = 2\n'
        "[grid]\ndetection_accuracy = [0.6]\n[scales.smoke]\n"
    )
    out = tmp_path / "res"
    summary = sweep.run_sweep(
        load_spec(path), "smoke", out, backend="serial", progress=False, device=DEVICE
    )
    assert summary.ok
    part = next((out / "algorithm=ma_td3").glob("part-*.parquet"))
    meta = results.read_metadata(part)["cell_meta"]
    assert meta["device"] == DEVICE
    if DEVICE == "cuda":  # and the GPU model (its random streams can depend on it)
        assert meta["gpu"] == torch.cuda.get_device_name()
