"""Sweep specs: the shipped files, cell counts and sharing, hashing, and every kind of bad file."""

from __future__ import annotations

import math
import tracemalloc
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from uavsearch.errors import UserInputError
from uavsearch.spec import (
    ALGORITHMS,
    AXES,
    MAX_CELLS,
    RUN_OVERRIDES,
    load_spec,
    spec_from_dict,
)
from uavsearch.train import SCALES, RunConfig
from uavsearch.tuning import tuned_settings

SWEEPS = Path(__file__).resolve().parent.parent / "sweeps"
SPEC_NAMES = ("convergence", "accuracy", "pairs", "jammer", "beta")
ALL_ALGORITHMS = [
    "ma_sd3",
    "ma_td3",
    "ma_ddpg",
    "sd3_joint",
    "ma_sd3_tp",
    "greedy_local",
    "greedy",
    "lawnmower",
    "random",
]


def _spec(name: str):
    return load_spec(SWEEPS / f"{name}.toml")


def _ids(cells) -> set[str]:
    return {c.cell_id() for c in cells}


def _write(tmp_path: Path, text: str, name: str = "bad.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


TINY = """
name = "tiny"
algorithms = ["ma_sd3", "greedy"]
seeds = 2
[scenario]
pairs = 2
[grid]
detection_accuracy = [0.3, 0.6]
[scales.smoke]
"""


# ----------------------------------------------------------------------------- shipped specs


@pytest.mark.parametrize("name", SPEC_NAMES)
def test_shipped_specs_define_every_scale(name):
    spec = _spec(name)
    assert spec.name == name
    assert spec.scale_names() == ["smoke", "quick", "paper"]
    assert set(spec.algorithms) <= set(ALGORITHMS)
    assert len(spec.seeds_for("paper")) >= 10
    assert len(spec.seeds_for("smoke")) == 1
    for axis, values in spec.grid_for("smoke").items():
        assert len(values) == 2, axis


@pytest.mark.parametrize(
    ("name", "scale", "count"),
    [
        # algorithms x grid points x seeds, counted by hand from the files
        ("convergence", "smoke", 2 * 1 * 1),
        ("convergence", "quick", 9 * 1 * 3),
        ("convergence", "paper", 9 * 1 * 10),
        ("accuracy", "smoke", 2 * 2 * 1),
        ("accuracy", "quick", 9 * 5 * 3),
        ("accuracy", "paper", 9 * 7 * 10),
        ("pairs", "quick", 9 * 4 * 3),
        ("pairs", "paper", 9 * 6 * 10),
        ("jammer", "quick", 9 * 3 * 3),
        ("jammer", "paper", 9 * 7 * 10),
        ("beta", "smoke", 1 * 2 * 1),
        ("beta", "quick", 1 * 3 * 3),
        ("beta", "paper", 1 * 5 * 10),
    ],
)
def test_cell_counts(name, scale, count):
    cells = _spec(name).cells(scale)
    assert len(cells) == count
    assert len(_ids(cells)) == count  # no duplicates


def test_paper_grids_are_the_papers():
    assert _spec("accuracy").grid_for("paper")["detection_accuracy"] == [
        0.3,
        0.4,
        0.5,
        0.6,
        0.7,
        0.8,
        0.9,
    ]
    assert _spec("pairs").grid_for("paper")["pairs"] == [1, 2, 3, 4, 5, 6]
    jammer = _spec("jammer").grid_for("paper")["jammer_power_w"]
    assert jammer[0] == 0.0 and jammer[-1] == 0.3
    assert _spec("accuracy").algorithms == ALL_ALGORITHMS
    cfg = _spec("convergence").cells("paper")[0]
    assert (cfg.scenario.detection_accuracy, cfg.scenario.pairs, cfg.scenario.jammer_power_w) == (
        0.6,
        4,
        0.15,
    )


@pytest.mark.parametrize("scale", ["smoke", "quick", "paper"])
def test_convergence_cell_is_shared_by_every_sweep(scale):
    """The paper-default cell has one cell_id in all four figure specs: computed once."""
    convergence = _ids(_spec("convergence").cells(scale))
    for name in ("accuracy", "pairs", "jammer"):
        assert convergence <= _ids(_spec(name).cells(scale)), name
    # beta = 1.0 is LearnerConfig's default: that beta cell is the convergence ma_sd3 cell
    beta_cells = _spec("beta").cells(scale)
    default = [c for c in beta_cells if c.learner.softmax_beta == 1.0]
    assert default and _ids(default) <= convergence


def test_cells_follow_the_grid_and_the_scale_budget():
    spec = _spec("pairs")
    cells = spec.cells("quick")
    assert sorted({c.scenario.pairs for c in cells}) == [1, 2, 4, 6]
    assert {c.scenario.detection_accuracy for c in cells} == {0.6}
    assert {c.seed for c in cells} == {0, 1, 2}
    assert {c.budget for c in cells} == {SCALES["quick"].episodes}
    assert {c.eval_every for c in cells} == {SCALES["quick"].eval_every}
    assert {c.scale for c in cells} == {"quick"}
    assert {c.algorithm for c in cells} == set(ALL_ALGORITHMS)
    # a cell equals the RunConfig built directly: one place for the defaults
    first = cells[0]
    direct = RunConfig.from_scale(
        first.algorithm,
        "quick",
        first.seed,
        pairs=first.scenario.pairs,
        detection_accuracy=0.6,
        jammer_power_w=0.15,
    )
    assert first.cell_id() == direct.cell_id()


def test_scale_overrides_seeds_algorithms_grid_and_budget(tmp_path):
    text = (
        TINY
        + """
[scales.quick]
seeds = [3, 7]
algorithms = ["greedy"]
grid.detection_accuracy = [0.9]
run.budget = 5
run.eval_episodes = 3
"""
    )
    spec = load_spec(_write(tmp_path, text, "tiny.toml"))
    smoke = spec.cells("smoke")
    assert len(smoke) == 2 * 2 * 2
    assert {c.seed for c in smoke} == {0, 1}
    quick = spec.cells("quick")
    assert [(c.algorithm, c.seed, c.scenario.detection_accuracy) for c in quick] == [
        ("greedy", 3, 0.9),
        ("greedy", 7, 0.9),
    ]
    assert {(c.budget, c.eval_episodes) for c in quick} == {(5, 3)}
    assert {c.eval_every for c in quick} == {SCALES["quick"].eval_every}


def test_adding_a_seed_adds_only_new_cells(tmp_path):
    base = load_spec(_write(tmp_path, TINY, "a.toml"))
    more = load_spec(_write(tmp_path, TINY.replace("seeds = 2", "seeds = 3"), "b.toml"))
    old, new = _ids(base.cells("smoke")), _ids(more.cells("smoke"))
    assert old < new and len(new - old) == 2 * 2


def test_softmax_beta_axis_reaches_the_learner(tmp_path):
    text = TINY.replace('["ma_sd3", "greedy"]', '["ma_sd3"]').replace(
        "detection_accuracy = [0.3, 0.6]", "softmax_beta = [0.1, 10.0]"
    )
    cells = load_spec(_write(tmp_path, text, "b.toml")).cells("smoke")
    assert sorted({c.learner.softmax_beta for c in cells}) == [0.1, 10.0]


def test_spec_hash_is_stable_and_content_based(tmp_path):
    a = load_spec(_write(tmp_path, TINY, "a.toml"))
    b = load_spec(
        _write(tmp_path, "# a comment\n" + TINY.replace("seeds = 2", "seeds   =   2"), "b.toml")
    )
    c = load_spec(_write(tmp_path, TINY.replace("0.6]", "0.7]"), "c.toml"))
    assert len(a.spec_hash()) == 16 and int(a.spec_hash(), 16) >= 0
    assert a.spec_hash() == b.spec_hash()
    assert a.spec_hash() != c.spec_hash()
    assert load_spec(SWEEPS / "accuracy.toml").spec_hash() == _spec("accuracy").spec_hash()


def test_spec_hash_reads_whole_numbers_in_float_fields_as_floats(tmp_path):
    """``jammer_power_w = 0`` and ``= 0.0`` build the same cells: one spec, one hash."""
    floats = TINY.replace("pairs = 2", "pairs = 2\njammer_power_w = 0.0").replace(
        "[scales.smoke]", "[scales.smoke]\ngrid.detection_accuracy = [0.5, 0.9]"
    )
    ints = floats.replace("jammer_power_w = 0.0", "jammer_power_w = 0")
    a = load_spec(_write(tmp_path, floats, "a.toml"))
    b = load_spec(_write(tmp_path, ints, "b.toml"))
    assert [c.cell_id() for c in a.cells("smoke")] == [c.cell_id() for c in b.cells("smoke")]
    assert a.spec_hash() == b.spec_hash()
    grid = TINY.replace("detection_accuracy = [0.3, 0.6]", "jammer_power_w = [0.0, 0.15]")
    c = load_spec(_write(tmp_path, grid, "c.toml"))
    d = load_spec(_write(tmp_path, grid.replace("[0.0,", "[0,"), "d.toml"))
    assert c.spec_hash() == d.spec_hash()
    three = load_spec(_write(tmp_path, floats.replace("pairs = 2", "pairs = 3"), "e.toml"))
    assert three.spec_hash() != a.spec_hash()  # an integer field stays an integer


def test_run_overrides_are_run_config_fields():
    assert set(RUN_OVERRIDES) <= set(RunConfig.model_fields)


@settings(max_examples=25, deadline=None)
@given(
    algorithms=st.lists(st.sampled_from(ALL_ALGORITHMS), min_size=1, max_size=3, unique=True),
    accuracies=st.lists(
        st.sampled_from([0.2, 0.3, 0.45, 0.6, 0.75, 0.9]), min_size=1, max_size=3, unique=True
    ),
    pairs=st.lists(st.integers(1, 6), min_size=1, max_size=3, unique=True),
    seeds=st.integers(1, 3),
)
def test_cells_are_the_full_product(algorithms, accuracies, pairs, seeds):
    spec = spec_from_dict(
        {
            "name": "prop",
            "algorithms": algorithms,
            "seeds": seeds,
            "grid": {"detection_accuracy": accuracies, "pairs": pairs},
            "scales": {"smoke": {}},
        }
    )
    cells = spec.cells("smoke")
    assert len(cells) == len(algorithms) * len(accuracies) * len(pairs) * seeds
    assert len(_ids(cells)) == len(cells)
    got = {(c.algorithm, c.scenario.detection_accuracy, c.scenario.pairs, c.seed) for c in cells}
    want = {
        (a, r, k, s) for a in algorithms for r in accuracies for k in pairs for s in range(seeds)
    }
    assert got == want


# ----------------------------------------------------------------------------- bad files


BAD_SPECS = [
    # (what, TOML text, expected key in the field, words the message must contain)
    ("malformed", 'name = "x"\nalgorithms = [', "", ["malformed TOML"]),
    ("unknown top key", "colour = 1\n" + TINY, "colour", ["unknown key", "algorithms", "grid"]),
    (
        "misspelt required key",
        TINY.replace("algorithms =", "algoritms ="),
        "algoritms",
        ["unknown key", "did you mean 'algorithms'", "seeds"],
    ),
    ("unknown scale key", TINY + "tweak = 1\n", "scales.smoke.tweak", ["unknown key", "seeds"]),
    (
        "grid value given as a string",  # the message named the union's int member only
        TINY.replace("[0.3, 0.6]", '["0.3"]'),
        "grid.detection_accuracy.0",
        ["should be a number (an integer or a float)", "got '0.3'"],
    ),
    (
        "unknown algorithm",
        TINY.replace('"greedy"', '"ma_sd4"'),
        "algorithms",
        ["ma_sd4", "ma_sd3", "lawnmower"],
    ),
    (
        "gym learner",
        TINY.replace('"greedy"', '"td3"'),
        "algorithms",
        ["td3", "allowed"],
    ),
    (
        "unknown axis",
        TINY.replace("detection_accuracy = [0.3, 0.6]", "altitude = [50]"),
        "grid",
        ["altitude", "detection_accuracy", "pairs", "jammer_power_w", "softmax_beta"],
    ),
    (  # a valid setting that is not an axis: it was "unknown axis 'mission_time_s'"
        "scenario setting as an axis",
        TINY.replace("detection_accuracy = [0.3, 0.6]", "mission_time_s = [120.0, 240.0]"),
        "grid",
        ["'mission_time_s' is a scenario setting, not a grid axis", "[scenario]", "one spec"],
    ),
    (
        "learner setting as an axis",
        TINY.replace("detection_accuracy = [0.3, 0.6]", "batch_size = [16, 32]"),
        "grid",
        ["'batch_size' is a learner setting", "[learner]"],
    ),
    (  # a key written below [grid]: it was "grid.algorithms.0: Input should be a number"
        "top-level key below [grid]",
        TINY.replace('algorithms = ["ma_sd3", "greedy"]\n', "").replace(
            "[scales.smoke]", 'algorithms = ["greedy"]\n[scales.smoke]'
        ),
        "grid",
        ["unknown axis 'algorithms'", "key of the section above", "before [grid]"],
    ),
    (  # a scalar under a scale's grid: it was "Input should be a valid list, got 0.3"
        "misspelt axis with a scalar in a scale's grid",
        TINY + "[scales.smoke.grid]\ndetection_acuracy = 0.3\n",
        "scales.smoke.grid",
        ["unknown axis 'detection_acuracy'", "did you mean 'detection_accuracy'"],
    ),
    (
        "seeds below a scale's [grid]",
        TINY + "[scales.smoke.grid]\ndetection_accuracy = [0.3]\nseeds = 4\n",
        "scales.smoke.grid",
        ["unknown axis 'seeds'", "key of the section above"],
    ),
    (
        "accuracy out of range",
        TINY.replace("0.6]", "1.5]"),
        "grid.detection_accuracy",
        ["1.5", "(0, 1)"],
    ),
    ("pairs out of range", TINY.replace("pairs = 2", "pairs = 7"), "scenario.pairs", ["1..6"]),
    (
        "pairs not an integer",
        TINY.replace("detection_accuracy = [0.3, 0.6]", "pairs = [2, 2.5]").replace(
            "[scenario]\npairs = 2", "[scenario]"
        ),
        "grid.pairs",
        ["integer"],
    ),
    (
        "negative jammer",
        TINY.replace("pairs = 2", "jammer_power_w = -0.1"),
        "scenario.jammer_power_w",
        [">= 0"],
    ),
    (
        "unknown scenario field",
        TINY.replace("pairs = 2", "colour = 2"),
        "scenario.colour",
        ["unknown"],
    ),
    (
        "axis also fixed",
        TINY.replace("pairs = 2", "detection_accuracy = 0.5"),
        "scenario.detection_accuracy",
        ["grid axis"],
    ),
    (
        "bad beta",
        TINY.replace('["ma_sd3", "greedy"]', '["ma_sd3"]').replace(
            "detection_accuracy = [0.3, 0.6]", "softmax_beta = [0.0, 1.0]"
        ),
        "grid.softmax_beta",
        ["0.0", "greater than 0"],
    ),
    (
        "beta with a non-SD3 algorithm",
        TINY.replace('"greedy"', '"ma_td3"').replace(
            "detection_accuracy = [0.3, 0.6]", "softmax_beta = [0.1, 1.0]"
        ),
        "algorithms",
        ["SD3", "ma_td3"],
    ),
    ("duplicate seed", TINY.replace("seeds = 2", "seeds = [1, 1]"), "seeds", ["twice"]),
    ("zero seeds", TINY.replace("seeds = 2", "seeds = 0"), "seeds", ["1..2147483648", "got 0"]),
    (
        "seed above the largest",
        TINY.replace("seeds = 2", "seeds = [0, 99999999999]"),
        "seeds",
        ["0..2147483647"],
    ),
    (
        "grid far too large to simulate",
        TINY.replace("pairs = 2", "pairs = 2\ncells_per_side = 100000"),
        "scenario.cells_per_side",
        ["2..100"],
    ),
    ("bool seeds", TINY.replace("seeds = 2", "seeds = true"), "seeds", ["integer"]),
    ("no seeds", TINY.replace("seeds = 2\n", ""), "scales.smoke.seeds", ["no seeds"]),
    ("unknown scale", TINY + "[scales.huge]\n", "scales.huge", ["smoke", "quick", "paper"]),
    (
        "scale axis not in the grid",
        TINY + "grid.pairs = [1, 2]\n",
        "scales.smoke.grid.pairs",
        ["not an axis", "detection_accuracy"],
    ),
    (
        "scale value out of range",
        TINY + "grid.detection_accuracy = [0.0]\n",
        "scales.smoke.grid.detection_accuracy",
        ["(0, 1)"],
    ),
    ("unknown run key", TINY + "run.episodes = 3\n", "scales.smoke.run.episodes", ["budget"]),
    ("zero budget", TINY + "run.budget = 0\n", "scales.smoke.run.budget", ["1..1,000,000,000"]),
    (
        "budget above RunConfig's bound",  # was only caught building cells, with no file key
        TINY + "run.budget = 99999999999\n",
        "scales.smoke.run.budget",
        ["1..1,000,000,000", "99999999999"],
    ),
    (
        "env-step floor without a learner",
        TINY.replace('["ma_sd3", "greedy"]', '["greedy"]') + "run.min_env_steps = 50\n",
        "scales.smoke.run.min_env_steps",
        ["learners only"],
    ),
    # scenario values exactly as typed: pydantic read `true` as K = 1, "2" and 2.0 as 2
    (
        "pairs a switch",
        TINY.replace("pairs = 2", "pairs = true"),
        "scenario.pairs",
        ["integer", "true"],
    ),
    (
        "pairs a string",
        TINY.replace("pairs = 2", 'pairs = "2"'),
        "scenario.pairs",
        ["integer", '"2"'],
    ),
    (
        "pairs a float",
        TINY.replace("pairs = 2", "pairs = 2.0"),
        "scenario.pairs",
        ["integer", "2.0"],
    ),
    (
        "switch given a number",
        TINY.replace("pairs = 2", "observe_interference = 1"),
        "scenario.observe_interference",
        ["true or false"],
    ),
    ("tuned not a switch", 'tuned = "yes"\n' + TINY, "tuned", ["boolean"]),
    ("unknown preset", 'preset = "fancy"\n' + TINY, "preset", ["paper", "extended"]),
    (
        "missing algorithms",
        TINY.replace('algorithms = ["ma_sd3", "greedy"]\n', ""),
        "algorithms",
        ["missing"],
    ),
    (
        "empty grid values",
        TINY.replace("[0.3, 0.6]", "[]"),
        "grid.detection_accuracy",
        ["at least one"],
    ),
    ("no scales", TINY.replace("[scales.smoke]\n", ""), "scales", ["missing"]),
]


@pytest.mark.parametrize(("what", "text", "key", "words"), BAD_SPECS, ids=[b[0] for b in BAD_SPECS])
def test_bad_spec_names_file_key_and_allowed_values(tmp_path, what, text, key, words):
    path = _write(tmp_path, text)
    with pytest.raises(UserInputError) as info:
        load_spec(path)
    field = info.value.field
    assert field.startswith(str(path)), field
    assert field == (f"{path}:{key}" if key else str(path))
    message = str(info.value)
    assert "\n" not in message.strip() or what == "malformed"
    for word in words:
        assert word in message, (word, message)


def test_tuned_without_a_tuned_file_names_the_spec_key(tmp_path, monkeypatch):
    """No tuned settings at the scale run: the error names the spec's ``tuned`` key, like
    every other spec error (it used to say only ``tuned``)."""
    monkeypatch.setenv("UAVSEARCH_TUNED_DIR", str(tmp_path / "none"))
    path = _write(tmp_path, 'recipe = "v3"\ntuned = true\n' + TINY.replace('"ma_sd3", ', ""))
    spec = load_spec(path)
    assert spec.cells("smoke")  # greedy has no learner: nothing to tune
    path = _write(tmp_path, 'recipe = "v3"\ntuned = true\n' + TINY)
    with pytest.raises(UserInputError) as info:
        load_spec(path).cells("smoke")
    assert info.value.field == f"{path}:tuned"
    assert "no tuned settings for scale 'smoke'" in info.value.message


def test_missing_file_and_unknown_scale(tmp_path):
    with pytest.raises(UserInputError, match="no such spec file"):
        load_spec(tmp_path / "nope.toml")
    spec = load_spec(_write(tmp_path, TINY, "tiny.toml"))
    with pytest.raises(UserInputError) as info:
        spec.cells("quick")
    assert info.value.field == "scale" and "smoke" in info.value.message


def test_axes_are_the_documented_four():
    assert AXES == ("detection_accuracy", "pairs", "jammer_power_w", "softmax_beta")
    assert not math.isnan(_spec("jammer").cells("smoke")[0].scenario.jammer_power_w)


# ----------------------------------------------------------------------------- huge grids


def _huge_text(values: int) -> str:
    accuracies = ", ".join(f"{0.05 + 0.9 * i / values:.6f}" for i in range(values))
    powers = ", ".join(f"{0.01 * (i + 1):g}" for i in range(values))
    return f"""
name = "huge"
algorithms = ["ma_sd3", "ma_td3", "greedy"]
seeds = 10
[scenario]
pairs = 2
[grid]
detection_accuracy = [{accuracies}]
jammer_power_w = [{powers}]
softmax_beta = [1.0, 2.0]
[scales.smoke]
algorithms = ["ma_sd3"]
"""


def test_cell_count_comes_from_the_axes_and_matches_cells(tmp_path):
    spec = load_spec(_write(tmp_path, TINY + "[scales.quick]\nseeds = 3\n", "t.toml"))
    assert spec.cell_count("smoke") == len(spec.cells("smoke")) == 2 * 2 * 2
    assert spec.cell_count("quick") == len(spec.cells("quick")) == 2 * 2 * 3
    for name in SPEC_NAMES:
        for scale in ("smoke", "quick"):
            assert _spec(name).cell_count(scale) == len(_spec(name).cells(scale)), (name, scale)


def test_a_huge_grid_is_counted_and_refused_without_building_it(tmp_path):
    """18 million cells: the count comes from the axes, the refusal names the option; loading
    and refusing use little memory (before: 3.9 GB and minutes before the first line)."""
    path = _write(tmp_path, _huge_text(950), "huge.toml")
    tracemalloc.start()
    try:
        spec = load_spec(path)
        assert spec.cell_count("smoke") == 950 * 950 * 2 * 10  # 18,050,000
        with pytest.raises(UserInputError) as info:
            spec.cells("smoke")
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 50 * 2**20, f"peak {peak / 2**20:.0f} MiB"
    assert info.value.field == "max_cells"
    assert "18,050,000 cells" in info.value.message and "--max-cells 18050000" in info.value.message
    assert f"{MAX_CELLS:,}" in info.value.message


def test_max_cells_raises_or_lowers_the_limit(tmp_path):
    spec = load_spec(_write(tmp_path, TINY, "t.toml"))
    with pytest.raises(UserInputError, match="8 cells at scale smoke, above the limit of 7"):
        spec.cells("smoke", max_cells=7)
    assert len(spec.cells("smoke", max_cells=8)) == 8
    big = load_spec(_write(tmp_path, _huge_text(80), "big.toml"))
    assert big.cell_count("smoke") == 80 * 80 * 2 * 10 > MAX_CELLS
    with pytest.raises(UserInputError, match="max_cells"):
        big.cells("smoke")
    assert big.check_size("smoke", max_cells=None) == 128_000


def test_a_spec_can_name_the_learning_recipe(tmp_path):
    plain = load_spec(_write(tmp_path, TINY, "plain.toml"))
    recipe = load_spec(_write(tmp_path, 'recipe = "v1"\n' + TINY, "recipe.toml"))
    assert plain.recipe is None and recipe.recipe == "v1"
    assert plain.spec_hash() != recipe.spec_hash()
    by_algo = {
        a: [c for c in recipe.cells("smoke") if c.algorithm == a] for a in ("ma_sd3", "greedy")
    }
    assert all(c.learner.codec == "unbiased" for c in by_algo["ma_sd3"])
    assert all(c.learner is None for c in by_algo["greedy"])
    plain_ids = {c.cell_id() for c in plain.cells("smoke")}
    # baselines are the same cells; learners are new ones
    assert {c.cell_id() for c in by_algo["greedy"]} <= plain_ids
    assert not {c.cell_id() for c in by_algo["ma_sd3"]} & plain_ids
    with pytest.raises(UserInputError, match="recipe"):
        load_spec(_write(tmp_path, 'recipe = "v9"\n' + TINY, "bad_recipe.toml"))


def test_the_shipped_recipe_spec_runs_the_recipe_on_reporting_seeds():
    spec = _spec("recipe_default")
    cells = spec.cells("quick")
    learners = [c for c in cells if c.learner is not None]
    assert learners and all(c.learner.codec == "unbiased" for c in learners)
    assert {c.seed for c in cells} == {0, 1, 2, 3, 4}  # reporting seeds, disjoint from tuning
    # its baseline cells of seeds 0-2 are the convergence figure's: computed once, shared
    shared = {c.cell_id() for c in cells if c.learner is None and c.seed < 3}
    assert shared and shared <= _ids(_spec("convergence").cells("quick"))


# ----------------------------------------------------------------------------- recipe folder

RECIPE_FOLDER = SWEEPS / "recipe_v3_tuned"


@pytest.mark.parametrize("name", SPEC_NAMES)
def test_the_recipe_folder_holds_every_figure_spec_with_the_tuned_recipe(name):
    """`reproduce all --sweeps sweeps/recipe_v3_tuned` needs every spec of the figures, each
    with recipe v3 + the tuned settings and 5 quick seeds; its grids are the paper specs'."""
    spec = load_spec(RECIPE_FOLDER / f"{name}.toml")
    paper = _spec(name)
    assert spec.name == name and spec.recipe == "v3" and spec.tuned
    assert len(spec.seeds_for("quick")) == 5
    assert spec.grid_for("quick") == paper.grid_for("quick")
    cells = spec.cells("quick")
    for c in cells:
        if c.learner is not None:
            for field, value in tuned_settings("quick", c.algorithm, "v3").items():
                assert getattr(c.learner, field) == value, (c.algorithm, field)
    # the baselines' cells are the paper specs' (a baseline has no recipe): computed once
    baselines = {c.cell_id() for c in cells if c.learner is None and c.seed < 3}
    assert baselines <= _ids(paper.cells("quick"))
    with pytest.raises(UserInputError, match="no tuned settings for scale 'paper'"):
        spec.cells("paper")  # until `uavsearch tune --scale paper` has run


def test_the_recipe_folder_convergence_cells_are_the_tuned_comparison():
    folder = load_spec(RECIPE_FOLDER / "convergence.toml").cells("quick")
    comparison = load_spec(SWEEPS / "recipe_v3_tuned.toml").cells("quick")
    assert _ids(comparison) <= _ids(folder)
    assert {c.algorithm for c in folder if c.cell_id() not in _ids(comparison)} == {"random"}


LEARNER_SPEC = """
name = "ls"
algorithms = ["ma_sd3", "ma_td3", "greedy"]
seeds = 1
[learner]
{learner}
[grid]
detection_accuracy = [0.4, 0.8]
[scales.smoke]
"""


def test_a_learner_section_sets_each_learner_that_uses_it(tmp_path):
    from uavsearch.train import RunConfig

    path = tmp_path / "ls.toml"
    path.write_text(LEARNER_SPEC.format(learner="batch_size = 8\nsoftmax_samples = 5"))
    spec = load_spec(path)
    by_algorithm = {c.algorithm: c for c in spec.cells("smoke")}
    assert by_algorithm["ma_sd3"].learner.batch_size == 8
    assert by_algorithm["ma_sd3"].learner.softmax_samples == 5
    td3 = by_algorithm["ma_td3"]  # TD3 reads no softmax_samples: its cell is as with batch only
    accuracy = td3.scenario.detection_accuracy
    assert td3 == RunConfig.from_scale(
        "ma_td3", "smoke", 0, batch_size=8, detection_accuracy=accuracy
    )
    assert by_algorithm["greedy"].learner is None
    plain = tmp_path / "plain.toml"  # without the section: the hash of a spec written before it
    plain.write_text(LEARNER_SPEC.replace("[learner]\n{learner}\n", ""))
    empty = tmp_path / "empty.toml"
    empty.write_text(LEARNER_SPEC.format(learner=""))
    assert load_spec(plain).spec_hash() == load_spec(empty).spec_hash() != spec.spec_hash()


@pytest.mark.parametrize(
    ("learner", "message"),
    [
        (
            "batch_sise = 8",
            r"learner.batch_sise: unknown learner setting; did you mean 'batch_size'",
        ),
        ("batch_size = -1", r"learner.batch_size: must be greater than or equal to 1, got -1"),
        ("codec = 'bogus'", r"learner.codec: must be 'landed', 'unbiased' or 'ranked'"),
        ("detection_accuracy = 0.5", r"learner.detection_accuracy: unknown learner setting"),
        ("batch_size = true", r"learner.batch_size: must be an integer, got true"),
        ("batch_size = 8.0", r"learner.batch_size: must be an integer, got 8.0"),
        ("importance_sampling = 1", r"learner.importance_sampling: must be true or false"),
    ],
)
def test_bad_learner_settings_name_the_key(tmp_path, learner, message):
    path = tmp_path / "ls.toml"
    path.write_text(LEARNER_SPEC.format(learner=learner))
    with pytest.raises(UserInputError, match=message):
        load_spec(path)


def test_a_learner_setting_no_listed_learner_uses_is_refused(tmp_path):
    path = tmp_path / "ls.toml"
    text = LEARNER_SPEC.format(learner="softmax_samples = 5").replace('"ma_sd3", ', "")
    path.write_text(text)
    with pytest.raises(UserInputError, match=r"learner.softmax_samples: no learner of this spec"):
        load_spec(path)
    path.write_text(LEARNER_SPEC.format(learner="softmax_beta = 2.0").replace(
        "detection_accuracy = [0.4, 0.8]", "softmax_beta = [1.0, 5.0]").replace(
        '"ma_td3", "greedy"', ""))  # fmt: skip
    with pytest.raises(UserInputError, match=r"learner.softmax_beta: is also a grid axis"):
        load_spec(path)


def test_a_learner_float_written_as_an_integer_keeps_the_spec_hash(tmp_path):
    """``gamma = 1`` and ``gamma = 1.0`` build the same cells: one spec hash."""
    hashes = []
    for text in ("gamma = 1", "gamma = 1.0"):
        path = tmp_path / f"{len(hashes)}.toml"
        path.write_text(LEARNER_SPEC.format(learner=text))
        spec = load_spec(path)
        hashes.append((spec.spec_hash(), [c.cell_id() for c in spec.cells("smoke")]))
    assert hashes[0] == hashes[1]
