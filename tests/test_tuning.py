"""Equal-budget tuning: seeds, the tuned-settings file, and a real (tiny) Ray Tune search."""

from __future__ import annotations

import pytest

from uavsearch import tuning
from uavsearch.errors import UserInputError
from uavsearch.train import RunConfig


def test_tuning_seeds_must_not_be_reporting_seeds():
    assert tuning.check_tuning_seeds([100, 101]) == (100, 101)
    with pytest.raises(UserInputError, match="reporting seeds"):
        tuning.check_tuning_seeds([99, 100])
    with pytest.raises(UserInputError, match="at least one"):
        tuning.check_tuning_seeds([])


def test_tuned_file_round_trip_and_train_reads_it(tmp_path, monkeypatch):
    meta = {"scale": "smoke", "trials": 2, "space": {"gamma": ["choice", "(0.9, 0.99)"]}}
    chosen = {
        "ma_td3": {"gamma": 0.9, "update_every": 2, "codec": "unbiased", "result": {"best": 0.5}},
        "ma_sd3": {"actor_lr": 3e-4, "hidden_sizes": [32, 32]},
    }
    tuning.write_tuned(tmp_path / "smoke.toml", meta, chosen)
    monkeypatch.setenv(tuning.TUNED_DIR_ENV, str(tmp_path))
    assert tuning.tuned_settings("smoke", "ma_td3") == {
        "gamma": 0.9,
        "update_every": 2,
        "codec": "unbiased",
    }
    assert tuning.tuned_settings("smoke", "ma_sd3")["hidden_sizes"] == (32, 32)
    assert tuning.tuned_settings("quick", "ma_td3") == {}  # no file for that scale
    cfg = RunConfig.from_scale("ma_td3", "smoke", seed=0)
    assert cfg.learner is not None and cfg.learner.gamma == 0.9 and cfg.learner.codec == "unbiased"
    explicit = RunConfig.from_scale("ma_td3", "smoke", seed=0, gamma=0.97)
    assert explicit.learner is not None and explicit.learner.gamma == 0.97  # overrides win
    untuned = RunConfig.from_scale("ma_td3", "smoke", seed=0, tuned=False)
    assert untuned.learner is not None and untuned.learner.gamma == 0.99
    assert RunConfig.from_scale("greedy", "smoke").learner is None  # baselines: no learner
    monkeypatch.setenv(tuning.TUNED_DIR_ENV, "off")
    assert tuning.tuned_settings("smoke", "ma_td3") == {}


def test_a_bad_tuned_file_is_one_clear_error(tmp_path, monkeypatch):
    (tmp_path / "smoke.toml").write_text("[ma_td3\ngamma = ")
    monkeypatch.setenv(tuning.TUNED_DIR_ENV, str(tmp_path))
    with pytest.raises(UserInputError, match="not valid TOML"):
        tuning.tuned_settings("smoke", "ma_td3")


def test_tune_learner_runs_a_ray_search(tmp_path, monkeypatch):
    monkeypatch.setenv(tuning.TUNED_DIR_ENV, "off")
    outcome = tuning.tune_learner(
        "ma_td3",
        "smoke",
        trials=2,
        budget=2,
        eval_every=1,
        recipe_fields={},
        seeds=(100, 101),
        scheduler="fifo",
        storage=tmp_path / "tune",
    )
    assert outcome.trials == 2
    assert set(outcome.best) == set(tuning.SEARCH_SPACE)
    assert 0.0 < outcome.best_metric <= 1.0
    assert outcome.table[0][tuning.METRIC] == outcome.best_metric
    with pytest.raises(UserInputError, match="search"):
        tuning.tune_learner(
            "ma_td3", "smoke", trials=1, budget=1, eval_every=1, recipe_fields={}, searcher="x"
        )
