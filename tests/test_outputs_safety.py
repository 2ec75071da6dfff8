"""No silent wrong results (issue 10): tidy final evaluation, outputs never silently replaced,
output folders checked first, provenance recorded once, no fake replication.

Uses the synthetic Parquet datasets of ``test_figures`` (the documented layout, known values).
"""

from __future__ import annotations

import io
import json
import math
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from test_figures import (
    FakeCell,
    FakeScenario,
    _cli,
    _real_spec,
    _spec_file,
    _write_spec_results,
    spec_cells,  # noqa: F401 - the fixture
    u_final,
    write_accuracy_dataset,
    write_sweep_cell,
)

from uavsearch import claims, figures, provenance, stats
from uavsearch.errors import UserInputError

# ----------------------------------------------------------------------------- item 1


def _mixed_dataset(root: Path) -> list[FakeCell]:
    """The accuracy spec's random cells (K = 4, P_J = 0.15 W) plus random cells of other pair
    counts and jammer powers at rho = 0.6 that share the folder (as in results/quick)."""
    spec = [FakeCell("random", s, FakeScenario(x), "acc") for x in (0.3, 0.6, 0.9) for s in (0, 1)]
    for c in spec:
        write_sweep_cell(root, c, 0.93 if c.scenario.detection_accuracy == 0.6 else 0.9)
    others = [
        (FakeCell("random", s, FakeScenario(0.6, pairs=k, jammer_power_w=pj), "other"), u)
        for s in (0, 1)
        for k, pj, u in ((2, 0.15, 0.97), (6, 0.15, 0.70), (4, 0.0, 0.75))
    ]
    for c, u in others:
        write_sweep_cell(root, c, u)
    return spec


def test_final_evaluation_returns_only_the_spec_cells(tmp_path, spec_cells):  # noqa: F811
    root = tmp_path / "results"
    spec_cells["accuracy"] = _mixed_dataset(root)
    table = figures.final_evaluation(root, _spec_file(tmp_path, "accuracy"), "quick")
    assert list(table.columns) == list(figures.FINAL_EVALUATION_COLUMNS)
    assert len(table) == 6  # one row per (cell, seed)
    at = table[table.detection_accuracy == 0.6]
    assert at["avg_uncertainty"].tolist() == pytest.approx([0.93, 0.93])
    assert set(table["pairs"]) == {4} and set(table["jammer_power_w"]) == {0.15}
    assert set(table["episodes"]) == {2} and set(table["train_episodes_done"]) == {10}
    # a figure name picks its default spec
    by_name = figures.final_evaluation(root, "accuracy", "quick")
    pd.testing.assert_frame_equal(by_name, table)
    # the README's old snippet mixes every pair count and jammer power: 0.8375, not 0.93
    df = pd.read_parquet(root)
    final = df[(df.phase == "eval") & (df.train_episodes_done == df.train_episodes_done.max())]
    mixed = final.groupby(["algorithm", "detection_accuracy"], observed=True).avg_uncertainty
    assert mixed.mean()[("random", 0.6)] == pytest.approx((0.93 + 0.97 + 0.70 + 0.75) / 4)


def test_readme_uses_final_evaluation():
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    assert "final_evaluation(" in readme
    assert "df.train_episodes_done == df.train_episodes_done.max()" not in readme


# ----------------------------------------------------------------------------- item 2


def test_render_refuses_to_replace_a_figure_from_another_dataset(tmp_path, spec_cells):  # noqa: F811
    quick, smoke = tmp_path / "quick", tmp_path / "smoke"
    spec_cells["accuracy"] = write_accuracy_dataset(quick)
    spec = _spec_file(tmp_path, "accuracy")
    out = tmp_path / "figs"
    figures.render("accuracy", quick, out, spec, "quick")
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    figures.render("accuracy", quick, out, spec, "quick")  # the same dataset: fine

    smaller = [c for c in spec_cells["accuracy"] if c.seed < 2]
    write_accuracy_dataset(smoke, smaller)
    spec_cells["accuracy"] = smaller
    with pytest.raises(UserInputError) as info:
        figures.render("accuracy", smoke, out, spec, "quick")
    assert info.value.field == "out"
    assert f"was made from {quick} at scale quick" in info.value.message
    assert "--overwrite" in info.value.message
    with pytest.raises(UserInputError, match="at scale quick, not"):  # same folder, other scale
        figures.render("accuracy", quick, out, spec, "smoke")
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before  # nothing replaced

    # the same data under another path (a copy, another working directory) is the same dataset
    spec_cells["accuracy"] = write_accuracy_dataset(tmp_path / "unused")
    shutil.copytree(quick, tmp_path / "copy")
    figures.render("accuracy", tmp_path / "copy", out, spec, "quick")
    # and --overwrite replaces on purpose
    spec_cells["accuracy"] = smaller
    figures.render("accuracy", smoke, out, spec, "quick", overwrite=True)
    assert json.loads((out / "accuracy.json").read_text())["results_dir"] == str(smoke)


