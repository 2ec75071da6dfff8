"""Claims table on a synthetic sweep with a known answer for every baseline."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from test_figures import FakeCell, FakeScenario, _write, write_sweep_cell
from test_results_damaged import _diagnostic_row

from uavsearch import claims, figures, results, stats
from uavsearch.errors import ResultsError

ACCURACIES = [0.4, 0.6, 0.8]
SEEDS = list(range(6))
NOISE = [1.0, 0.9, 1.1, 0.95, 1.05, 1.02]  # per-seed multiplicative noise of the ratio


def u_td3(x: float, seed: int) -> float:
    return 0.02 * math.exp(-4 * (x - 0.6)) * (1 + 0.2 * seed)


def u_sd3(x: float, seed: int) -> float:
    """MA-SD3: about 20 % below MA-TD3 at every accuracy, noisy per seed."""
    return u_td3(x, seed) * 0.8 * NOISE[seed]


def u_ddpg(x: float, seed: int) -> float:
    """MA-DDPG: better than MA-SD3 (ratio 1/1.3) at 0.4 and 0.6, worse (x2) at 0.8."""
    return u_sd3(x, seed) * (2.0 if x == 0.8 else 1 / 1.3)


def u_joint(x: float, seed: int) -> float:
    """SD3 (joint): MA-SD3 halves it -> reduction 50 %, above the paper's 27 %."""
    return u_sd3(x, seed) * 2.0 * NOISE[::-1][seed]


VALUES = {"ma_sd3": u_sd3, "ma_td3": u_td3, "ma_ddpg": u_ddpg, "sd3_joint": u_joint}


@pytest.fixture
def dataset(tmp_path, monkeypatch):
    root = tmp_path / "results"
    cells = [
        FakeCell(a, s, FakeScenario(detection_accuracy=x), "claims")
        for a in VALUES
        for x in ACCURACIES
        for s in SEEDS
    ]
    for c in cells:
        write_sweep_cell(root, c, VALUES[c.algorithm](c.scenario.detection_accuracy, c.seed))
    monkeypatch.setattr(figures, "load_spec_cells", lambda path, scale: cells)
    spec = tmp_path / "accuracy.toml"
    spec.write_text('name = "accuracy"\n')
    return root, spec


def _report(dataset) -> claims.ClaimsReport:
    root, spec = dataset
    missing = Path(spec.parent / "absent.toml")
    return claims.build_claims(
        root,
        "quick",
        {"accuracy": spec, "convergence": missing, "pairs": missing, "jammer": missing},
    )


def test_reductions_equal_the_hand_computed_ratio_of_means(dataset):
    report = _report(dataset)
    rows = {(r.baseline, r.x): r for r in report.rows}
    assert {b for b, _ in rows} == {"ma_td3", "ma_ddpg", "sd3_joint"}
    for baseline in ("ma_td3", "ma_ddpg", "sd3_joint"):
        for x in ACCURACIES:
            a = np.array([u_sd3(x, s) for s in SEEDS])
            b = np.array([VALUES[baseline](x, s) for s in SEEDS])
            row = rows[(baseline, x)]
            assert row.seeds == SEEDS
            assert row.reduction.estimate == pytest.approx(1 - a.sum() / b.sum(), rel=1e-9)
            expected_t = stats.paired_test(a, b)
            assert row.test.t_p_value == pytest.approx(expected_t.t_p_value, rel=1e-6)
    # MA-TD3: reduction = 1 - 0.8 * sum(noise * w) / sum(w), with w the per-seed weights
    w = np.array([1 + 0.2 * s for s in SEEDS])
    expected = 1 - 0.8 * (np.array(NOISE) * w).sum() / w.sum()
    assert rows[("ma_td3", 0.6)].reduction.estimate == pytest.approx(expected)
    # Holm across the three accuracies of one baseline
    raw = [rows[("ma_td3", x)].test.t_p_value for x in ACCURACIES]
    np.testing.assert_allclose([rows[("ma_td3", x)].holm_p for x in ACCURACIES], stats.holm(raw))


