"""Figures from a small synthetic Parquet dataset with known values.

The dataset is written here with pyarrow, in exactly the documented layout (ARCHITECTURE.md
"Episode row schema", results.py: Hive partitions ``algorithm=<a>/part-<cell_id>.parquet``
with the ``uavsearch`` key-value metadata, ``_trajectories`` and ``_maps`` folders), so the
figure code is tested against the contract rather than against the writer.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from scipy import stats as sps

from uavsearch import figures, results, stats
from uavsearch.errors import ResultsError, UserInputError

EPISODE_SCHEMA = pa.schema(
    [
        ("schema_version", pa.int32()),
        ("cell_id", pa.string()),
        ("algorithm", pa.string()),
        ("task", pa.string()),
        ("seed", pa.int64()),
        ("detection_accuracy", pa.float64()),
        ("pairs", pa.int64()),
        ("jammer_power_w", pa.float64()),
        ("preset", pa.string()),
        ("scale", pa.string()),
        ("softmax_beta", pa.float64()),
        ("episode", pa.int64()),
        ("phase", pa.string()),
        ("eval_seed", pa.int64()),
        ("train_episodes_done", pa.int64()),
        ("avg_uncertainty", pa.float64()),
        ("episode_return", pa.float64()),
        ("slots", pa.int64()),
        ("mean_slot_duration_s", pa.float64()),
        ("uav_energy_j", pa.float64()),
        ("battery_depletions", pa.int64()),
        ("mean_offload_uav", pa.float64()),
        ("mean_offload_gv", pa.float64()),
        ("env_steps", pa.int64()),
        ("wall_s", pa.float64()),
        ("config_hash", pa.string()),
    ]
)
TRAJECTORY_SCHEMA = pa.schema(
    [
        ("cell_id", pa.string()),
        ("algorithm", pa.string()),
        ("seed", pa.int64()),
        ("eval_seed", pa.int64()),
        ("slot", pa.int64()),
        ("entity", pa.string()),
        ("entity_index", pa.int64()),
        ("x_m", pa.float64()),
        ("y_m", pa.float64()),
        ("z_m", pa.float64()),
    ]
)
MAP_SCHEMA = pa.schema(
    [
        ("cell_id", pa.string()),
        ("algorithm", pa.string()),
        ("seed", pa.int64()),
        ("eval_seed", pa.int64()),
        ("ix", pa.int64()),
        ("iy", pa.int64()),
        ("uncertainty", pa.float64()),
    ]
)

# ----------------------------------------------------------------------------- fakes


@dataclass(frozen=True)
class FakeScenario:
    detection_accuracy: float = 0.6
    pairs: int = 4
    jammer_power_w: float = 0.15


@dataclass(frozen=True)
class FakeCell:
    """What figures need of a RunConfig: cell_id(), algorithm, seed, scenario axes."""

    algorithm: str
    seed: int
    scenario: FakeScenario
    tag: str = "spec"

    def cell_id(self) -> str:
        key = f"{self.tag}|{self.algorithm}|{self.seed}|{self.scenario}"
        return hashlib.sha256(key.encode()).hexdigest()[:16]


BASE = {"ma_sd3": 0.010, "ma_td3": 0.013, "greedy": 0.05, "lawnmower": 0.08}
SEEDS = {
    "ma_sd3": [0, 1, 2, 3, 4],
    "ma_td3": [0, 1, 2],
    "greedy": [0, 1, 2, 3, 4],
    "lawnmower": [0, 1, 2, 3, 4, 5],
}
ACCURACIES = [0.4, 0.6, 0.8]
FINAL = 10  # training episodes at the final evaluation


def u_final(algorithm: str, x: float, seed: int) -> float:
    """The known per-seed mean of the final evaluation episodes."""
    return BASE[algorithm] * math.exp(-5.0 * (x - 0.6)) * (1.0 + 0.1 * seed)


def u_curve(algorithm: str, seed: int, done: int) -> float:
    """Known per-seed eval mean at evaluation point ``done`` (convergence figure)."""
    return BASE[algorithm] * (1.0 + 0.1 * seed) * (3.0 - 0.2 * done)


def _row(cell: FakeCell, phase: str, episode: int, done: int, u: float) -> dict:
    sc = cell.scenario
    return {
        "schema_version": 1,
        "cell_id": cell.cell_id(),
        "algorithm": cell.algorithm,
        "task": "uavsearch",
        "seed": cell.seed,
        "detection_accuracy": sc.detection_accuracy,
        "pairs": sc.pairs,
        "jammer_power_w": sc.jammer_power_w,
        "preset": "paper",
        "scale": "quick",
        "softmax_beta": getattr(getattr(cell, "learner", None), "softmax_beta", 1.0)
        if "sd3" in cell.algorithm
        else math.nan,
        "episode": episode,
        "phase": phase,
        "eval_seed": 1_000_000 + episode if phase == "eval" else -1,
        "train_episodes_done": done,
        "avg_uncertainty": u,
        "episode_return": -u,
        "slots": 120,
        "mean_slot_duration_s": 2.0,
        "uav_energy_j": 1e4,
        "battery_depletions": 0,
        "mean_offload_uav": 0.5,
        "mean_offload_gv": 0.5,
        "env_steps": done * 120,
        "wall_s": 1.0,
        "config_hash": "0" * 16,
    }


def _write(path: Path, rows: list[dict], schema: pa.Schema, kind: str, cell: FakeCell) -> None:
    meta = {
        "schema_version": 1,
        "kind": kind,
        "cell_id": cell.cell_id(),
        "algorithm": cell.algorithm,
    }
    table = pa.Table.from_pylist(rows, schema=schema)
    if kind == "episodes":
        table = table.drop_columns(["algorithm"])
    table = table.replace_schema_metadata({b"uavsearch": json.dumps(meta)})
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(table, path)


def write_cell(root: Path, cell: FakeCell, rows: list[dict]) -> None:
    name = f"part-{cell.cell_id()}.parquet"
    _write(root / f"algorithm={cell.algorithm}" / name, rows, EPISODE_SCHEMA, "episodes", cell)


def write_sweep_cell(root: Path, cell: FakeCell, u: float) -> None:
    """Train rows (ignored), an early eval point (ignored), two final eval episodes (mean u)."""
    rows = []
    learner = cell.algorithm not in figures.BASELINE_ORDER
    if learner:
        rows += [_row(cell, "train", e, e, 100 * u) for e in range(FINAL)]
        rows += [_row(cell, "eval", e, 5, 10 * u) for e in range(2)]
    rows += [_row(cell, "eval", 0, FINAL, 0.8 * u), _row(cell, "eval", 1, FINAL, 1.2 * u)]
    write_cell(root, cell, rows)


def accuracy_cells(tag: str = "spec") -> list[FakeCell]:
    return [
        FakeCell(a, s, FakeScenario(detection_accuracy=x), tag)
        for a in BASE
        for x in ACCURACIES
        for s in SEEDS[a]
    ]


def convergence_cells() -> list[FakeCell]:
    return [FakeCell(a, s, FakeScenario(), "conv") for a in BASE for s in SEEDS[a]]


def write_accuracy_dataset(root: Path, cells: list[FakeCell] | None = None) -> list[FakeCell]:
    cells = accuracy_cells() if cells is None else cells
    for c in cells:
        write_sweep_cell(root, c, u_final(c.algorithm, c.scenario.detection_accuracy, c.seed))
    return cells


def write_convergence_dataset(root: Path) -> list[FakeCell]:
    cells = convergence_cells()
    for c in cells:
        rows = []
        for done in (0, 5, FINAL):  # baselines evaluate on the same schedule
            u = u_curve(c.algorithm, c.seed, done)
            rows += [_row(c, "eval", 0, done, 0.5 * u), _row(c, "eval", 1, done, 1.5 * u)]
        rows += [_row(c, "train", e, e, 1.0) for e in range(FINAL)]
        write_cell(root, c, rows)
        if c.algorithm in ("ma_sd3", "greedy") and c.seed in (0, 1):
            write_trajectory_parts(root, c)
    return cells


def write_trajectory_parts(root: Path, c) -> None:
    """Two pairs moving along x for 4 slots, the jammer on the diagonal, a patterned map."""
    common = {
        "cell_id": c.cell_id(),
        "algorithm": c.algorithm,
        "seed": c.seed,
        "eval_seed": 1_000_000,
    }
    traj = []
    for slot in range(4):
        for k in range(2):
            traj.append(
                {
                    **common,
                    "slot": slot,
                    "entity": "pair",
                    "entity_index": k,
                    "x_m": 10.0 + 20 * slot,
                    "y_m": 10.0 + 150 * k,
                    "z_m": 50.0 + 5 * slot,
                }
            )
        traj.append(
            {
                **common,
                "slot": slot,
                "entity": "jammer",
                "entity_index": 0,
                "x_m": 5.0 * slot,
                "y_m": 5.0 * slot,
                "z_m": 0.0,
            }
        )
    grid = [
        {
            **common,
            "ix": q,
            "iy": r,
            "uncertainty": 0.4 ** ((r + q) % 5 + (c.algorithm == "ma_sd3")),
        }
        for r in range(10)
        for q in range(10)
    ]
    name = f"part-{c.cell_id()}.parquet"
    _write(root / "_trajectories" / name, traj, TRAJECTORY_SCHEMA, "trajectories", c)
    _write(root / "_maps" / name, grid, MAP_SCHEMA, "maps", c)


def reference_bound(pairs: int, detection_accuracy: float) -> float:
    """env_model §5, interpretation A, written out independently: V = 180 K visits."""
    q = 1.0 - detection_accuracy
    v = 180 * pairs
    m, r = divmod(v, 100)
    return ((100 - r) * q**m + r * q ** (m + 1)) / 100


@pytest.fixture
def spec_cells(monkeypatch):
    """Route figures' spec loading to in-memory fake cells keyed by spec file name."""
    registry: dict[str, list[FakeCell]] = {}

    def fake_load(spec_path, scale):
        if scale not in ("smoke", "quick", "paper"):
            raise UserInputError("scale", f"unknown scale {scale!r}; choose smoke, quick, paper")
        return registry[Path(spec_path).stem]

    monkeypatch.setattr(figures, "load_spec_cells", fake_load)
    return registry


