"""Equal-budget tuning: seeds, the tuned-settings file, and a real (tiny) Ray Tune search."""

from __future__ import annotations

import pytest

from uavsearch import tuning
from uavsearch.errors import UserInputError
from uavsearch.learner_config import LearnerConfig, recipe_settings
from uavsearch.train import RunConfig


def test_tuning_seeds_must_not_be_reporting_seeds():
    assert tuning.check_tuning_seeds([100, 101]) == (100, 101)
    with pytest.raises(UserInputError, match="reporting seeds"):
        tuning.check_tuning_seeds([99, 100])
    with pytest.raises(UserInputError, match="at least one"):
        tuning.check_tuning_seeds([])


def test_tuned_file_round_trip_and_train_reads_it_when_asked(tmp_path, monkeypatch):
    meta = {"scale": "smoke", "recipe": "v1", "trials": 2, "space": {"gamma": ["choice", "x"]}}
    chosen = {
        "ma_td3": {"gamma": 0.9, "update_every": 2, "codec": "unbiased", "result": {"best": 0.5}},
        "ma_sd3": {"actor_lr": 3e-4, "hidden_sizes": [32, 32]},
    }
    tuning.write_tuned(tmp_path / "smoke.toml", meta, chosen)
    monkeypatch.setenv(tuning.TUNED_DIR_ENV, str(tmp_path))
    assert tuning.tuned_settings("smoke", "ma_td3", "v1") == {
        "gamma": 0.9,
        "update_every": 2,
        "codec": "unbiased",
    }
    assert tuning.tuned_settings("smoke", "ma_sd3", "v1")["hidden_sizes"] == (32, 32)
    cfg = RunConfig.from_scale("ma_td3", "smoke", seed=0, recipe="v1", tuned=True)
    assert cfg.learner is not None and cfg.learner.gamma == 0.9 and cfg.learner.codec == "unbiased"
    explicit = RunConfig.from_scale("ma_td3", "smoke", seed=0, recipe="v1", tuned=True, gamma=0.97)
    assert explicit.learner is not None and explicit.learner.gamma == 0.97  # overrides win
    # opt-in: a committed file changes nothing that does not ask for it (cell ids stay)
    untuned = RunConfig.from_scale("ma_td3", "smoke", seed=0, recipe="v1")
    assert untuned.learner is not None and untuned.learner.gamma == 0.99
    assert untuned.cell_id() != cfg.cell_id()
    assert RunConfig.from_scale("greedy", "smoke", tuned=True).learner is None  # no learner
    with pytest.raises(UserInputError, match="tuned on recipe 'v1', this run uses recipe 'v3'"):
        RunConfig.from_scale("ma_td3", "smoke", seed=0, recipe="v3", tuned=True)
    with pytest.raises(UserInputError, match="no settings for 'ma_ddpg'; it holds ma_sd3, ma_td3"):
        RunConfig.from_scale("ma_ddpg", "smoke", seed=0, recipe="v1", tuned=True)
    with pytest.raises(UserInputError, match="no tuned settings for scale 'quick'"):
        tuning.tuned_settings("quick", "ma_td3", "v1")  # no file for that scale
    monkeypatch.setenv(tuning.TUNED_DIR_ENV, "off")
    with pytest.raises(UserInputError, match="=off"):
        tuning.tuned_settings("smoke", "ma_td3", "v1")
    monkeypatch.setenv(tuning.TUNED_DIR_ENV, str(tmp_path))
    (tmp_path / "smoke.toml").write_text("[ma_td3]\ngamma = 0.9\n")  # no [meta]
    with pytest.raises(UserInputError, match=r"no \[meta\] recipe"):
        tuning.tuned_settings("smoke", "ma_td3", "paper")
    (tmp_path / "smoke.toml").write_text('ma_td3 = 1\n[meta]\nrecipe = "paper"\n')
    with pytest.raises(UserInputError, match="it holds none"):
        tuning.tuned_settings("smoke", "ma_td3", "paper")


def test_a_bad_tuned_file_is_one_clear_error(tmp_path, monkeypatch):
    (tmp_path / "smoke.toml").write_text("[ma_td3\ngamma = ")
    monkeypatch.setenv(tuning.TUNED_DIR_ENV, str(tmp_path))
    with pytest.raises(UserInputError, match="not valid TOML"):
        tuning.tuned_settings("smoke", "ma_td3")