def test_a_new_figure_is_refused_beside_another_datasets_figures(tmp_path):
    """``figure diagnostics --results results/smoke --scale smoke`` with the default --out
    added smoke files beside the committed quick figures: one folder holds one dataset's."""
    quick, smoke, out = tmp_path / "quick", tmp_path / "smoke", tmp_path / "figs"
    quick.mkdir(), smoke.mkdir(), out.mkdir()
    record = {"figure": "accuracy", "results_dir": str(quick), "scale": "quick"}
    (out / "accuracy.json").write_text(json.dumps(record))
    (out / "notes.json").write_text("{}")  # not an output record: ignored
    figures.check_overwrite(out, ["diagnostics"], quick, "quick")  # the same dataset: fine
    for results_dir, scale in ((smoke, "smoke"), (smoke, "quick"), (quick, "smoke")):
        with pytest.raises(UserInputError) as info:
            figures.check_overwrite(out, ["diagnostics"], results_dir, scale)
        assert info.value.field == "out" and "one folder, one dataset" in info.value.message
    figures.check_overwrite(out, ["diagnostics"], smoke, "smoke", overwrite=True)  # on purpose


def test_render_refuses_a_figure_without_its_manifest(tmp_path, spec_cells):  # noqa: F811
    root = tmp_path / "results"
    spec_cells["accuracy"] = write_accuracy_dataset(root)
    out = tmp_path / "figs"
    out.mkdir()
    (out / "accuracy.png").write_bytes(b"someone else's figure")
    with pytest.raises(UserInputError, match="without its record accuracy.json"):
        figures.render("accuracy", root, out, _spec_file(tmp_path, "accuracy"), "quick")
    assert (out / "accuracy.png").read_bytes() == b"someone else's figure"


def test_render_refuses_a_figure_of_another_spec_on_the_same_data(tmp_path, spec_cells):  # noqa: F811
    """The recipe folder's accuracy spec must not silently replace the paper-literal figure
    (same results folder and scale); the same spec from another checkout is the same spec."""
    root = tmp_path / "results"
    spec_cells["accuracy"] = write_accuracy_dataset(root)
    spec = _spec_file(tmp_path, "accuracy")  # .../sweeps/accuracy.toml
    out = tmp_path / "figs"
    figures.render("accuracy", root, out, spec, "quick")
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    other = tmp_path / "sweeps" / "recipe_v3_tuned" / "accuracy.toml"
    other.parent.mkdir()
    shutil.copy(spec, other)
    with pytest.raises(UserInputError) as info:
        figures.render("accuracy", root, out, other, "quick")
    assert info.value.field == "out"
    assert "made from the spec sweeps/accuracy.toml, not recipe_v3_tuned/accuracy.toml" in (
        info.value.message
    )
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    elsewhere = tmp_path / "worktree" / "sweeps" / "accuracy.toml"
    elsewhere.parent.mkdir(parents=True)
    shutil.copy(spec, elsewhere)
    figures.render("accuracy", root, out, elsewhere, "quick")
    figures.render("accuracy", root, out, other, "quick", overwrite=True)
    recorded = json.loads((out / "accuracy.json").read_text())["spec"]["path"]
    assert recorded == str(other)


