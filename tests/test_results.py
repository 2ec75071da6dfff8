"""Parquet results store: round trip, tidy read_parquet, atomicity, validation, summary."""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from uavsearch import results
from uavsearch.errors import ResultsError


@dataclass(frozen=True)
class FakeConfig:
    """Stands in for train.RunConfig: the three things results.py uses."""

    algorithm: str
    seed: int
    scenario_tag: str = "paper"

    def cell_id(self) -> str:
        key = f"{self.algorithm}|{self.seed}|{self.scenario_tag}"
        return hashlib.sha256(key.encode()).hexdigest()[:16]

    def model_dump_json(self) -> str:
        return json.dumps({"algorithm": self.algorithm, "seed": self.seed})


@dataclass
class FakeResult:
    config: FakeConfig
    episodes: list[dict] = field(default_factory=list)
    trajectories: list[dict] = field(default_factory=list)
    maps: list[dict] = field(default_factory=list)


def episode_row(cfg: FakeConfig, episode: int, phase: str, **overrides) -> dict:
    row = {
        "schema_version": results.SCHEMA_VERSION,
        "cell_id": cfg.cell_id(),
        "algorithm": cfg.algorithm,
        "task": "uavsearch",
        "seed": cfg.seed,
        "detection_accuracy": 0.9,
        "pairs": 4,
        "jammer_power_w": 1.0,
        "preset": "paper",
        "scale": "smoke",
        "softmax_beta": 1.0 if "sd3" in cfg.algorithm else math.nan,
        "episode": episode,
        "phase": phase,
        "eval_seed": 1_000_000 + episode if phase == "eval" else -1,
        "train_episodes_done": episode,
        "avg_uncertainty": 0.5 - 0.01 * episode,
        "episode_return": 10.0 + episode,
        "slots": 90 + episode,
        "mean_slot_duration_s": 2.5,
        "uav_energy_j": 1.2e4,
        "battery_depletions": 0,
        "mean_offload_uav": 0.5,
        "mean_offload_gv": 0.25,
        "env_steps": 100 * episode,
        "wall_s": 0.1 * episode,
        "config_hash": "0123456789abcdef" if cfg.scenario_tag == "paper" else "fedcba9876543210",
    }
    row.update(overrides)
    return row


def make_result(algorithm: str = "ma_sd3", seed: int = 0, train: int = 3, evals: int = 2, **kw):
    cfg = FakeConfig(algorithm, seed, **kw)
    rows = [episode_row(cfg, i, "train") for i in range(train)]
    rows += [episode_row(cfg, i, "eval") for i in range(evals)]
    cid = cfg.cell_id()
    traj = [
        {
            "cell_id": cid,
            "algorithm": algorithm,
            "seed": seed,
            "eval_seed": 1_000_000,
            "slot": slot,
            "entity": entity,
            "entity_index": idx,
            "x_m": 10.0 * slot,
            "y_m": 5.0,
            "z_m": 0.0 if entity == "jammer" else 60.0,
        }
        for slot in range(3)
        for entity, idx in (("pair", 0), ("pair", 1), ("jammer", 0))
    ]
    maps = [
        {
            "cell_id": cid,
            "algorithm": algorithm,
            "seed": seed,
            "eval_seed": 1_000_000,
            "ix": c,
            "iy": r,
            "uncertainty": 0.01 * (10 * r + c),
        }
        for r in range(10)
        for c in range(10)
    ]
    return FakeResult(cfg, rows, traj, maps)