def test_verdicts_state_agreement_and_disagreement(dataset):
    report = _report(dataset)
    verdicts = {v.baseline: v for v in report.verdicts}
    td3 = verdicts["ma_td3"]
    assert td3.lower_at == 3 and td3.worse_at == 0 and td3.significant_lower == 3
    assert td3.verdict.startswith("reproduced: MA-SD3 lower at all 3 accuracies")
    assert "covers the paper's 'up to 19%'" in td3.verdict
    ddpg = verdicts["ma_ddpg"]
    assert ddpg.worse_at == 2 and ddpg.lower_at == 1
    assert ddpg.verdict.startswith(
        "not reproduced: MA-SD3 is worse than MA-DDPG at 2 of 3 accuracies"
    )
    joint = verdicts["sd3_joint"]
    assert joint.verdict.startswith("direction reproduced, magnitude larger")
    assert joint.best_reduction.low > 0.27
    tp = verdicts["ma_sd3_tp"]  # no cells at all
    assert tp.n_values == 0 and tp.verdict.startswith("cannot compare")
    assert report.absent_sweeps == ["convergence", "pairs", "jammer"]


def test_claims_files(dataset, tmp_path):
    report = _report(dataset)
    md, js = claims.write_claims(report, tmp_path / "figs")
    text = md.read_text()
    assert "| accuracy | MA-TD3 | up to 19% |" in text
    assert "not reproduced: MA-SD3 is worse than MA-DDPG at 2 of 3 accuracies" in text
    assert "## accuracy sweep (detection_accuracy)" in text
    data = json.loads(js.read_text())
    assert data["paper_reductions"]["ma_ddpg"] == 0.34
    assert len(data["rows"]) == 9 and data["statistics"]["bootstrap_seed"] == 0


def test_few_seeds_mentions_the_wilcoxon_floor(tmp_path, monkeypatch):
    root = tmp_path / "results"
    cells = [
        FakeCell(a, s, FakeScenario(0.6), "few") for a in ("ma_sd3", "ma_td3") for s in range(3)
    ]
    for c in cells:
        write_sweep_cell(root, c, VALUES[c.algorithm](0.6, c.seed))
    monkeypatch.setattr(figures, "load_spec_cells", lambda path, scale: cells)
    spec = tmp_path / "accuracy.toml"
    spec.write_text("")
    no = tmp_path / "no"
    report = claims.build_claims(
        root, "quick", {"accuracy": spec, "convergence": no, "pairs": no, "jammer": no}
    )
    td3 = next(v for v in report.verdicts if v.baseline == "ma_td3")
    assert td3.min_seeds == 3 and "with 3 seeds Wilcoxon cannot reach p<0.05" in td3.verdict