def test_cli_figure_and_claims_refuse_with_one_line(tmp_path):
    spec = _real_spec(tmp_path / "sweeps")
    first, second = tmp_path / "first", tmp_path / "second"
    _write_spec_results(first, spec)
    _write_spec_results(second, _real_spec(tmp_path / "other", seeds=1))
    out = tmp_path / "figs"
    base = ["figure", "accuracy", "--out", str(out), "--spec", str(spec), "--allow-missing"]
    assert _cli([*base, "--results", str(first)]).exit_code == 0
    png = (out / "accuracy.png").read_bytes()
    result = _cli([*base, "--results", str(second)])
    assert result.exit_code == 2
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: --out: ")
    assert str(first) in lines[0] and "--overwrite" in lines[0]
    assert (out / "accuracy.png").read_bytes() == png
    assert _cli([*base, "--results", str(second), "--overwrite"]).exit_code == 0
    assert (out / "accuracy.png").read_bytes() != png


def test_write_claims_refuses_claims_from_another_dataset(tmp_path, monkeypatch):
    report = claims.ClaimsReport("results/quick", "quick", {}, [], [])
    out = tmp_path / "figs"
    claims.write_claims(report, out)
    text = (out / "claims.md").read_text()
    other = claims.ClaimsReport("results/smoke", "smoke", {}, [], [])
    with pytest.raises(UserInputError, match="made from results/quick at scale quick"):
        claims.write_claims(other, out)
    assert (out / "claims.md").read_text() == text
    claims.write_claims(other, out, overwrite=True)
    assert "results/smoke" in (out / "claims.md").read_text()


# ----------------------------------------------------------------------------- item 5


def _unwritable(tmp_path: Path) -> Path:
    if os.geteuid() == 0:  # root ignores permission bits; nobody can create files in /proc
        return Path("/proc")
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    return locked


def test_figure_out_that_cannot_be_written_is_one_line(tmp_path):
    spec = _real_spec(tmp_path / "sweeps")
    root = tmp_path / "results"
    _write_spec_results(root, spec)
    out = _unwritable(tmp_path) / "uavsearch-figs"
    result = _cli(["figure", "accuracy", "--results", str(root), "--out", str(out),
                   "--spec", str(spec)])  # fmt: skip
    assert result.exit_code == 2, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: --out: "), result.output
    assert not out.exists()


# ----------------------------------------------------------------------------- item 6


def _git(repo: Path, *args: str) -> None:
    subprocess.run(["git", *args], cwd=repo, check=True, capture_output=True)


def test_git_revision_ignores_the_output_folders(tmp_path):
    repo = tmp_path / "repo"
    (repo / "figures").mkdir(parents=True)
    (repo / "code.py").write_text("x = 1\n")
    (repo / "figures" / "a.json").write_text("{}\n")
    (repo / "sweeps").mkdir()
    (repo / "sweeps" / "s.toml").write_text("seeds = 1\n")
    _git(repo, "init", "-q")
    _git(repo, "add", ".")
    _git(repo, "-c", "user.email=a@b", "-c", "user.name=a", "commit", "-qm", "x")
    rev, dirty = provenance.git_revision(checkout=repo)
    assert rev is not None and len(rev) == 40 and dirty is False
    (repo / "figures" / "a.json").write_text('{"re": "rendered"}\n')
    # the checkout's figures/ and results/ are outputs, whoever wrote them
    assert provenance.git_revision(checkout=repo) == (rev, False)
    (repo / "sweeps" / "s.toml").write_text("seeds = 2\n")  # an input: dirty
    assert provenance.git_revision(checkout=repo) == (rev, True)
    assert provenance.git_revision([repo / "sweeps"], checkout=repo) == (rev, False)
    (repo / "code.py").write_text("x = 2\n")
    assert provenance.git_revision([repo / "sweeps"], checkout=repo) == (rev, True)
    _git(repo, "checkout", "-q", "code.py")
    (repo / "notes.txt").write_text("a user's file\n")  # untracked, not code: clean
    assert provenance.git_revision([repo / "sweeps"], checkout=repo) == (rev, False)
    (repo / "new_module.py").write_text("y = 1\n")  # untracked code the package may import
    assert provenance.git_revision([repo / "sweeps"], checkout=repo) == (rev, True)