def test_round_trip_preserves_every_value_and_dtype(tmp_path: Path):
    res = make_result()
    part = results.write_cell(tmp_path, res, {"sweep": "fig3"})
    assert part == tmp_path / "algorithm=ma_sd3" / f"part-{res.config.cell_id()}.parquet"
    df = results.load(tmp_path)
    assert list(df.columns) == results.EPISODE_SCHEMA.names
    expected = pd.DataFrame(res.episodes)[results.EPISODE_SCHEMA.names]
    pd.testing.assert_frame_equal(df, expected, check_dtype=False)
    assert df["schema_version"].dtype == "int32"
    assert df["seed"].dtype == "int64"
    assert df["avg_uncertainty"].dtype == "float64"
    assert not isinstance(df["algorithm"].dtype, pd.CategoricalDtype)
    assert math.isnan(results.load(tmp_path)["softmax_beta"].iloc[0]) is False

    meta = results.read_metadata(part)
    assert meta["schema_version"] == 1
    assert meta["cell_id"] == res.config.cell_id()
    assert meta["config"] == {"algorithm": "ma_sd3", "seed": 0}
    assert meta["cell_meta"] == {"sweep": "fig3"}
    assert {"numpy", "torch", "pyarrow"} <= set(meta["versions"])
    assert "revision" in meta["git"]

    traj = results.load_trajectories(tmp_path)
    assert len(traj) == 9 and set(traj["entity"]) == {"pair", "jammer"}
    maps = results.load_maps(tmp_path)
    assert len(maps) == 100
    assert maps["uncertainty"].sum() == pytest.approx(0.01 * sum(range(100)))


def test_read_parquet_loads_one_tidy_table_with_categorical_partition(tmp_path: Path):
    for algo in ("ma_sd3", "greedy"):
        for seed in (0, 1):
            results.write_cell(tmp_path, make_result(algo, seed))
    df = pd.read_parquet(tmp_path)  # the trajectory/map/_failed folders are ignored
    assert len(df) == 4 * 5
    assert set(df.columns) == set(results.EPISODE_SCHEMA.names)
    assert isinstance(df["algorithm"].dtype, pd.CategoricalDtype)  # Hive partition column
    assert df.groupby("algorithm", observed=True)["seed"].nunique().to_dict() == {
        "greedy": 2,
        "ma_sd3": 2,
    }
    ours = results.load(tmp_path)
    assert len(ours) == len(df)
    key = ["algorithm", "seed", "phase", "episode"]
    left = ours.sort_values(key).reset_index(drop=True)
    right = df.assign(algorithm=df["algorithm"].astype(str))[ours.columns]
    right = right.sort_values(key).reset_index(drop=True)
    pd.testing.assert_frame_equal(left, right, check_dtype=False)


def test_include_selects_cells(tmp_path: Path):
    a, b = make_result("ma_sd3", 0), make_result("ma_sd3", 1)
    results.write_cell(tmp_path, a)
    results.write_cell(tmp_path, b)
    df = results.load(tmp_path, include=[b.config.cell_id()])
    assert set(df["seed"]) == {1}
    # one id as a string (it was read character by character: "none of the included cells")
    assert results.load(tmp_path, include=b.config.cell_id()).equals(df)
    with pytest.raises(ResultsError, match="none of the included"):
        results.load(tmp_path, include=["0" * 16])


def test_rewrite_replaces_and_never_duplicates(tmp_path: Path):
    res = make_result()
    results.write_cell(tmp_path, res)
    res2 = make_result(train=4, evals=1)
    results.write_cell(tmp_path, res2)
    df = results.load(tmp_path)
    assert (df["phase"] == "train").sum() == 4 and (df["phase"] == "eval").sum() == 1
    assert len(list((tmp_path / "algorithm=ma_sd3").iterdir())) == 1
    # a rewrite without trajectories removes the stale trajectory part
    res3 = make_result()
    res3.trajectories, res3.maps = [], []
    results.write_cell(tmp_path, res3)
    assert results.load_trajectories(tmp_path).empty
    assert results.load_maps(tmp_path).empty