def test_tune_learner_runs_a_ray_search(tmp_path, monkeypatch):
    monkeypatch.setenv(tuning.TUNED_DIR_ENV, "off")
    monkeypatch.chdir(tmp_path)
    scratch = tmp_path / "scratch"
    scratch.mkdir()
    monkeypatch.setattr(tuning.tempfile, "tempdir", str(scratch))
    from ray.tune.search import basic_variant

    made, real = [], basic_variant.BasicVariantGenerator
    monkeypatch.setattr(  # Tune ignores max_concurrent_trials for a generator: the cap is its own
        basic_variant, "BasicVariantGenerator", lambda **kw: made.append(kw) or real(**kw)
    )
    outcome = tuning.tune_learner(
        "ma_td3",
        "smoke",
        trials=2,
        budget=2,
        eval_every=1,
        # v1 sets actor_preact_penalty, which the search also samples: the sample wins
        recipe_fields=recipe_settings("v1", "smoke"),
        seeds=(100, 101),
        # the opt-in scheduler, one trial at a time (the repeatable form of ASHA); the default
        # fifo runs in the tune command's test below
        scheduler="asha",
        grace_period=1,
        max_concurrent=1,
    )
    assert outcome.trials == 2
    assert [kw["max_concurrent"] for kw in made] == [1]
    # Tune's state went to a temporary folder, removed after the search: nothing in the
    # working directory (it used to leave ./results/_tune-search)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scratch"]
    assert list(scratch.iterdir()) == []
    # the first trial is the recipe's own point (the same start for every learner)
    recipe = LearnerConfig.from_scale("smoke", **recipe_settings("v1", "smoke"))
    searched = tuning.search_space(recipe_settings("v1", "smoke"), "smoke")
    # v1 has no cloning: its weight 0 lies outside the searched range and stays off
    assert set(searched) == set(tuning.SEARCH_SPACE) - {"actor_bc_weight"}
    start = {name: getattr(recipe, name) for name in searched}
    assert start["actor_preact_penalty"] == 1e-3
    assert start in [{k: row[k] for k in searched} for row in outcome.table]
    assert set(outcome.best) == set(searched)
    assert set(tuning.search_space(recipe_settings("v3", "quick"), "quick")) == set(
        tuning.SEARCH_SPACE
    )
    assert 0.0 < outcome.best_metric <= 1.0
    # the choice is the best trial that ran to the end (a trial ASHA stopped reports a
    # partway score, never chosen); the first trial always reaches the end
    complete = [r for r in outcome.table if r["train_episodes"] == 2]
    assert start in [{k: row[k] for k in searched} for row in complete]
    assert min(r[tuning.METRIC] for r in complete) == outcome.best_metric
    assert outcome.trials_stopped_early == 2 - len(complete)
    with pytest.raises(UserInputError, match="search"):
        tuning.tune_learner(
            "ma_td3", "smoke", trials=1, budget=1, eval_every=1, recipe_fields={}, searcher="x"
        )


def test_a_spec_asks_for_tuned_settings_and_untuned_specs_keep_their_hash(tmp_path, monkeypatch):
    from uavsearch.spec import spec_from_dict

    raw = {
        "name": "t",
        "recipe": "v1",
        "algorithms": ["ma_td3", "greedy"],
        "scenario": {"pairs": 2},
        "scales": {"smoke": {"seeds": 1}},
    }
    plain = spec_from_dict(dict(raw))
    assert spec_from_dict({**raw, "tuned": False}).spec_hash() == plain.spec_hash()
    tuned = spec_from_dict({**raw, "tuned": True})
    assert tuned.spec_hash() != plain.spec_hash()
    meta = {"scale": "smoke", "recipe": "v1"}
    tuning.write_tuned(tmp_path / "smoke.toml", meta, {"ma_td3": {"gamma": 0.9}})
    monkeypatch.setenv(tuning.TUNED_DIR_ENV, str(tmp_path))
    by_algo = {c.algorithm: c for c in tuned.cells("smoke")}
    assert by_algo["ma_td3"].learner is not None and by_algo["ma_td3"].learner.gamma == 0.9
    assert by_algo["greedy"].learner is None
    untuned = {c.algorithm: c for c in plain.cells("smoke")}["ma_td3"]
    assert untuned.learner is not None and untuned.learner.gamma == 0.99