def _spec_file(tmp_path: Path, name: str) -> Path:
    path = tmp_path / "sweeps" / f"{name}.toml"
    path.parent.mkdir(exist_ok=True)
    path.write_text(f'name = "{name}"\n')
    return path


def _independent_ci(values: list[float]) -> tuple[float, float]:
    res = sps.bootstrap(
        (np.asarray(values),),
        np.mean,
        n_resamples=stats.N_RESAMPLES,
        method="percentile",
        confidence_level=0.95,
        rng=np.random.default_rng(stats.BOOTSTRAP_SEED),
    )
    return res.confidence_interval.low, res.confidence_interval.high


# ----------------------------------------------------------------------------- tests


def test_fixture_schema_matches_results_module():
    from uavsearch import results

    assert EPISODE_SCHEMA.equals(results.EPISODE_SCHEMA)
    assert TRAJECTORY_SCHEMA.equals(results.TRAJECTORY_SCHEMA)
    assert MAP_SCHEMA.equals(results.MAP_SCHEMA)


def test_accuracy_figure_plots_the_known_means_and_intervals(tmp_path, spec_cells):
    root = tmp_path / "results"
    spec_cells["accuracy"] = write_accuracy_dataset(root)
    spec = _spec_file(tmp_path, "accuracy")
    out = tmp_path / "figs"
    fig = figures.render("accuracy", root, out, spec, "quick", command="test")

    series = {s["algorithm"]: s for s in fig.data["series"]}
    assert list(series) == ["ma_sd3", "ma_td3", "greedy", "lawnmower"]
    for algorithm, s in series.items():
        assert s["x"] == ACCURACIES
        for i, x in enumerate(ACCURACIES):
            per_seed = [u_final(algorithm, x, seed) for seed in SEEDS[algorithm]]
            assert s["mean"][i] == pytest.approx(np.mean(per_seed), rel=1e-12)
            low, high = _independent_ci(per_seed)
            assert s["ci_low"][i] == pytest.approx(low, rel=1e-9)
            assert s["ci_high"][i] == pytest.approx(high, rel=1e-9)
            assert s["n_seeds"][i] == len(SEEDS[algorithm])
            assert s["few_seeds"][i] == (len(SEEDS[algorithm]) < 5)
    assert fig.data["train_episodes_done"] == [FINAL]
    assert fig.data["fixed"] == {"pairs": 4, "jammer_power_w": 0.15}
    # the bound line equals env_model §5 at each accuracy
    assert fig.data["bound"]["value"] == pytest.approx([reference_bound(4, x) for x in ACCURACIES])

    for ext in ("png", "pdf", "json"):
        assert (out / f"accuracy.{ext}").stat().st_size > 1000
    manifest = json.loads((out / "accuracy.json").read_text())
    assert manifest["data"]["series"][0]["mean"] == series["ma_sd3"]["mean"]
    assert "MA-TD3@0.4" in manifest["few_seed_groups"]
    # paired comparisons: MA-TD3 = 1.3 x MA-SD3 on the 3 seeds both have, at every accuracy
    vs_td3 = next(c for c in manifest["data"]["comparisons"] if c["baseline"] == "ma_td3")
    assert vs_td3["n_values"] == 3 and vs_td3["lower_at"] == 3
    for row in vs_td3["rows"]:
        assert row["seeds"] == [0, 1, 2]
        assert row["reduction"] == pytest.approx(1 - 1 / 1.3)
        assert row["p_improvement"] == pytest.approx(
            stats.probability_of_improvement(
                [u_final("ma_sd3", row["x"], s) for s in (0, 1, 2)],
                [u_final("ma_td3", row["x"], s) for s in (0, 1, 2)],
            )
        )
    assert "MA-TD3 3/" in manifest["caption"]
    assert "fewer than 5 seeds" in manifest["caption"]


