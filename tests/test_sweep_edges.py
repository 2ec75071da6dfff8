"""Sweep sharp edges (issue 10): damaged parts, unwritable folders, unreachable cluster
addresses, Ctrl-C, huge grids and dry runs, git-ignored scratch results."""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pyarrow.parquet as pq
import pytest
from test_results_damaged import _unwritable_folder
from test_sweep import SMALL, SORT_KEYS, _pythonpath_env, _spec, _table
from typer.testing import CliRunner

from uavsearch import results, sweep
from uavsearch.cli import app
from uavsearch.errors import UserInputError

REPO = Path(__file__).resolve().parent.parent
runner = CliRunner()


def _damage_zero(part: Path) -> None:
    part.write_bytes(b"")


def _damage_truncate(part: Path) -> None:
    part.write_bytes(part.read_bytes()[: part.stat().st_size // 2])


def _damage_old_schema(part: Path) -> None:
    table = pq.read_table(part)
    meta = json.loads(table.schema.metadata[results.METADATA_KEY])
    meta["schema_version"] = 0
    pq.write_table(table.replace_schema_metadata({results.METADATA_KEY: json.dumps(meta)}), part)


def test_damaged_parts_are_moved_aside_and_recomputed_to_the_undamaged_rows(tmp_path):
    """Zero-byte, truncated and old-schema parts of finished cells: the re-run ends with exactly
    the rows of an undamaged sweep, and every damaged file is still there under _damaged/."""
    spec, _ = _spec(tmp_path, SMALL.format(seeds=2))
    out, reference = tmp_path / "res", tmp_path / "reference"
    sweep.run_sweep(spec, "smoke", reference, backend="serial", progress=False)
    shutil.copytree(reference, out)
    parts = sorted(out.glob("algorithm=*/part-*.parquet"))
    assert len(parts) == 8
    damaged = {parts[0]: _damage_zero, parts[3]: _damage_truncate, parts[6]: _damage_old_schema}
    saved = {}
    for part, damage in damaged.items():
        damage(part)
        saved[part.relative_to(out)] = part.read_bytes()
    side = out / "_maps" / parts[5].name  # a damaged side part makes its cell unfinished too
    _damage_truncate(side)
    saved[side.relative_to(out)] = side.read_bytes()
    ids = {p.name[5:21] for p in damaged} | {parts[5].name[5:21]}

    summary = sweep.run_sweep(spec, "smoke", out, backend="serial", progress=False)
    assert summary.ok, summary.format()
    assert set(summary.damaged) == ids and sorted(summary.finished) == sorted(ids)
    assert summary.skipped == 8 - len(ids)
    folder = summary.damaged_dir
    assert folder is not None and folder.parent == out / "_damaged"
    assert f"moved to {folder}" in summary.format()
    for rel, data in saved.items():  # nothing deleted: each damaged file, byte for byte
        assert (folder / rel).read_bytes() == data
    pd.testing.assert_frame_equal(_table(out), _table(reference))
    left = pd.read_parquet(out).drop(columns=["wall_s"]).sort_values(SORT_KEYS)
    right = pd.read_parquet(reference).drop(columns=["wall_s"]).sort_values(SORT_KEYS)
    pd.testing.assert_frame_equal(left.reset_index(drop=True), right.reset_index(drop=True))
    for kind in ("trajectories", "maps"):
        ours = getattr(results, f"load_{kind}")(out).sort_values(["cell_id"]).reset_index(drop=True)
        theirs = getattr(results, f"load_{kind}")(reference).sort_values(["cell_id"])
        assert len(ours) == len(theirs)
    assert results.scan(out).damaged == {}
    again = sweep.run_sweep(spec, "smoke", out, backend="serial", progress=False)
    assert again.skipped == 8 and again.damaged == {}


def test_the_real_schedule_gives_the_row_counts_check_cell_expects(tmp_path):
    """expected_episode_rows against train.run: budget 5, evaluation every 2 (not a multiple)."""
    text = SMALL.format(seeds=1) + "run.budget = 5\nrun.eval_every = 2\nrun.eval_episodes = 1\n"
    spec, _ = _spec(tmp_path, text)
    out = tmp_path / "res"
    sweep.run_sweep(spec, "smoke", out, backend="serial", progress=False)
    assert len(results.finished_cells(out)) == 4
    for part in out.glob("algorithm=*/part-*.parquet"):
        meta = results.read_metadata(part)
        frame = pq.read_table(part).to_pandas()
        want = results.expected_episode_rows(meta["config"])
        assert want == ((frame["phase"] == "train").sum(), (frame["phase"] == "eval").sum())
        assert want[1] == 4  # after 0, 2, 4 and 5 training episodes


def test_an_unwritable_results_folder_is_refused_before_any_work(tmp_path):
    spec_path = _spec(tmp_path)[1]
    target = _unwritable_folder(tmp_path) / "results"
    with pytest.raises(UserInputError) as info:
        sweep.run_cells(load_cells(spec_path), target, backend="serial", progress=False)
    assert info.value.field == "results" and "cannot be written" in info.value.message
    res = runner.invoke(app, ["sweep", str(spec_path), "--scale", "smoke", "--results",
                              str(target), "--backend", "serial", "--quiet"])  # fmt: skip
    assert res.exit_code == 2, res.output
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    # the error alone: the folder is checked before the sweep's header line
    assert len(lines) == 1 and lines[0].startswith("error: --results:"), res.stderr
    assert "Traceback" not in res.output


def load_cells(path: Path):
    from uavsearch.spec import load_spec

    return load_spec(path).cells("smoke")


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]  # closed again when the block ends: nothing listens


@pytest.mark.parametrize(
    ("address", "words"),
    [
        ("127.0.0.1:{port}", ["127.0.0.1:{port}", "ray start --head --port={port}"]),
        ("notahost", ["'notahost'", "host:port"]),
        ("notahost.invalid:6379", ["cannot resolve host 'notahost.invalid'", "10.0.0.5:6379"]),
        ("127.0.0.1:99999", ["host:port"]),
    ],
)
def test_an_unreachable_address_is_one_line_exit_2(tmp_path, address, words):
    port = _closed_port()
    address = address.format(port=port)
    spec_path = _spec(tmp_path)[1]
    out = tmp_path / "res"
    res = runner.invoke(app, ["sweep", str(spec_path), "--scale", "smoke", "--results",
                              str(out), "--address", address, "--connect-timeout", "2"])  # fmt: skip
    assert res.exit_code == 2, res.output
    errors = [line for line in res.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and errors[0].startswith("error: --address:"), res.stderr
    for word in words:
        assert word.format(port=port) in errors[0], errors[0]
    assert "Traceback" not in res.output and not out.exists()


def test_an_address_that_accepts_but_is_not_ray_is_refused_within_the_timeout():
    """Ray would retry such an address for ever ("Failed to connect to GCS ... within 5
    seconds", repeated); check_address sends the HTTP/2 preface Ray's gRPC GCS answers."""
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(4)  # accepts (backlog), never answers
    port = server.getsockname()[1]
    try:
        with pytest.raises(UserInputError) as info:
            sweep.check_address(f"127.0.0.1:{port}", timeout_s=0.5)
    finally:
        server.close()
    assert info.value.field == "address"
    assert f"127.0.0.1:{port}" in info.value.message and "not a Ray head" in info.value.message


def test_dry_run_prints_the_count_and_writes_nothing(tmp_path):
    spec_path = _spec(tmp_path, SMALL.format(seeds=3))[1]
    out = tmp_path / "res"
    res = runner.invoke(app, ["sweep", str(spec_path), "--scale", "smoke", "--results",
                              str(out), "--dry-run"])  # fmt: skip
    assert res.exit_code == 0, res.output
    assert "12 cells" in res.output and "12 to run" in res.output
    assert "stacks: 4 to run, 3 seeds each" in res.output
    assert not out.exists()
    one_seed = _spec(tmp_path, SMALL.format(seeds=1), "one.toml")[0]
    sweep.run_sweep(one_seed, "smoke", out, backend="serial", progress=False)
    before = sorted(p.relative_to(out) for p in out.rglob("*"))
    res = runner.invoke(app, ["sweep", str(spec_path), "--scale", "smoke", "--results",
                              str(out), "--dry-run"])  # fmt: skip
    assert res.exit_code == 0, res.output
    assert "4 finished" in res.output and "8 to run" in res.output
    assert sorted(p.relative_to(out) for p in out.rglob("*")) == before


def test_a_huge_grid_is_refused_unless_max_cells_raises_the_limit(tmp_path):
    values = ", ".join(f"{0.05 + 0.009 * i:.3f}" for i in range(100))
    text = SMALL.format(seeds=60).replace("[0.3, 0.6]", f"[{values}]")
    spec_path = _spec(tmp_path, text)[1]
    out = tmp_path / "res"
    base = ["sweep", str(spec_path), "--scale", "smoke", "--results", str(out), "--backend",
            "serial"]  # fmt: skip
    res = runner.invoke(app, base)
    assert res.exit_code == 2, res.output
    errors = [line for line in res.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and "12,000 cells" in errors[0] and "--max-cells 12000" in errors[0]
    assert not out.exists()
    res = runner.invoke(app, [*base, "--dry-run"])
    assert res.exit_code == 0 and "12,000 cells" in res.output
    assert "above the limit of 10,000" in res.output and not out.exists()
    # costed from evenly spaced grid points, each standing for its share of the grid
    assert "costed from 50 of the 100 grid points" in res.output  # every 2nd of 100 (<= 64)
    assert "this machine" in res.output


def test_a_seed_count_beyond_the_seeds_is_refused_and_a_huge_one_dry_runs_at_once(tmp_path):
    # 99999999999 seeds: a MemoryError traceback (the list of seeds was built before the limit)
    spec_path = tmp_path / "huge.toml"
    spec_path.write_text(SMALL.format(seeds=99_999_999_999))
    res = runner.invoke(app, ["sweep", str(spec_path), "--scale", "smoke", "--dry-run"])
    assert res.exit_code == 2, res.output
    assert "seeds: a seed count must be in 1..2147483648, got 99999999999" in res.output
    # the largest count: counted from the axes, costed from stacks of 1,000 of its seeds
    spec_path = _spec(tmp_path, SMALL.format(seeds=2**31))[1]
    out = tmp_path / "res"
    res = runner.invoke(app, ["sweep", str(spec_path), "--scale", "smoke", "--results",
                              str(out), "--dry-run"])  # fmt: skip
    assert res.exit_code == 0, res.output
    assert "8,589,934,592" in res.output and "stacks of 999-1,000 seeds" in res.output
    assert not out.exists()
    # the shares add up to the seeds exactly: 1,500 = 2 x 750, 2,001 = 667 + 667 + 667
    for seeds, words in ((1_500, "2 stacks of 750 seeds"), (2_001, "3 stacks of 667 seeds")):
        spec_path = _spec(tmp_path, SMALL.format(seeds=seeds))[1]
        res = runner.invoke(app, ["sweep", str(spec_path), "--scale", "smoke", "--dry-run",
                                  "--max-cells", "100"])  # fmt: skip
        assert res.exit_code == 0 and words in res.output, res.output
        assert f"the {2 * seeds:,} of {4 * seeds:,} cells with known costs" in res.output


def _wait_for(predicate, deadline_s: float, proc: subprocess.Popen) -> None:
    deadline = time.monotonic() + deadline_s
    while time.monotonic() < deadline and proc.poll() is None:
        if predicate():
            return
        time.sleep(0.05)


@pytest.mark.parametrize(
    ("backend", "stop"),
    [
        ("serial", "ctrl-c"),
        pytest.param("ray", "ctrl-c", marks=pytest.mark.ray),
        # a scheduler's or ``timeout``'s SIGTERM, to the driver alone: it used to abort the
        # driver (Ray's handler) and leave its workers running
        pytest.param("ray", "sigterm", marks=pytest.mark.ray),
    ],
)
def test_first_ctrl_c_stops_with_130_and_the_rerun_resumes_exactly(tmp_path, backend, stop):
    text = """
name = "ctrlc"
algorithms = ["ma_sd3"]
seeds = 3
[scenario]
pairs = 2
[scales.smoke]
run.budget = 40
run.eval_every = 20
run.eval_episodes = 1
run.checkpoint_every = 2
"""
    spec, path = _spec(tmp_path, text, "ctrlc.toml")
    out = tmp_path / "res"
    cmd = [sys.executable, "-c", "from uavsearch.cli import main; main()", "sweep", str(path),
           "--scale", "smoke", "--results", str(out), "--backend", backend,
           "--max-concurrent", "1"]  # fmt: skip
    log = tmp_path / "driver.log"
    with log.open("wb") as handle:
        driver = subprocess.Popen(
            cmd, env=_pythonpath_env(), start_new_session=True, stdout=handle, stderr=handle
        )
    try:
        _wait_for(lambda: (out / "_checkpoints").is_dir() and any(
            (p / "checkpoint.pt").exists() for p in (out / "_checkpoints").iterdir()
        ), 150, driver)  # fmt: skip
        assert driver.poll() is None, log.read_text()[-3000:]
        if stop == "ctrl-c":  # what the terminal sends to the foreground group
            os.killpg(driver.pid, signal.SIGINT)
        else:
            os.kill(driver.pid, signal.SIGTERM)
        code = driver.wait(timeout=60)  # "within seconds"; the bound only keeps CI from hanging
    finally:
        if driver.poll() is None:
            os.killpg(driver.pid, signal.SIGKILL)
            driver.wait()
    text_out = log.read_text()
    assert code == 130, text_out[-3000:]
    assert "re-run the same command to resume" in text_out
    assert "Traceback" not in text_out
    assert len(results.finished_cells(out)) < 3

    summary = sweep.run_sweep(spec, "smoke", out, backend="serial", progress=False)
    assert summary.ok, summary.format()
    reference = tmp_path / "reference"
    sweep.run_sweep(spec, "smoke", reference, backend="serial", progress=False)
    pd.testing.assert_frame_equal(_table(out), _table(reference))


def test_scratch_results_folders_are_ignored_by_git():
    if shutil.which("git") is None or not (REPO / ".git").exists():
        pytest.skip("not a git checkout")
    paths = ["results/smoke/algorithm=greedy/part-0.parquet", "results/train/x",
             "results/quick/_damaged/x", "results/quick/algorithm=greedy/part-0.parquet"]  # fmt: skip
    done = subprocess.run(
        ["git", "check-ignore", *paths], cwd=REPO, capture_output=True, text=True, check=False
    )
    assert done.stdout.split() == paths[:3]


def test_a_failing_seed_fails_only_its_own_cell_of_the_stack(tmp_path):
    """Seed 0's part cannot be written: its stack fails, is retried, then split into single
    seeds, so seed 1 is finished and only seed 0 is recorded as failed."""
    text = SMALL.format(seeds=2).replace('"ma_sd3", ', "").replace("[0.3, 0.6]", "[0.3]")
    spec, _ = _spec(tmp_path, text)
    bad, good = sorted(spec.cells("smoke"), key=lambda c: c.seed)
    out = tmp_path / "res"
    (out / f"algorithm={bad.algorithm}" / f"part-{bad.cell_id()}.parquet").mkdir(parents=True)
    summary = sweep.run_sweep(spec, "smoke", out, backend="serial", max_failures=1, progress=False)
    assert summary.finished == [good.cell_id()]
    assert list(summary.failed) == [bad.cell_id()]
    assert "IsADirectoryError" in results.failed_cells(out)[bad.cell_id()]["error"]
    assert results.finished_cells(out) == {good.cell_id()}


def test_a_diverging_seed_fails_alone_and_its_stack_mates_are_not_rerun(tmp_path, monkeypatch):
    """Seed 0's update diverges in a stack of seeds 0 and 1: seed 1 trains to its end in that
    same stack (its part written once), seed 0 is recorded as failed with its DivergenceError
    at once (a retry would diverge again: none is run)."""
    from learner_hooks import hook_learner

    from uavsearch.errors import DivergenceError

    text = SMALL.format(seeds=2).replace(', "greedy"', "").replace("[0.3, 0.6]", "[0.3]")
    spec, _ = _spec(tmp_path, text)
    bad, good = sorted(spec.cells("smoke"), key=lambda c: c.seed)

    def diverge(learner, out, seed_mask):
        seeds = list(learner.seeds)
        if bad.seed in seeds and seed_mask[seeds.index(bad.seed)]:  # its first step
            slot = seeds.index(bad.seed)
            exc = DivergenceError(f"seed {bad.seed}: critic_loss is nan")
            exc.seed_index, exc.stats = slot, out
            exc.diverged = {slot: str(exc)}
            raise exc
        return out

    stacks = hook_learner(monkeypatch, update=diverge)
    out = tmp_path / "res"
    summary = sweep.run_sweep(spec, "smoke", out, backend="serial", max_failures=1, progress=False)
    assert summary.finished == [good.cell_id()]
    assert summary.cell_wall_s[good.cell_id()] > 0  # reported as its part was written
    assert list(summary.failed) == [bad.cell_id()]
    assert "DivergenceError" in results.failed_cells(out)[bad.cell_id()]["error"]
    assert results.finished_cells(out) == {good.cell_id()}
    assert stacks == [[bad.seed, good.seed], [good.seed]]  # compacted to seed 1; no retry


def test_python_entry_points_take_a_spec_file_or_a_loaded_spec_and_a_run_config(tmp_path):
    """run_sweep takes the spec's path too, final_evaluation a loaded SweepSpec too, and
    expected_episode_rows a RunConfig too (each raised an AttributeError or TypeError)."""
    from uavsearch import figures
    from uavsearch.spec import load_spec

    text = SMALL.format(seeds=1).replace('"ma_sd3", ', "")
    spec, path = _spec(tmp_path, text)
    out = tmp_path / "res"
    summary = sweep.run_sweep(str(path), "smoke", out, backend="serial", progress=False)
    assert len(summary.finished) == 2
    by_path = figures.final_evaluation(out, path, "smoke")
    pd.testing.assert_frame_equal(figures.final_evaluation(out, load_spec(path), "smoke"), by_path)
    cell = spec.cells("smoke")[0]
    assert results.expected_episode_rows(cell) == results.expected_episode_rows(
        json.loads(cell.model_dump_json())
    )
    assert results.expected_episode_rows(cell) is not None


def test_ray_workers_get_the_tuned_folder_in_use(monkeypatch, tmp_path):
    """A part names its recipe against the tuned file in use where it is written (a trial, on
    any node of a cluster): the driver's UAVSEARCH_TUNED_DIR travels in the runtime env."""
    import types

    from uavsearch import sweep, tuning

    calls = []
    fake = types.SimpleNamespace(init=lambda **kw: calls.append(kw))
    monkeypatch.setenv(tuning.TUNED_DIR_ENV, str(tmp_path))
    sweep._init_ray(fake, "10.0.0.1:6379")
    assert calls[0]["runtime_env"]["env_vars"][tuning.TUNED_DIR_ENV] == str(tmp_path)
    monkeypatch.delenv(tuning.TUNED_DIR_ENV)
    sweep._init_ray(fake, "10.0.0.1:6379")
    assert tuning.TUNED_DIR_ENV not in calls[1]["runtime_env"]["env_vars"]
