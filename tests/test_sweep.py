"""Sweep orchestration: serial and Ray Tune backends, failures, resume after SIGKILL, a Ray
cluster joined by address, and the ``uavsearch sweep`` CLI's input checks.

Tests marked ``ray`` start real Ray runtimes (one embedded Ray for the module, plus a driver
subprocess and a ``ray start`` head where the test needs its own).
"""

from __future__ import annotations

import contextlib
import math
import os
import secrets
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest
import torch
from typer.testing import CliRunner

from uavsearch import results, sweep
from uavsearch.cli import app
from uavsearch.errors import UserInputError
from uavsearch.spec import load_spec
from uavsearch.train import SCALES, Progress

REPO = Path(__file__).resolve().parent.parent
SORT_KEYS = ["cell_id", "phase", "episode", "eval_seed"]

SMALL = """
name = "small"
algorithms = ["ma_sd3", "greedy"]
seeds = {seeds}
[scenario]
pairs = 2
[grid]
detection_accuracy = [0.3, 0.6]
[scales.smoke]
"""

runner = CliRunner()


def _spec(tmp_path: Path, text: str = SMALL.format(seeds=1), name: str = "small.toml"):
    path = tmp_path / name
    path.write_text(text)
    return load_spec(path), path


def _table(folder: Path) -> pd.DataFrame:
    """Every episode row, sorted, without the only column allowed to differ (wall_s)."""
    frame = results.load(folder).drop(columns=["wall_s"])
    return frame.sort_values(SORT_KEYS).reset_index(drop=True)


def _expected_rows(cfg) -> int:
    """Eval before training, every eval_every episodes and at the end; train rows if learning."""
    evals = (cfg.budget // cfg.eval_every + 1) * cfg.eval_episodes
    return evals + (0 if cfg.is_baseline else cfg.budget)


def _block_part(root: Path, cfg) -> None:
    """Make write_cell fail for this cell: its part path is a folder, so os.replace fails."""
    (root / f"algorithm={cfg.algorithm}" / f"part-{cfg.cell_id()}.parquet").mkdir(parents=True)


def _pythonpath_env(**extra: str) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(REPO), env.get("PYTHONPATH", "")) if p)
    env.update(extra)
    return env


def _kill_group(proc: subprocess.Popen, grace_s: float = 10.0) -> None:
    """SIGTERM, then SIGKILL, the process group this test started (nothing else)."""
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            return
        try:
            proc.wait(timeout=grace_s)
            return
        except subprocess.TimeoutExpired:
            continue


@pytest.fixture(scope="module")
def ray_local():
    """One embedded 2-CPU Ray for the module; run_cells reuses it and leaves it running."""
    import ray

    ray.init(
        address="local",
        num_cpus=2,
        num_gpus=1,  # logical: lets a cuda sweep of baselines run here (no GPU is used)
        include_dashboard=False,
        log_to_driver=False,
        runtime_env={"env_vars": {"PYTHONPATH": str(REPO)}},
    )
    yield ray
    ray.shutdown()


# ----------------------------------------------------------------------------- serial backend


@pytest.mark.skipif(torch.cuda.is_available(), reason="needs a machine without a GPU")
def test_serial_cuda_sweep_without_a_gpu_is_refused_before_any_work(tmp_path):
    spec, _ = _spec(tmp_path)
    out = tmp_path / "res"
    with pytest.raises(UserInputError, match="needs a GPU on this machine") as info:
        sweep.run_sweep(spec, "smoke", out, backend="serial", progress=False, device="cuda")
    assert info.value.field == "device"
    assert not out.exists() or not any(out.iterdir())  # no parts, no failure records


def test_a_local_ray_cuda_sweep_without_a_gpu_is_refused_before_ray_starts(monkeypatch):
    """A cuda sweep on the private local Ray of a machine without a GPU: one line before Ray
    starts (it used to start Ray and say "no GPU in the Ray cluster" 15 s later); with a
    cluster address the cluster's GPUs decide, in the sweep."""
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    ray = sys.modules.get("ray")
    if ray is not None and ray.is_initialized():
        pytest.skip("a Ray is already up in this process (its resources decide)")
    with pytest.raises(UserInputError, match="cuda needs a GPU; this machine has none") as info:
        sweep.check_options("ray", None, 1, 0, None, device="cuda")
    assert info.value.field == "device"
    assert "--address" in str(info.value)


def test_auto_device_is_this_machines_gpu_and_refused_with_a_cluster(monkeypatch):
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    here = "cuda" if torch.cuda.is_available() else "cpu"
    assert sweep.resolve_device("auto", "serial") == here
    assert sweep.resolve_device("auto", "ray") == here  # a private local Ray: this machine
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    assert sweep.resolve_device("auto", "serial") == "cuda"
    assert sweep.resolve_device("cpu", "ray", "auto") == "cpu"  # named devices pass through
    for address, env in (("auto", None), (None, "127.0.0.1:6379")):
        if env is not None:
            monkeypatch.setenv("RAY_ADDRESS", env)
        with pytest.raises(UserInputError, match="name cpu or cuda") as info:
            sweep.check_options("ray", None, 1, 1, address, device="auto")
        assert info.value.field == "device"