def _reproduce_setup(tmp_path: Path, monkeypatch):
    """Specs for the accuracy target and a fake sweep that writes known cells."""
    from uavsearch import sweep

    sweeps_dir = tmp_path / "sweeps"
    _real_spec(sweeps_dir, "accuracy")
    for name in ("pairs", "jammer"):  # other cells, absent from the results: claims skip them
        _real_spec(sweeps_dir, name, jammer=0.3)
    calls = []

    def fake_run_cells(cells, results_dir, **options):
        root = Path(results_dir)
        done = set()
        if root.is_dir():
            done = {p.stem.removeprefix("part-") for p in root.glob("algorithm=*/part-*.parquet")}
        todo = [c for c in cells if c.cell_id() not in done]
        calls.append(len(todo))
        for c in todo:
            u = u_final("ma_sd3" if c.algorithm == "ma_sd3" else "greedy",
                        c.scenario.detection_accuracy, c.seed)  # fmt: skip
            write_sweep_cell(root, c, u)
        return sweep.SweepSummary(
            results_dir=root,
            backend="serial",
            requested=len(cells),
            skipped=len(cells) - len(todo),
            finished=[c.cell_id() for c in todo],
        )

    monkeypatch.setattr(sweep, "run_cells", fake_run_cells)
    return sweeps_dir, calls


def test_reproduce_records_the_revision_taken_at_its_start(tmp_path, monkeypatch):
    from uavsearch.cli import figure_cmds

    sweeps_dir, _ = _reproduce_setup(tmp_path, monkeypatch)
    seen = []

    def fake_revision(ignore=(), checkout=None):
        seen.append(list(ignore))
        # the first call sees a clean checkout; any later one sees the files this call wrote
        return "f" * 40, len(seen) > 1

    monkeypatch.setattr(provenance, "git_revision", fake_revision)
    out = tmp_path / "figs"
    record = figure_cmds.run_reproduce(
        "accuracy", "quick", tmp_path / "res", out, None, "serial", sweeps_dir, False
    )
    assert record["ok"], record["errors"]
    assert len(seen) == 1 and {Path(p) for p in seen[0]} == {out, tmp_path / "res"}
    manifest = json.loads((out / "accuracy.json").read_text())
    assert manifest["code_revision"] == {"commit": "f" * 40, "dirty": False}
    assert json.loads((out / "claims.json").read_text())["code_revision"]["dirty"] is False
    timing = json.loads((out / "reproduce_timing.json").read_text())
    assert timing["code_revision"] == {"commit": "f" * 40, "dirty": False}


def test_rerender_keeps_the_computing_runs_timing(tmp_path, monkeypatch):
    from uavsearch.cli import figure_cmds

    sweeps_dir, calls = _reproduce_setup(tmp_path, monkeypatch)
    out, res = tmp_path / "figs", tmp_path / "res"
    args = ("accuracy", "quick", res, out, None, "serial", sweeps_dir, False)
    figure_cmds.run_reproduce(*args)
    first = json.loads((out / "reproduce_timing.json").read_text())
    assert first["cells_finished_now"] == 8 and first["rerenders"] == []
    figure_cmds.run_reproduce(*args)  # every cell finished: a re-render
    figure_cmds.run_reproduce(*args)
    assert calls == [8, 0, 0]
    timing = json.loads((out / "reproduce_timing.json").read_text())
    assert timing["cells_finished_now"] == 8
    assert timing["stages_s"] == first["stages_s"]  # the computing run's record is kept
    assert [r["cells_finished_now"] for r in timing["rerenders"]] == [0, 0]
    assert all(r["cells_skipped"] == 8 for r in timing["rerenders"])


def test_reproduce_from_another_dataset_is_refused_before_any_work(tmp_path, monkeypatch):
    from uavsearch.cli import figure_cmds

    sweeps_dir, calls = _reproduce_setup(tmp_path, monkeypatch)
    out = tmp_path / "figs"
    figure_cmds.run_reproduce(
        "accuracy", "quick", tmp_path / "res", out, None, "serial", sweeps_dir, False
    )
    with pytest.raises(UserInputError, match="was made from .*res at scale quick") as info:
        figure_cmds.run_reproduce(
            "accuracy", "quick", tmp_path / "other", out, None, "serial", sweeps_dir, False
        )
    assert info.value.field == "out" and calls == [8]  # the sweep never started