def test_bound_uses_baselines_uncertainty_lower_bound():
    from uavsearch import baselines

    for pairs, rho in ((4, 0.3), (4, 0.6), (2, 0.6), (6, 0.9)):
        assert figures._bound(pairs, rho) == pytest.approx(
            baselines.uncertainty_lower_bound(pairs, rho)
        )
        assert figures._bound(pairs, rho) == pytest.approx(reference_bound(pairs, rho), rel=1e-9)


def test_plotted_artists_carry_the_data(tmp_path, spec_cells):
    root = tmp_path / "results"
    spec_cells["accuracy"] = write_accuracy_dataset(root)
    inputs = figures.load_inputs(root, _spec_file(tmp_path, "accuracy"), "quick")
    data = figures.sweep_data(inputs.episodes, "accuracy")
    fig = figures.draw_sweep(data, figures.caption_for(data))
    ax = fig.axes[0]
    lines = {line.get_gid(): line for line in ax.get_lines()}
    expected = [np.mean([u_final("ma_sd3", x, s) for s in SEEDS["ma_sd3"]]) for x in ACCURACIES]
    np.testing.assert_allclose(lines["mean:ma_sd3"].get_ydata().astype(float), expected, rtol=1e-12)
    np.testing.assert_allclose(
        lines["bound"].get_ydata(), [reference_bound(4, x) for x in ACCURACIES]
    )
    assert ax.get_yscale() == "log"
    # few-seed points (ma_td3 has 3 seeds) are drawn hollow
    hollow = [ln for ln in ax.get_lines() if ln.get_markerfacecolor() == "white"]
    assert len(hollow) == 1 and len(hollow[0].get_ydata()) == 3
    legend = [t.get_text() for t in ax.get_legend().get_texts()]
    assert "MA-TD3 (n=3†)" in legend and "MA-SD3 (n=5)" in legend


def test_convergence_figure(tmp_path, spec_cells):
    root = tmp_path / "results"
    spec_cells["convergence"] = write_convergence_dataset(root)
    fig = figures.render(
        "convergence", root, tmp_path / "figs", _spec_file(tmp_path, "convergence")
    )
    series = {s["algorithm"]: s for s in fig.data["series"]}
    assert set(series) == {"ma_sd3", "ma_td3"}  # baselines are horizontal references
    for algorithm, s in series.items():
        assert s["x"] == [0, 5, FINAL]
        for i, done in enumerate(s["x"]):
            per_seed = [u_curve(algorithm, seed, done) for seed in SEEDS[algorithm]]
            assert s["mean"][i] == pytest.approx(np.mean(per_seed), rel=1e-12)
            assert (s["ci_low"][i], s["ci_high"][i]) == pytest.approx(_independent_ci(per_seed))
    refs = {b["algorithm"]: b for b in fig.data["baselines"]}
    assert refs["greedy"]["mean"] == pytest.approx(
        np.mean([u_curve("greedy", s, FINAL) for s in SEEDS["greedy"]])
    )
    assert fig.data["bound"]["value"] == pytest.approx(reference_bound(4, 0.6))
    assert "Evaluation episodes (2 per seed" in json.loads(fig.manifest.read_text())["caption"]


def test_trajectory_figure(tmp_path, spec_cells):
    root = tmp_path / "results"
    spec_cells["convergence"] = write_convergence_dataset(root)
    fig = figures.render("trajectory", root, tmp_path / "figs", _spec_file(tmp_path, "convergence"))
    panels = fig.data["panels"]
    assert [p["algorithm"] for p in panels] == ["ma_sd3", "greedy"]
    assert fig.data["seed"] == 0
    assert len(panels[0]["pairs"]) == 2 and len(panels[0]["pairs"][0]["xyz"]) == 4
    assert panels[0]["pairs"][1]["xyz"][3] == [70.0, 160.0, 65.0]
    grid = np.asarray(panels[1]["uncertainty"])  # [iy, ix]
    assert grid.shape == (10, 10) and grid[2, 1] == pytest.approx(0.4**3)
    assert np.asarray(panels[0]["uncertainty"])[0, 1] == pytest.approx(0.4**2)
    manifest = json.loads(fig.manifest.read_text())
    kinds = {p["path"].split("/")[0] for p in manifest["parquet_parts"]}
    assert kinds == {"algorithm=ma_sd3", "algorithm=greedy", "_trajectories", "_maps"}
    with pytest.raises(UserInputError, match="seed"):
        figures.render(
            "trajectory", root, tmp_path / "f2", _spec_file(tmp_path, "convergence"), seed=3
        )
    assert not (tmp_path / "f2").exists()