def test_an_auto_device_sweep_says_where_it_trained(tmp_path, monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    spec, _ = _spec(tmp_path, SMALL.format(seeds=1).replace('"ma_sd3", ', ""))
    summary = sweep.run_sweep(spec, "smoke", tmp_path / "res", backend="serial", progress=False,
                              device="auto")  # fmt: skip
    assert summary.ok and summary.device == "cpu"
    assert "[serial, cpu]" in summary.format()


def test_serial_sweep_writes_every_cell_once_then_skips(tmp_path):
    spec, _ = _spec(tmp_path)
    cells = spec.cells("smoke")
    out = tmp_path / "res"
    summary = sweep.run_sweep(spec, "smoke", out, backend="serial", progress=False)
    assert summary.ok and summary.requested == 4 and summary.skipped == 0
    assert sorted(summary.finished) == sorted(c.cell_id() for c in cells)
    frame = results.load(out)
    counts = frame.groupby("cell_id").size().to_dict()
    assert counts == {c.cell_id(): _expected_rows(c) for c in cells}
    assert _expected_rows(cells[0]) == 2 + 3 * 2  # smoke: 2 train episodes, 3 evals of 2
    assert SCALES["smoke"].episodes == 2
    assert not frame.duplicated(SORT_KEYS).any()
    assert set(frame["seed"]) == {0} and set(frame["detection_accuracy"]) == {0.3, 0.6}
    assert not (out / "_checkpoints").exists()  # removed once every cell is written
    part = next((out / "algorithm=ma_sd3").glob("part-*.parquet"))
    meta = results.read_metadata(part)
    assert meta["cell_meta"]["torch_threads"] == 1
    assert meta["cell_meta"]["launch"] == summary.launch
    assert meta["cell_meta"]["resumed_from"] is None
    assert meta["cell_meta"]["device"] == "cpu"  # results depend on the device type
    mtimes = {p: p.stat().st_mtime_ns for p in out.rglob("part-*.parquet")}

    again = sweep.run_sweep(spec, "smoke", out, backend="serial", progress=False)
    assert again.ok and again.skipped == 4 and again.finished == [] and again.launch == ""
    assert {p: p.stat().st_mtime_ns for p in out.rglob("part-*.parquet")} == mtimes


def test_added_seeds_run_only_the_new_cells(tmp_path):
    spec, _ = _spec(tmp_path, SMALL.format(seeds=1).replace('"ma_sd3", ', ""))
    out = tmp_path / "res"
    sweep.run_sweep(spec, "smoke", out, backend="serial", progress=False)
    bigger, _ = _spec(tmp_path, SMALL.format(seeds=3).replace('"ma_sd3", ', ""), "b.toml")
    summary = sweep.run_sweep(bigger, "smoke", out, backend="serial", progress=False)
    old = {c.cell_id() for c in spec.cells("smoke")}
    assert (
        summary.skipped == 2
        and set(summary.finished) == {c.cell_id() for c in bigger.cells("smoke")} - old
    )
    assert sorted(set(results.load(out)["seed"])) == [0, 1, 2]


def test_serial_failure_is_retried_then_recorded_and_the_sweep_goes_on(tmp_path, capsys):
    spec, _ = _spec(tmp_path)
    cells = spec.cells("smoke")
    out = tmp_path / "res"
    bad = cells[1]
    _block_part(out, bad)
    summary = sweep.run_sweep(spec, "smoke", out, backend="serial", max_failures=2)
    assert not summary.ok
    assert list(summary.failed) == [bad.cell_id()]
    assert len(summary.finished) == 3
    assert "IsADirectoryError" in summary.failed[bad.cell_id()]
    record = results.failed_cells(out)[bad.cell_id()]
    assert "IsADirectoryError" in record["error"] and record["config"]["seed"] == bad.seed
    err = capsys.readouterr().err
    assert err.count(f"retry  {bad.algorithm}") == 2 and err.count("FAILED") == 1
    assert "failed " + bad.cell_id() in summary.format()

    (out / f"algorithm={bad.algorithm}" / f"part-{bad.cell_id()}.parquet").rmdir()
    fixed = sweep.run_sweep(spec, "smoke", out, backend="serial", progress=False)
    assert fixed.ok and fixed.finished == [bad.cell_id()] and fixed.skipped == 3
    assert results.failed_cells(out) == {}  # write_cell clears the record


def test_a_results_folder_takes_one_launch_at_a_time(tmp_path):
    import fcntl

    spec, _ = _spec(tmp_path, SMALL.format(seeds=1).replace('"ma_sd3", ', ""))
    out = tmp_path / "res"
    out.mkdir()
    with (out / ".sweep.lock").open("a+") as other:  # as another live driver would hold it
        other.write("pid 4242 on elsewhere")
        other.flush()
        fcntl.flock(other, fcntl.LOCK_EX | fcntl.LOCK_NB)
        with pytest.raises(UserInputError) as info:
            sweep.run_sweep(spec, "smoke", out, backend="serial", progress=False)
        assert info.value.field == "results" and "pid 4242" in info.value.message
        assert results.finished_cells(out) == set()
    summary = sweep.run_sweep(spec, "smoke", out, backend="serial", progress=False)  # released
    assert summary.ok and len(summary.finished) == 2
    assert pd.read_parquet(out)["cell_id"].nunique() == 2  # the lock file is not a part


def test_trial_threads_follow_cpus_per_trial_and_are_restored(tmp_path, monkeypatch):
    import torch

    from uavsearch import cost

    monkeypatch.setattr(cost, "available_cores", lambda: 2)  # serial: at most the cores
    spec, _ = _spec(tmp_path, SMALL.format(seeds=1).replace('"ma_sd3", ', ""))
    out = tmp_path / "res"
    before = torch.get_num_threads()
    sweep.run_sweep(spec, "smoke", out, backend="serial", cpus_per_trial=2, progress=False)
    assert torch.get_num_threads() == before
    for part in out.glob("algorithm=*/part-*.parquet"):
        assert results.read_metadata(part)["cell_meta"]["torch_threads"] == 2


@pytest.mark.parametrize(
    ("options", "field"),
    [
        ({"backend": "dask"}, "backend"),
        ({"max_concurrent": 0}, "max_concurrent"),
        ({"cpus_per_trial": 0}, "cpus_per_trial"),
        ({"max_failures": -1}, "max_failures"),
        ({"backend": "serial", "address": "auto"}, "address"),
        ({"address": " "}, "address"),
    ],
)
def test_bad_options_raise_before_anything_is_written(tmp_path, options, field):
    spec, _ = _spec(tmp_path)
    out = tmp_path / "res"
    with pytest.raises(UserInputError) as info:
        sweep.run_sweep(spec, "smoke", out, progress=False, **options)
    assert info.value.field == field
    assert not out.exists()


def test_eta_is_remaining_cells_times_mean_time(monkeypatch):
    clock = iter([100.0, 130.0])
    monkeypatch.setattr(sweep.time, "perf_counter", lambda: next(clock))
    progress = sweep._Progress(total=5, enabled=False)  # t0 = 100
    assert progress.eta_s() is None
    progress.done, progress.failures = 2, 1  # 3 completed in 30 s: 10 s each, 2 left
    assert progress.eta_s() == pytest.approx(20.0)


def test_progress_reports_a_few_scalars_every_few_episodes_and_at_the_end():
    reports: list[dict] = []
    callback = sweep._progress_callback(reports.append)
    for done in range(1, 13):
        callback(
            Progress(algorithm="ma_sd3", seed=0, unit="episodes", done=done, total=12,
                     train_episodes_done=done, env_steps=10 * done, steps_per_s=1.0,
                     metric="avg_uncertainty", last_train=0.5, last_eval=0.25)
        )  # fmt: skip
    assert sweep.REPORT_EVERY == 5
    assert [r["episodes_done"] for r in reports] == [5, 10, 12]
    assert "done" not in reports[0]  # Tune would end the trial at the first report
    assert reports[-1] == {
        "episodes_done": 12,
        "episodes_total": 12,
        "env_steps": 120,
        "train_avg_uncertainty": 0.5,
        "eval_avg_uncertainty": 0.25,
    }


# ----------------------------------------------------------------------------- CLI


def test_cli_serial_smoke_uses_results_scale_by_default(tmp_path, monkeypatch):
    _, path = _spec(tmp_path)
    monkeypatch.chdir(tmp_path)
    res = runner.invoke(
        app, ["sweep", str(path), "--scale", "smoke", "--backend", "serial", "--quiet"]
    )
    assert res.exit_code == 0, res.output
    assert len(results.finished_cells(tmp_path / "results" / "smoke")) == 4
    assert "4 finished now" in res.output


@pytest.mark.parametrize(
    ("spec_text", "args", "words"),
    [
        ("malformed = [", [], ["malformed TOML"]),
        (SMALL.format(seeds=1).replace('"greedy"', '"greedy2"'), [], ["algorithms", "greedy2"]),
        (SMALL.format(seeds=1) + "colour = 2\n", [], ["scales.smoke.colour", "unknown key"]),
        (SMALL.format(seeds=1).replace("0.6]", "1.6]"), [], ["grid.detection_accuracy", "(0, 1)"]),
        (SMALL.format(seeds=1), ["--scale", "huge"], ["scale", "smoke"]),
        (SMALL.format(seeds=1), ["--backend", "dask"], ["backend", "ray, serial"]),
        (SMALL.format(seeds=1), ["--max-concurrent", "0"], ["--max-concurrent", ">= 1"]),
        (SMALL.format(seeds=1), ["--cpus-per-trial", "0"], ["--cpus-per-trial"]),
        (SMALL.format(seeds=1), ["--max-failures", "-2"], ["--max-failures"]),
        (SMALL.format(seeds=1), ["--backend", "serial", "--address", "auto"], ["address"]),
        # the dry run (and the real run, before ~20 s of Ray start-up) checks the local Ray's
        # CPUs: this machine's cores (a dry run used to pass, the real run refused later)
        (
            SMALL.format(seeds=1),
            ["--cpus-per-trial", "4096", "--dry-run"],
            ["--cpus-per-trial", "CPUs of the local Ray", "got 4096"],
        ),
        # the serial backend trains here: more threads than cores was taken silently
        (
            SMALL.format(seeds=1),
            ["--backend", "serial", "--cpus-per-trial", "4096"],
            ["--cpus-per-trial", "CPUs of this machine", "got 4096"],
        ),
    ],
)
def test_cli_bad_input_is_one_line_exit_2_and_writes_nothing(tmp_path, spec_text, args, words):
    path = tmp_path / "spec.toml"
    path.write_text(spec_text)
    out = tmp_path / "res"
    base = ["sweep", str(path), "--results", str(out)]
    res = runner.invoke(app, base + (args if "--scale" in args else ["--scale", "smoke", *args]))
    assert res.exit_code == 2, res.output
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), res.stderr
    for word in words:
        assert word in lines[0]
    assert not out.exists()