def test_outputs_committed_from_one_checkout_match_the_same_folder_of_a_clone(
    tmp_path, monkeypatch
):
    """Outputs made in checkout A with an absolute --results (e.g. from a worktree) and
    committed: in a clone B, `reproduce` with B's results folder re-renders them (the record's
    checkout-relative folder matches; A's absolute path does not exist there); another folder
    of the same checkout is still refused."""
    from uavsearch.cli import figure_cmds

    sweeps_dir, calls = _reproduce_setup(tmp_path, monkeypatch)
    a, b = tmp_path / "a", tmp_path / "b"
    (a / ".git").mkdir(parents=True)
    figure_cmds.run_reproduce("accuracy", "quick", (a / "res").resolve(), a / "figs", None,
                              "serial", sweeps_dir, False)  # fmt: skip
    timing = json.loads((a / "figs" / "reproduce_timing.json").read_text())
    assert timing["results_dir_in_checkout"] == "res"
    shutil.copytree(a, b)
    shutil.rmtree(a)
    monkeypatch.chdir(b)
    figure_cmds.run_reproduce("accuracy", "quick", Path("res"), Path("figs"), None, "serial",
                              sweeps_dir, False)  # fmt: skip
    assert calls == [8, 0]
    with pytest.raises(UserInputError, match="was made from"):
        figure_cmds.run_reproduce("accuracy", "quick", Path("other"), Path("figs"), None,
                                  "serial", sweeps_dir, False)  # fmt: skip
    # another checkout's folder of the same name is another dataset
    c = tmp_path / "c"
    (c / ".git").mkdir(parents=True)
    shutil.copytree(b / "res", c / "res")
    with pytest.raises(UserInputError, match="was made from"):
        figure_cmds.run_reproduce("accuracy", "quick", c / "res", b / "figs", None, "serial",
                                  sweeps_dir, False)  # fmt: skip


def test_reproduce_with_another_spec_folder_is_refused_before_any_work(tmp_path, monkeypatch):
    """`reproduce --sweeps <recipe folder>` without `--out` would replace the paper-literal
    figures and claims made from the same results folder: refused before the sweep starts."""
    from uavsearch.cli import figure_cmds

    sweeps_dir, calls = _reproduce_setup(tmp_path, monkeypatch)
    out = tmp_path / "figs"
    figure_cmds.run_reproduce("accuracy", "quick", tmp_path / "res", out, None, "serial",
                              sweeps_dir, False)  # fmt: skip
    recipe_dir = tmp_path / "recipe_folder"
    shutil.copytree(sweeps_dir, recipe_dir)
    with pytest.raises(UserInputError, match="spec sweeps/accuracy.toml, not recipe_folder/"):
        figure_cmds.run_reproduce("accuracy", "quick", tmp_path / "res", out, None, "serial",
                                  recipe_dir, False)  # fmt: skip
    assert calls == [8]  # the sweep never started again


def test_merge_timing_keeps_earlier_computing_runs():
    from uavsearch.cli.figure_cmds import merge_timing

    run1 = {"cells_finished_now": 5, "stages_s": {"sweep": 100.0}}
    merged = merge_timing(None, run1)
    merged = merge_timing(merged, {"cells_finished_now": 0, "stages_s": {"sweep": 1.0}})
    run2 = {"cells_finished_now": 2, "stages_s": {"sweep": 40.0}}
    merged = merge_timing(merged, run2)
    assert merged["stages_s"] == {"sweep": 40.0} and merged["rerenders"] == []
    (earlier,) = merged["earlier_runs"]
    assert earlier["stages_s"] == {"sweep": 100.0} and len(earlier["rerenders"]) == 1


def test_merge_timing_keeps_the_last_rerenders_only():
    """Re-rendering a committed folder on every fresh clone does not grow the file for ever."""
    from uavsearch.cli.figure_cmds import RERENDERS_KEPT, merge_timing

    merged = merge_timing(None, {"cells_finished_now": 5, "stages_s": {"sweep": 100.0}})
    for i in range(RERENDERS_KEPT + 3):
        merged = merge_timing(merged, {"cells_finished_now": 0, "stages_s": {"figures": i}})
    assert [r["stages_s"]["figures"] for r in merged["rerenders"]] == list(
        range(3, RERENDERS_KEPT + 3)
    )
    assert merged["stages_s"] == {"sweep": 100.0}  # the computing run's record stays on top