def test_trajectory_figure_refuses_a_spec_that_crosses_an_axis(tmp_path, spec_cells):
    # its panels would show different scenarios side by side (before: the last grid point
    # per seed won, silently, e.g. MA-SD3 at one jammer power beside greedy at another)
    root = tmp_path / "results"
    spec_cells["accuracy"] = write_accuracy_dataset(root)
    for c in spec_cells["accuracy"]:
        if c.algorithm in ("ma_sd3", "greedy"):
            write_trajectory_parts(root, c)
    with pytest.raises(
        ResultsError, match=r"one grid point.*cross detection_accuracy \(0\.4, 0\.6, 0\.8\)"
    ):
        figures.render("trajectory", root, tmp_path / "f", _spec_file(tmp_path, "accuracy"))
    assert not (tmp_path / "f").exists()


def test_manifest_has_every_field(tmp_path, spec_cells):
    root = tmp_path / "results"
    spec_cells["accuracy"] = write_accuracy_dataset(root)
    spec = _spec_file(tmp_path, "accuracy")
    fig = figures.render(
        "accuracy", root, tmp_path / "figs", spec, command="uavsearch figure accuracy"
    )
    m = json.loads(fig.manifest.read_text())
    for key in (
        "figure",
        "files",
        "command",
        "code_revision",
        "spec",
        "scale",
        "cells",
        "seeds",
        "package_versions",
        "parquet_parts",
        "statistics",
        "caption",
        "data",
        "bound",
        "metric",
        "episodes_used",
        "missing_cells",
    ):
        assert key in m, key
    assert m["command"] == "uavsearch figure accuracy"
    assert set(m["code_revision"]) == {"commit", "dirty"}
    assert m["spec"]["sha256"] == hashlib.sha256(spec.read_bytes()).hexdigest()
    assert set(m["package_versions"]) == set(figures.MANIFEST_PACKAGES)
    assert m["statistics"]["bootstrap_seed"] == stats.BOOTSTRAP_SEED
    assert m["statistics"]["bootstrap_resamples"] == stats.N_RESAMPLES
    assert m["seeds"]["ma_td3"] == [0, 1, 2]
    assert len(m["cells"]) == len(spec_cells["accuracy"])
    assert len(m["parquet_parts"]) == len(spec_cells["accuracy"])
    part = root / m["parquet_parts"][0]["path"]
    assert m["parquet_parts"][0]["sha256"] == hashlib.sha256(part.read_bytes()).hexdigest()
    png = (tmp_path / "figs" / "accuracy.png").read_bytes()
    assert m["files"]["png"]["sha256"] == hashlib.sha256(png).hexdigest()


def test_rendering_twice_gives_identical_bytes(tmp_path, spec_cells):
    root = tmp_path / "results"
    spec_cells["accuracy"] = write_accuracy_dataset(root)
    spec = _spec_file(tmp_path, "accuracy")
    a = figures.render("accuracy", root, tmp_path / "a", spec)
    b = figures.render("accuracy", root, tmp_path / "b", spec)
    assert a.png.read_bytes() == b.png.read_bytes()
    assert a.pdf.read_bytes() == b.pdf.read_bytes()
    assert b"CreationDate" not in a.pdf.read_bytes()


def test_only_the_spec_cells_are_used(tmp_path, spec_cells):
    root = tmp_path / "results"
    cells = write_accuracy_dataset(root)
    write_accuracy_dataset(root, accuracy_cells(tag="other"))  # another spec's cells, same folder
    spec_cells["accuracy"] = cells
    fig = figures.render("accuracy", root, tmp_path / "figs", _spec_file(tmp_path, "accuracy"))
    assert fig.data["series"][0]["n_seeds"] == [5, 5, 5]


def test_missing_cells_fail_with_a_message_and_write_nothing(tmp_path, spec_cells):
    root = tmp_path / "results"
    cells = write_accuracy_dataset(root)
    spec_cells["accuracy"] = [*cells, FakeCell("ma_sd3", 9, FakeScenario(0.4))]
    out = tmp_path / "figs"
    with pytest.raises(ResultsError, match=r"1 of \d+ cells have no results \(ma_sd3 seed 9"):
        figures.render("accuracy", root, out, _spec_file(tmp_path, "accuracy"))
    assert not out.exists()
    fig = figures.render(
        "accuracy", root, out, _spec_file(tmp_path, "accuracy"), allow_missing=True
    )
    assert json.loads(fig.manifest.read_text())["missing_cells"][0]["seed"] == 9


def test_a_damaged_part_is_a_missing_cell_with_its_reason(tmp_path, spec_cells):
    """A part that does not check complete (here: its metadata says 999 episode rows were
    written) is what the sweep recomputes; figures leave it out and name it (it was drawn)."""
    import pyarrow.parquet as pq

    root = tmp_path / "results"
    cells = spec_cells["accuracy"] = write_accuracy_dataset(root)
    victim = cells[0]
    part = root / f"algorithm={victim.algorithm}" / f"part-{victim.cell_id()}.parquet"
    table = pq.read_table(part)
    meta = json.loads(table.schema.metadata[b"uavsearch"])
    meta["rows"] = {"episodes": 999}
    pq.write_table(table.replace_schema_metadata({b"uavsearch": json.dumps(meta)}), part)
    assert victim.cell_id() in results.scan(root).damaged
    spec, out = _spec_file(tmp_path, "accuracy"), tmp_path / "figs"
    with pytest.raises(ResultsError, match=r"1 of \d+ cells have no results .* damaged part"):
        figures.render("accuracy", root, out, spec)
    assert not out.exists()
    inputs = figures.load_inputs(root, spec, "quick", allow_missing=True)
    assert victim.cell_id() not in set(inputs.episodes["cell_id"])
    assert [m["cell_id"] for m in inputs.missing] == [victim.cell_id()]
    assert "999 were written" in inputs.missing[0]["damaged"]