def test_cli_missing_spec_file(tmp_path):
    res = runner.invoke(app, ["sweep", str(tmp_path / "nope.toml"), "--scale", "smoke"])
    assert res.exit_code == 2 and "no such spec file" in res.stderr


# ----------------------------------------------------------------------------- Ray backend


@pytest.mark.ray
def test_ray_sweep_writes_the_same_rows_as_serial(tmp_path, ray_local, monkeypatch):
    spec, _ = _spec(tmp_path)
    cells = spec.cells("smoke")
    via_ray, via_loop = tmp_path / "ray", tmp_path / "serial"
    monkeypatch.setenv(sweep.KEEP_TUNE_STATE_ENV, "1")  # Tune's files are looked at below
    summary = sweep.run_sweep(spec, "smoke", via_ray, progress=False)
    assert summary.ok and len(summary.finished) == 4, summary.format()
    assert set(summary.cell_wall_s) == {c.cell_id() for c in cells}
    assert ray_local.is_initialized()  # a Ray it did not start is left running
    sweep.run_sweep(spec, "smoke", via_loop, backend="serial", progress=False)
    pd.testing.assert_frame_equal(_table(via_ray), _table(via_loop))
    frame = pd.read_parquet(via_ray)  # tidy for plain pandas too
    assert set(frame["cell_id"]) == {c.cell_id() for c in cells}
    assert sorted(set(frame["algorithm"].astype(str))) == ["greedy", "ma_sd3"]
    for part in via_ray.glob("algorithm=*/part-*.parquet"):
        assert results.read_metadata(part)["cell_meta"]["torch_threads"] == 1
    assert (via_ray / "_tune" / summary.launch).is_dir()
    # Tune's experiment state (rewritten during the run) holds stack ids, not cell configs:
    # 91k cell JSONs made a 228 MB state file that Tune rewrote on Ctrl-C for 8 minutes. (The
    # cells reach the trials once per batch through tune.with_parameters / tuner.pkl.)
    state_files = list((via_ray / "_tune").rglob("experiment_state*.json"))
    assert state_files
    for path in state_files:
        assert b"detection_accuracy" not in path.read_bytes(), path
    assert not (via_ray / "_checkpoints").exists()
    again = sweep.run_sweep(spec, "smoke", via_ray, progress=False)
    assert again.ok and again.skipped == 4 and again.launch == ""

    # by default a launch that finished every cell removes Tune's state (it grew by a folder a
    # launch and is never read again): only the ledger, no _tune/, no checkpoints
    monkeypatch.delenv(sweep.KEEP_TUNE_STATE_ENV)
    plain = tmp_path / "plain"
    assert sweep.run_sweep(spec, "smoke", plain, progress=False).ok
    assert (via_ray / "_tune").is_dir() and not (plain / "_tune").exists()
    assert not (plain / "_checkpoints").exists()


