"""Slow learning checks through the real training loop (``pytest -m slow``; ``nox -s slow``).

- td3, ddpg and sd3 on Gymnasium Pendulum-v1 within 20k steps reach a mean final evaluation
  return of at least -250 over 3 seeds (published TD3/DDPG: about -150, algorithms.md §e).
- On the default scenario at ``quick`` scale, ``ma_sd3`` ends clearly below ``random``.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import torch

from uavsearch.train import RunConfig, run

pytestmark = pytest.mark.slow


def _final_eval(rows: list[dict], column: str) -> float:
    frame = pd.DataFrame(rows)
    final = frame[
        (frame.phase == "eval") & (frame.train_episodes_done == frame.train_episodes_done.max())
    ]
    return float(final[column].mean())


@pytest.mark.parametrize("algorithm", ["td3", "ddpg", "sd3"])
def test_pendulum_learns_within_20k_steps(algorithm):
    torch.set_num_threads(1)
    returns = []
    for seed in range(3):
        cfg = RunConfig.from_scale(algorithm, "paper", seed=seed, task="gym:Pendulum-v1")
        assert cfg.budget == 20_000
        returns.append(_final_eval(run(cfg).episodes, "episode_return"))
    assert np.mean(returns) >= -250, returns


def test_ma_sd3_beats_random_on_default_scenario_at_quick_scale():
    torch.set_num_threads(1)
    learned = _final_eval(
        run(RunConfig.from_scale("ma_sd3", "quick", seed=0)).episodes, "avg_uncertainty"
    )
    random = _final_eval(
        run(RunConfig.from_scale("random", "quick", seed=0)).episodes, "avg_uncertainty"
    )
    # "clearly below": at least 10% lower final average uncertainty on the same eval seeds
    assert learned < 0.9 * random, (learned, random)