def test_the_manifest_names_the_revisions_that_trained_the_cells(tmp_path, spec_cells):
    """code_revision is the rendering checkout; the cells may come from other commits."""
    import pyarrow.parquet as pq

    root = tmp_path / "results"
    cells = spec_cells["accuracy"] = write_accuracy_dataset(root)
    for cell in cells[:3]:
        part = root / f"algorithm={cell.algorithm}" / f"part-{cell.cell_id()}.parquet"
        table = pq.read_table(part)
        meta = json.loads(table.schema.metadata[b"uavsearch"])
        meta["git"] = {"revision": "0ldrev", "dirty": True}
        pq.write_table(table.replace_schema_metadata({b"uavsearch": json.dumps(meta)}), part)
    fig = figures.render("accuracy", root, tmp_path / "figs", _spec_file(tmp_path, "accuracy"))
    revisions = json.loads(fig.manifest.read_text())["training_revisions"]
    assert {"revision": "0ldrev", "dirty": True, "cells": 3} in revisions
    assert sum(r["cells"] for r in revisions) == len(cells)


def test_convergence_of_two_scenarios_names_the_axis(tmp_path):
    """Cells of two pair counts: the scenario check speaks before seed_means' generic "2 cells
    would be averaged as one seed"."""
    root = tmp_path / "results"
    write_convergence_dataset(root)
    rows = results.load(root)
    other = rows.assign(pairs=2, cell_id=rows["cell_id"] + "-k2")
    with pytest.raises(ResultsError, match="needs one pairs across its cells, found 2, 4"):
        figures.convergence_data(pd.concat([rows, other], ignore_index=True))


def test_a_reproduce_dry_run_refuses_what_the_run_refuses(tmp_path):
    """A results folder holding other files: the run refused it, its dry run estimated."""
    folder = tmp_path / "res"
    folder.mkdir()
    (folder / "notes.txt").write_text("mine\n")
    result = _cli(["reproduce", "accuracy", "--scale", "smoke", "--results", str(folder),
                   "--out", str(tmp_path / "figs"), "--dry-run"])  # fmt: skip
    assert result.exit_code == 2 and "holds other files (notes.txt)" in result.output


def test_other_spec_and_empty_folder_fail(tmp_path, spec_cells):
    root = tmp_path / "results"
    write_accuracy_dataset(root, accuracy_cells(tag="other"))
    spec_cells["accuracy"] = accuracy_cells()
    out = tmp_path / "figs"
    with pytest.raises(ResultsError, match="none of the spec's .* another spec or scale"):
        figures.render("accuracy", root, out, _spec_file(tmp_path, "accuracy"))
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(ResultsError, match="is empty"):
        figures.render("accuracy", empty, out, _spec_file(tmp_path, "accuracy"))
    with pytest.raises(ResultsError, match="no such directory"):
        figures.render("accuracy", tmp_path / "nope", out, _spec_file(tmp_path, "accuracy"))
    with pytest.raises(UserInputError, match="figure"):
        figures.render("histogram", root, out)
    assert not out.exists()


# ----------------------------------------------------------------------------- CLI, real specs

SPEC_TOML = """
name = "{name}"
preset = "paper"
algorithms = ["ma_sd3", "greedy"]

[scenario]
pairs = 4
jammer_power_w = {jammer}

[grid]
detection_accuracy = [0.4, 0.6]

[scales.quick]
seeds = {seeds}
"""


def _real_spec(folder: Path, name: str = "accuracy", seeds: int = 2, jammer: float = 0.15) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{name}.toml"
    path.write_text(SPEC_TOML.format(name=name, seeds=seeds, jammer=jammer))
    return path


def _write_spec_results(root: Path, spec: Path) -> list:
    from uavsearch.spec import load_spec

    cells = load_spec(spec).cells("quick")
    for c in cells:
        write_sweep_cell(
            root,
            c,
            u_final(
                "ma_sd3" if c.algorithm == "ma_sd3" else "greedy",
                c.scenario.detection_accuracy,
                c.seed,
            ),
        )
    return cells


def _cli(args: list[str]):
    from typer.testing import CliRunner

    from uavsearch.cli import app

    return CliRunner().invoke(app, args)


def test_cli_figure_with_a_real_spec(tmp_path):
    from uavsearch.baselines import uncertainty_lower_bound

    spec = _real_spec(tmp_path / "sweeps")
    root = tmp_path / "results"
    cells = _write_spec_results(root, spec)
    out = tmp_path / "figs"
    result = _cli(
        ["figure", "accuracy", "--results", str(root), "--out", str(out), "--spec", str(spec)]
    )
    assert result.exit_code == 0, result.output
    manifest = json.loads((out / "accuracy.json").read_text())
    assert manifest["command"].startswith(f"uavsearch figure accuracy --results {root}")
    assert {c["cell_id"] for c in manifest["cells"]} == {c.cell_id() for c in cells}
    assert manifest["data"]["bound"]["value"] == pytest.approx(
        [uncertainty_lower_bound(4, 0.4), uncertainty_lower_bound(4, 0.6)]
    )
    assert manifest["data"]["series"][0]["ci_low"] == [None, None] or all(
        v is not None for v in manifest["data"]["series"][0]["ci_low"]
    )