def test_fewer_stacks_than_workers_are_split_into_consecutive_seeds():
    """A stack per core beats one stack beside idle cores (sweep.fill_workers): learner stacks
    are split first, the widest first, never below one seed, and nothing splits when the
    stacks already fill the workers."""
    from uavsearch.train import RunConfig

    learner = [RunConfig.from_scale("ma_td3", "smoke", s) for s in range(5)]
    baseline = [RunConfig.from_scale("greedy", "smoke", s) for s in range(4)]

    def seeds(stacks):
        return [(s[0].algorithm, [c.seed for c in s]) for s in stacks]

    assert seeds(sweep.fill_workers([learner, baseline], 2)) == seeds([learner, baseline])
    assert seeds(sweep.fill_workers([learner, baseline], 3)) == [
        ("ma_td3", [0, 1, 2]), ("ma_td3", [3, 4]), ("greedy", [0, 1, 2, 3])]  # fmt: skip
    split = sweep.fill_workers([learner, baseline], 8)
    assert seeds(split) == [("ma_td3", [0]), ("ma_td3", [1]), ("ma_td3", [2]), ("ma_td3", [3]),
                            ("ma_td3", [4]), ("greedy", [0]), ("greedy", [1]),
                            ("greedy", [2, 3])]  # fmt: skip
    assert len(sweep.fill_workers([learner, baseline], 100)) == 9  # one seed each, then stops
    assert sweep.fill_workers([], 4) == []


def test_with_costs_the_costliest_stack_is_split_while_that_shortens_the_sweep():
    """fill_workers with stack costs: the costliest stack first, and past one stack per worker
    only while the estimate max(sum / workers, longest) drops (halves lose stacking gain)."""
    from uavsearch.train import RunConfig

    big = [RunConfig.from_scale("ma_sd3", "smoke", s) for s in range(4)]
    cheap = [RunConfig.from_scale("ma_td3", "smoke", s) for s in range(4)]
    table = {"ma_sd3": {4: 100.0, 2: 60.0, 1: 35.0}, "ma_td3": {4: 10.0, 2: 6.0, 1: 3.5}}

    def seconds(stack):
        return table[stack[0].algorithm][len(stack)]

    def seeds(stacks):
        return [(s[0].algorithm, [c.seed for c in s]) for s in stacks]

    # 2 workers: 100 + 10 -> wall 100; halving the big one: 60 + 60 + 10 -> 65; halving again
    # would give 35 + 35 + 60 + 10 -> 70, longer: stop
    assert seeds(sweep.fill_workers([cheap, big], 2, seconds)) == [
        ("ma_td3", [0, 1, 2, 3]), ("ma_sd3", [0, 1]), ("ma_sd3", [2, 3])]  # fmt: skip
    # 8 workers: split until every worker has a stack, the costliest first
    assert seeds(sweep.fill_workers([cheap, big], 8, seconds)) == [
        ("ma_td3", [0]), ("ma_td3", [1]), ("ma_td3", [2]), ("ma_td3", [3]), ("ma_sd3", [0]),
        ("ma_sd3", [1]), ("ma_sd3", [2]), ("ma_sd3", [3])]  # fmt: skip
    # a cost unknown: the seed-count rule (no split once the stacks fill the workers)
    assert seeds(sweep.fill_workers([cheap, big], 2, lambda s: None)) == seeds([cheap, big])
    # stacks tied for the longest are split together: halving one of two 60 s halves alone
    # could never lower the longest (8 seeds and three single seeds on 4 workers: 2 seeds each)
    eight = [RunConfig.from_scale("ma_sd3", "smoke", s) for s in range(8)]
    singles = [[RunConfig.from_scale("ma_td3", "smoke", s)] for s in range(3)]
    costs = {8: 160.0, 4: 90.0, 2: 50.0, 1: 30.0}
    split = sweep.fill_workers([eight, *singles], 4, lambda s: costs[len(s)])
    assert [len(s) for s in split] == [2, 2, 2, 2, 1, 1, 1]  # wall 72.5 s; stopping at 4 + 4: 90 s
    assert sweep.fill_workers([eight], 0, lambda s: costs[len(s)]) == [eight]  # no workers


def test_dry_run_names_the_split_and_costs_it(tmp_path):
    """The dry run forms the trials as the sweep does: one cell's 4 seeds on 2 cores are 2
    trials, and the estimate is that of two 2-seed stacks side by side."""
    from uavsearch import cost
    from uavsearch.train import RunConfig

    cells = [RunConfig.from_scale("ma_td3", "quick", s) for s in range(4)]
    lines = sweep.cells_dry_run_lines(cells, tmp_path / "none", cores=2, nodes=1)
    split = (
        "stacks: 1 to run, 4 seeds each (split into 2 trials on this machine's 2 cores, 1 CPU each)"
    )
    assert split in lines
    m = cost.load_measurements()
    halves = cost.estimate([cells[:2]], m, workers=1).seconds
    assert cost.estimate([cells], m, workers=2).seconds == pytest.approx(halves)
    whole = cost.estimate([cells], m, workers=1).seconds
    assert whole > halves
    # the serial backend (or a GPU sweep) never splits: one stack, costed whole
    lines = sweep.cells_dry_run_lines(cells, tmp_path / "none", cores=2, nodes=1, split=False)
    assert "stacks: 1 to run, 4 seeds each" in lines
    assert cost.estimate([cells], m, workers=2, split=False).seconds == pytest.approx(whole)


