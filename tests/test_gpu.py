"""On a CUDA GPU (skipped without one): every learner trains there, a stack of seeds gives each
seed the rows it gives alone on the same device (or the test prints the largest deviation),
checkpoints resume on the device, and parts record it. Run by benchmarks/gpu_check.sh.

``UAVSEARCH_TEST_DEVICE=cpu`` runs the same checks on the CPU (to check the tests themselves on
a machine without a GPU)."""

from __future__ import annotations

import math
import os
from pathlib import Path

import pytest
import torch
from test_train_stack import STACK_ALGOS, cfg_for

from uavsearch import results, sweep, train
from uavsearch.spec import load_spec

DEVICE = os.environ.get("UAVSEARCH_TEST_DEVICE", "cuda")
pytestmark = pytest.mark.skipif(
    DEVICE == "cuda" and not torch.cuda.is_available(), reason="needs a CUDA GPU"
)


def _cuda(algorithm: str, seed: int, **kw) -> train.RunConfig:
    return cfg_for(algorithm, seed, **kw).model_copy(update={"device": DEVICE})


def _largest_difference(a: list[dict], b: list[dict]) -> float:
    worst = 0.0
    for x, y in zip(a, b, strict=True):
        for k, v in x.items():
            if k == "wall_s" or not isinstance(v, float) or math.isnan(v):
                continue
            worst = max(worst, abs(v - y[k]))
    return worst


@pytest.mark.parametrize("algorithm", STACK_ALGOS)
def test_stack_vs_alone_on_the_gpu(algorithm: str):
    alone = [train.run(_cuda(algorithm, s)) for s in (0, 1, 2)]
    stack = train.run_stack([_cuda(algorithm, s) for s in (0, 1, 2)])
    for a, b in zip(alone, stack, strict=True):
        assert len(a.episodes) == len(b.episodes)
        worst = _largest_difference(a.episodes, b.episodes)
        print(f"{algorithm} seed {a.config.seed}: largest stack-vs-alone difference {worst:.3g}")
        assert worst < 1e-3, worst  # bit-identical on CPU; on a GPU reported, and small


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
    for a, b in zip(whole, resumed, strict=True):
        assert _largest_difference(a.episodes, b.episodes) == 0.0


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
    assert results.read_metadata(part)["cell_meta"]["device"] == DEVICE