def test_cli_errors_exit_2_and_write_nothing(tmp_path):
    spec = _real_spec(tmp_path / "sweeps")
    root = tmp_path / "results"
    _write_spec_results(root, spec)
    out = tmp_path / "figs"
    base = ["figure", "accuracy", "--results", str(root), "--out", str(out)]

    more_seeds = _real_spec(tmp_path / "more", seeds=3)  # seed 2 has no results
    result = _cli([*base, "--spec", str(more_seeds)])
    assert result.exit_code == 2
    assert "error: --results:" in result.output and "4 of 12 cells have no results" in result.output

    other = _real_spec(tmp_path / "other", jammer=0.3)  # another spec: no matching cells
    result = _cli([*base, "--spec", str(other)])
    assert result.exit_code == 2 and "none of the spec's 8 cells" in result.output
    assert "it holds 8 other cells" in result.output

    (tmp_path / "empty").mkdir()
    result = _cli(
        [
            "figure",
            "accuracy",
            "--results",
            str(tmp_path / "empty"),
            "--out",
            str(out),
            "--spec",
            str(spec),
        ]
    )
    assert result.exit_code == 2 and "is empty" in result.output

    result = _cli([*base, "--spec", str(spec), "--scale", "huge"])
    assert result.exit_code == 2 and "scale" in result.output

    result = _cli([*base, "--spec", str(tmp_path / "nope.toml")])
    assert result.exit_code == 2 and "nope.toml" in result.output
    assert not out.exists()


def test_cli_figure_names_match_the_library():
    from uavsearch.cli import figure_cmds

    assert figure_cmds.FIGURE_NAMES == figures.FIGURES


def _reproduce_specs(sweeps_dir: Path) -> None:
    """Five small specs sharing the rho 0.6 / K 4 / 0.15 W point: 18 unique cells, 9 stacks of 2
    seeds (4 points x ma_sd3 and greedy, + ma_sd3 at beta 0.1)."""
    _real_spec(sweeps_dir, "accuracy")
    for name, axis, values in (
        ("pairs", "pairs", "[2, 4]"),
        ("jammer", "jammer_power_w", "[0.0, 0.15]"),
    ):
        text = SPEC_TOML.format(name=name, seeds=2, jammer=0.15).replace(
            "[grid]\ndetection_accuracy = [0.4, 0.6]", f"[grid]\n{axis} = {values}"
        )
        text = text.replace(
            "pairs = 4\n", "detection_accuracy = 0.6\n" if axis == "pairs" else "pairs = 4\n"
        )
        if axis == "jammer_power_w":
            text = text.replace("jammer_power_w = 0.15\n", "detection_accuracy = 0.6\n", 1)
        (sweeps_dir / f"{name}.toml").write_text(text)
    conv = (
        SPEC_TOML.format(name="convergence", seeds=2, jammer=0.15)
        .replace("[grid]\ndetection_accuracy = [0.4, 0.6]", "")
        .replace("pairs = 4\n", "pairs = 4\ndetection_accuracy = 0.6\n")
    )
    (sweeps_dir / "convergence.toml").write_text(conv)
    beta = conv.replace('name = "convergence"', 'name = "beta"').replace(
        'algorithms = ["ma_sd3", "greedy"]', 'algorithms = ["ma_sd3"]'
    )
    (sweeps_dir / "beta.toml").write_text(beta + "\n[grid]\nsoftmax_beta = [0.1, 1.0]\n")


def test_reproduce_runs_the_union_once_then_every_figure(tmp_path, monkeypatch):
    from uavsearch import sweep

    sweeps_dir = tmp_path / "sweeps"
    _reproduce_specs(sweeps_dir)
    calls = []

    def fake_run_cells(cells, results_dir, **options):
        calls.append((list(cells), options))
        root = Path(results_dir)
        for c in cells:
            sc = c.scenario
            u = u_final(
                "ma_sd3" if c.algorithm == "ma_sd3" else "greedy", sc.detection_accuracy, c.seed
            )
            write_sweep_cell(root, c, u * 4 / sc.pairs * (1 + sc.jammer_power_w))
            write_trajectory_parts(root, c)
        return sweep.SweepSummary(
            results_dir=root,
            backend=options["backend"],
            requested=len(cells),
            skipped=0,
            finished=[c.cell_id() for c in cells],
        )

    monkeypatch.setattr(sweep, "run_cells", fake_run_cells)
    out = tmp_path / "figs"
    result = _cli(
        [
            "reproduce",
            "all",
            "--scale",
            "quick",
            "--results",
            str(tmp_path / "res"),
            "--out",
            str(out),
            "--sweeps",
            str(sweeps_dir),
            "--backend",
            "serial",
            "--max-concurrent",
            "1",
            "--device",
            "auto",
        ]
    )
    assert result.exit_code == 0, result.output
    assert len(calls) == 1
    cells, options = calls[0]
    assert options["device"] == "auto" and options["address"] is None  # run_cells resolves
    ids = [c.cell_id() for c in cells]
    # unique scenario points: rho 0.4, K 2, P_J 0 and the shared rho 0.6 / K 4 / 0.15 W point
    # (in all four specs) -> 4 points x 2 algorithms x 2 seeds, + ma_sd3 beta 0.1 x 2 seeds
    assert len(ids) == len(set(ids)) == 4 * 2 * 2 + 2
    assert options["max_concurrent"] == 1 and options["backend"] == "serial"
    for name in figures.FIGURES:
        assert (out / f"{name}.png").is_file() and (out / f"{name}.json").is_file()
    assert (out / "claims.md").is_file()
    timing = json.loads((out / "reproduce_timing.json").read_text())
    assert set(timing["stages_s"]) == {
        "sweep",
        "claims",
        "total",
        *(f"figure:{n}" for n in figures.FIGURES),
    }
    assert timing["ok"] and timing["cells"] == 18
    assert timing["device"] == "cpu"  # where the sweep says it trained


def test_reproduce_dry_run_counts_the_union_once_and_writes_nothing(tmp_path, monkeypatch):
    from uavsearch import sweep

    sweeps_dir, res, out = tmp_path / "sweeps", tmp_path / "res", tmp_path / "figs"
    _reproduce_specs(sweeps_dir)
    monkeypatch.setattr(sweep, "run_cells", lambda *a, **k: pytest.fail("the dry run trained"))
    base = ["reproduce", "all", "--scale", "quick", "--results", str(res), "--out", str(out),
            "--sweeps", str(sweeps_dir), "--dry-run"]  # fmt: skip
    result = _cli(base)
    assert result.exit_code == 0, result.output
    assert "cells: 18 (0 finished, 0 damaged and to be recomputed, 18 to run)" in result.output
    assert "stacks: 9 to run, 2 seeds each" in result.output
    assert "this machine (" in result.output and "accuracy.toml" in result.output
    assert not res.exists() and not out.exists()
    from uavsearch.cli import figure_cmds

    cells, _ = figure_cmds.reproduce_cells("all", "quick", sweeps_dir)
    for cfg in list(cells.values())[:4]:  # 4 cells finished: the dry run counts them
        write_sweep_cell(res, cfg, 0.5)
    result = _cli(base)
    assert "cells: 18 (4 finished, 0 damaged and to be recomputed, 14 to run)" in result.output
    assert not out.exists()
    bad = _cli([*base, "--nodes", "0"])
    assert bad.exit_code == 2 and "nodes" in bad.output and "must be >= 1" in bad.output