# ----------------------------------------------------------------------------- item 7


def test_identical_seeds_count_as_one():
    per_seed = pd.DataFrame(
        {
            "algorithm": ["greedy"] * 3 + ["ma_sd3"] * 3,
            "seed": [0, 1, 2] * 2,
            "avg_uncertainty": [0.2755] * 3 + [0.7, 0.74, 0.78],
        }
    )
    table = stats.summarize(per_seed, by=["algorithm"]).set_index("algorithm")
    greedy, sd3 = table.loc["greedy"], table.loc["ma_sd3"]
    assert greedy["n_seeds"] == 1 and bool(greedy["identical_seeds"])
    assert math.isnan(greedy["ci_low"]) and math.isnan(greedy["ci_high"])
    assert greedy["mean"] == 0.2755 and greedy["seeds"] == [0, 1, 2]
    assert sd3["n_seeds"] == 3 and not sd3["identical_seeds"] and sd3["ci_low"] < sd3["ci_high"]
    assert stats.identical_seeds([1.0, 1.0]) and not stats.identical_seeds([1.0])


def test_deterministic_baseline_is_drawn_and_captioned_as_n_1(tmp_path, spec_cells):  # noqa: F811
    root = tmp_path / "results"
    cells = [
        FakeCell(a, s, FakeScenario(x), "det")
        for a in ("ma_sd3", "greedy")
        for x in (0.4, 0.6)
        for s in range(3)
    ]
    for c in cells:  # greedy: the same evaluation whatever the seed
        x = c.scenario.detection_accuracy
        u = u_final("greedy", x, 0) if c.algorithm == "greedy" else u_final("ma_sd3", x, c.seed)
        write_sweep_cell(root, c, u)
    spec_cells["accuracy"] = cells
    fig = figures.render("accuracy", root, tmp_path / "figs", _spec_file(tmp_path, "accuracy"))
    greedy = next(s for s in fig.data["series"] if s["algorithm"] == "greedy")
    assert greedy["n_seeds"] == [1, 1] and greedy["identical_seeds"] == [True, True]
    assert greedy["ci_low"] == [pytest.approx(np.nan, nan_ok=True)] * 2
    manifest = json.loads(fig.manifest.read_text())
    assert "greedy: every seed gives the same evaluation" in manifest["caption"]
    assert "n = 1" in manifest["caption"] and "greedy 3 (all alike: n = 1)" in manifest["caption"]
    assert figures._label(greedy) == "greedy (n=1: deterministic†)"  # 3 seeds run: few
    assert figures._label({**greedy, "few_seeds": [False, False]}) == "greedy (n=1: deterministic)"


# ----------------------------------------------------------------------------- friction


def test_claims_table_fits_80_columns():
    from rich.console import Console

    verdict = claims.ClaimVerdict(
        "accuracy", "ma_td3", 0.19, 5, 5, 0, 0, 0, 0.6, stats.Interval(0.205, 0.1, 0.3, 3), 3,
        "not shown: MA-SD3 is lower at all 5 accuracies but at none significantly (Holm, "
        "α=0.05); max reduction 20.5% [10.0%, 30.0%] at detection_accuracy=0.6 (with 3 seeds "
        "Wilcoxon cannot reach p<0.05)",
    )  # fmt: skip
    report = claims.ClaimsReport("results/quick", "quick", {}, [], [verdict] * 4)
    buffer = io.StringIO()
    Console(file=buffer, width=80).print(claims.rich_table(report))
    lines = buffer.getvalue().splitlines()
    assert max(len(line) for line in lines) <= 80
    assert len(lines) <= 6 + 4 * 3, buffer.getvalue()  # at most 3 lines per verdict
    assert "not shown" in buffer.getvalue()


def test_claims_run_from_any_working_directory(tmp_path, monkeypatch):
    root = tmp_path / "results"
    cells = [FakeCell(a, s, FakeScenario(0.6), "cwd") for a in ("ma_sd3", "ma_td3")
             for s in range(3)]  # fmt: skip
    for c in cells:
        write_sweep_cell(root, c, u_final("ma_sd3", 0.6, c.seed) * (c.algorithm == "ma_td3" or 0.8))
    monkeypatch.setattr(figures, "load_spec_cells", lambda path, scale: cells)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)  # no sweeps/ here
    result = _cli(["claims", "--results", str(root), "--out", str(tmp_path / "figs")])
    assert result.exit_code == 0, result.output
    data = json.loads((tmp_path / "figs" / "claims.json").read_text())
    checkout = Path(__file__).resolve().parents[1]
    assert Path(data["specs"]["accuracy"]["path"]) == checkout / "sweeps" / "accuracy.toml"