def test_the_tune_command_writes_after_every_learner_and_resumes(tmp_path, monkeypatch):
    """An interrupted `tune --algo all` keeps the learners it finished: the same command again
    tunes only the rest (each learner's search is the same, so nothing changes for them)."""
    import tomllib

    from typer.testing import CliRunner

    from uavsearch.cli import app

    monkeypatch.setenv(tuning.TUNED_DIR_ENV, str(tmp_path / "tuned"))
    monkeypatch.chdir(tmp_path)
    args = ["tune", "--scale", "smoke", "--recipe", "v1", "--trials", "1", "--budget", "2",
            "--eval-every", "1", "--scheduler", "fifo"]  # fmt: skip
    runner = CliRunner()
    first = runner.invoke(app, [*args, "--algo", "ma_td3"])
    assert first.exit_code == 0, first.output
    target = tmp_path / "tuned" / "smoke.toml"  # where train --tuned reads
    written = tomllib.loads(target.read_text())
    assert set(written) == {"meta", "ma_td3"} and written["meta"]["recipe"] == "v1"
    # the search's record: every trial (here one: the recipe's point), and the code that ran it
    result = written["ma_td3"]["result"]
    assert [row["train_episodes"] for row in result["table"]] == [2]
    assert result["table"][0][tuning.METRIC] == result["best_avg_uncertainty"]
    assert result["table"][0]["gamma"] == written["ma_td3"]["gamma"]
    assert isinstance(result["code_revision"], str) and "code_dirty" in result
    assert "table" not in tuning.tuned_settings("smoke", "ma_td3", "v1")  # not a setting
    second = runner.invoke(app, [*args, "--algo", "ma_td3,ma_ddpg"])
    assert second.exit_code == 0, second.output
    assert "ma_td3: kept from" in second.output and "tuning ma_td3" not in second.output
    both = tomllib.loads(target.read_text())
    assert both["ma_td3"] == written["ma_td3"] and "ma_ddpg" in both
    other = runner.invoke(app, [*args, "--algo", "ma_sd3", "--trials", "2"])
    assert other.exit_code == 2 and "another search" in other.output  # budgets must match
    assert "trials 1 in the file, 2 here" in other.output and "--overwrite" in other.output
    # trials at once change which ones ASHA stops: another search too
    serial = runner.invoke(app, [*args, "--algo", "ma_sd3", "--max-concurrent", "1"])
    assert serial.exit_code == 2 and "max_concurrent none in the file, 1 here" in serial.output
    # re-tuning every learner of the file with another search replaced it silently (the help
    # said a new search needs another --out): refused too, unless --overwrite
    again = [*args[:-4], "--trials", "2", "--algo", "ma_td3,ma_ddpg"]
    refused = runner.invoke(app, again)
    assert refused.exit_code == 2 and "another search" in refused.output
    assert tomllib.loads(target.read_text()) == both
    replaced = runner.invoke(app, [*again, "--overwrite"])
    assert replaced.exit_code == 0, replaced.output
    new = tomllib.loads(target.read_text())
    assert new["meta"]["trials"] == 2 and set(new) == {"meta", "ma_td3", "ma_ddpg"}


def test_infer_recipe_names_the_recipe_of_a_stored_learner_config():
    def learner(recipe="paper", tuned=False, **overrides):
        cfg = RunConfig.from_scale("ma_sd3", "quick", 0, recipe=recipe, tuned=tuned, **overrides)
        return cfg.learner.to_dict()

    assert tuning.infer_recipe("greedy", "quick", None) == "-"
    assert tuning.infer_recipe("ma_sd3", "quick", learner()) == "paper"
    assert tuning.infer_recipe("ma_sd3", "quick", learner("v2")) == "v2"
    assert tuning.infer_recipe("ma_sd3", "quick", learner("v3")) == "v3"
    assert tuning.infer_recipe("ma_sd3", "quick", learner("v3", True)) == "v3 tuned"
    # the softmax_beta sweep axis does not count; other settings are counted
    assert tuning.infer_recipe("ma_sd3", "quick", learner("v3", softmax_beta=0.1)) == "v3"
    assert tuning.infer_recipe("ma_sd3", "quick", learner("v3", codec="landed")) == "v3 +1"
    # a part written before the recipe fields existed: the paper-literal learner
    old = {k: v for k, v in learner().items() if k not in ("codec", "observation", "warmup")}
    assert tuning.infer_recipe("ma_sd3", "quick", old) == "paper"
    assert tuning.infer_recipe("ma_sd3", "quick", {"batch_size": -1}) == "?"