def test_reproduce_dry_run_checks_what_the_run_checks(tmp_path):
    sweeps_dir = tmp_path / "sweeps"
    _reproduce_specs(sweeps_dir)
    a_file = tmp_path / "a-file"
    a_file.write_text("")
    base = ["reproduce", "all", "--scale", "quick", "--sweeps", str(sweeps_dir), "--dry-run"]
    for extra, field in (
        (["--results", str(a_file)], "--results"),
        (["--results", str(tmp_path / "r"), "--out", str(a_file)], "--out"),
        (["--results", str(tmp_path / "r"), "--max-concurrent", "0"], "--max-concurrent"),
    ):
        result = _cli([*base, *extra])
        assert result.exit_code == 2, result.output
        assert result.output.startswith(f"error: {field}: "), result.output
    assert not (tmp_path / "r").exists() and a_file.read_text() == ""


def test_reproduce_dry_run_warns_that_the_run_would_refuse_its_outputs():
    """`reproduce accuracy --scale smoke --dry-run` said nothing although the run is refused:
    the checkout's figures/ were made from results/quick at scale quick. The estimate is still
    printed (what a dry run is asked for), then the warning."""
    result = _cli(["reproduce", "accuracy", "--scale", "smoke", "--dry-run"])
    assert result.exit_code == 0, result.output
    assert "estimated wall time" in result.output
    assert "warning: the run itself would be refused: --out: " in result.output
    assert "at scale quick" in result.output


def test_reproduce_from_another_folder_uses_the_checkouts_results(tmp_path, monkeypatch):
    """Run from a folder without sweeps/, reproduce finds the checkout's specs and, with them,
    its results folder (a relative results/<scale> there would retrain everything)."""
    from uavsearch import sweep

    checkout = Path(__file__).resolve().parents[1]
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sweep, "run_cells", lambda *a, **k: pytest.fail("the dry run trained"))
    assert figures.default_project_root() == checkout
    result = _cli(["reproduce", "accuracy", "--scale", "quick", "--dry-run"])
    assert result.exit_code == 0, result.output
    assert f"in {checkout / 'results' / 'quick'}" in result.output
    assert " 0 to run)" in result.output  # the committed cells
    spec = str(checkout / "sweeps" / "accuracy.toml")  # sweep's default is the same folder
    result = _cli(["sweep", spec, "--scale", "quick", "--dry-run"])
    assert result.exit_code == 0 and " 0 to run)" in result.output, result.output
    assert f"in {checkout / 'results' / 'quick'}" in result.output
    # and the committed figures (their records name results/quick of this checkout) accept
    # these results as theirs from here too: a real run would not be refused
    figures._check_same_dataset_as_the_folder(
        checkout / "figures", checkout / "results" / "quick", "quick"
    )
    (tmp_path / "sweeps").mkdir()  # a project of its own: its own folders
    assert figures.default_project_root() == Path(".")
    assert not any(tmp_path.glob("results*")) and not any(tmp_path.glob("figures*"))


def test_reproduce_convergence_smoke_end_to_end(tmp_path):
    """Real specs, real training (smoke scale, serial backend), real Parquet, both figures."""
    sweeps_dir = Path(__file__).resolve().parents[1] / "sweeps"
    out = tmp_path / "figs"
    result = _cli(
        [
            "reproduce",
            "convergence",
            "--scale",
            "smoke",
            "--results",
            str(tmp_path / "res"),
            "--out",
            str(out),
            "--sweeps",
            str(sweeps_dir),
            "--backend",
            "serial",
            "--quiet",
        ]
    )
    assert result.exit_code == 0, result.output
    conv = json.loads((out / "convergence.json").read_text())
    assert {s["algorithm"] for s in conv["data"]["series"]} == {"ma_sd3"}
    assert [b["algorithm"] for b in conv["data"]["baselines"]] == ["greedy"]
    traj = json.loads((out / "trajectory.json").read_text())
    assert [p["algorithm"] for p in traj["data"]["panels"]] == ["ma_sd3", "greedy"]
    assert len(traj["data"]["panels"][0]["pairs"]) == 4
    timing = json.loads((out / "reproduce_timing.json").read_text())
    assert timing["cells"] == 2 and timing["cells_finished_now"] == 2


def test_seed_note_counts_the_seeds_run_of_a_deterministic_baseline():
    # five seeds that all gave the same value: "greedy 5 (all alike: n = 1)", not flagged as
    # fewer than 5 seeds (the caption said "greedy 1" and then "every point has >= 5 seeds")
    alike = {"label": "greedy", "n_seeds": [1, 1], "few_seeds": [False, False],
             "identical_seeds": [True, True], "seeds": [[0, 1, 2, 3, 4]] * 2, "x": [0.1, 0.2]}  # fmt: skip
    learner = {"label": "MA-SD3", "n_seeds": [5, 3], "few_seeds": [False, True],
               "identical_seeds": [False, False], "seeds": [[0, 1, 2, 3, 4], [0, 1, 2]],
               "x": [0.1, 0.2]}  # fmt: skip
    text, flagged = figures._seed_note([learner, alike])
    assert text == "MA-SD3 3-5, greedy 5 (all alike: n = 1)"
    assert flagged == ["MA-SD3@0.2"]