@pytest.mark.parametrize(
    ("args", "split"),
    [
        ([], True),
        (["--backend", "serial"], False),
        (["--device", "cuda"], False),
        # one trial at a time, or one 2-CPU trial on 2 cores: the run does not split either
        # (the dry run used to split and cost 2 trials whatever these said)
        (["--max-concurrent", "1"], False),
        (["--cpus-per-trial", "2"], False),
    ],
)
def test_cli_dry_run_splits_only_where_the_run_would(tmp_path, monkeypatch, args, split):
    from uavsearch import cost

    monkeypatch.setattr(cost, "available_cores", lambda: 2)
    if "cuda" in args:  # a GPU machine (else refused before a private Ray starts)
        monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    _, path = _spec(tmp_path, SMALL.format(seeds=4).replace(', "greedy"', ""))
    cmd = ["sweep", str(path), "--scale", "smoke", "--results", str(tmp_path / "r"), "--dry-run"]
    res = runner.invoke(app, [*cmd, *args])
    assert res.exit_code == 0, res.output
    assert "stacks: 2 to run, 4 seeds each" in res.output
    assert ("split into" in res.output) is False  # 2 stacks fill 2 cores: nothing to split
    one = path.with_name("one.toml")
    one.write_text(path.read_text().replace("[0.3, 0.6]", "[0.6]"))
    res = runner.invoke(app, [*cmd[:1], str(one), *cmd[2:], *args])
    assert res.exit_code == 0, res.output
    assert ("(split into 2 trials on this machine's 2 cores, 1 CPU each)" in res.output) is split


def test_a_cell_of_more_seeds_than_a_stack_holds_is_cut_into_even_stacks(monkeypatch):
    from uavsearch import train
    from uavsearch.train import RunConfig

    monkeypatch.setattr(train, "MAX_STACK_SEEDS", 4)
    assert sweep.even_stacks(10) == (3, 3, 1)  # what the dry run of a huge seed count costs
    cells = [RunConfig.from_scale("greedy", "smoke", s) for s in (9, 0, 3, 1, 2, 8, 4, 5, 7, 6)]
    other = [RunConfig.from_scale("greedy", "smoke", s, detection_accuracy=0.3) for s in (0, 1)]
    stacks = sweep.group_stacks(cells + other)
    assert [[c.seed for c in s] for s in stacks] == [[0, 1, 2, 3], [4, 5, 6], [7, 8, 9], [0, 1]]
    assert len({sweep.stack_key(c) for s in stacks[:3] for c in s}) == 1


def test_dry_run_costs_the_trials_the_run_would_run_at_once(tmp_path):
    """Trials at once as the run forms them: the serial backend one stack after another (and no
    cluster), --max-concurrent and --cpus-per-trial fewer trials than cores."""
    from uavsearch import cost
    from uavsearch.train import RunConfig

    m = cost.load_measurements()
    stacks = [
        [RunConfig.from_scale("ma_td3", "quick", s, detection_accuracy=rho) for s in range(2)]
        for rho in (0.3, 0.6)
    ]
    cells = [c for stack in stacks for c in stack]
    one_at_a_time = cost.format_duration(cost.estimate(stacks, m, workers=1, split=False).seconds)
    two_at_a_time = cost.format_duration(cost.estimate(stacks, m, workers=2).seconds)
    assert one_at_a_time != two_at_a_time

    def here(**options):
        lines = sweep.cells_dry_run_lines(cells, tmp_path / "none", 2, 4, **options)
        return next(line for line in lines if "this machine" in line), lines

    line, _ = here()
    assert line == f"  this machine (2 cores, 1 per trial): {two_at_a_time}"
    line, lines = here(split=False, serial=True)
    assert line.endswith(f"one stack at a time): {one_at_a_time}")
    assert "  4-node cluster (8 cores): - (the serial backend joins no cluster: --backend ray)" in (
        lines
    )
    line, _ = here(max_concurrent=1)
    assert (
        line
        == f"  this machine (2 cores, 1 per trial, 1 at once (--max-concurrent)): {one_at_a_time}"
    )
    line, lines = here(cpus_per_trial=2)
    assert line == f"  this machine (2 cores, 2 per trial): {one_at_a_time}"
    assert any("costed at one torch thread's speed" in line for line in lines)
    assert cost.concurrent_trials(8, 3) == 2 and cost.concurrent_trials(2, 4) == 1
    assert cost.concurrent_trials(8, 1, max_concurrent=3) == 3


@pytest.mark.ray
def test_a_ray_sweep_splits_one_cell_over_the_free_cpus(tmp_path, ray_local):
    """One cell of 4 seeds on the 2-CPU Ray: 2 trials of 2 seeds (each part records its
    stack's seeds), the same rows as the serial sweep's single stack."""
    spec, _ = _spec(tmp_path, SMALL.format(seeds=4).replace(', "greedy"', "").replace(
        "[0.3, 0.6]", "[0.6]"))  # fmt: skip
    via_ray, via_loop = tmp_path / "ray", tmp_path / "serial"
    assert sweep.run_sweep(spec, "smoke", via_ray, progress=False).ok
    metas = [results.read_metadata(p)["cell_meta"] for p in via_ray.glob("algorithm=*/part-*")]
    assert sorted(m["stack_seeds"] for m in metas) == [[0, 1], [0, 1], [2, 3], [2, 3]]
    assert sweep.run_sweep(spec, "smoke", via_loop, backend="serial", progress=False).ok
    serial = [results.read_metadata(p)["cell_meta"] for p in via_loop.glob("algorithm=*/part-*")]
    assert all(m["stack_seeds"] == [0, 1, 2, 3] for m in serial)
    pd.testing.assert_frame_equal(_table(via_ray), _table(via_loop))


