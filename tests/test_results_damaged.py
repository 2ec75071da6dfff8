"""Parts that do not read back complete are not finished cells; they are moved aside, never
deleted. Also: writable-folder checks, file modes from the umask, diagnostics parts."""

from __future__ import annotations

import json
import os
import stat
from pathlib import Path

import pandas as pd
import pyarrow.parquet as pq
import pytest
from test_results import FakeConfig, make_result

from uavsearch import results
from uavsearch.errors import ResultsError, UserInputError


def _damage(part: Path, how: str) -> None:
    data = part.read_bytes()
    if how == "zero":
        part.write_bytes(b"")
    elif how == "truncated":
        part.write_bytes(data[: len(data) // 2])
    elif how == "tail":  # the footer survives, a data page does not
        part.write_bytes(data[:4] + bytes(len(data) // 3) + data[4 + len(data) // 3 :])
    elif how == "old_schema":
        table = pq.read_table(part)
        meta = json.loads(table.schema.metadata[results.METADATA_KEY])
        meta["schema_version"] = 0
        pq.write_table(
            table.replace_schema_metadata({results.METADATA_KEY: json.dumps(meta)}), part
        )
    elif how == "rows_lost":  # a part rewritten with fewer rows than were recorded
        table = pq.read_table(part)
        pq.write_table(table.slice(0, len(table) - 1), part)
    else:
        raise ValueError(how)


@pytest.mark.parametrize("how", ["zero", "truncated", "tail", "old_schema", "rows_lost"])
def test_a_damaged_part_is_not_a_finished_cell(tmp_path: Path, how: str):
    good, bad = make_result("ma_sd3", 0), make_result("ma_sd3", 1)
    results.write_cell(tmp_path, good)
    part = results.write_cell(tmp_path, bad)
    assert results.finished_cells(tmp_path) == {good.config.cell_id(), bad.config.cell_id()}
    _damage(part, how)
    assert results.finished_cells(tmp_path) == {good.config.cell_id()}
    scan = results.scan(tmp_path)
    assert list(scan.damaged) == [bad.config.cell_id()]
    assert part.name in scan.damaged[bad.config.cell_id()]
    info = results.summary(tmp_path)  # what `uavsearch results` prints (and exits 1 on)
    assert info["cells"] == 1 and len(info["bad_parts"]) == 1


def test_a_damaged_side_part_makes_the_cell_unfinished(tmp_path: Path):
    res = make_result()
    results.write_cell(tmp_path, res)
    side = tmp_path / "_maps" / f"part-{res.config.cell_id()}.parquet"
    side.write_bytes(side.read_bytes()[:50])
    assert results.finished_cells(tmp_path) == set()
    side.unlink()  # its metadata says 100 map rows were written: missing is damage too
    assert "missing" in results.scan(tmp_path).damaged[res.config.cell_id()]


def test_zero_byte_part_names_the_problem(tmp_path: Path):
    part = results.write_cell(tmp_path, make_result())
    part.write_bytes(b"")
    with pytest.raises(ResultsError, match=r"empty file \(0 bytes\)"):
        results.load(tmp_path)


def test_row_counts_implied_by_the_run_config(tmp_path: Path):
    learner = {"task": "uavsearch", "budget": 5, "eval_every": 2, "eval_episodes": 3}
    # evaluations after 0, 2, 4 and at the end (5) training episodes
    assert results.expected_episode_rows({**learner, "learner": {}}) == (5, 12)
    assert results.expected_episode_rows({**learner, "budget": 4, "learner": {}}) == (4, 9)
    assert results.expected_episode_rows({**learner, "learner": None}) == (0, 12)
    assert results.expected_episode_rows({**learner, "task": "gym:Pendulum-v1"}) is None
    assert results.expected_episode_rows({"algorithm": "x"}) is None


def test_moving_damaged_cells_aside_deletes_nothing(tmp_path: Path):
    good, bad = make_result("ma_sd3", 0), make_result("greedy", 1)
    results.write_cell(tmp_path, good)
    part = results.write_cell(tmp_path, bad)
    _damage(part, "truncated")
    before = {p.relative_to(tmp_path): p.read_bytes() for p in tmp_path.rglob("part-*")}
    folder = results.move_damaged(tmp_path, results.scan(tmp_path).damaged)
    assert folder is not None and folder.parent == tmp_path / results.DAMAGED_DIR
    moved = sorted(p.relative_to(folder).as_posix() for p in folder.rglob("part-*"))
    name = part.name
    assert moved == [f"_maps/{name}", f"_trajectories/{name}", f"algorithm=greedy/{name}"]
    reasons = json.loads((folder / "reasons.json").read_text())
    assert "not a readable Parquet file" in reasons[bad.config.cell_id()]["reason"]
    after = {
        p.relative_to(folder if folder in p.parents else tmp_path): p.read_bytes()
        for p in tmp_path.rglob("part-*")
    }
    assert after == before  # every file still there, byte for byte: moved, not deleted
    assert not part.exists() and results.finished_cells(tmp_path) == {good.config.cell_id()}
    assert len(results.load(tmp_path)) == 5  # the _damaged folder is invisible to readers
    assert len(pd.read_parquet(tmp_path)) == 5
    again = results.move_damaged(tmp_path, {bad.config.cell_id(): "again"})
    assert again is not None and again != folder  # a second move never overwrites the first


def test_parts_follow_the_umask(tmp_path: Path):
    old = os.umask(0o022)
    try:
        part = results.write_cell(tmp_path / "a", make_result())
        assert stat.S_IMODE(part.stat().st_mode) == 0o644
        os.umask(0o077)
        part = results.write_cell(tmp_path / "b", make_result())
        assert stat.S_IMODE(part.stat().st_mode) == 0o600
    finally:
        os.umask(old)


def _unwritable_folder(tmp_path: Path) -> Path:
    """A folder this process cannot write: mode 0500 as a normal user; as root (who ignores
    modes) /sys, which is read-only even for root."""
    if os.geteuid() != 0:
        folder = tmp_path / "ro"
        folder.mkdir(mode=0o500)
        return folder
    folder = Path("/sys")
    try:
        (folder / ".uavsearch-probe").touch()
    except OSError:
        return folder
    pytest.skip("no folder this process cannot write")


def test_check_writable(tmp_path: Path):
    assert results.check_writable(tmp_path / "new" / "deeper", "results") == (
        tmp_path / "new" / "deeper"
    )
    assert not (tmp_path / "new").exists()  # nothing is left behind
    assert list(tmp_path.iterdir()) == []
    (tmp_path / "file").write_text("x")
    with pytest.raises(UserInputError, match="is a file") as info:
        results.check_writable(tmp_path / "file", "out")
    assert info.value.field == "out"
    with pytest.raises(UserInputError, match="cannot be made"):
        results.check_writable(tmp_path / "file" / "sub", "out")
    ro = _unwritable_folder(tmp_path)
    with pytest.raises(UserInputError, match="cannot be written") as info:
        results.check_writable(ro / "results", "results")
    assert info.value.field == "results" and "\n" not in str(info.value)


def _diagnostic_row(cfg: FakeConfig, evaluation: int) -> dict:
    names = results.DIAGNOSTIC_SCHEMA.names
    row = {name: 0.5 for name in names}
    row.update(
        cell_id=cfg.cell_id(),
        algorithm=cfg.algorithm,
        seed=cfg.seed,
        evaluation=evaluation,
        train_episodes_done=10 * evaluation,
        env_steps=35 * evaluation,
        critic_loss=1.0 / (1 + evaluation),
    )
    return row


def test_diagnostics_round_trip_and_are_written_before_the_episode_part(tmp_path, monkeypatch):
    res = make_result()
    res.diagnostics = [_diagnostic_row(res.config, i) for i in range(3)]  # type: ignore[attr-defined]
    order: list[str] = []
    real = results._atomic_write_table

    def spy(table, target, meta):
        order.append(target.parent.name)
        real(table, target, meta)

    monkeypatch.setattr(results, "_atomic_write_table", spy)
    results.write_cell(tmp_path, res)
    assert order == ["_trajectories", "_maps", "_diagnostics", "algorithm=ma_sd3"]
    frame = results.load_diagnostics(tmp_path)
    assert list(frame.columns) == results.DIAGNOSTIC_SCHEMA.names
    assert frame["evaluation"].tolist() == [0, 1, 2]
    assert frame["critic_loss"].tolist() == pytest.approx([1.0, 0.5, 1 / 3])
    assert len(pd.read_parquet(tmp_path)) == 5  # not mixed into the episode table
    # a rewrite without diagnostics removes the stale part
    results.write_cell(tmp_path, make_result())
    assert results.load_diagnostics(tmp_path).empty


def test_diagnostics_rows_are_validated(tmp_path: Path):
    res = make_result()
    row = _diagnostic_row(res.config, 0)
    del row["q_t0"]
    res.diagnostics = [row]  # type: ignore[attr-defined]
    with pytest.raises(ValueError, match=r"missing columns \['q_t0'\]"):
        results.write_cell(tmp_path, res)
    assert not tmp_path.joinpath("_trajectories").exists()


def test_diagnostic_columns_are_the_trainers():
    train = pytest.importorskip("uavsearch.train")
    columns = getattr(train, "DIAGNOSTIC_COLUMNS", None)
    if columns is None:
        pytest.skip("uavsearch.train.DIAGNOSTIC_COLUMNS not there yet (issue 8, engineer D)")
    assert list(columns) == results.DIAGNOSTIC_SCHEMA.names