def test_a_sweep_figure_refuses_a_spec_that_does_not_vary_its_axis():
    """`figure accuracy --spec sweeps/pairs.toml --allow-missing` drew one point at rho = 0.6
    with a caption from the pairs grid."""
    sweeps = Path(__file__).resolve().parents[1] / "sweeps"
    pairs = figures.load_spec_cells(sweeps / "pairs.toml", "quick")
    with pytest.raises(UserInputError, match="accuracy figure plots detection_accuracy"):
        figures._check_spec_axis("accuracy", pairs, sweeps / "pairs.toml", "quick")
    with pytest.raises(UserInputError, match="beta figure plots softmax_beta"):
        figures._check_spec_axis("beta", pairs, sweeps / "pairs.toml", "quick")
    figures._check_spec_axis("pairs", pairs, sweeps / "pairs.toml", "quick")
    beta = figures.load_spec_cells(sweeps / "beta.toml", "quick")
    figures._check_spec_axis("beta", beta, sweeps / "beta.toml", "quick")


def test_env_step_grid_takes_each_seeds_latest_evaluation_at_every_step():
    """Seeds evaluate at other env steps (runs under a floor of env steps): at grid point x a
    seed shows its latest evaluation at or before x, up to the first point at or after its end."""
    rows = []
    # seed 0 evaluates at 0, 900, 2100 steps; seed 1 at 0, 1500 (two eval episodes each)
    for seed, points in ((0, [(0, 0, 0.9), (10, 900, 0.5), (20, 2100, 0.2)]),
                         (1, [(0, 0, 0.8), (10, 1500, 0.4)])):  # fmt: skip
        for done, steps, u in points:
            for e in range(2):
                rows.append({"algorithm": "ma_sd3", "seed": seed, "train_episodes_done": done,
                             "env_steps": steps, "avg_uncertainty": u + 0.01 * e})  # fmt: skip
    grid, step = figures.env_step_grid(pd.DataFrame(rows))
    assert step == 100  # 2100 / 30 = 70 -> the round step above it
    per_point = grid.groupby(["seed", "train_env_steps"]).avg_uncertainty.mean()
    assert per_point[(0, 800)] == pytest.approx(0.905)  # still the evaluation at 0 steps
    assert per_point[(0, 900)] == pytest.approx(0.505)
    assert per_point[(0, 2100)] == pytest.approx(0.205)
    assert per_point[(1, 1500)] == pytest.approx(0.405)
    assert max(per_point[1].index) == 1500 and max(per_point[0].index) == 2100
    assert len(grid[(grid.seed == 1) & (grid.train_env_steps == 1500)]) == 2  # both episodes


def test_only_the_convergence_figure_takes_an_x_axis(tmp_path):
    with pytest.raises(UserInputError, match="x-axis"):
        figures.render("accuracy", tmp_path, tmp_path / "f", x_axis="env-steps")
    with pytest.raises(UserInputError, match="x-axis"):
        figures.render("convergence", tmp_path, tmp_path / "f", x_axis="frames")


def test_sweep_caption_gives_many_final_episodes_as_a_range(tmp_path, spec_cells):
    """Runs under a floor of env steps end at many episodes: the caption says their range."""
    root = tmp_path / "results"
    spec_cells["accuracy"] = write_accuracy_dataset(root)
    inputs = figures.load_inputs(root, _spec_file(tmp_path, "accuracy"), "quick")
    data = figures.sweep_data(inputs.episodes, "accuracy")
    assert f"after {FINAL} training episodes" in figures.caption_for(data)
    data["train_episodes_done"] = [240, 251, 263, 2276]
    caption = figures.caption_for(data)
    assert "after 240-2276 (each run's last evaluation) training episodes" in caption


def test_env_step_ticks_read_as_numbers_below_a_thousand():
    labels = [figures._steps_label(v) for v in (0, 2, 500, 1000, 2500, 12500)]
    assert labels == ["0", "2", "500", "1k", "2.5k", "12.5k"]  # smoke runs showed "0.002k"


def test_a_spec_that_fixes_other_scenario_fields_gets_its_own_tight_bound(tmp_path):
    """[scenario] mission_time_s = 120 (preset column 'custom'): the figure and the claims'
    bound table draw the tight bound of the cells' scenario, not of the preset (the figure
    was refused with "preset: must be one of paper, extended, got 'custom'")."""
    from uavsearch import results, sweep
    from uavsearch.baselines import tight_lower_bound
    from uavsearch.config import ScenarioConfig
    from uavsearch.spec import load_spec

    spec_path = tmp_path / "mt.toml"
    spec_path.write_text(
        'name = "mt"\nalgorithms = ["greedy", "random"]\nseeds = 1\n'
        "[scenario]\npairs = 2\nmission_time_s = 120.0\n"
        "[grid]\ndetection_accuracy = [0.4, 0.8]\n[scales.smoke]\n"
    )
    root = tmp_path / "res"
    sweep.run_sweep(load_spec(spec_path), "smoke", root, backend="serial", progress=False)
    assert set(results.load(root)["preset"]) == {"custom"}
    out = tmp_path / "figs"
    args = ["--results", str(root), "--spec", str(spec_path), "--scale", "smoke", "--out"]
    done = _cli(["figure", "accuracy", *args, str(out)])
    assert done.exit_code == 0, done.output
    tight = json.loads((out / "accuracy.json").read_text())["data"]["tight_bound"]["value"]
    want = [
        tight_lower_bound(
            ScenarioConfig.from_preset("paper", pairs=2, detection_accuracy=x, mission_time_s=120.0)
        )
        for x in (0.4, 0.8)
    ]
    preset = [
        tight_lower_bound(ScenarioConfig.from_preset("paper", pairs=2, detection_accuracy=x))
        for x in (0.4, 0.8)
    ]
    assert tight == pytest.approx(want) and want != pytest.approx(preset)
    from uavsearch import claims, stats

    inputs = figures.load_inputs(root, spec_path, "smoke")
    final = figures.final_eval_rows(inputs.episodes)
    per_seed = stats.seed_means(final, by=["algorithm", "detection_accuracy"])
    table = claims.bound_table(final, per_seed, "accuracy", inputs.scenarios)
    assert [row["tight_bound"] for row in table] == pytest.approx(want)
