"""``uavsearch train`` and ``uavsearch results``: bad options exit 2 and write nothing."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pandas as pd
import pytest
import torch
from typer.testing import CliRunner

from uavsearch import results
from uavsearch.cli import app
from uavsearch.errors import DivergenceError

runner = CliRunner()


def invoke(*args: str):
    return runner.invoke(app, list(args), catch_exceptions=False)


def test_train_writes_a_cell_and_prints_a_summary(tmp_path: Path):
    out = tmp_path / "res"
    res = invoke("train", "--algo", "ma_td3", "--scale", "smoke", "--seed", "2", "--pairs", "3",
                 "--results", str(out), "--quiet")  # fmt: skip
    assert res.exit_code == 0, res.output
    df = results.load(out)
    assert set(df["seed"]) == {2} and set(df["pairs"]) == {3}
    assert (df["phase"] == "train").sum() == 2
    assert "written:" in res.output and "final evaluation" in res.output
    assert len(results.finished_cells(out)) == 1
    assert "ma_td3 on uavsearch" not in res.output  # --quiet: no header, no progress lines
    assert "ma_td3 seed 2:" not in res.output


def test_quiet_stack_prints_only_its_summaries(tmp_path: Path):
    out = tmp_path / "res"
    res = invoke("train", "--algo", "ma_td3", "--scale", "smoke", "--seeds", "0-1",
                 "--episodes", "2", "--results", str(out), "--quiet")  # fmt: skip
    assert res.exit_code == 0, res.output
    seeds = sorted(
        line.split(":")[0] for line in res.output.splitlines() if line.startswith("seed")
    )
    assert seeds == ["seed 0", "seed 1"]  # in the order they finish
    assert "one stack" not in res.output and "ma_td3 seed" not in res.output


def test_train_gym_with_steps(tmp_path: Path):
    out = tmp_path / "res"
    res = invoke("train", "--algo", "ddpg", "--task", "gym:Pendulum-v1", "--scale", "smoke",
                 "--steps", "200", "--eval-every", "200", "--results", str(out))  # fmt: skip
    assert res.exit_code == 0, res.output
    df = results.load(out)
    assert set(df["task"]) == {"gym:Pendulum-v1"}
    assert (df["phase"] == "train").sum() == 1 and (df["phase"] == "eval").sum() == 2
    assert "episode_return" in res.output


BAD_OPTIONS = [  # the error names the option as typed on the command line
    (["--algo", "ma_ppo"], "--algo"),
    (["--algo", "ma_sd3", "--scale", "huge"], "--scale"),
    (["--algo", "ma_sd3", "--pairs", "9"], "--pairs"),
    (["--algo", "ma_sd3", "--detection-accuracy", "1.2"], "--detection-accuracy"),
    (["--algo", "ma_sd3", "--jammer-power-w", "-1"], "--jammer-power-w"),
    (["--algo", "ma_sd3", "--jammer-power-w", "1e308"], "--jammer-power-w"),
    (["--algo", "ma_sd3", "--jammer-power-w", "nan"], "--jammer-power-w"),
    (["--algo", "ma_sd3", "--preset", "fancy"], "--preset"),
    (["--algo", "ma_sd3", "--beta", "0"], "--beta"),
    (["--algo", "ma_td3", "--beta", "2"], "--beta"),
    (["--algo", "ma_sd3", "--steps", "100"], "--steps"),
    (["--algo", "ma_sd3", "--episodes", "0"], "--episodes"),
    (["--algo", "ma_sd3", "--eval-every", "0"], "--eval-every"),
    (["--algo", "ma_sd3", "--seed", "-1"], "--seed"),
    (["--algo", "ma_sd3", "--device", "tpu"], "--device"),
    (["--algo", "ma_sd3", "--threads", "0"], "--threads"),
    (["--algo", "sd3", "--task", "gym:NoSuchEnv-v0"], "--task"),
    (["--algo", "sd3", "--task", "gym:CartPole-v1"], "--task"),  # Discrete actions
    (["--algo", "sd3", "--task", "gym:Pendulum-v1", "--episodes", "3"], "--episodes"),
    (["--algo", "sd3", "--task", "gym:Pendulum-v1", "--pairs", "2"], "--pairs"),
    (["--algo", "ma_sd3", "--task", "gym:Pendulum-v1"], "--algo"),
    (["--algo", "ma_sd3", "--task", "mujoco"], "--task"),
]


@pytest.mark.parametrize(("args", "field"), BAD_OPTIONS)
def test_bad_options_exit_2_naming_the_option_and_write_nothing(
    tmp_path: Path, monkeypatch, args: list[str], field: str
):
    monkeypatch.chdir(tmp_path)  # the default --results is relative
    out = tmp_path / "res"
    scale = [] if "--scale" in args else ["--scale", "smoke"]
    res = invoke("train", *args, *scale, "--results", str(out))
    assert res.exit_code == 2, res.output
    lines = [line for line in res.output.splitlines() if line.startswith("error:")]
    assert len(lines) == 1 and lines[0].startswith(f"error: {field}:"), res.output
    assert res.output.strip().splitlines() == lines  # refused before the run's header line
    assert list(tmp_path.iterdir()) == []  # no results folder, no checkpoint, nothing


@pytest.mark.skipif(torch.cuda.is_available(), reason="needs a machine without a GPU")
@pytest.mark.parametrize(
    "args",
    [
        ["--algo", "ma_sd3", "--seed", "0"],
        ["--algo", "ma_td3", "--seeds", "0-1"],
        ["--algo", "greedy", "--seed", "0"],  # a baseline would have run on CPU
    ],
)
def test_cuda_without_a_gpu_exits_2_in_one_line_and_writes_nothing(tmp_path: Path, args):
    res = invoke("train", *args, "--scale", "smoke", "--device", "cuda",
                 "--results", str(tmp_path / "res"), "--checkpoint", str(tmp_path / "ck"))  # fmt: skip
    assert res.exit_code == 2, res.output
    assert res.output.strip().splitlines() == [
        "error: --device: cuda requested but no CUDA device is available; allowed: cpu, auto"
    ]
    assert list(tmp_path.iterdir()) == []


def test_results_path_that_is_a_file_is_refused(tmp_path: Path):
    f = tmp_path / "res"
    f.write_text("x")
    res = invoke("train", "--algo", "greedy", "--scale", "smoke", "--results", str(f))
    assert res.exit_code == 2 and "error: --results:" in res.output


def unwritable_folder(tmp_path: Path) -> Path:
    """A folder nobody can create files in: read-only bits, or /proc when running as root."""
    if os.geteuid() == 0:
        return Path("/proc")
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    return locked


@pytest.mark.parametrize("option", ["--results", "--checkpoint"])
def test_unwritable_output_is_refused_before_training(tmp_path: Path, monkeypatch, option: str):
    from uavsearch import train

    def must_not_run(*args, **kwargs):
        raise AssertionError("trained although the output folder is not writable")

    monkeypatch.setattr(train, "run", must_not_run)
    locked = unwritable_folder(tmp_path)
    args = ["train", "--algo", "greedy", "--scale", "smoke", "--results", str(tmp_path / "r")]
    res = invoke(*args, option, str(locked / "uavsearch-sub"))
    assert res.exit_code == 2, res.output
    assert f"error: {option}: " in res.output and "not writable" in res.output
    assert not (locked / "uavsearch-sub").exists() and not (tmp_path / "r").exists()


def test_plain_progress_lines_outside_a_terminal(tmp_path: Path):
    res = runner.invoke(app, ["train", "--algo", "ma_td3", "--scale", "smoke", "--episodes", "4",
                              "--results", str(tmp_path / "r")])  # fmt: skip
    assert res.exit_code == 0, res.output
    lines = [line for line in res.output.splitlines() if line.startswith("ma_td3 seed 0:")]
    assert [line.split(",")[0] for line in lines] == [
        f"ma_td3 seed 0: {i}/4 episodes" for i in range(1, 5)
    ]
    assert "0:0" not in res.output and "━" not in res.output


def test_results_takes_the_folder_as_option_or_positional(tmp_path: Path):
    out = tmp_path / "res"
    assert invoke("train", "--algo", "greedy", "--scale", "smoke", "--results", str(out),
                  "--quiet").exit_code == 0  # fmt: skip
    by_option, by_position = invoke("results", "--results", str(out)), invoke("results", str(out))
    assert by_option.exit_code == 0 and by_position.exit_code == 0
    assert by_option.output == by_position.output and "cells: 1" in by_option.output
    both = invoke("results", str(out), "--results", str(tmp_path / "other"))
    assert both.exit_code == 2 and "error: --results: two folders given" in both.output
    none = invoke("results")
    assert none.exit_code == 2 and "error: --results:" in none.output


def test_divergence_exits_1_and_writes_nothing(tmp_path: Path, monkeypatch):
    from uavsearch import train

    def diverge(cfg, checkpoint_dir=None, progress=None):
        raise DivergenceError(f"run {cfg.algorithm} seed {cfg.seed} diverged at env step 7")

    monkeypatch.setattr(train, "run", diverge)
    out = tmp_path / "res"
    res = invoke("train", "--algo", "ma_sd3", "--scale", "smoke", "--results", str(out))
    assert res.exit_code == 1
    assert "diverged at env step 7" in res.output and "nothing was written" in res.output
    assert not out.exists()


def test_a_diverged_seed_of_a_stack_fails_alone(tmp_path: Path, monkeypatch):
    """--seeds 0-2 where seed 1's losses turn NaN: seeds 0 and 2 are written, exit 1 names
    seed 1 (one bad seed does not cost the others their runs)."""
    import numpy as np

    from uavsearch.env import BatchedSearchEnv

    real_step = BatchedSearchEnv.step

    def step(self, actions):
        out = real_step(self, actions)
        if self.batch_size == 3:  # the stack's training env
            out.rewards[1] = np.nan
        return out

    monkeypatch.setattr(BatchedSearchEnv, "step", step)
    out = tmp_path / "res"
    res = invoke("train", "--algo", "ma_td3", "--scale", "smoke", "--seeds", "0-2",
                 "--episodes", "3", "--set", "warmup_steps=4", "--results", str(out),
                 "--quiet")  # fmt: skip
    assert res.exit_code == 1, res.output
    assert "ma_td3 seed 1 (cell" in res.output and "is nan" in res.output
    assert "written: seeds 0, 2; the others were not" in res.output
    assert set(results.load(out)["seed"]) == {0, 2}


def test_a_finished_cell_is_skipped_unless_overwrite(tmp_path: Path):
    """As in a sweep, a cell --results already holds finished is not trained (nor replaced)
    again; a stack trains only its missing seeds; --overwrite retrains."""
    out = tmp_path / "res"
    common = ["train", "--algo", "ma_td3", "--scale", "smoke", "--results", str(out), "--quiet"]
    assert invoke(*common, "--seed", "1").exit_code == 0
    (part,) = out.glob("algorithm=*/part-*.parquet")
    stamp = part.stat().st_mtime_ns
    again = invoke(*common, "--seed", "1")
    assert again.exit_code == 0 and "is already finished" in again.output
    assert "--overwrite trains it again" in again.output and "written:" not in again.output
    assert part.stat().st_mtime_ns == stamp
    stack = invoke(*common, "--seeds", "0-1")
    assert stack.exit_code == 0 and "seed 1: cell " in stack.output
    assert "seed 0: cell " in stack.output and stack.output.count("written:") == 1
    assert part.stat().st_mtime_ns == stamp and len(results.finished_cells(out)) == 2
    new = [p for p in out.glob("algorithm=*/part-*") if p != part]
    assert results.read_metadata(new[0])["cell_meta"]["stack_seeds"] == [0]  # 1 was skipped
    assert invoke(*common, "--seed", "1", "--overwrite").exit_code == 0
    assert part.stat().st_mtime_ns != stamp


def test_checkpoint_and_resume_through_the_cli(tmp_path: Path):
    out, ckpt = tmp_path / "res", tmp_path / "ckpt"
    args = ["train", "--algo", "ma_td3", "--scale", "smoke", "--episodes", "3",
            "--results", str(out), "--checkpoint", str(ckpt), "--quiet"]  # fmt: skip
    assert invoke(*args).exit_code == 0
    first = results.load(out)
    (part,) = out.glob("algorithm=*/part-*.parquet")
    assert results.read_metadata(part)["cell_meta"]["resumed_from"] is None
    again = invoke(*args, "--overwrite")  # the finished checkpoint: same rows, no recompute
    assert again.exit_code == 0 and "resumed after 3 episodes" in again.output
    assert results.read_metadata(part)["cell_meta"]["resumed_from"] == 3  # as a sweep records
    second = results.load(out)
    assert len(second) == len(first)
    assert second.drop(columns="wall_s").equals(first.drop(columns="wall_s"))


def test_one_seed_and_a_stack_share_the_checkpoint_layout(tmp_path: Path):
    """``--seed 0`` then ``--seeds 0-1`` on one --checkpoint: seed 0 resumes from its own
    checkpoint (it used to start afresh: one seed kept <checkpoint>/checkpoint.pt, a stack
    <checkpoint>/<cell_id>/); a checkpoint.pt of that older one-seed layout is still read."""
    from uavsearch import train

    out, ckpt = tmp_path / "res", tmp_path / "ckpt"
    common = ["train", "--algo", "ma_td3", "--scale", "smoke", "--episodes", "3",
              "--results", str(out), "--checkpoint", str(ckpt), "--quiet"]  # fmt: skip
    assert invoke(*common, "--seed", "0").exit_code == 0
    cfg = train.RunConfig.from_scale("ma_td3", "smoke", 0, budget=3)
    assert (ckpt / cfg.cell_id() / train.CHECKPOINT_NAME).is_file()
    stack = invoke(*common, "--seeds", "0-1", "--overwrite")
    assert stack.exit_code == 0, stack.output
    assert "seed 0: " in stack.output and "resumed after 3 episodes" in stack.output
    assert stack.output.count("resumed after") == 1  # seed 1 trained afresh

    flat = tmp_path / "flat"
    train.run(cfg, checkpoint_dir=flat)  # the older layout: the run's own folder
    args = [*common[:-3], "--checkpoint", str(flat), "--quiet", "--seed", "0", "--overwrite"]
    again = invoke(*args)
    assert again.exit_code == 0 and "resumed after 3 episodes" in again.output
    assert sorted(p.name for p in flat.iterdir()) == [train.CHECKPOINT_NAME]

    junk = tmp_path / "junk"  # a damaged file there is refused, not silently passed over
    junk.mkdir()
    (junk / train.CHECKPOINT_NAME).write_bytes(b"not a checkpoint")
    refused = invoke(*common[:-3], "--checkpoint", str(junk), "--seed", "0", "--overwrite")
    assert refused.exit_code == 2 and "is not a readable checkpoint" in refused.output


def test_results_summary_with_failures_and_missing(tmp_path: Path):
    out = tmp_path / "res"
    for seed in ("0", "1"):
        assert invoke("train", "--algo", "greedy", "--scale", "smoke", "--seed", seed,
                      "--results", str(out), "--quiet").exit_code == 0  # fmt: skip
    results.record_failure(out, "0123456789abcdef", "", "Traceback\nDivergenceError: nan")
    res = invoke("results", str(out))
    assert res.exit_code == 0, res.output
    assert "cells: 2" in res.output and "failed: 1" in res.output
    assert "DivergenceError: nan" in res.output
    assert "greedy" in res.output
    as_json = json.loads(invoke("results", str(out), "--json").output)
    assert as_json["cells"] == 2 and as_json["groups"][0]["seeds"] == [0, 1]
    assert list(as_json["failed"]) == ["0123456789abcdef"]
    assert as_json["groups"][0]["softmax_beta"] is None  # NaN -> null: strict JSON


def test_results_exits_nonzero_when_parts_cannot_be_read(tmp_path: Path):
    out = tmp_path / "res"
    for seed in ("0", "1"):
        assert invoke("train", "--algo", "greedy", "--scale", "smoke", "--seed", seed,
                      "--results", str(out), "--quiet").exit_code == 0  # fmt: skip
    assert invoke("results", "--results", str(out)).exit_code == 0
    part = sorted((out / "algorithm=greedy").glob("part-*.parquet"))[0]
    part.write_bytes(part.read_bytes()[:100])  # truncated
    res = invoke("results", "--results", str(out))
    assert res.exit_code == 1, res.output
    assert "cannot be read" in res.output and "_damaged" in res.output
    assert invoke("results", "--results", str(out), "--json").exit_code == 1
    assert part.exists()  # nothing deleted by a summary


def test_results_against_a_spec_lists_missing_cells(tmp_path: Path):
    spec = Path(__file__).resolve().parents[1] / "sweeps" / "accuracy.toml"
    if not spec.is_file():
        pytest.skip("sweeps/accuracy.toml not written yet")
    from uavsearch.spec import load_spec

    cells = load_spec(spec).cells("smoke")
    out = tmp_path / "res"
    from uavsearch import train

    results.write_cell(out, train.run(cells[0]))
    res = invoke("results", str(out), "--spec", str(spec), "--scale", "smoke")
    assert res.exit_code == 0, res.output
    assert f"expected: {len(cells)}   missing: {len(cells) - 1}" in res.output
    # a sweep killed before any cell finished leaves only its checkpoints: all are missing
    # (this was "holds no results", exit 2)
    started = tmp_path / "started"
    (started / "_checkpoints").mkdir(parents=True)
    res = invoke("results", "--results", str(started), "--spec", str(spec), "--scale", "smoke")
    assert res.exit_code == 0, res.output
    assert f"expected: {len(cells)}   missing: {len(cells)}" in res.output
    assert "algorithm" not in res.output.splitlines()[0]  # no empty table
    # parts moved to _damaged/ leave an empty algorithm= folder; a part being written is a
    # hidden .tmp file there
    (started / "_damaged").mkdir()
    (started / "algorithm=greedy").mkdir()
    (started / "algorithm=greedy" / ".part-x.parquet.tmp").write_text("")
    res = invoke("results", "--results", str(started), "--spec", str(spec), "--scale", "smoke")
    assert res.exit_code == 0 and f"missing: {len(cells)}" in res.output, res.output
    (started / "notes.txt").write_text("x")  # any other folder is a wrong path
    res = invoke("results", "--results", str(started), "--spec", str(spec), "--scale", "smoke")
    assert res.exit_code == 2 and "holds no results" in res.output


@pytest.mark.parametrize(
    ("setup", "needle"),
    [
        ("missing", "no such results folder"),
        ("empty", "holds no results"),
        ("file", "not a folder"),
    ],
)
def test_results_bad_folder_exits_2(tmp_path: Path, setup: str, needle: str):
    target = tmp_path / "res"
    if setup == "empty":
        target.mkdir()
    elif setup == "file":
        target.write_text("x")
    res = invoke("results", str(target))
    assert res.exit_code == 2 and needle in res.output, res.output
    assert res.output.count("error:") == 1


def test_seeds_parse_ranges_and_lists():
    from uavsearch.cli.train_cmds import parse_seeds

    assert parse_seeds("0-9") == list(range(10))
    assert parse_seeds("0,2,5-7") == [0, 2, 5, 6, 7]
    assert parse_seeds("3") == [3]


@pytest.mark.parametrize(
    ("value", "needle"),
    [("a-b", "not a seed list"), ("-3", "not a seed list"), ("5-2", "is empty"),
     ("0-3,2", "given twice"), ("0-5000", "at most 1000 seeds"),
     ("0--2", "not a seed list"), ("+1-3", "not a seed list"),
     # int() takes these: "1_0" trained seed 10, an Arabic-Indic three seed 3
     ("1_0", "not a seed list"), ("0-1_0", "not a seed list"), ("\u0663", "not a seed list")],
)  # fmt: skip
def test_bad_seed_lists_exit_2(tmp_path: Path, value: str, needle: str):
    res = invoke("train", "--algo", "greedy", "--scale", "smoke", "--seeds", value,
                 "--results", str(tmp_path / "r"))  # fmt: skip
    assert res.exit_code == 2 and res.output.startswith("error: --seeds: "), res.output
    assert needle in res.output and not (tmp_path / "r").exists()


def test_an_interrupted_stack_says_which_seeds_were_written(tmp_path: Path, monkeypatch):
    from uavsearch import train

    real = train.run_stack

    def interrupted(cfgs, checkpoint_dirs=None, progress=None, on_seed_done=None):
        on_seed_done(real([cfgs[1]])[0])  # seed 1 finishes, then Ctrl-C
        raise KeyboardInterrupt

    monkeypatch.setattr(train, "run_stack", interrupted)
    args = ["train", "--algo", "greedy", "--scale", "smoke", "--quiet", "--results"]
    res = invoke(*args, str(tmp_path / "r"), "--seeds", "0-2")
    assert res.exit_code == 130, res.output
    assert "interrupted; written: seed 1; the others were not" in res.output
    monkeypatch.setattr(
        train, "run_stack", lambda *a, **k: (_ for _ in ()).throw(KeyboardInterrupt)
    )
    res = invoke(*args, str(tmp_path / "r2"), "--seeds", "0-2")
    assert (
        res.exit_code == 130
        and "interrupted; no seed had finished; nothing was written" in res.output
    )


@pytest.mark.parametrize("inside", ["", "ck", "ck/deeper"])
def test_a_checkpoint_folder_inside_the_results_is_refused(tmp_path: Path, inside: str):
    """Its checkpoint.pt files broke pd.read_parquet(results) (README's loading line)."""
    res = tmp_path / "res"
    out = invoke("train", "--algo", "ma_td3", "--scale", "smoke", "--results", str(res),
                 "--checkpoint", str(res / inside))  # fmt: skip
    assert out.exit_code == 2 and "error: --checkpoint: " in out.output, out.output
    assert "inside the results folder" in out.output and not res.exists()


def test_a_checkpoint_folder_under_an_underscore_name_in_the_results_is_fine(tmp_path: Path):
    res = tmp_path / "res"
    out = invoke("train", "--algo", "ma_td3", "--scale", "smoke", "--episodes", "1", "--quiet",
                 "--results", str(res), "--checkpoint", str(res / "_checkpoints"))  # fmt: skip
    assert out.exit_code == 0, out.output
    assert len(pd.read_parquet(res)) > 0  # Parquet readers skip _checkpoints


def test_seed_and_seeds_together_are_refused(tmp_path: Path):
    res = invoke("train", "--algo", "greedy", "--scale", "smoke", "--seed", "1", "--seeds", "0-2",
                 "--results", str(tmp_path / "r"))  # fmt: skip
    assert res.exit_code == 2 and "error: --seeds: give --seed N or --seeds LIST" in res.output


def test_seeds_train_one_stack_with_the_rows_of_each_seed_alone(tmp_path: Path):
    stack, alone = tmp_path / "stack", tmp_path / "alone"
    common = ["--algo", "ma_td3", "--scale", "smoke", "--episodes", "3", "--quiet"]
    res = invoke("train", *common, "--seeds", "0-1,3", "--results", str(stack))
    assert res.exit_code == 0, res.output
    assert all(res.output.count(f"seed {s}: cell ") == 1 for s in (0, 1, 3)), res.output
    assert len(results.finished_cells(stack)) == 3
    assert invoke("train", *common, "--seed", "3", "--results", str(alone)).exit_code == 0
    a = results.load(stack)
    a = a[a["seed"] == 3].drop(columns="wall_s").reset_index(drop=True)
    b = results.load(alone).drop(columns="wall_s").reset_index(drop=True)
    pd.testing.assert_frame_equal(a, b)
    # each part's wall_s is the stack's elapsed time: its metadata names the stack's seeds
    metas = [results.read_metadata(p)["cell_meta"] for p in stack.glob("algorithm=*/part-*")]
    assert [m["stack_seeds"] for m in metas] == [[0, 1, 3]] * 3
    assert all(m["torch_threads"] == 1 for m in metas)
    (lone,) = alone.glob("algorithm=*/part-*")
    assert results.read_metadata(lone)["cell_meta"]["torch_threads"] == 1


def test_train_recipe_option(tmp_path: Path):
    out = tmp_path / "res"
    res = invoke("train", "--algo", "ma_td3", "--scale", "smoke", "--recipe", "v1",
                 "--results", str(out), "--quiet")  # fmt: skip
    assert res.exit_code == 0, res.output
    cfg = results.load(out)
    meta = results.read_metadata(sorted((out / "algorithm=ma_td3").glob("part-*.parquet"))[0])
    assert "unbiased" in json.dumps(meta) and len(cfg) > 0
    bad = invoke("train", "--algo", "greedy", "--recipe", "v1", "--results", str(out))
    assert bad.exit_code == 2 and "--recipe" in bad.output
    unknown = invoke("train", "--algo", "ma_td3", "--recipe", "zz", "--results", str(out))
    assert unknown.exit_code == 2 and "allowed: paper, v1, v2, v3" in unknown.output


def test_train_set_option(tmp_path: Path):
    from uavsearch.cli.train_cmds import parse_learner_settings

    assert parse_learner_settings(["codec=ranked", "warmup-steps=4000", "actor_lr=3e-4",
                                   "hidden_sizes=32,32", "importance_sampling=false"]) == {
        "codec": "ranked", "warmup_steps": 4000, "actor_lr": 3e-4, "hidden_sizes": (32, 32),
        "importance_sampling": False}  # fmt: skip
    # the list forms a user tries (they failed with "Input should be a valid tuple"), one layer
    for text, want in (("[64,64]", (64, 64)), ("(64, 32)", (64, 32)), ("64", (64,))):
        assert parse_learner_settings([f"hidden_sizes={text}"]) == {"hidden_sizes": want}
    out = tmp_path / "res"
    res = invoke("train", "--algo", "ma_td3", "--scale", "smoke", "--recipe", "v1",
                 "--set", "codec=ranked", "--set", "observation=sectors",
                 "--results", str(out), "--quiet")  # fmt: skip
    assert res.exit_code == 0, res.output
    part = sorted((out / "algorithm=ma_td3").glob("part-*.parquet"))[0]
    learner = results.read_metadata(part)["config"]["learner"]
    assert (learner["codec"], learner["observation"], learner["warmup"]) == (
        "ranked",
        "sectors",
        "local_offload",
    )
    for args, words in (
        (["--set", "codec"], "expected FIELD=VALUE"),
        (["--set", "colour=red"], "unknown learner field 'colour'"),
        (["--set", "codec=fancy"], "--set: codec='fancy'"),
        (["--set", "gamma=0.9", "--set", "gamma=0.8"], "gamma is given twice"),
        # true/false for a number: it was taken as 1/0 (the same cell as update_every=1)
        (["--set", "update_every=true"], "update_every='true': must be a valid integer"),
        # the field of a cross-field check and of a list element, not learner:config / .0
        (["--set", "buffer_size=1"], "--set: buffer_size=1: must be >= batch_size, got"),
        (
            ["--set", "batch_size=60000"],
            "--set: batch_size=60000: must be <= buffer_size, got "
            "buffer_size 5000 < batch_size 60000",
        ),  # the item given, not learner:buffer_size
        (["--set", "typo="], "unknown learner field 'typo'"),
        (["--set", "hidden_sizes=64,x"], "--set: hidden_sizes="),
        (["--set", "hidden_sizes="], "hidden_sizes: no value after '='"),
        # gym: recipes and uavsearch-only settings made new cells with the same rows
        (
            ["--task", "gym:Pendulum-v1", "--algo", "td3", "--recipe", "v3"],
            "the learning recipes apply to task 'uavsearch' only",
        ),
        (
            ["--task", "gym:Pendulum-v1", "--algo", "td3", "--set", "codec=ranked"],
            "codec='ranked': applies to task 'uavsearch' only",
        ),
    ):
        bad = invoke("train", "--algo", "ma_td3", "--scale", "smoke", "--results",
                     str(tmp_path / "bad"), *args)  # fmt: skip
        assert bad.exit_code == 2 and words in bad.output, (args, bad.output)
    assert not (tmp_path / "bad").exists()
    base = invoke("train", "--algo", "greedy", "--set", "gamma=0.9", "--results", str(out))
    assert base.exit_code == 2 and "--set" in base.output


def test_the_budget_option_helps_give_each_scales_default():
    """--episodes / --steps / --eval-every / --eval-episodes name the numbers that an omitted
    option means at each scale (the help must stay fast, so they are written out: checked)."""
    import inspect

    from uavsearch.cli.train_cmds import train as train_command
    from uavsearch.train import SCALES

    params = inspect.signature(train_command).parameters
    fields = {
        "episodes": ["episodes"],
        "steps": ["gym_steps"],
        "eval_every": ["eval_every", "gym_eval_every"],
        "eval_episodes": ["eval_episodes", "gym_eval_episodes"],
    }
    for option, names in fields.items():
        text = params[option].default.help
        for name in names:
            listed = ", ".join(f"{s} {getattr(b, name)}" for s, b in SCALES.items())
            assert listed in text, (option, listed, text)


def test_train_refuses_a_results_folder_a_sweep_is_writing(tmp_path: Path):
    """``train`` takes the results folder's lock as a sweep does: into a folder another live
    launch holds, it writes nothing and says who holds it (it used to write beside it)."""
    import fcntl

    out = tmp_path / "res"
    out.mkdir()
    args = ["train", "--algo", "greedy", "--scale", "smoke", "--results", str(out), "--quiet"]
    with (out / ".sweep.lock").open("a+") as other:  # as a live sweep driver holds it
        other.write("pid 4242 on elsewhere")
        other.flush()
        fcntl.flock(other, fcntl.LOCK_EX | fcntl.LOCK_NB)
        refused = invoke(*args)
        assert refused.exit_code == 2, refused.output
        assert "in use by another sweep or train run (pid 4242 on elsewhere)" in refused.output
        assert sorted(p.name for p in out.iterdir()) == [".sweep.lock"]
    assert invoke(*args).exit_code == 0  # released: the run writes its part
    assert len(results.load(out)) > 0


def test_a_baseline_says_it_does_not_train_and_shows_its_evaluation_only(tmp_path: Path):
    res = runner.invoke(app, ["train", "--algo", "greedy", "--scale", "smoke", "--episodes", "2",
                              "--results", str(tmp_path / "r")])  # fmt: skip
    assert res.exit_code == 0, res.output
    assert "a baseline (no training), evaluated on the schedule of 2 episodes" in res.output
    lines = [line for line in res.output.splitlines() if line.startswith("greedy seed 0:")]
    assert len(lines) == 2 and all(", eval u " in line for line in lines)
    assert not any("steps/s" in line or "train u" in line for line in lines)


def test_results_folders_that_would_not_read_back_are_refused(tmp_path: Path):
    """A partition folder of another dataset (its rows read back as that algorithm) and a
    folder of other files (pd.read_parquet then failed on them) were accepted."""
    nest = tmp_path / "nest" / "algorithm=ma_td3"
    other = tmp_path / "other"
    other.mkdir()
    (other / "ext.toml").write_text("")
    for folder, words in ((nest, "named like a partition folder"), (other, "holds other files")):
        res = invoke("train", "--algo", "greedy", "--scale", "smoke", "--results", str(folder))
        assert res.exit_code == 2 and "--results" in res.output and words in res.output
    assert not nest.exists() and sorted(p.name for p in other.iterdir()) == ["ext.toml"]
    ok = tmp_path / "ok"
    res = invoke("train", "--algo", "greedy", "--scale", "smoke", "--results", str(ok), "--quiet")
    assert res.exit_code == 0, res.output
    res = invoke("train", "--algo", "greedy", "--scale", "smoke", "--seed", "1", "--results",
                 str(ok), "--quiet")  # fmt: skip
    assert res.exit_code == 0, res.output  # a results folder is one