def test_baseline_trials_of_a_gpu_sweep_ask_for_cpus_only(tmp_path):
    from ray import tune

    spec, _ = _spec(tmp_path)
    cells = spec.cells("smoke")
    learner = [next(c for c in cells if c.algorithm == "ma_sd3")]
    baseline = [next(c for c in cells if c.algorithm == "greedy")]
    assert baseline[0].is_baseline and not learner[0].is_baseline
    jobs = {"r0-0": learner, "r0-1": baseline}
    ask = sweep._trial_resources(tune, jobs, {"cpu": 2, "gpu": 1})
    assert ask({"stack": "r0-0"}).bundles == [{"CPU": 2, "GPU": 1}]
    assert ask({"stack": "r0-1"}).bundles == [{"CPU": 2}]
    assert sweep._trial_resources(tune, jobs, {"cpu": 1}) == {"cpu": 1}  # a CPU sweep
    assert sweep._trial_resources(tune, {"r0-0": learner}, {"cpu": 1, "gpu": 1}) == {
        "cpu": 1,
        "gpu": 1,
    }


@pytest.mark.ray
def test_cuda_sweep_of_baselines_runs_on_cpus(tmp_path, ray_local):
    """On a Ray with one (logical) GPU, a cuda sweep of baselines runs through Tune with the
    per-trial resource requests (what they ask for: the test above) and writes parts that
    record the CPU (baselines have no networks)."""
    spec, _ = _spec(tmp_path, SMALL.format(seeds=1).replace('"ma_sd3", ', ""))
    out = tmp_path / "res"
    summary = sweep.run_sweep(spec, "smoke", out, progress=False, device="cuda")
    assert summary.ok and len(summary.finished) == 2, summary.format()
    for part in out.glob("algorithm=*/part-*.parquet"):
        assert results.read_metadata(part)["cell_meta"]["device"] == "cpu"


@pytest.mark.ray
def test_more_cpus_per_trial_than_the_cluster_has_is_refused(tmp_path, ray_local):
    spec, _ = _spec(tmp_path)
    out = tmp_path / "res"
    with pytest.raises(UserInputError) as info:
        sweep.run_sweep(spec, "smoke", out, cpus_per_trial=3, progress=False)
    assert info.value.field == "cpus_per_trial" and "2 CPUs" in info.value.message
    assert not out.exists()


@pytest.mark.ray
def test_ray_failure_is_retried_then_recorded(tmp_path, ray_local, capsys):
    spec, _ = _spec(tmp_path, SMALL.format(seeds=1).replace('"ma_sd3", ', ""))
    good, bad = spec.cells("smoke")
    out = tmp_path / "res"
    _block_part(out, bad)
    summary = sweep.run_sweep(spec, "smoke", out, max_failures=1, max_concurrent=1)
    assert summary.finished == [good.cell_id()]
    assert list(summary.failed) == [bad.cell_id()] and summary.incomplete == []
    assert "IsADirectoryError" in results.failed_cells(out)[bad.cell_id()]["error"]
    err = capsys.readouterr().err
    assert err.count("retry  greedy") == 1 and err.count("FAILED greedy") == 1


def _plant_diverged_checkpoint(root: Path, cfg) -> None:
    """A part-done checkpoint of ``cfg`` in ``root/_checkpoints`` whose networks are NaN: the
    sweep resumes it and its first action is not finite (a real divergence, in any process)."""
    import torch

    from uavsearch import train

    folder = root / "_checkpoints" / cfg.cell_id()

    def stop(p) -> None:
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train.run(cfg, checkpoint_dir=folder, progress=stop)
    path = folder / train.CHECKPOINT_NAME
    payload = torch.load(path, weights_only=True)
    state = train._decode(payload["learner"])

    def nan(x):
        if isinstance(x, dict):
            return {k: nan(v) for k, v in x.items()}
        if isinstance(x, list | tuple):
            return type(x)(nan(v) for v in x)
        return torch.full_like(x, math.nan) if torch.is_tensor(x) and x.is_floating_point() else x

    state["networks"] = nan(state["networks"])
    payload["learner"] = train._encode(state)
    train.atomic_torch_save(payload, path)


@pytest.mark.parametrize("backend", ["serial", pytest.param("ray", marks=pytest.mark.ray)])
def test_a_diverging_seed_is_recorded_at_once_and_its_stack_mate_written(
    tmp_path, request, capsys, backend
):
    """Seed 0 resumes from NaN networks in a stack with seed 1: seed 1 is written, seed 0 is
    recorded as failed with its DivergenceError, and nothing is retried (on Ray the trial
    reports the error and ends instead of raising into Tune's retries)."""
    if backend == "ray":
        request.getfixturevalue("ray_local")
    text = SMALL.format(seeds=2).replace(', "greedy"', "").replace("[0.3, 0.6]", "[0.3]")
    spec, _ = _spec(tmp_path, text)
    bad, good = sorted(spec.cells("smoke"), key=lambda c: c.seed)
    out = tmp_path / "res"
    _plant_diverged_checkpoint(out, bad)
    summary = sweep.run_sweep(spec, "smoke", out, backend=backend, max_failures=1)
    assert summary.finished == [good.cell_id()] and list(summary.failed) == [bad.cell_id()]
    error = results.failed_cells(out)[bad.cell_id()]["error"]
    assert "DivergenceError" in error and "action is not finite" in error
    assert results.finished_cells(out) == {good.cell_id()}
    err = capsys.readouterr().err
    assert "retry" not in err and err.count("FAILED ma_sd3") == 1