def test_results_table_shows_the_recipe_and_a_config_only_where_groups_read_the_same():
    from uavsearch import results

    def group(recipe, config_hash, task="uavsearch"):
        return {"algorithm": "ma_sd3", "task": task, "scale": "quick", "preset": "paper",
                "pairs": 4, "detection_accuracy": 0.6, "jammer_power_w": 0.15,
                "softmax_beta": 1.0, "config_hash": config_hash, "recipe": recipe,
                "seeds": [0, 1], "train_episodes": 2, "eval_episodes": 4}  # fmt: skip

    def columns(groups):
        info = {"dataset": "d", "groups": groups}
        return [c.header for c in results.summary_table(info).columns]

    assert columns([group("paper", "a" * 16), group("v3", "b" * 16)]) == [
        "algorithm", "scenario", "scale", "recipe", "beta", "seeds", "train ep", "eval ep"]  # fmt: skip
    assert "config" in columns([group("v3 +1", "a" * 16), group("v3 +1", "b" * 16)])
    assert "task" in columns([group("v3", "a" * 16, task="gym:Pendulum-v1")])


@pytest.mark.parametrize(
    ("args", "field", "needle"),
    [
        (["--search", "bayes"], "--search", "must be one of random, optuna"),
        (["--scheduler", "hyperband"], "--scheduler", "must be one of asha, fifo"),
        (["--out", "{notes}"], "--out", "is not a tuned-settings file"),
        (["--out", "{empty}"], "--out", "no [meta] table"),
        (["--out", "{folder}"], "--out", "is a folder"),
    ],
)
def test_tune_refuses_bad_options_and_foreign_out_files_before_any_trial(
    tmp_path, monkeypatch, args, field, needle
):
    from typer.testing import CliRunner

    from uavsearch.cli import app

    notes, empty, folder = tmp_path / "notes.txt", tmp_path / "empty.toml", tmp_path / "dir"
    notes.write_text("my notes: not toml\n")
    empty.write_text("")
    folder.mkdir()
    monkeypatch.setattr(tuning, "tune_learner", lambda *a, **k: pytest.fail("a search ran"))
    monkeypatch.chdir(tmp_path)
    args = [a.format(notes=notes, empty=empty, folder=folder) for a in args]
    result = CliRunner().invoke(app, ["tune", "--algo", "ma_td3", "--scale", "smoke", *args])
    assert result.exit_code == 2, result.output
    assert result.output.startswith(f"error: {field}: ") and needle in result.output
    assert "tuning ma_td3" not in result.output
    assert notes.read_text() == "my notes: not toml\n" and empty.read_text() == ""


def test_a_user_input_error_survives_pickling():
    """Raised in a Ray worker, it must reach the driver whole (it lost its arguments)."""
    import pickle

    from uavsearch.errors import ResultsError

    for exc in (UserInputError("seeds", "too large"), ResultsError("results", "empty")):
        back = pickle.loads(pickle.dumps(exc))
        assert type(back) is type(exc)
        assert (back.field, back.message, str(back)) == (exc.field, exc.message, str(exc))


@pytest.mark.parametrize(
    ("options", "field", "words"),
    [
        ({"seeds": (2**32,)}, "seeds", "seed 4294967296"),
        ({"budget": 3 * 10**9}, "budget", "less than or equal to 1000000000"),
        ({"searcher": "optuna"}, "search", "optuna is not installed"),
    ],
)
def test_tune_learner_refuses_bad_values_before_ray_starts(monkeypatch, options, field, words):
    import importlib.util

    from uavsearch import sweep

    real_find_spec = importlib.util.find_spec
    monkeypatch.setattr(  # optuna absent, whether or not this machine has it
        importlib.util,
        "find_spec",
        lambda name, *a: None if name == "optuna" else real_find_spec(name, *a),
    )

    def no_ray(*args, **kwargs):
        raise AssertionError("Ray started")

    monkeypatch.setattr(sweep, "_init_ray", no_ray)
    kwargs = {"trials": 1, "budget": 2, "eval_every": 1, **options}
    with pytest.raises(UserInputError) as info:
        tuning.tune_learner(
            "ma_td3", "smoke", recipe_fields=recipe_settings("v3", "smoke"), **kwargs
        )
    assert info.value.field == field and words in info.value.message, info.value


