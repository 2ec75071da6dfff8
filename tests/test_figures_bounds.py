"""greedy_local and the tight lower bound on every figure and in the claims table."""

from __future__ import annotations

import json

import pytest
from test_figures import (
    FakeCell,
    FakeScenario,
    _spec_file,
    spec_cells,  # noqa: F401 - the fixture
    write_sweep_cell,
)

from uavsearch import baselines, claims, figures
from uavsearch.config import ScenarioConfig

ACCURACIES = (0.4, 0.6, 0.8)
LEVEL = {"ma_sd3": 0.5, "greedy": 0.3, "greedy_local": 0.35, "lawnmower": 0.4}


def _dataset(root) -> list[FakeCell]:
    cells = [
        FakeCell(a, s, FakeScenario(x), "bounds")
        for a in LEVEL
        for x in ACCURACIES
        for s in range(3)
    ]
    for c in cells:  # the baselines are deterministic: the same value for every seed
        noise = 1 + 0.05 * c.seed if c.algorithm == "ma_sd3" else 1.0
        write_sweep_cell(
            root, c, LEVEL[c.algorithm] * (1.2 - c.scenario.detection_accuracy) * noise
        )
    return cells


def test_sweep_figure_draws_greedy_local_and_the_tight_bound(tmp_path, spec_cells):  # noqa: F811
    root = tmp_path / "results"
    spec_cells["accuracy"] = _dataset(root)
    fig = figures.render("accuracy", root, tmp_path / "figs", _spec_file(tmp_path, "accuracy"))
    assert [s["algorithm"] for s in fig.data["series"]] == list(LEVEL)
    expected = [
        baselines.tight_lower_bound(ScenarioConfig.from_preset("paper", detection_accuracy=x))
        for x in ACCURACIES
    ]
    assert fig.data["tight_bound"]["value"] == pytest.approx(expected)
    assert all(t > b for t, b in zip(expected, fig.data["bound"]["value"], strict=True))
    manifest = json.loads(fig.manifest.read_text())
    assert "tight bound (baselines.tight_lower_bound)" in manifest["caption"]
    assert "assumes the paper's search model" in manifest["caption"]
    assert manifest["bound"]["tight"]["value"] == pytest.approx(expected)
    drawn = figures.draw_sweep(fig.data, "c")
    lines = {line.get_gid(): line for line in drawn.axes[0].get_lines()}
    assert list(lines["tight_bound"].get_ydata()) == pytest.approx(expected)
    assert "mean:greedy_local" in lines
    legend = [t.get_text() for t in drawn.axes[0].get_legend().get_texts()]
    assert "greedy-local (n=1: deterministic†)" in legend


def test_claims_compare_with_greedy_local_greedy_and_lawnmower(tmp_path, monkeypatch):
    root = tmp_path / "results"
    cells = _dataset(root)
    monkeypatch.setattr(figures, "load_spec_cells", lambda path, scale: cells)
    spec = tmp_path / "accuracy.toml"
    spec.write_text("")
    absent = tmp_path / "absent.toml"
    report = claims.build_claims(root, "quick", {"accuracy": spec, "convergence": absent,
                                                 "pairs": absent, "jammer": absent})  # fmt: skip
    verdicts = {v.baseline: v for v in report.verdicts}
    for name in ("greedy", "greedy_local", "lawnmower"):
        v = verdicts[name]
        assert v.worse_at == 3 and v.lower_at == 0  # MA-SD3 is above every baseline here
        assert v.verdict.startswith("context (no claim in the paper): MA-SD3 is lower than")
        assert "deterministic (every seed gives the same evaluation, n = 1)" in v.verdict
    rows = [r for r in report.rows if r.baseline == "greedy_local"]
    assert len(rows) == 3 and all(r.baseline_identical for r in rows)
    (entry, *_) = report.bounds["accuracy"]
    assert entry["x"] == 0.4 and entry["mean_u"]["greedy_local"] == pytest.approx(0.35 * 0.8)
    assert entry["tight_bound"] == pytest.approx(
        baselines.tight_lower_bound(ScenarioConfig.from_preset("paper", detection_accuracy=0.4))
    )
    md, _ = claims.write_claims(report, tmp_path / "figs")
    text = md.read_text()
    assert "## accuracy sweep: mean final U next to the lower bounds" in text
    assert "| greedy-local |" in text and "tight bound |" in text


def test_trajectory_figure_adds_greedy_local_when_the_spec_has_it(tmp_path, spec_cells):  # noqa: F811
    from test_figures import write_trajectory_parts

    root = tmp_path / "results"
    cells = [FakeCell(a, 0, FakeScenario(), "traj") for a in ("ma_sd3", "greedy", "greedy_local")]
    for c in cells:
        write_sweep_cell(root, c, 0.3)
        write_trajectory_parts(root, c)
    spec_cells["convergence"] = cells
    fig = figures.render("trajectory", root, tmp_path / "f", _spec_file(tmp_path, "convergence"))
    assert [p["algorithm"] for p in fig.data["panels"]] == ["ma_sd3", "greedy", "greedy_local"]
    spec_cells["convergence"] = cells[:2]  # without greedy_local: the two panels as before
    fig = figures.render("trajectory", root, tmp_path / "g", _spec_file(tmp_path, "convergence"))
    assert [p["algorithm"] for p in fig.data["panels"]] == ["ma_sd3", "greedy"]