@pytest.mark.ray
def test_resume_after_sigkill_gives_exactly_the_uninterrupted_rows(tmp_path, ray_local):
    """A driver SIGKILLed (with its local Ray) mid-sweep, then re-run: no missing, no dup rows."""
    text = """
name = "resume"
algorithms = ["ma_sd3"]
seeds = 2
[scenario]
pairs = 2
[grid]
detection_accuracy = [0.3, 0.6]
[scales.smoke]
run.budget = 24
run.eval_every = 12
run.eval_episodes = 1
run.checkpoint_every = 2
"""
    spec, path = _spec(tmp_path, text, "resume.toml")
    ids = {c.cell_id() for c in spec.cells("smoke")}
    out = tmp_path / "res"
    cmd = [
        sys.executable,
        "-c",
        "from uavsearch.cli import main; main()",
        "sweep",
        str(path),
        "--scale",
        "smoke",
        "--results",
        str(out),
        "--quiet",
        "--max-concurrent",
        "1",
    ]  # fmt: skip  (one stack of 2 seeds after the other)
    log = tmp_path / "driver.log"
    with log.open("wb") as handle:  # a file, not a pipe: a full pipe would stall the driver
        driver = subprocess.Popen(
            cmd, env=_pythonpath_env(), start_new_session=True, stdout=handle, stderr=handle
        )
    done: set[str] = set()
    partial: set[str] = set()
    try:
        deadline = time.monotonic() + 150
        while time.monotonic() < deadline and driver.poll() is None:
            done = results.finished_cells(out)
            partial = {
                p.name
                for p in (out / "_checkpoints").glob("*")
                if p.name not in done and (p / "checkpoint.pt").exists()
            }
            if done and partial:
                break
            time.sleep(0.05)
    finally:  # SIGKILL the driver and its embedded Ray (its own process group) at once
        with contextlib.suppress(ProcessLookupError):
            os.killpg(driver.pid, signal.SIGKILL)
        driver.wait(timeout=30)
    assert partial, (
        f"never saw a finished cell next to a partly-done one: {log.read_text()[-2000:]}"
    )
    assert done < ids

    summary = sweep.run_sweep(spec, "smoke", out, progress=False)
    assert summary.ok, summary.format()
    assert summary.skipped >= 1 and partial <= set(summary.finished)
    for cell_id in partial:  # those cells went on from their checkpoint, not from episode 0
        (part,) = out.glob(f"algorithm=*/part-{cell_id}.parquet")
        assert results.read_metadata(part)["cell_meta"]["resumed_from"] >= 2
    reference = tmp_path / "uninterrupted"
    sweep.run_sweep(spec, "smoke", reference, backend="serial", progress=False)
    resumed = _table(out)
    assert not resumed.duplicated(SORT_KEYS).any()
    pd.testing.assert_frame_equal(resumed, _table(reference))
    assert not (out / "_checkpoints").exists()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.ray
def test_cluster_joined_by_address_with_token_auth(tmp_path):
    """`ray start --head` (token auth, as Ray 2.60 does when a token exists), then
    `uavsearch sweep --address`: the driver and the head share RAY_AUTH_MODE / RAY_AUTH_TOKEN."""
    _, path = _spec(tmp_path, SMALL.format(seeds=1).replace('"ma_sd3", ', ""))
    port = _free_port()
    auth = {"RAY_AUTH_MODE": "token", "RAY_AUTH_TOKEN": secrets.token_hex(32)}
    ray_exe = str(Path(sys.executable).with_name("ray"))
    log = tmp_path / "head.log"
    with log.open("wb") as handle:
        head = subprocess.Popen(
            [ray_exe, "start", "--head", "--node-ip-address=127.0.0.1", f"--port={port}",
             f"--dashboard-agent-listen-port={_free_port()}",  # no clash with other Rays here
             "--num-cpus=2", "--include-dashboard=false", "--disable-usage-stats", "--block"],
            env=_pythonpath_env(**auth),
            start_new_session=True,
            stdout=handle,
            stderr=subprocess.STDOUT,
        )  # fmt: skip
    try:
        deadline = time.monotonic() + 60
        while "Ray runtime started" not in log.read_text() and time.monotonic() < deadline:
            assert head.poll() is None, log.read_text()
            time.sleep(0.2)
        out = tmp_path / "res"
        cmd = [sys.executable, "-c", "from uavsearch.cli import main; main()", "sweep", str(path),
               "--scale", "smoke", "--results", str(out), "--address", f"127.0.0.1:{port}",
               "--quiet"]  # fmt: skip
        done = subprocess.run(
            cmd, env=_pythonpath_env(**auth), capture_output=True, text=True, timeout=150
        )
        assert done.returncode == 0, done.stdout + done.stderr
        assert "2 finished now" in done.stdout
        assert len(results.finished_cells(out)) == 2
        assert len(results.load(out)) == 2 * (3 * 2)  # greedy: 3 evaluations of 2 episodes
    finally:
        _kill_group(head)  # `ray stop` would stop every Ray on this machine, not just ours


def _interrupt_after_first_checkpoint(spec, out: Path, monkeypatch) -> str:
    """Run ``spec`` (one learner cell) serially until its first checkpoint is saved, then stop
    as Ctrl-C would; returns the cell id."""
    from uavsearch import train

    save = train.atomic_torch_save

    def save_then_stop(payload, path):
        save(payload, path)
        raise KeyboardInterrupt

    with monkeypatch.context() as patch:
        patch.setattr(train, "atomic_torch_save", save_then_stop)
        with pytest.raises(sweep.SweepInterrupted):
            sweep.run_sweep(spec, "smoke", out, backend="serial", progress=False)
    (cell_id,) = [p.name for p in (out / "_checkpoints").iterdir()]
    return cell_id


def _set_checkpoint_device(path: Path, device: str) -> None:
    payload = torch.load(path, weights_only=True, map_location="cpu")
    payload["learner"]["device"] = device  # as a launch on that device writes it
    torch.save(payload, path)