def test_a_figure_is_written_whole_or_not_at_all(tmp_path, spec_cells):  # noqa: F811
    """A figure's png, pdf and manifest go in together: a target that cannot be replaced (here
    a folder named accuracy.pdf) is refused before any is written (the png used to be replaced,
    then an IsADirectoryError traceback)."""
    quick = tmp_path / "quick"
    spec_cells["accuracy"] = write_accuracy_dataset(quick)
    spec = _spec_file(tmp_path, "accuracy")
    out = tmp_path / "figs"
    (out / "accuracy.pdf").mkdir(parents=True)
    with pytest.raises(UserInputError, match="accuracy.pdf is a folder") as info:
        figures.render("accuracy", quick, out, spec, "quick", overwrite=True)
    assert info.value.field == "out"
    assert sorted(p.name for p in out.iterdir()) == ["accuracy.pdf"]  # no png, no temp file


def test_write_files_leaves_no_temp_file_when_a_write_fails(tmp_path, monkeypatch):
    from uavsearch import atomic

    (tmp_path / "a.txt").write_text("old a")
    real = os.replace
    calls = []

    def failing(src, dst):
        calls.append(dst)
        if len(calls) == 2:
            raise OSError("disk full")
        real(src, dst)

    monkeypatch.setattr(atomic.os, "replace", failing)
    with pytest.raises(OSError, match="disk full"):
        atomic.write_files({tmp_path / "a.txt": b"new a", tmp_path / "b.txt": b"new b"})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]  # no .b.txt.*.tmp left
    monkeypatch.setattr(atomic.os, "replace", real)
    atomic.write_files({tmp_path / "a.txt": b"A", tmp_path / "b.txt": b"B"})
    assert (tmp_path / "a.txt").read_bytes() == b"A" and (tmp_path / "b.txt").read_bytes() == b"B"


def test_a_relative_results_folder_means_the_folder_it_named_when_recorded(tmp_path, monkeypatch):
    """A record keeps the resolved folder: the same relative --results from another working
    directory is another dataset (it replaced figures, claims and ablation tables), and the same
    folder under another name is the same one (an ablation refused it)."""
    from uavsearch import ablation

    for name in ("X", "Y"):
        (tmp_path / name / "res").mkdir(parents=True)
    out = tmp_path / "out"
    out.mkdir()
    monkeypatch.chdir(tmp_path / "X")
    (out / "jammer.json").write_text(
        json.dumps({**provenance.folder_record("res"), "scale": "smoke"})
    )
    table = {"algorithm": "ma_sd3", "scale": "smoke", "recipe": "v3", "per_seed": []}
    (out / "ablation.json").write_text(json.dumps({**table, **provenance.folder_record("res")}))
    (out / "ablation.md").write_text("# table\n")
    figures.check_overwrite(out, ["jammer"], "res", "smoke")
    ablation.check_overwrite(out, "ma_sd3", "smoke", "v3", [], results_dir="res")
    monkeypatch.chdir(tmp_path / "Y")
    with pytest.raises(UserInputError, match="was made from res"):
        figures.check_overwrite(out, ["jammer"], "res", "smoke")
    with pytest.raises(UserInputError, match="results folder 'res'"):
        ablation.check_overwrite(out, "ma_sd3", "smoke", "v3", [], results_dir="res")
    monkeypatch.chdir(tmp_path)
    figures.check_overwrite(out, ["jammer"], "X/res", "smoke")
    ablation.check_overwrite(out, "ma_sd3", "smoke", "v3", [], results_dir="X/res")


def test_a_spec_in_the_working_directory_is_named_with_its_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert figures._spec_key("acc.toml") == f"{tmp_path.name}/acc.toml"  # was "/acc.toml"
    assert figures._spec_key("sweeps/accuracy.toml") == "sweeps/accuracy.toml"