def test_the_default_cell_compares_learners_the_accuracy_grid_lacks(tmp_path, monkeypatch):
    """A recipe folder trains only MA-SD3 on the grid: the learners are compared at the default
    cell (the convergence spec), the grid says "cannot compare" for them."""
    root = tmp_path / "results"
    grid = [FakeCell("ma_sd3", s, FakeScenario(x), "t") for x in ACCURACIES for s in SEEDS]
    default = [FakeCell(a, s, FakeScenario(0.6), "t") for a in VALUES for s in SEEDS]
    for c in {c.cell_id(): c for c in grid + default}.values():
        write_sweep_cell(root, c, VALUES[c.algorithm](c.scenario.detection_accuracy, c.seed))
    by_spec = {"accuracy.toml": grid, "convergence.toml": default}
    monkeypatch.setattr(figures, "load_spec_cells", lambda path, scale: by_spec[Path(path).name])
    for name in by_spec:
        (tmp_path / name).write_text("")
    no = tmp_path / "no"
    report = claims.build_claims(
        root,
        "quick",
        {"accuracy": tmp_path / "accuracy.toml", "convergence": tmp_path / "convergence.toml",
         "pairs": no, "jammer": no},
    )  # fmt: skip
    verdicts = {(v.sweep, v.baseline): v for v in report.verdicts}
    assert verdicts[("accuracy", "ma_td3")].verdict.startswith("cannot compare")
    at_default = verdicts[("convergence", "ma_td3")]
    assert at_default.n_values == 1 and at_default.best_x == 0.6
    assert at_default.paper_reduction is None  # the paper's "up to" is over the accuracy sweep
    assert at_default.verdict.startswith("direction reproduced: MA-SD3 lower at all 1 cell,")
    row = next(r for r in report.rows if r.sweep == "convergence" and r.baseline == "ma_td3")
    a = np.array([u_sd3(0.6, s) for s in SEEDS])
    b = np.array([u_td3(0.6, s) for s in SEEDS])
    assert row.reduction.estimate == pytest.approx(1 - a.sum() / b.sum(), rel=1e-9)
    assert row.holm_p == pytest.approx(row.test.t_p_value)  # one value: Holm changes nothing
    text = claims.claims_markdown(report)
    assert "## default cell (convergence spec)" in text
    assert "| convergence | MA-TD3 | – |" in text


def test_claims_need_the_accuracy_sweep(tmp_path, monkeypatch):
    root = tmp_path / "results"
    other = [FakeCell("ma_sd3", 0, FakeScenario(0.6), "x")]
    write_sweep_cell(root, other[0], 0.1)
    monkeypatch.setattr(
        figures,
        "load_spec_cells",
        lambda path, scale: [FakeCell("ma_sd3", 0, FakeScenario(0.6), "y")],
    )
    spec = tmp_path / "accuracy.toml"
    spec.write_text("")
    with pytest.raises(ResultsError, match="none of the spec's"):
        claims.build_claims(root, "quick", {"accuracy": spec})


def test_claims_cli(dataset, tmp_path):
    from typer.testing import CliRunner

    from uavsearch.cli import app

    root, spec = dataset
    out = tmp_path / "figs"
    args = ["claims", "--results", str(root), "--out", str(out), "--sweeps", str(spec.parent)]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    assert "MA-DDPG" in result.output and (out / "claims.md").is_file()
    assert "warning" not in result.output
    # a missing cell is said on the terminal too (it was only a count inside claims.md)
    part = sorted(root.glob("algorithm=ma_sd3/part-*.parquet"))[0]
    gappy = tmp_path / "gappy"
    shutil.copytree(root, gappy)
    (gappy / part.relative_to(root)).unlink()
    args = ["claims", "--results", str(gappy), "--out", str(tmp_path / "g"), "--sweeps"]
    result = CliRunner().invoke(app, [*args, str(spec.parent)])
    assert result.exit_code == 0, result.output
    assert "warning: the claims leave out 1 missing or damaged cells (accuracy 1)" in result.output
    empty = tmp_path / "empty"
    empty.mkdir()
    result = CliRunner().invoke(
        app,
        [
            "claims",
            "--results",
            str(empty),
            "--out",
            str(tmp_path / "x"),
            "--sweeps",
            str(spec.parent),
        ],
    )
    assert result.exit_code == 2 and "error: --results:" in result.output
    assert not (tmp_path / "x").exists()