def test_failed_write_leaves_no_partial_or_temp_file(tmp_path: Path, monkeypatch):
    res = make_result()

    def broken_write(table, where, **kwargs):
        where.write(b"PAR1 half a file")
        raise OSError("disk full")

    monkeypatch.setattr(results.pq, "write_table", broken_write)
    with pytest.raises(OSError, match="disk full"):
        results.write_cell(tmp_path, res)
    leftovers = [p for p in tmp_path.rglob("*") if p.is_file()]
    assert leftovers == []
    assert results.finished_cells(tmp_path) == set()


def test_episode_part_is_written_last(tmp_path: Path, monkeypatch):
    res = make_result()
    order: list[str] = []
    real = results._atomic_write_table

    def spy(table, target, meta):
        order.append(target.parent.name)
        real(table, target, meta)

    monkeypatch.setattr(results, "_atomic_write_table", spy)
    results.write_cell(tmp_path, res)
    assert order == ["_trajectories", "_maps", "algorithm=ma_sd3"]


def test_temp_files_are_ignored_by_readers(tmp_path: Path):
    results.write_cell(tmp_path, make_result())
    (tmp_path / "algorithm=ma_sd3" / ".part-abc.parquet.tmp").write_bytes(b"garbage")
    assert len(pd.read_parquet(tmp_path)) == 5
    assert len(results.load(tmp_path)) == 5


def test_corrupt_file_is_named_and_strict_false_loads_the_rest(tmp_path: Path):
    good, bad = make_result("ma_sd3", 0), make_result("ma_sd3", 1)
    results.write_cell(tmp_path, good)
    bad_path = results.write_cell(tmp_path, bad)
    bad_path.write_bytes(bad_path.read_bytes()[:100])  # truncated part
    with pytest.raises(ResultsError, match=bad_path.name) as info:
        results.load(tmp_path)
    assert str(bad_path) in str(info.value)
    with pytest.warns(UserWarning, match=bad_path.name):
        df = results.load(tmp_path, strict=False)
    assert set(df["seed"]) == {0}


def test_foreign_and_other_version_parts_are_rejected(tmp_path: Path):
    res = make_result()
    part = results.write_cell(tmp_path, res)
    pq.write_table(pa.table({"x": [1, 2]}), part)  # a foreign Parquet file under our name
    with pytest.raises(ResultsError, match="not a uavsearch results part"):
        results.load(tmp_path)

    part = results.write_cell(tmp_path, res)
    table = pq.read_table(part)
    meta = json.loads(table.schema.metadata[results.METADATA_KEY])
    meta["schema_version"] = 99
    pq.write_table(table.replace_schema_metadata({results.METADATA_KEY: json.dumps(meta)}), part)
    with pytest.raises(ResultsError, match="schema version 99"):
        results.load(tmp_path)

    part = results.write_cell(tmp_path, res)
    table = pq.read_table(part)
    pq.write_table(table.drop_columns(["wall_s"]), part)  # keeps our metadata
    with pytest.raises(ResultsError, match="columns differ"):
        results.load(tmp_path)


def test_not_a_folder_or_empty_raises(tmp_path: Path):
    with pytest.raises(ResultsError, match="no such results folder"):
        results.load(tmp_path / "nope")
    f = tmp_path / "file.parquet"
    f.write_bytes(b"x")
    with pytest.raises(ResultsError, match="not a folder"):
        results.load(f)
    with pytest.raises(ResultsError, match="no episode parts"):
        results.load(tmp_path)


def test_write_validates_rows(tmp_path: Path):
    res = make_result()
    del res.episodes[0]["wall_s"]
    with pytest.raises(ValueError, match=r"missing columns \['wall_s'\]"):
        results.write_cell(tmp_path, res)
    res = make_result()
    res.episodes[1]["cell_id"] = "f" * 16
    with pytest.raises(ValueError, match="cell_id"):
        results.write_cell(tmp_path, res)
    assert not tmp_path.joinpath("algorithm=ma_sd3").exists()