ONE_LEARNER = SMALL.format(seeds=1).replace(', "greedy"', "").replace("0.3, 0.6", "0.6")


def test_a_checkpoint_of_another_device_waits_and_the_cell_starts_afresh(tmp_path, monkeypatch):
    """A sweep interrupted on a GPU and relaunched on the CPU: the cell's checkpoint (it resumes
    only on the device it was written on) moves to _checkpoints_cuda/ and the cell trains
    afresh to the uninterrupted rows; nothing fails, no checkpoint is left once it is done."""
    spec, _ = _spec(tmp_path, ONE_LEARNER)
    clean = tmp_path / "clean"
    sweep.run_sweep(spec, "smoke", clean, backend="serial", progress=False)
    out = tmp_path / "res"
    cell_id = _interrupt_after_first_checkpoint(spec, out, monkeypatch)
    _set_checkpoint_device(out / "_checkpoints" / cell_id / "checkpoint.pt", "cuda")
    moved = sweep._match_checkpoints_to_device(out, spec.cells("smoke"), "cpu")
    assert moved == {cell_id: f"its cuda checkpoint moved to _checkpoints_cuda/{cell_id}; "
                     "starts afresh on cpu"}  # fmt: skip
    assert (out / "_checkpoints_cuda" / cell_id / "checkpoint.pt").is_file()
    os.replace(out / "_checkpoints_cuda" / cell_id, out / "_checkpoints" / cell_id)  # undo

    summary = sweep.run_sweep(spec, "smoke", out, backend="serial", progress=False)
    assert summary.ok and summary.finished == [cell_id] and not summary.failed
    assert summary.checkpoints_moved == moved and "starts afresh on cpu" in summary.format()
    pd.testing.assert_frame_equal(_table(out), _table(clean))
    part = next(out.glob("algorithm=*/part-*.parquet"))
    assert results.read_metadata(part)["cell_meta"]["resumed_from"] is None
    assert not any(out.glob("_checkpoints*"))


def test_a_kept_checkpoint_of_the_launch_device_is_resumed(tmp_path, monkeypatch):
    """Back on the device a checkpoint was kept for, the cell resumes from it."""
    spec, _ = _spec(tmp_path, ONE_LEARNER)
    clean = tmp_path / "clean"
    sweep.run_sweep(spec, "smoke", clean, backend="serial", progress=False)
    out = tmp_path / "res"
    cell_id = _interrupt_after_first_checkpoint(spec, out, monkeypatch)
    (out / "_checkpoints_cpu").mkdir()
    os.replace(out / "_checkpoints" / cell_id, out / "_checkpoints_cpu" / cell_id)
    summary = sweep.run_sweep(spec, "smoke", out, backend="serial", progress=False)
    assert summary.ok and summary.checkpoints_moved == {
        cell_id: "resumes from its cpu checkpoint (kept by an earlier launch)"
    }
    pd.testing.assert_frame_equal(_table(out), _table(clean))
    part = next(out.glob("algorithm=*/part-*.parquet"))
    assert results.read_metadata(part)["cell_meta"]["resumed_from"] is not None
    assert not any(out.glob("_checkpoints*"))


def test_an_unreadable_checkpoint_moves_aside_and_the_cell_starts_afresh(tmp_path, monkeypatch):
    """A truncated checkpoint failed the cell on every launch and every retry (the cell was
    stuck); it moves to _damaged/ with its reason and the cell trains afresh to the rows of
    an uninterrupted run."""
    spec, _ = _spec(tmp_path, ONE_LEARNER)
    clean = tmp_path / "clean"
    sweep.run_sweep(spec, "smoke", clean, backend="serial", progress=False)
    out = tmp_path / "res"
    cell_id = _interrupt_after_first_checkpoint(spec, out, monkeypatch)
    path = out / "_checkpoints" / cell_id / "checkpoint.pt"
    path.write_bytes(path.read_bytes()[:100])  # truncated
    summary = sweep.run_sweep(spec, "smoke", out, backend="serial", progress=False)
    assert summary.ok and summary.finished == [cell_id] and not summary.failed
    assert "its unreadable checkpoint moved to _damaged/" in summary.checkpoints_moved[cell_id]
    pd.testing.assert_frame_equal(_table(out), _table(clean))
    (aside,) = out.glob(f"_damaged/*-checkpoint/_checkpoints/{cell_id}")
    assert (aside / "checkpoint.pt").stat().st_size == 100
    reason = (aside / "reason.txt").read_text()
    assert "not a readable checkpoint" in reason and "delete it" not in reason  # done already


def test_cli_dry_run_refuses_a_results_path_that_is_a_file(tmp_path):
    _, path = _spec(tmp_path)
    a_file = tmp_path / "a-file"
    a_file.write_text("")
    result = runner.invoke(
        app, ["sweep", str(path), "--scale", "smoke", "--results", str(a_file), "--dry-run"]
    )
    assert result.exit_code == 2 and "error: --results: " in result.output, result.output
    assert "is a file" in result.output and a_file.read_text() == ""


def test_cli_dry_run_of_a_read_only_results_folder_warns_and_estimates(tmp_path, monkeypatch):
    """A dry run only reads: on a read-only (committed, shared) folder it said "cannot be
    written" and stopped; it now warns that the run would be refused and estimates."""
    from uavsearch import results as results_module
    from uavsearch.errors import UserInputError

    def read_only(path, field):
        raise UserInputError(field, f"{path} cannot be written: Read-only file system")

    monkeypatch.setattr(results_module, "check_writable", read_only)
    _, path = _spec(tmp_path)
    folder = tmp_path / "res"
    folder.mkdir()
    cmd = ["sweep", str(path), "--scale", "smoke", "--results", str(folder)]
    result = runner.invoke(app, [*cmd, "--dry-run"])
    assert result.exit_code == 0, result.output
    assert "warning: the run would be refused: " in result.output
    assert "cells:" in result.output
    result = runner.invoke(app, cmd)  # the run itself is refused
    assert result.exit_code == 2 and "cannot be written" in result.output
