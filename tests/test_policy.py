"""``policy.load_policy``: a run's checkpoint back as a policy on the env it was trained on."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from uavsearch import train
from uavsearch.errors import UserInputError
from uavsearch.policy import load_policy
from uavsearch.train import RunConfig


def _rollout(policy, seeds: list[int]) -> np.ndarray:
    env = policy.env(batch_size=len(seeds))
    obs, state = env.reset(seeds)
    while not env.done.all():
        step = env.step(policy.act(env, obs, state))
        obs, state = step.obs, step.state
    return env.episode_metrics()["avg_uncertainty"]


@pytest.mark.parametrize(
    ("algorithm", "recipe"), [("ma_td3", "paper"), ("ma_sd3_tp", "paper"), ("sd3_joint", "v3")]
)
def test_a_loaded_policy_replays_the_runs_final_evaluation(tmp_path: Path, algorithm, recipe):
    cfg = RunConfig.from_scale(
        algorithm, "smoke", 4, recipe=recipe, budget=3, warmup_steps=6, batch_size=4
    )
    result = train.run(cfg, checkpoint_dir=tmp_path)
    policy = load_policy(tmp_path)  # the folder, or the file itself
    assert policy.finished and policy.train_episodes_done == 3 and policy.config == cfg
    final = [r for r in result.episodes if r["phase"] == "eval"][-cfg.eval_episodes :]
    replayed = _rollout(policy, [r["eval_seed"] for r in final])
    assert replayed.tolist() == [r["avg_uncertainty"] for r in final]
    env = policy.parallel_env()  # the PettingZoo env of the run's codec and observation
    obs, _ = env.reset(seed=0)
    assert obs["pair_0"].shape == (policy.learner.stack.spec.obs_dim,)


def test_what_has_no_policy_is_refused(tmp_path: Path):
    with pytest.raises(UserInputError, match="does not exist"):
        load_policy(tmp_path / "nothing.pt")
    train.run(RunConfig.from_scale("greedy", "smoke", 0, budget=1), checkpoint_dir=tmp_path)
    with pytest.raises(UserInputError, match="greedy, which has no learned policy"):
        load_policy(tmp_path / train.CHECKPOINT_NAME)


def test_a_train_checkpoint_folder_of_a_stack_needs_the_cell(tmp_path: Path):
    """``train --checkpoint DIR --seeds 0-1`` keeps DIR/<cell_id>/checkpoint.pt per seed."""
    from typer.testing import CliRunner

    from uavsearch.cli import app

    done = CliRunner().invoke(app, ["train", "--algo", "ma_ddpg", "--scale", "smoke", "--seeds",
                                    "0-1", "--episodes", "1", "--results", str(tmp_path / "r"),
                                    "--checkpoint", str(tmp_path / "ck"), "--quiet"])  # fmt: skip
    assert done.exit_code == 0, done.output
    cells = sorted(p.name for p in (tmp_path / "ck").iterdir())
    with pytest.raises(UserInputError, match="holds the checkpoints of 2 cells"):
        load_policy(tmp_path / "ck")
    policy = load_policy(tmp_path / "ck", cell_id=cells[1])
    assert policy.config.cell_id() == cells[1] and policy.finished
    sim = CliRunner().invoke(app, ["simulate", "--checkpoint", str(tmp_path / "ck")])
    assert sim.exit_code == 2 and "error: --cell: " in sim.output, sim.output  # was cell_id


def test_an_unreadable_checkpoint_is_one_line_without_torchs_unsafe_advice(tmp_path: Path):
    """torch's weights-only error embeds its advice to load with weights_only=False (arbitrary
    code execution) over several lines; the run's advice to delete the file is not a policy's."""
    garbage = tmp_path / "garbage.pt"
    garbage.write_text("garbage\n")
    with pytest.raises(UserInputError) as info:
        load_policy(garbage)
    message = info.value.message
    assert message == f"{garbage} is not a readable checkpoint (Unsupported operand 103)"
    with pytest.raises(UserInputError) as info:  # a run is told what to do with it
        train.read_checkpoint(garbage, None)
    assert info.value.message.endswith(train.DAMAGED_ADVICE) and "\n" not in info.value.message


def test_simulate_a_checkpoint_replays_the_final_evaluation_and_refuses_mixups(tmp_path: Path):
    from typer.testing import CliRunner

    from uavsearch.cli import app

    cfg = RunConfig.from_scale("ma_td3", "smoke", 0, budget=3, warmup_steps=6, batch_size=4)
    result = train.run(cfg, checkpoint_dir=tmp_path)
    final = [r for r in result.episodes if r["phase"] == "eval"][-cfg.eval_episodes :]
    runner = CliRunner()
    args = ["simulate", "--checkpoint", str(tmp_path), "--seed", str(final[0]["eval_seed"])]
    done = runner.invoke(app, [*args, "--episodes", str(len(final))])
    assert done.exit_code == 0, done.output
    mean = np.mean([r["avg_uncertainty"] for r in final])
    assert f"final average uncertainty: {mean:.4f}" in done.output
    assert (
        f"policy=ma_td3 (cell {cfg.cell_id()}, after 3 training episodes, finished)" in done.output
    )
    other = runner.invoke(app, [*args, "--detection-accuracy", "0.9"])
    assert other.exit_code == 0 and "detection_accuracy=0.9" in other.output
    for extra, message in (
        (["--pairs", "3"], "--pairs: the policy was trained with 4 pairs"),
        (["--policy", "greedy"], "--policy: give --policy or --checkpoint, not both"),
        (["--preset", "extended"], "--preset: a --checkpoint policy runs in its run's scenario"),
        (["--detection-accuracy", "1.5"], "--detection-accuracy: must be in (0, 1)"),
    ):
        bad = runner.invoke(app, [*args, *extra])
        assert bad.exit_code == 2 and message in bad.output, (extra, bad.output)
    alone = runner.invoke(app, ["simulate", "--cell", "x"])
    assert (
        alone.exit_code == 2 and "--cell: picks the cell of a --checkpoint folder" in alone.output
    )


def test_a_scenario_whose_observations_do_not_fit_the_policy_is_named(tmp_path: Path):
    """Another grid or observation setting changes the observation sizes: a UserInputError
    naming them (it was a ValueError of the learner's shape check)."""
    cfg = RunConfig.from_scale("ma_td3", "smoke", 0, budget=1, warmup_steps=6, batch_size=4)
    train.run(cfg, checkpoint_dir=tmp_path)
    policy = load_policy(tmp_path)
    assert cfg.scenario is not None
    other = cfg.scenario.model_copy(update={"cells_per_side": cfg.scenario.cells_per_side + 2})
    with pytest.raises(
        UserInputError, match="obs_dim .* differs from the trained scenario in"
    ) as e:
        policy.evaluate([0], other)
    assert e.value.field == "scenario" and "cells_per_side" in e.value.message


def test_simulate_refuses_a_gym_checkpoint_in_one_line(tmp_path: Path):
    from typer.testing import CliRunner

    from uavsearch.cli import app

    cfg = RunConfig.from_scale("td3", "smoke", 0, task="gym:Pendulum-v1", budget=2)
    train.run(cfg, checkpoint_dir=tmp_path)
    res = CliRunner().invoke(app, ["simulate", "--checkpoint", str(tmp_path)])
    assert res.exit_code == 2 and res.output.startswith(
        "error: --checkpoint: a gym:Pendulum-v1 run"
    )
    assert res.output.count("\n") == 1, res.output