def test_failures_record_clear_and_finished_write_clears(tmp_path: Path):
    res = make_result()
    cid = res.config.cell_id()
    path = results.record_failure(tmp_path, cid, res.config.model_dump_json(), "Traceback\nBoom")
    assert path == tmp_path / "_failed" / f"{cid}.json"
    rec = results.failed_cells(tmp_path)[cid]
    assert rec["error"].endswith("Boom") and rec["config"]["seed"] == 0
    assert [p.name for p in (tmp_path / "_failed").iterdir()] == [f"{cid}.json"]
    results.write_cell(tmp_path, res)
    assert results.failed_cells(tmp_path) == {}
    assert results.finished_cells(tmp_path) == {cid}
    results.record_failure(tmp_path, cid, "", "again")
    assert results.clear_failure(tmp_path, cid) is True
    assert results.clear_failure(tmp_path, cid) is False


def test_summary_counts(tmp_path: Path):
    for algo in ("ma_sd3", "greedy"):
        for seed in (0, 1, 2):
            results.write_cell(
                tmp_path, make_result(algo, seed, train=0 if algo == "greedy" else 3)
            )
    results.write_cell(tmp_path, make_result("ma_sd3", 5, scenario_tag="ext"))
    failed = make_result("ma_td3", 0)
    results.record_failure(tmp_path, failed.config.cell_id(), "", "DivergenceError: nan")
    expected = [FakeConfig(a, s) for a in ("ma_sd3", "greedy", "ma_td3") for s in (0, 1, 2, 3)]

    info = results.summary(tmp_path, expected)
    assert info["cells"] == 7
    assert info["episodes"] == {"train": 4 * 3, "eval": 7 * 2}
    seeds = {(g["algorithm"], g["config_hash"]): g["seeds"] for g in info["groups"]}
    assert seeds == {
        ("greedy", "0123456789abcdef"): [0, 1, 2],
        ("ma_sd3", "0123456789abcdef"): [0, 1, 2],
        ("ma_sd3", "fedcba9876543210"): [5],
    }
    assert list(info["failed"]) == [failed.config.cell_id()]
    assert info["expected"] == 12
    missing = {(m["algorithm"], m["seed"]) for m in info["missing"]}
    assert missing == {("ma_sd3", 3), ("greedy", 3)} | {("ma_td3", s) for s in range(4)}
    text = results.format_summary(info)
    assert "cells: 7" in text and "missing: 6" in text and "seeds 3 (0-2)" in text
    assert "another spec or --scale?" not in text  # some of the spec's cells are here
    assert results.summary_table(info).row_count == 3
    other = results.summary(tmp_path, [FakeConfig("ma_td3", s) for s in (1, 2)])
    assert "another spec or --scale?" in results.format_summary(other)  # none of them


def test_summary_keeps_runs_of_another_budget_apart(tmp_path: Path):
    """One seed at budget 2 and at 4 (same scenario and learner, so one config_hash) was one
    group "seeds 2 (0, 0)"; they are two runs of one seed each, told apart by their budget."""
    from uavsearch import train
    from uavsearch.schedule import evaluation_count

    class Cell:
        def __init__(self, cfg):
            self.cfg, self.scenario_tag = cfg, "paper"

        def cell_id(self):
            return self.cfg.cell_id()

        def __getattr__(self, name):
            return getattr(self.cfg, name)

    for budget in (2, 4):
        cfg = train.RunConfig.from_scale("ma_sd3", "smoke", 0, budget=budget)
        n_eval = evaluation_count(budget, cfg.eval_every) * cfg.eval_episodes
        rows = [
            episode_row(Cell(cfg), i, phase, config_hash=cfg.config_hash(), scale="smoke")
            for phase, n in (("train", budget), ("eval", n_eval))
            for i in range(n)
        ]
        results.write_cell(tmp_path, FakeResult(cfg, rows))
    info = results.summary(tmp_path)
    assert [(g["seeds"], g["run"]["budget"]) for g in info["groups"]] == [([0], 2), ([0], 4)]
    assert "budget 2, eval" in results.format_summary(info)
    headers = [c.header for c in results.summary_table(info).columns]
    assert "run" in headers and "config" not in headers  # one config hash: no column for it


