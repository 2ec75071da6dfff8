"""The recipe ablation: variants, cells and the table (uavsearch.ablation)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from uavsearch import ablation as ab
from uavsearch.errors import UserInputError
from uavsearch.learner_config import RECIPES, recipe_settings


@pytest.mark.parametrize(
    ("recipe", "scale"), [("v1", "quick"), ("v2", "quick"), ("v2", "smoke"), ("v3", "quick")]
)
def test_variants_remove_one_element_each(recipe, scale):
    vs = {v.name: v for v in ab.variants(recipe, scale=scale)}
    assert list(vs)[0] == ab.FULL and list(vs)[-1] == ab.PAPER
    full, paper = recipe_settings(recipe, scale), recipe_settings("paper", scale)
    for name, v in vs.items():
        if name in (ab.FULL, ab.PAPER):
            continue
        element = name[1:]
        fields = ab.RECIPE_ELEMENTS[element]
        # the removed element is paper-literal, everything else is the full recipe
        for key, value in v.learner.items():
            expected = paper[key] if key in fields else full[key]
            assert value == expected, (name, key)
        assert any(full[f] != paper[f] for f in fields)
    assert vs[ab.PAPER].learner == paper
    if recipe == "v2" and scale == "quick":  # removing the warm-up also restores its length
        assert vs["-warmup"].learner["warmup_steps"] == 256
        assert vs[ab.FULL].learner["warmup_steps"] == 4000


def test_v3_without_cloning_is_v2_cell_for_cell():
    """v3 = v2 + the cloning element, so its '-cloning' variant runs exactly the v2 cells (the
    committed recipe_v2 results serve both tables)."""
    v3 = ab.cells("ma_sd3", "quick", [0, 1], "v3")
    v2 = ab.cells("ma_sd3", "quick", [0, 1], "v2")
    assert [c.cell_id() for c in v3["-cloning"]] == [c.cell_id() for c in v2[ab.FULL]]
    full = v3[ab.FULL][0].learner
    assert full is not None
    assert (full.actor_pretrain_steps, full.actor_bc_weight, full.warmup) == (
        1000,
        10.0,
        "heuristic",
    )


def test_unknown_recipe_is_refused():
    with pytest.raises(UserInputError, match="recipe"):
        ab.variants("nope")


def test_cells_share_seeds_and_differ_in_the_learner():
    by_variant = ab.cells("ma_td3", "smoke", [0, 1], "v1")
    assert set(by_variant) == {v.name for v in ab.variants("v1")}
    ids = [c.cell_id() for cfgs in by_variant.values() for c in cfgs]
    assert len(ids) == len(set(ids))  # every variant x seed is its own cell
    for cfgs in by_variant.values():
        assert [c.seed for c in cfgs] == [0, 1]
    full = by_variant[ab.FULL][0].learner
    assert full is not None and full.codec == RECIPES["v1"]["codec"]
    with pytest.raises(UserInputError, match="algorithm"):
        ab.cells("greedy", "smoke", [0], "v1")


def _episodes(by_variant, finals):
    rows = []
    for name, cfgs in by_variant.items():
        for cfg in cfgs:
            for done, value in ((0, 0.9), (2, finals[name][cfg.seed])):
                for e in range(2):
                    rows.append(
                        dict(
                            cell_id=cfg.cell_id(),
                            seed=cfg.seed,
                            phase="eval",
                            train_episodes_done=done,
                            avg_uncertainty=value + 0.001 * e,
                            slots=10,
                            mean_offload_gv=0.0,
                            mean_offload_uav=0.2,
                        )
                    )
    return pd.DataFrame(rows)


def test_table_uses_the_final_evaluation_and_pairs_seeds():
    seeds = [0, 1, 2, 3, 4]
    by_variant = ab.cells("ma_td3", "smoke", seeds, "v1")
    rng = np.random.default_rng(0)
    finals = {name: {s: 0.3 + 0.01 * rng.random() for s in seeds} for name in by_variant}
    finals["paper"] = {s: 0.8 + 0.01 * s for s in seeds}  # clearly worse on every seed
    table = ab.ablation_table(_episodes(by_variant, finals), by_variant, "ma_td3", "smoke", "v1")
    rows = {r["variant"]: r for r in table.rows}
    expected = np.mean([finals["recipe"][s] + 0.0005 for s in seeds])
    assert rows["recipe"]["mean"] == pytest.approx(expected)
    assert rows["recipe"]["n_seeds"] == 5
    assert rows["paper"]["change_vs_recipe"] > 1.0
    assert rows["paper"]["t_p_value"] < 0.01
    assert rows["paper"]["holm_p_value"] >= rows["paper"]["t_p_value"]
    md = ab.table_markdown(table, "K = 4")
    assert "| paper | 5 |" in md and "Holm" in md


def test_table_refuses_unfinished_variants():
    by_variant = ab.cells("ma_td3", "smoke", [0, 1], "v1")
    finals = {name: {0: 0.3, 1: 0.3} for name in by_variant}
    episodes = _episodes(by_variant, finals)
    drop = by_variant["paper"][0].cell_id()
    with pytest.raises(UserInputError, match="not finished"):
        ab.ablation_table(episodes[episodes.cell_id != drop], by_variant, "ma_td3", "smoke", "v1")


def test_ablation_command_end_to_end(tmp_path, monkeypatch):
    """`uavsearch ablation` runs every variant x seed (serial) and writes the table."""
    import json

    import torch
    from typer.testing import CliRunner

    from uavsearch.cli import app

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)  # --device auto: the CPU
    out, res_dir = tmp_path / "out", tmp_path / "res"
    args = ["ablation", "--algo", "ma_td3", "--scale", "smoke", "--seeds", "0-1", "--recipe", "v1",
            "--backend", "serial", "--results", str(res_dir), "--out", str(out),
            "--device", "auto"]  # fmt: skip
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    assert "[serial, cpu]" in result.output  # the sweep summary: where it trained
    # every progress line names its variant (they read alike but for the cell id)
    done = [line for line in result.output.splitlines() if "] done   " in line]
    named = {v.name for v in ab.variants("v1") for line in done if f"variant {v.name} (" in line}
    assert len(done) == 2 * len(ab.variants("v1")) and named == {v.name for v in ab.variants("v1")}
    args.append("--quiet")
    payload = json.loads((out / "ablation.json").read_text())
    names = [r["variant"] for r in payload["rows"]]
    assert names == [v.name for v in ab.variants("v1")]
    assert all(r["n_seeds"] == 2 for r in payload["rows"])
    assert len(payload["per_seed"]) == 2 * len(names)
    assert "| recipe | 2 |" in (out / "ablation.md").read_text()
    again = CliRunner().invoke(app, args)  # every cell is in the ledger: nothing retrains
    assert again.exit_code == 0 and "0 finished now" in again.output


def test_ablation_refuses_to_replace_another_table_before_running(tmp_path):
    """A table in --out made for another learner, recipe or seeds is kept: the command exits 2
    before any cell runs (the results folder is not even created); --overwrite goes ahead."""
    import json

    from typer.testing import CliRunner

    from uavsearch.cli import app

    out, res_dir = tmp_path / "out", tmp_path / "res"
    out.mkdir()
    committed = {"algorithm": "ma_sd3", "scale": "quick", "recipe": "v3",
                 "per_seed": [{"variant": "recipe", "seed": s} for s in range(5)]}  # fmt: skip
    (out / "ablation.json").write_text(json.dumps(committed))
    (out / "ablation.md").write_text("# the committed table\n")
    args = ["ablation", "--algo", "ma_td3", "--scale", "smoke", "--seeds", "0-1", "--recipe", "v1",
            "--backend", "serial", "--results", str(res_dir), "--out", str(out), "--quiet"]  # fmt: skip
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 2, result.output
    for text in ("algorithm 'ma_sd3'", "scale 'quick'", "recipe 'v3'", "seeds [0, 1, 2, 3, 4]",
                 "--overwrite"):  # fmt: skip
        assert text in result.output
    assert not res_dir.exists()
    assert (out / "ablation.md").read_text() == "# the committed table\n"
    # the same learner, scale, recipe and seeds is the same table: re-rendering it is allowed
    ab.check_overwrite(out, "ma_sd3", "quick", "v3", [4, 3, 2, 1, 0])
    (out / "ablation.json").unlink()
    with pytest.raises(UserInputError, match="without a readable ablation.json"):
        ab.check_overwrite(out, "ma_sd3", "quick", "v3", range(5))
    ab.check_overwrite(out, "ma_td3", "smoke", "v1", [0, 1], overwrite=True)


def test_ablation_refuses_a_table_made_from_another_results_folder(tmp_path):
    """The same learner, scale, recipe and seeds from another results folder is another table
    (as for figures and claims); a table from before the folder was recorded is kept usable."""
    import json

    out = tmp_path / "out"
    out.mkdir()
    (tmp_path / "a").mkdir()
    table = {"algorithm": "ma_sd3", "scale": "quick", "recipe": "v3",
             "per_seed": [{"variant": "recipe", "seed": s} for s in range(2)]}  # fmt: skip
    (out / "ablation.md").write_text("# table\n")
    (out / "ablation.json").write_text(json.dumps({**table, "results_dir": str(tmp_path / "a")}))
    ab.check_overwrite(out, "ma_sd3", "quick", "v3", [0, 1], results_dir=tmp_path / "a")
    with pytest.raises(UserInputError, match="results folder") as info:
        ab.check_overwrite(out, "ma_sd3", "quick", "v3", [0, 1], results_dir=tmp_path / "b")
    assert info.value.field == "out" and "--overwrite" in info.value.message
    ab.check_overwrite(out, "ma_sd3", "quick", "v3", [0, 1], True, tmp_path / "b")
    (out / "ablation.json").write_text(json.dumps(table))  # no folder recorded (older tables)
    ab.check_overwrite(out, "ma_sd3", "quick", "v3", [0, 1], results_dir=tmp_path / "b")