def test_a_trial_reports_the_mean_of_every_seeds_evaluation_at_one_episode(monkeypatch):
    """The seeds of a stack reach an episode at their own pace: the score ASHA sees at episode e
    is the mean of each seed's own evaluation at e (a faster seed's later one was averaged in,
    labelled with the slower seed's episode)."""
    import math
    import types

    from ray import tune

    from uavsearch import train

    reports = []
    monkeypatch.setattr(tune, "report", lambda metrics: reports.append(metrics))
    cfgs = [types.SimpleNamespace(seed=100), types.SimpleNamespace(seed=101)]
    monkeypatch.setattr(tuning, "trial_configs", lambda config: cfgs)
    # (seed, episodes done, last evaluation): seed 100 runs two episodes ahead of seed 101
    order = [(100, 1, 0.9), (100, 2, 0.8), (100, 3, 0.7), (101, 1, 0.5), (101, 2, 0.3),
             (101, 3, 0.1), (100, 4, math.nan)]  # fmt: skip

    def run_stack(cfgs_, progress, stop_on_divergence):
        for seed, done, value in order:
            progress(types.SimpleNamespace(seed=seed, train_episodes_done=done, last_eval=value))
        rows = {100: 0.7, 101: 0.1}
        return [
            types.SimpleNamespace(
                episodes=[{"phase": "eval", "train_episodes_done": 3, "avg_uncertainty": v}]
            )
            for v in rows.values()
        ]

    monkeypatch.setattr(train, "run_stack", run_stack)
    tuning._trial({"cpus": 1, "eval_every": 1, "budget": 3})
    got = [(r["train_episodes"], round(r[tuning.METRIC], 6)) for r in reports]
    assert got == [(1, 0.7), (2, 0.55), (3, 0.4), (3, 0.4)]  # the last one: the final score


def test_a_cell_keeps_the_recipe_name_it_was_trained_under_when_the_tuned_file_changes(
    tmp_path, monkeypatch
):
    """The recipe label is written with the part: a later tune that changes the tuned file
    must not rename the same cells' "v3 tuned" (to "v3 +2" here; parts without the label are
    still named from their learner config)."""
    import json

    import pyarrow.parquet as pq

    from uavsearch import results
    from uavsearch.errors import ResultsError
    from uavsearch.train import run

    tuned = tmp_path / "tuned"
    tuned.mkdir()
    meta = {"scale": "smoke", "recipe": "v3", "trials": 1}
    tuning.write_tuned(tuned / "smoke.toml", meta, {"ma_td3": {"gamma": 0.9, "update_every": 2}})
    monkeypatch.setenv(tuning.TUNED_DIR_ENV, str(tuned))
    cfg = RunConfig.from_scale("ma_td3", "smoke", 0, recipe="v3", tuned=True, budget=2,
                               eval_every=2, eval_episodes=1)  # fmt: skip
    out = tmp_path / "res"
    results.write_cell(out, run(cfg))
    assert list(results.cells(out)["recipe"]) == ["v3 tuned"]
    # a new search chose other values: the cell keeps its name, in cells() and the summary
    tuning.write_tuned(tuned / "smoke.toml", meta, {"ma_td3": {"gamma": 0.95, "update_every": 1}})
    relabelled = tuning.infer_recipe("ma_td3", "smoke", cfg.learner.to_dict())
    assert relabelled == "v3 +2"  # what reading the learner config now names it
    assert list(results.cells(out)["recipe"]) == ["v3 tuned"]
    assert [g["recipe"] for g in results.summary(out)["groups"]] == ["v3 tuned"]
    # a spec's tuned cells are now other cells: a figure says it holds them under other settings
    from uavsearch import figures

    retuned = RunConfig.from_scale("ma_td3", "smoke", 0, recipe="v3", tuned=True, budget=2,
                                   eval_every=2, eval_episodes=1)  # fmt: skip
    assert retuned.cell_id() != cfg.cell_id()
    with pytest.raises(ResultsError, match="1 of them are here with other learner settings"):
        figures.select_cells(results.load(out), [retuned], "here",
                             folder_identities=lambda: figures._folder_identities(out))  # fmt: skip
    # a part from before the label was recorded: named from its learner config, as before
    part = next(out.glob("algorithm=ma_td3/part-*.parquet"))
    table = pq.read_table(part)
    old = json.loads(table.schema.metadata[results.METADATA_KEY])
    del old["recipe"]
    pq.write_table(table.replace_schema_metadata({results.METADATA_KEY: json.dumps(old)}), part)
    assert list(results.cells(out)["recipe"]) == [relabelled]