def test_summary_lists_unreadable_parts(tmp_path: Path):
    part = results.write_cell(tmp_path, make_result())
    results.write_cell(tmp_path, make_result(seed=1))
    part.write_bytes(b"not parquet")
    info = results.summary(tmp_path)
    assert info["cells"] == 1 and len(info["bad_parts"]) == 1
    assert part.name in info["bad_parts"][0]


def test_ranges_formatting():
    assert results._ranges([0, 1, 2, 5, 7, 8]) == "0-2,5,7-8"
    assert results._ranges([3]) == "3"


float_values = st.floats(allow_nan=True, allow_infinity=True, width=64)


@settings(
    max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    values=st.lists(
        st.tuples(float_values, float_values, st.integers(-1, 10**6)), min_size=1, max_size=6
    )
)
def test_round_trip_of_arbitrary_metric_values(tmp_path_factory, values):
    root = tmp_path_factory.mktemp("prop")
    res = make_result(train=0, evals=0)
    cfg = res.config
    res.episodes = [
        episode_row(cfg, i, "eval", avg_uncertainty=u, episode_return=r, slots=n)
        for i, (u, r, n) in enumerate(values)
    ]
    results.write_cell(root, res)
    df = results.load(root)
    np.testing.assert_array_equal(df["avg_uncertainty"].to_numpy(), [v[0] for v in values])
    np.testing.assert_array_equal(df["episode_return"].to_numpy(), [v[1] for v in values])
    assert df["slots"].tolist() == [v[2] for v in values]


def test_cells_lists_each_cells_settings_to_join_on_cell_id(tmp_path: Path):
    """results.cells: one row per finished cell with its recipe and every setting, so cells of
    two recipes at the same scenario (one config_hash each in the episode rows) can be told
    apart by name; a damaged part raises, or is skipped with a warning."""
    from uavsearch import train
    from uavsearch.train import RunConfig

    cfgs = [
        RunConfig.from_scale("ma_td3", "smoke", 0, budget=1),
        RunConfig.from_scale("ma_td3", "smoke", 0, recipe="v3", budget=1),
        RunConfig.from_scale("greedy", "smoke", 1, budget=1),
    ]
    for cfg in cfgs:
        results.write_cell(tmp_path, train.run(cfg))
    table = results.cells(tmp_path)
    assert len(table) == 3 and set(table["cell_id"]) == {c.cell_id() for c in cfgs}
    by_id = table.set_index("cell_id")
    assert by_id.loc[cfgs[0].cell_id(), "recipe"] == "paper"
    assert by_id.loc[cfgs[1].cell_id(), "recipe"] == "v3"
    assert by_id.loc[cfgs[2].cell_id(), "recipe"] == "-"
    assert by_id.loc[cfgs[1].cell_id(), "learner.observation"] == cfgs[1].learner.observation
    assert by_id.loc[cfgs[0].cell_id(), "scenario.pairs"] == cfgs[0].scenario.pairs
    assert json.loads(by_id.loc[cfgs[0].cell_id(), "learner.hidden_sizes"]) == list(
        cfgs[0].learner.hidden_sizes
    )
    assert {"budget", "eval_every", "code_revision"} <= set(table.columns)
    episodes = results.load(tmp_path)
    joined = episodes.merge(table, on=["cell_id", "algorithm", "seed"])
    assert len(joined) == len(episodes)
    assert set(joined.loc[joined["recipe"] == "v3", "cell_id"]) == {cfgs[1].cell_id()}

    part = next((tmp_path / "algorithm=greedy").glob("part-*.parquet"))
    part.write_bytes(b"")
    with pytest.raises(ResultsError, match="empty file"):
        results.cells(tmp_path)
    with pytest.warns(UserWarning, match="skipped"):
        assert len(results.cells(tmp_path, strict=False)) == 2
