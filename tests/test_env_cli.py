"""``uavsearch simulate`` and ``uavsearch bound`` through typer's CliRunner."""

from __future__ import annotations

import math

import pytest
from typer.testing import CliRunner

from uavsearch.cli import app

runner = CliRunner()


def test_simulate_prints_metrics():
    result = runner.invoke(app, ["simulate", "--policy", "greedy", "--seed", "0"])
    assert result.exit_code == 0, result.output
    for text in (
        "final average uncertainty",
        "slots",
        "mean slot duration",
        "UAV energy",
        "battery depletions",
    ):
        assert text in result.output


def test_simulate_with_overrides_and_preset():
    result = runner.invoke(
        app,
        [
            "simulate",
            "--policy",
            "lawnmower",
            "--pairs",
            "2",
            "--detection-accuracy",
            "0.5",
            "--jammer-power-w",
            "0",
            "--preset",
            "extended",
        ],
    )
    assert result.exit_code == 0, result.output
    assert "pairs=2" in result.output and "jammer_power_w=0.0" in result.output


def test_bound_prints_table_value():
    result = runner.invoke(app, ["bound", "--detection-accuracy", "0.6", "--pairs", "4"])
    assert result.exit_code == 0, result.output
    assert "1.4418e-03" in result.output
    result = runner.invoke(app, ["bound", "--mean-slot-s", "2.5"])
    assert "3.17" in result.output


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["simulate", "--pairs", "9"], "error: --pairs: must be in 1..6"),
        (["simulate", "--policy", "smart"], "error: --policy: must be one of random"),
        (["simulate", "--detection-accuracy", "1.5"], "error: --detection-accuracy: must be in"),
        (
            ["simulate", "--jammer-power-w", "-1"],
            "error: --jammer-power-w: must be >= 0 and <= 100 W",
        ),
        (["simulate", "--preset", "huge"], "error: --preset: must be one of paper, extended"),
        (["simulate", "--episodes", "0"], "error: --episodes: must be in 1..1,000,000, got 0"),
        (["simulate", "--jammer-power-w", "1e308"], "error: --jammer-power-w: must be >= 0 and"),
        (["simulate", "--seed", "-3"], "error: --seed: must be in 0..2147483647, got -3"),
        (["bound", "--mean-slot-s", "0"], "error: --mean-slot-s: must be a finite number > 0"),
        (["bound", "--mean-slot-s", "inf"], "error: --mean-slot-s: must be a finite number > 0"),
        (["bound", "--pairs", "0"], "error: --pairs: must be in 1..6"),
        (["bound", "--pairs", "99"], "error: --pairs: must be in 1..6"),
        (["bound", "--mission-time-s", "inf"], "error: --mission-time-s: must be finite"),
    ],
)
def test_bad_options_exit_2_with_one_line(args, message):
    result = runner.invoke(app, args)
    assert result.exit_code == 2
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith(message), result.output


def test_mean_slot_duration_skips_episodes_without_slots():
    from uavsearch.cli.env_cmds import mean_slot_duration

    rows = [
        {"slots": 2.0, "mean_slot_duration_s": 3.0},
        {"slots": 0.0, "mean_slot_duration_s": float("nan")},  # ended before its first slot
        {"slots": 1.0, "mean_slot_duration_s": 6.0},
    ]
    assert mean_slot_duration(rows) == pytest.approx(4.0)  # (2*3 + 1*6) / 3 slots
    assert math.isnan(mean_slot_duration(rows[1:2]))


def test_simulate_random_20_episodes_prints_a_finite_slot_duration():
    # random seed 16 ends before its first slot completes (0 slots, NaN mean duration)
    result = runner.invoke(app, ["simulate", "--policy", "random", "--episodes", "20"])
    assert result.exit_code == 0, result.output
    line = next(x for x in result.output.splitlines() if x.startswith("mean slot duration"))
    assert "nan" not in line and float(line.split(":")[1]) > 0


def test_bound_honours_the_mission_time():
    """Issue 10 item 8: without a mean slot length the bound used N = 180 for any T."""
    result = runner.invoke(
        app, ["bound", "--pairs", "4", "--detection-accuracy", "0.6", "--mission-time-s", "120"]
    )
    assert result.exit_code == 0, result.output
    assert "4.0960e-02" in result.output  # 90 straight slots: (40 * 0.4^3 + 60 * 0.4^4) / 100
    # the header names the slots the bound used (it printed slots=180 for any T)
    assert "slots=90" in result.output and "cap binds" not in result.output
    result = runner.invoke(app, ["bound", "--pairs", "1", "--detection-accuracy", "0.5",
                                 "--mission-time-s", "0.3", "--mean-slot-s", "0.1"])  # fmt: skip
    assert "slots=3" in result.output and "9.8500e-01" in result.output  # 0.3 / 0.1 = 2.999...


def test_simulate_greedy_local():
    result = runner.invoke(app, ["simulate", "--policy", "greedy_local", "--seed", "0"])
    assert result.exit_code == 0, result.output
    assert "final average uncertainty" in result.output


def test_the_scenario_option_helps_state_the_paper_defaults():
    """The help of --pairs / --detection-accuracy / --jammer-power-w gives the default that an
    omitted option means (the paper preset's), for simulate and train alike."""
    import inspect

    from uavsearch.cli.env_cmds import simulate_cmd as simulate
    from uavsearch.cli.train_cmds import train
    from uavsearch.config import ScenarioConfig

    paper = ScenarioConfig.from_preset("paper")
    for command in (simulate, train):
        params = inspect.signature(command).parameters
        for name in ("pairs", "detection_accuracy", "jammer_power_w"):
            text = params[name].default.help
            assert f"default {getattr(paper, name)})" in text, (command.__name__, name, text)