def test_search_section_reads_the_last_evaluation_of_each_seed(dataset):
    """Every learner searches? cells_per_slot of each seed's *last* evaluation against 0.6; an
    algorithm without diagnostics is absent, not counted as failing."""
    root, _spec = dataset
    share = {"ma_sd3": 0.7, "ma_td3": 0.5}  # MA-DDPG and SD3 (joint): no diagnostics stored
    for cell in figures.load_spec_cells(None, "quick"):
        if cell.algorithm not in share:
            continue
        value = share[cell.algorithm] + (0.15 if cell.seed == 0 else 0.0)  # seed 0 passes both
        rows = [
            {**_diagnostic_row(cell, 0), "cells_per_slot": 0.1},
            {**_diagnostic_row(cell, 1), "cells_per_slot": value},
        ]
        table_path = root / "_diagnostics" / f"part-{cell.cell_id()}.parquet"
        _write(table_path, rows, results.DIAGNOSTIC_SCHEMA, "diagnostics", cell)
    report = _report(dataset)
    entries = report.search["accuracy"]
    assert {e["algorithm"] for e in entries} == {"ma_sd3", "ma_td3"}
    assert len(entries) == 2 * len(ACCURACIES)
    for e in entries:
        assert e["seeds"] == len(SEEDS)
        assert e["min"] == pytest.approx(share[e["algorithm"]])  # the early 0.1 is ignored
        assert e["max"] == pytest.approx(share[e["algorithm"]] + 0.15)
        assert e["seeds_met"] == (len(SEEDS) if e["algorithm"] == "ma_sd3" else 1)
    text = claims.claims_markdown(report)
    assert "Every seed at every value: MA-SD3." in text
    assert "| MA-SD3 | **0.70-0.85 (6/6)** |" in text
    assert "| MA-TD3 | 0.50-0.65 (1/6) |" in text
    assert report.search_missing["accuracy"] == ["ma_ddpg", "sd3_joint"]
    assert "so not shown: MA-DDPG, SD3." in text
    assert json.loads(json.dumps(report.to_dict()))["search"]["accuracy"] == entries


def test_no_diagnostics_no_search_section(dataset):
    report = _report(dataset)
    assert report.search == {"accuracy": []}
    assert "Every learner searches?" not in claims.claims_markdown(report)


def test_a_learner_the_spec_does_not_run_is_named_as_such():
    """At smoke scale sweeps/accuracy.toml runs MA-SD3 and the baselines only: its MA-TD3
    verdict said "no seed has both MA-SD3 and MA-TD3", as if cells were missing."""
    spec = Path(__file__).resolve().parents[1] / "sweeps" / "accuracy.toml"
    expected = [figures._describe_cell(c) for c in figures.load_spec_cells(spec, "smoke")]
    inputs = figures.FigureInputs(Path("r"), "smoke", spec, None, expected[:1], expected[1:])
    listed = claims._expected_algorithms(inputs)  # found or missing: the spec's cells
    assert "ma_sd3" in listed and "ma_td3" not in listed
    why = "accuracy.toml has no MA-TD3 at scale smoke"
    assert claims.verdict_for([], "accuracy", "ma_td3", why).verdict == f"cannot compare: {why}"
    assert "no seed has both" in claims.verdict_for([], "accuracy", "ma_td3").verdict


def test_claims_refuse_cells_that_differ_on_a_second_axis(tmp_path, monkeypatch):
    """An accuracy spec that also crosses pairs: the claims pooled K = 2 and K = 8 into one
    per-seed value (a verdict for a configuration that never ran); the figure refused it."""
    root = tmp_path / "results"
    cells = [
        FakeCell(a, s, FakeScenario(detection_accuracy=x, pairs=k), "claims")
        for a in ("ma_sd3", "ma_td3")
        for x in (0.4, 0.8)
        for k in (2, 8)
        for s in range(5)
    ]
    for c in cells:
        write_sweep_cell(
            root, c, 0.1 * (1 + c.seed) * (c.scenario.pairs if c.algorithm == "ma_sd3" else 4)
        )
    monkeypatch.setattr(figures, "load_spec_cells", lambda path, scale: cells)
    spec = tmp_path / "accuracy.toml"
    spec.write_text('name = "accuracy"\n')
    with pytest.raises(ResultsError, match="2 cells would be averaged as one seed"):
        _report((root, spec))
