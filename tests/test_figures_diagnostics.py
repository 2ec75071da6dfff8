"""``uavsearch figure diagnostics`` on a real smoke dataset (two learners, two seeds)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from uavsearch import figures, results, train
from uavsearch.cli import app
from uavsearch.errors import ResultsError, UserInputError


@pytest.fixture(scope="module")
def smoke(tmp_path_factory) -> tuple[Path, dict[str, list[str]]]:
    root = tmp_path_factory.mktemp("diag") / "results"
    cells: dict[str, list[str]] = {}
    for algorithm in ("ma_td3", "ma_ddpg", "greedy"):
        cfgs = [
            train.RunConfig.from_scale(algorithm, "smoke", seed, budget=4, eval_every=2)
            for seed in (0, 1)
        ]
        for result in train.run_stack(cfgs):
            results.write_cell(root, result)
        cells[algorithm] = [c.cell_id() for c in cfgs]
    return root, cells


def test_diagnostics_figure_draws_the_stored_means(smoke, tmp_path):
    root, cells = smoke
    out = tmp_path / "figs"
    args = ["figure", "diagnostics", "--results", str(root), "--out", str(out)]
    res = CliRunner().invoke(app, [*args, *(f"--cell={c}" for c in cells["ma_td3"])])
    assert res.exit_code == 0, res.output
    manifest = json.loads((out / "diagnostics.json").read_text())
    data = manifest["data"]
    stored = results.load_diagnostics(root)
    mine = stored[stored["cell_id"].isin(cells["ma_td3"])]
    assert data["x"] == [0, 2, 4] and data["rows_per_point"] == [2, 2, 2]
    assert data["seeds"] == [0, 1] and data["algorithms"] == ["ma_td3"]
    for column in ("saturated_share_d3", "reversal_share", "cells_per_pair", "slots", "q_t0"):
        expected = mine.groupby("train_episodes_done")[column].mean().tolist()
        assert data["columns"][column] == pytest.approx(expected, nan_ok=True)
    assert "Q at t = 0 against the Monte-Carlo return" in manifest["caption"]
    assert manifest["scale"] == "smoke" and "scale smoke" in manifest["caption"]  # the cells'
    assert "--scale" not in manifest["command"]
    assert (out / "diagnostics.png").stat().st_size > 1000
    fig = figures.draw_diagnostics(data, "c")
    gids = {line.get_gid() for ax in fig.axes for line in ax.get_lines()}
    assert {"saturation:d0", "saturation:d6", "reversal", "cells_per_pair", "slots", "q_t0",
            "mc_return_t0"} <= gids  # fmt: skip


def test_diagnostics_needs_a_selection_and_one_learner(smoke, tmp_path):
    root, cells = smoke
    with pytest.raises(UserInputError, match="give --spec"):
        figures.render_diagnostics(root, tmp_path / "a")
    both = cells["ma_td3"] + cells["ma_ddpg"]
    with pytest.raises(UserInputError, match="choose one with --algo"):
        figures.render_diagnostics(root, tmp_path / "b", cell_ids=both)
    fig = figures.render_diagnostics(root, tmp_path / "c", cell_ids=both, algorithm="ma_ddpg")
    assert fig.data["algorithms"] == ["ma_ddpg"] and fig.data["cells"] == sorted(cells["ma_ddpg"])
    greedy = figures.render_diagnostics(root, tmp_path / "d", cell_ids=cells["greedy"])
    assert greedy.data["algorithms"] == ["greedy"]  # baselines have diagnostics too (no Q)
    assert all(v != v for v in greedy.data["columns"]["q_t0"])  # NaN: no critic
    drawn = figures.draw_diagnostics(greedy.data, "c")  # panels (a) and (e) say why they are empty
    notes = [t.get_text() for ax in drawn.axes for t in ax.texts]
    assert notes.count("not defined here\n(no learned policy or critic)") == 2
    learned = figures.draw_diagnostics(fig.data, "c")
    assert not [t for ax in learned.axes for t in ax.texts]
    with pytest.raises(ResultsError, match="holds no finished cell 0123456789abcdef"):
        figures.render_diagnostics(root, tmp_path / "f", cell_ids=["0123456789abcdef"])
    res = CliRunner().invoke(app, ["figure", "diagnostics", "--results", str(root), "--out",
                                   str(tmp_path / "e"), *(f"--cell={c}" for c in both)])  # fmt: skip
    assert res.exit_code == 2 and res.output.startswith("error: --algo: ")
    assert not (tmp_path / "a").exists() and not (tmp_path / "e").exists()
