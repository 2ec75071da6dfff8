"""Figures and their provenance manifests, from Parquet results and spec files only.

This is the only module that draws. Each figure selects the cells of its sweep spec at one scale
(by cell id from ``spec.cells(scale)``), averages the evaluation episodes per seed, and plots
the mean over seeds with a 95 % bootstrap interval over seeds (:mod:`uavsearch.stats`). Every
figure is written as PNG and PDF with a JSON manifest next to it; the same inputs give the same
bytes (fixed style, fixed bootstrap seed, no timestamps in the files).

Figures (``FIGURES``):
- ``convergence`` (paper Fig. 2): evaluation avg_uncertainty against training episodes done.
- ``accuracy`` (Fig. 3), ``pairs`` (Fig. 4), ``jammer`` (new): final evaluation avg_uncertainty
  against the sweep axis, with the baselines and the analytic lower bound.
- ``trajectory`` (new): 3D paths of the pairs and the jammer over the final uncertainty map of
  one evaluation episode, ``ma_sd3`` next to ``greedy`` (and ``greedy_local`` when the spec has it).

Shapes: per-seed tables have one row per (algorithm, x, seed); a plotted series holds lists of
length ``X`` (one entry per x value). Maps are ``[rows, cols]``; paths are ``[slots, 3]``.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import textwrap
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import matplotlib
import matplotlib.style
import numpy as np
import pandas as pd
from matplotlib.colors import LogNorm
from matplotlib.figure import Figure
from matplotlib.ticker import FuncFormatter
from mpl_toolkits.mplot3d.axes3d import Axes3D

from uavsearch import provenance, results, stats
from uavsearch.atomic import write_files
from uavsearch.errors import OVERWRITE_HINT, ResultsError, UserInputError

FIGURES = ("convergence", "accuracy", "pairs", "jammer", "beta", "trajectory")
SWEEP_FIGURES = ("accuracy", "pairs", "jammer", "beta")
#: the scenario sweep axes (episode-row columns); a figure holds the others fixed
SCENARIO_AXES = ("detection_accuracy", "pairs", "jammer_power_w")
#: figure -> the sweep axis on its x (episode-row column)
SWEEP_AXES = {
    "accuracy": "detection_accuracy",
    "pairs": "pairs",
    "jammer": "jammer_power_w",
    "beta": "softmax_beta",
}
#: figure -> the spec it reads by default (``sweeps/<name>.toml``)
DEFAULT_SPECS = {
    "convergence": "convergence",
    "accuracy": "accuracy",
    "pairs": "pairs",
    "jammer": "jammer",
    "beta": "beta",
    "trajectory": "convergence",
}
AXIS_LABELS = {
    "detection_accuracy": "target detection accuracy ρ",
    "pairs": "number of UAV-GV pairs K",
    "jammer_power_w": "jammer power P_J (W)",
    "softmax_beta": "MA-SD3 softmax inverse temperature β",
}
LEARNER_ORDER = ("ma_sd3", "ma_td3", "ma_ddpg", "sd3_joint", "ma_sd3_tp")
BASELINE_ORDER = ("greedy", "greedy_local", "lawnmower", "random")
LABELS = {
    "ma_sd3": "MA-SD3",
    "ma_td3": "MA-TD3",
    "ma_ddpg": "MA-DDPG",
    "sd3_joint": "SD3",
    "ma_sd3_tp": "MA-SD3-TP",
    "greedy": "greedy",
    "greedy_local": "greedy-local",
    "lawnmower": "lawnmower",
    "random": "random",
}
COLORS = {
    "ma_sd3": "#d62728",
    "ma_td3": "#1f77b4",
    "ma_ddpg": "#2ca02c",
    "sd3_joint": "#9467bd",
    "ma_sd3_tp": "#ff7f0e",
    "greedy": "#555555",
    "greedy_local": "#17becf",
    "lawnmower": "#8c564b",
    "random": "#bcbd22",
}
METRIC_TEXT = (
    "avg_uncertainty = mean over the 10×10 cells of the uncertainty u at episode end "
    "(lower is better)"
)
MANIFEST_PACKAGES = (
    "numpy",
    "pandas",
    "torch",
    "matplotlib",
    "scipy",
    "pyarrow",
    "ray",
    "uavsearch",
)
FEW_SEEDS_MARK = "†"
ALPHA = 0.05  # significance level of the paired tests (after Holm)
_STYLE = {
    "figure.dpi": 100,
    "savefig.dpi": 150,
    "font.family": "DejaVu Sans",
    "font.size": 9,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "legend.fontsize": 7,
    "svg.hashsalt": "uavsearch",
    "pdf.compression": 6,
}


@dataclass
class FigureInputs:
    """The selected episode rows of one figure plus what the manifest needs to trace them."""

    results_dir: Path
    scale: str
    spec_path: Path | None
    episodes: pd.DataFrame
    cells: list[dict[str, Any]]
    missing: list[dict[str, Any]] = field(default_factory=list)
    #: the spec cells' scenarios by sweep point (:func:`scenarios_by_point`): the bounds' model
    scenarios: dict[tuple[int, float, float], Any] = field(default_factory=dict)


@dataclass
class RenderedFigure:
    """Paths of the written files and the plotted data (also in the manifest under "data")."""

    name: str
    png: Path
    pdf: Path
    manifest: Path
    data: dict[str, Any]


# ----------------------------------------------------------------------------- selection


#: The folder above the package: the checkout when installed editable from one.
PACKAGE_CHECKOUT = Path(__file__).resolve().parents[1]


def default_spec_path(figure: str) -> Path:
    """``sweeps/<spec>.toml`` for a figure: in the working directory, else in the checkout."""
    check_figure(figure)
    name = f"{DEFAULT_SPECS[figure]}.toml"
    here = Path("sweeps") / name
    if here.is_file():
        return here
    checkout = PACKAGE_CHECKOUT / "sweeps" / name
    return checkout if checkout.is_file() else here


def default_project_root() -> Path:
    """Where ``reproduce``'s default ``results/`` and ``figures/`` live: the working directory
    when it holds a ``sweeps/`` folder (a project of its own), else the checkout the package sits
    in (where :func:`default_spec_path` finds the specs), else the working directory. So a run
    from another folder finds the checkout's committed results instead of retraining them."""
    if Path("sweeps").is_dir():
        return Path(".")
    return PACKAGE_CHECKOUT if (PACKAGE_CHECKOUT / "sweeps").is_dir() else Path(".")


def check_figure(figure: str) -> None:
    if figure not in FIGURES:
        raise UserInputError(
            "figure", f"unknown figure {figure!r}; choose one of {', '.join(FIGURES)}"
        )


def check_results_folder(root: Path) -> None:
    """:class:`ResultsError` unless ``root`` is a folder (a file, or nothing, at that path)."""
    if root.is_dir():
        return
    if root.exists():
        raise ResultsError("results", f"{root} is a file, not a results folder")
    raise ResultsError("results", f"{root} is not a results folder (no such directory)")


def load_spec_cells(spec_path: Path, scale: str) -> list[Any]:
    """The RunConfig cells of a spec at ``scale`` (``uavsearch.spec``; validates both)."""
    from uavsearch.spec import load_spec

    if not Path(spec_path).is_file():
        raise UserInputError("spec", f"{spec_path} not found; pass --spec sweeps/<name>.toml")
    return list(load_spec(spec_path).cells(scale))


def _describe_cell(cell: Any) -> dict[str, Any]:
    """Identity of an expected cell (a RunConfig) for messages and manifests."""
    scenario = getattr(cell, "scenario", None)
    out: dict[str, Any] = {
        "cell_id": cell.cell_id(),
        "algorithm": getattr(cell, "algorithm", "?"),
        "seed": getattr(cell, "seed", None),
    }
    for axis in SCENARIO_AXES:
        if scenario is not None and hasattr(scenario, axis):
            out[axis] = getattr(scenario, axis)
    return out


def _identity(cell: Mapping[str, Any]) -> tuple[Any, ...]:
    """(algorithm, seed, *scenario axes) of a described cell: what stays when only learner
    settings change."""
    return (cell["algorithm"], cell["seed"], *(cell.get(k) for k in SCENARIO_AXES))


def _folder_identities(root: Path) -> set[tuple[Any, ...]]:
    """:func:`_identity` of every finished cell of a results folder, from its parts' metadata."""
    table = results.cells(root, strict=False)
    columns = [f"scenario.{k}" for k in SCENARIO_AXES]
    if table.empty or any(c not in table for c in columns):
        return set()
    return {
        (row["algorithm"], int(row["seed"]), *(row[c] for c in columns))
        for row in table.to_dict("records")
    }


def _other_settings(
    missing: Sequence[Mapping[str, Any]],
    folder_identities: Callable[[], set[tuple[Any, ...]]] | None,
) -> str:
    """The part of a missing-cells message that says how many of them the folder holds under
    other learner settings ("" if none or unknown)."""
    identities = folder_identities() if folder_identities is not None else set()
    twins = sum(_identity(m) in identities for m in missing)
    if not twins:
        return ""
    return (
        f"; {twins} of them are here with other learner settings (the same learner, seed and "
        "scenario: was the tuned file, the recipe or a setting changed after they were "
        "trained? a sweep would train them anew beside the old ones)"
    )


def select_cells(
    episodes: pd.DataFrame,
    expected: Sequence[Any],
    where: str,
    allow_missing: bool = False,
    folder_cells: int | None = None,
    damaged: Mapping[str, str] | None = None,
    folder_identities: Callable[[], set[tuple[Any, ...]]] | None = None,
) -> tuple[pd.DataFrame, list[dict[str, Any]]]:
    """Rows of the expected cells; raise if none match, or (unless allowed) some are missing.

    ``expected``: RunConfig-like objects with ``cell_id()``; ``where`` names the results folder,
    spec and scale in messages; ``folder_cells``: how many cells the folder holds in all (for
    the message when none match); ``damaged``: cell id -> why its part is damaged (its rows
    must not be in ``episodes``: such a cell is missing, with the reason);
    ``folder_identities``: (algorithm, seed, *scenario axes) of every cell the folder holds,
    read only to explain missing cells that the folder holds under other learner settings
    (a changed tuned file or recipe). Returns the rows and the descriptions of missing cells.
    """
    damaged = damaged or {}
    if not expected:
        raise UserInputError("spec", f"{where}: the spec defines no cells at this scale")
    wanted = {cell.cell_id(): cell for cell in expected}
    present = set(episodes["cell_id"].unique()) if len(episodes) else set()
    matched = present & set(wanted)
    broken = [c for c in wanted if c in damaged]
    why = (
        f"; {len(broken)} of them have a damaged part ({damaged[broken[0]]}), which the sweep "
        "moves aside and recomputes"
        if broken
        else ""
    )
    if not matched:
        held = len(present) if folder_cells is None else folder_cells
        other = _other_settings([_describe_cell(c) for c in wanted.values()], folder_identities)
        raise ResultsError(
            "results",
            f"{where}: none of the spec's {len(wanted)} cells are in this folder "
            f"(it holds {held} other cells: another spec or scale?){why}{other}; "
            "run `uavsearch sweep` for this spec first",
        )
    missing = sorted(
        (
            {**_describe_cell(wanted[c]), **({"damaged": damaged[c]} if c in damaged else {})}
            for c in set(wanted) - matched
        ),
        key=lambda m: (
            m["algorithm"],
            *(m.get(k, 0) for k in SCENARIO_AXES),
            -1 if m["seed"] is None else m["seed"],
            m["cell_id"],
        ),
    )
    if missing and not allow_missing:
        shown = ", ".join(
            f"{m['algorithm']} seed {m['seed']}"
            + "".join(f" {k}={m[k]}" for k in SCENARIO_AXES if k in m)
            for m in missing[:5]
        )
        more = f" and {len(missing) - 5} more" if len(missing) > 5 else ""
        raise ResultsError(
            "results",
            f"{where}: {len(missing)} of {len(wanted)} cells have no results ({shown}{more})"
            f"{why}{_other_settings(missing, folder_identities)}; finish the sweep (it resumes) "
            "or pass --allow-missing",
        )
    rows = episodes[episodes["cell_id"].isin(matched)].reset_index(drop=True)
    return rows, missing


def load_inputs(
    results_dir: str | Path,
    spec_path: str | Path,
    scale: str,
    allow_missing: bool = False,
    figure: str | None = None,
) -> FigureInputs:
    """Validate the folder, spec and scale; load and select the spec's cells. ``figure``: a
    sweep figure's spec must vary that figure's axis."""
    root = Path(results_dir)
    check_results_folder(root)
    cells = load_spec_cells(Path(spec_path), scale)
    if figure in SWEEP_AXES:
        _check_spec_axis(figure, cells, Path(spec_path), scale)
    scan = results.scan(root)
    if not scan.finished and not scan.damaged:
        raise ResultsError(
            "results",
            f"{root} is empty: no algorithm=<name>/part-<cell_id>.parquet parts; "
            "run `uavsearch sweep` or `uavsearch reproduce` first",
        )
    where = f"{root} (spec {Path(spec_path).name}, scale {scale})"
    # only cells whose parts check complete (a damaged part is missing, as the sweep sees it)
    wanted_ids = [c.cell_id() for c in cells if c.cell_id() in scan.finished]
    try:
        episodes = results.load(root, include=wanted_ids)
    except ResultsError as exc:
        if "none of the included cells" in str(exc):
            episodes = pd.DataFrame({"cell_id": pd.Series([], dtype=str)})
        else:
            raise
    rows, missing = select_cells(
        episodes,
        cells,
        where,
        allow_missing,
        len(scan.finished),
        scan.damaged,
        folder_identities=lambda: _folder_identities(root),
    )
    return FigureInputs(
        root, scale, Path(spec_path), rows, _cell_table(rows), missing, scenarios_by_point(cells)
    )


def _spec_file(spec: Any) -> Path:
    """A spec argument as its file: a path, a figure name, or a loaded ``SweepSpec`` (its
    ``source`` file is read again: the results are traced to the file, so a spec built or
    changed in memory is not what is used; one not loaded from a file is refused)."""
    from uavsearch.spec import SweepSpec

    if not isinstance(spec, SweepSpec):
        return Path(spec)
    if not Path(spec.source).is_file():
        raise UserInputError(
            "spec",
            f"a SweepSpec not loaded from a file ({spec.source}); give its .toml path "
            "(results are traced to the spec file's hash)",
        )
    return Path(spec.source)


def scenarios_by_point(cells: Sequence[Any]) -> dict[tuple[int, float, float], Any]:
    """(pairs, detection_accuracy, jammer_power_w) -> the ScenarioConfig of the spec's cells
    there (one per point: a spec fixes every other field), so a bound is computed for the
    scenario the cells ran, also one with fields outside the sweep axes (preset ``custom``)."""
    from uavsearch.config import ScenarioConfig

    out: dict[tuple[int, float, float], Any] = {}
    for cell in cells:
        sc = cell.scenario
        if isinstance(sc, ScenarioConfig):  # gym tasks have none
            out.setdefault(_point_key(sc.pairs, sc.detection_accuracy, sc.jammer_power_w), sc)
    return out


def _point_key(
    pairs: Any, detection_accuracy: Any, jammer_power_w: Any
) -> tuple[int, float, float]:
    return int(pairs), float(detection_accuracy), float(jammer_power_w)


def _check_spec_axis(figure: str, cells: Sequence[Any], spec_path: Path, scale: str) -> None:
    """A sweep figure of a spec whose cells hold one value of its axis would draw one point
    and a caption from another figure's grid (``figure accuracy --spec sweeps/pairs.toml``)."""
    axis = SWEEP_AXES[figure]
    values = set()
    for cell in cells:
        if axis == "softmax_beta":
            if cell.learner is not None:
                values.add(float(cell.learner.softmax_beta))
        elif cell.scenario is not None:
            values.add(getattr(cell.scenario, axis))
    if len(values) < 2:
        shown = ", ".join(f"{v:g}" for v in sorted(values)) or "none"
        raise UserInputError(
            "spec",
            f"the {figure} figure plots {axis}, but the cells of {spec_path.name} at scale "
            f"{scale} hold one value of it ({shown}); give that sweep's spec "
            f"(e.g. sweeps/{DEFAULT_SPECS[figure]}.toml)",
        )


def _cell_table(rows: pd.DataFrame) -> list[dict[str, Any]]:
    """One entry per used cell: id, algorithm, seed and sweep-axis values."""
    cols = ["cell_id", "algorithm", "seed", *SCENARIO_AXES, "softmax_beta"]
    first = rows[cols].drop_duplicates("cell_id").sort_values(["algorithm", "seed", "cell_id"])
    return [
        {
            "cell_id": r.cell_id,
            "algorithm": r.algorithm,
            "seed": int(r.seed),
            "detection_accuracy": float(r.detection_accuracy),
            "pairs": int(r.pairs),
            "jammer_power_w": float(r.jammer_power_w),
            "softmax_beta": float(r.softmax_beta),
        }
        for r in first.itertuples()
    ]


def final_eval_rows(episodes: pd.DataFrame) -> pd.DataFrame:
    """Evaluation rows at each cell's last evaluation point (the end of training)."""
    evals = episodes[episodes["phase"] == "eval"]
    no_eval = sorted(set(episodes["cell_id"]) - set(evals["cell_id"]))
    if no_eval:
        raise ResultsError(
            "results", f"cell(s) {', '.join(no_eval[:5])} have no evaluation episodes"
        )
    last = evals.groupby("cell_id")["train_episodes_done"].transform("max")
    return evals[evals["train_episodes_done"] == last].reset_index(drop=True)


#: columns of :func:`final_evaluation`, one row per (cell, seed)
FINAL_EVALUATION_COLUMNS = (
    "cell_id",
    "algorithm",
    "seed",
    *SCENARIO_AXES,
    "softmax_beta",
    "train_episodes_done",
    "episodes",
    "avg_uncertainty",
    "episode_return",
)


def final_evaluation(
    results_dir: str | Path,
    spec: str | Path | Any,
    scale: str = "quick",
    allow_missing: bool = False,
) -> pd.DataFrame:
    """The final evaluation of one spec's (one figure's) cells, tidy: one row per (cell, seed).

    ``spec``: a spec file (``sweeps/accuracy.toml``) or a figure name (``"accuracy"``, its
    default spec). Only the cells of that spec at ``scale`` are used, so cells of other pair
    counts, jammer powers or betas in a shared results folder never mix in. Each row holds the
    per-seed mean of the cell's evaluation episodes at its last evaluation point (the number
    every figure and the claims plot), ``episodes`` how many were averaged. Columns:
    :data:`FINAL_EVALUATION_COLUMNS`. Bad input raises :class:`UserInputError`.
    """
    spec_path = _spec_file(spec)
    if spec_path.suffix != ".toml" and str(spec) in FIGURES:
        spec_path = default_spec_path(str(spec))
    inputs = load_inputs(results_dir, spec_path, scale, allow_missing)
    final = final_eval_rows(inputs.episodes)
    keys = ["cell_id", "algorithm", "seed", *SCENARIO_AXES, "softmax_beta", "train_episodes_done"]
    table = (
        final.groupby(keys, sort=True, dropna=False)
        .agg(
            episodes=("avg_uncertainty", "size"),
            avg_uncertainty=("avg_uncertainty", "mean"),
            episode_return=("episode_return", "mean"),
        )
        .reset_index()
    )
    table["algorithm"] = table["algorithm"].astype(str)
    order = {a: i for i, a in enumerate(_ordered(table["algorithm"].unique()))}
    table = table.sort_values(
        ["algorithm", *SCENARIO_AXES, "softmax_beta", "seed"],
        key=lambda c: c.map(order) if c.name == "algorithm" else c,
    )
    return table[list(FINAL_EVALUATION_COLUMNS)].reset_index(drop=True)


def _ordered(algorithms: Sequence[str]) -> list[str]:
    known = [a for a in (*LEARNER_ORDER, *BASELINE_ORDER) if a in set(algorithms)]
    return known + sorted(set(algorithms) - set(known))


def _is_baseline(algorithm: str) -> bool:
    return algorithm in BASELINE_ORDER


def _single_value(rows: pd.DataFrame, column: str, figure: str) -> float:
    values = sorted(rows[column].unique())
    if len(values) != 1:
        raise ResultsError(
            "spec",
            f"the {figure} figure needs one {column} across its cells, found "
            + ", ".join(f"{v:g}" if isinstance(v, float | int) else str(v) for v in values),
        )
    return values[0]


# ----------------------------------------------------------------------------- data


def _bound(pairs: int, detection_accuracy: float) -> float:
    from uavsearch.baselines import uncertainty_lower_bound

    return float(uncertainty_lower_bound(int(pairs), float(detection_accuracy)))


TIGHT_BOUND_TEXT = (
    "tight bound (baselines.tight_lower_bound): every slot lasts at least the shortest slot the "
    "model allows (one straight cell move plus the least device delay, with unjammed ideal "
    "channels and the best offloading split), so at most T / t_min slots fit in the mission; "
    "assumes the paper's search model (A1-A5) and the cells' other scenario parameters"
)


def _tight_bound(
    point: dict[str, Any],
    preset: str,
    scenarios: dict[tuple[int, float, float], Any] | None = None,
) -> float:
    """``baselines.tight_lower_bound`` at one sweep point: of the cells' own scenario there
    (``scenarios``, from the spec), else of ``preset`` with the point's axes; NaN (not drawn)
    for a ``custom`` scenario that ``scenarios`` does not hold."""
    from uavsearch.baselines import tight_lower_bound
    from uavsearch.config import PRESETS, ScenarioConfig

    key = _point_key(point["pairs"], point["detection_accuracy"], point["jammer_power_w"])
    scenario = (scenarios or {}).get(key)
    if scenario is None:
        if preset not in PRESETS:
            return math.nan
        scenario = ScenarioConfig.from_preset(
            preset, pairs=key[0], detection_accuracy=key[1], jammer_power_w=key[2]
        )
    return float(tight_lower_bound(scenario))


def _preset(rows: pd.DataFrame) -> str:
    presets = sorted(str(p) for p in rows["preset"].unique()) if "preset" in rows else []
    return presets[0] if len(presets) == 1 else "paper"


def _series(table: pd.DataFrame, x_column: str, algorithm: str) -> dict[str, Any]:
    part = table[table["algorithm"] == algorithm].sort_values(x_column)
    return {
        "algorithm": algorithm,
        "label": LABELS.get(algorithm, algorithm),
        "x": [_plain(v) for v in part[x_column]],
        "mean": [float(v) for v in part["mean"]],
        "ci_low": [float(v) for v in part["ci_low"]],
        "ci_high": [float(v) for v in part["ci_high"]],
        "n_seeds": [int(v) for v in part["n_seeds"]],
        "few_seeds": [bool(v) for v in part["few_seeds"]],
        "seeds": [list(v) for v in part["seeds"]],
        "identical_seeds": [bool(v) for v in part["identical_seeds"]],
    }


def _plain(v: Any) -> float | int:
    return int(v) if isinstance(v, (int, np.integer)) else float(v)


def sweep_data(
    episodes: pd.DataFrame,
    figure: str,
    scenarios: dict[tuple[int, float, float], Any] | None = None,
) -> dict[str, Any]:
    """Plotted numbers of a sweep figure: one series per algorithm, the bound at each x
    (the tight bound of ``scenarios``' scenario there, :func:`_tight_bound`)."""
    axis = SWEEP_AXES[figure]
    final = final_eval_rows(episodes)
    fixed = {c: _single_value(final, c, figure) for c in SCENARIO_AXES if c != axis}
    per_seed = stats.seed_means(final, by=["algorithm", axis])
    table = stats.summarize(per_seed, by=["algorithm", axis])
    xs = sorted(final[axis].unique())
    bound, tight = [], []
    preset = _preset(final)
    for x in xs:
        point = {**fixed, axis: x}
        bound.append(_bound(point["pairs"], point["detection_accuracy"]))
        tight.append(_tight_bound(point, preset, scenarios))
    algorithms = _ordered(final["algorithm"].unique())
    eval_episodes = per_seed.groupby("algorithm")["episodes"].max().to_dict()
    return {
        "figure": figure,
        "x_axis": axis,
        "fixed": {k: _plain(v) for k, v in fixed.items()},
        "x": [_plain(x) for x in xs],
        "series": [_series(table, axis, a) for a in algorithms],
        "bound": {"x": [_plain(x) for x in xs], "value": bound},
        "tight_bound": {"x": [_plain(x) for x in xs], "value": tight, "assumes": TIGHT_BOUND_TEXT},
        "train_episodes_done": sorted({int(v) for v in final["train_episodes_done"]}),
        "eval_episodes_per_seed": {a: int(n) for a, n in sorted(eval_episodes.items())},
        "comparisons": comparisons(per_seed, axis, algorithms),
    }


def comparisons(
    per_seed: pd.DataFrame, axis: str, algorithms: Sequence[str], treatment: str = "ma_sd3"
) -> list[dict[str, Any]]:
    """MA-SD3 against every other algorithm along ``axis`` (paired over seeds, Holm over x)."""
    if treatment not in algorithms:
        return []
    out = []
    for other in algorithms:
        if other == treatment:
            continue
        rows = stats.compare_along_axis(per_seed, axis, treatment, other)
        significant = [r for r in rows if not math.isnan(r.holm_p) and r.holm_p < ALPHA]
        out.append(
            {
                "baseline": other,
                "label": LABELS.get(other, other),
                "n_values": len(rows),
                "lower_at": sum(r.reduction.estimate > 0 for r in rows),
                "significant_lower": sum(r.reduction.estimate > 0 for r in significant),
                "significant_worse": sum(r.reduction.estimate < 0 for r in significant),
                "rows": [
                    {
                        "x": r.x,
                        "seeds": r.seeds,
                        "reduction": r.reduction.estimate,
                        "reduction_ci": [r.reduction.low, r.reduction.high],
                        "t_p_value": r.test.t_p_value,
                        "holm_p": r.holm_p,
                        "wilcoxon_p_value": r.test.wilcoxon_p_value,
                        "p_improvement": r.p_improvement,
                    }
                    for r in rows
                ],
            }
        )
    return out


#: convergence x axes: training episodes (the paper's Fig. 2) or training env steps
CONVERGENCE_X = {"episodes": "train_episodes_done", "env-steps": "train_env_steps"}
#: the env-steps axis holds about this many points (a round step: 1, 2 or 5 x 10^k)
ENV_STEP_POINTS = 30


def env_step_grid(evals: pd.DataFrame) -> tuple[pd.DataFrame, int]:
    """Learner evaluation rows on a common grid of training env steps, and its step.

    Seeds evaluate at different env steps (every ``eval_every`` episodes, whose lengths differ),
    so each seed's value at grid point x is its latest evaluation at or before x, for every x up
    to the first grid point at or after its last evaluation (where its final evaluation shows):
    one row per (grid point, evaluation episode), column ``train_env_steps``.
    """
    points = evals.groupby(["algorithm", "seed", "train_episodes_done"], sort=True)
    steps = points["env_steps"].max().rename("at").reset_index()
    top = int(steps["at"].max()) if len(steps) else 0
    raw = max(top / ENV_STEP_POINTS, 1.0)
    scale = 10 ** math.floor(math.log10(raw))
    step = int(next(m * scale for m in (1, 2, 5, 10) if m * scale >= raw))
    frames = []
    for _, seed_points in steps.groupby(["algorithm", "seed"], sort=True):
        at = seed_points["at"].to_numpy()
        grid = np.arange(0, -(-int(at.max()) // step) * step + 1, step)  # to the first >= end
        latest = np.searchsorted(at, grid, side="right") - 1  # at is increasing per seed
        keep = latest >= 0
        frames.append(
            pd.DataFrame(
                {
                    "algorithm": seed_points["algorithm"].iloc[0],
                    "seed": seed_points["seed"].iloc[0],
                    "train_episodes_done": seed_points["train_episodes_done"].to_numpy()[
                        latest[keep]
                    ],
                    "train_env_steps": grid[keep],
                }
            )
        )
    columns = ["algorithm", "seed", "train_episodes_done", "train_env_steps"]
    grid_rows = pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(columns=columns)
    on = ["algorithm", "seed", "train_episodes_done"]
    return grid_rows.merge(evals, on=on, how="left"), step


def convergence_data(
    episodes: pd.DataFrame,
    x_axis: str = "episodes",
    scenarios: dict[tuple[int, float, float], Any] | None = None,
) -> dict[str, Any]:
    """Eval avg_uncertainty per evaluation point for learners; final values for baselines
    (``scenarios``: the cells' scenarios for the tight bound, :func:`_tight_bound`).

    ``x_axis``: ``episodes`` (training episodes completed, the paper's axis) or ``env-steps``
    (training env steps, :func:`env_step_grid`: for runs under a floor of env steps, whose
    learners train very different numbers of episodes).
    """
    if x_axis not in CONVERGENCE_X:
        raise UserInputError("x-axis", f"must be one of {', '.join(CONVERGENCE_X)}, got {x_axis!r}")
    x_column = CONVERGENCE_X[x_axis]
    evals = episodes[episodes["phase"] == "eval"]
    if evals.empty:
        raise ResultsError("results", "the convergence cells have no evaluation episodes")
    # one scenario: said before seed_means would name two cells of one seed
    fixed = {c: _single_value(episodes, c, "convergence") for c in SCENARIO_AXES}
    algorithms = _ordered(evals["algorithm"].unique())
    learners = [a for a in algorithms if not _is_baseline(a)]
    baselines = [a for a in algorithms if _is_baseline(a)]
    learner_evals = evals[evals["algorithm"].isin(learners)]
    # training episodes at each learner's runs' ends (they differ under a floor of env steps)
    ends = learner_evals.groupby(["algorithm", "seed"])["train_episodes_done"].max()
    last = ends.groupby("algorithm").agg(["min", "max"])
    step = None
    if x_axis == "env-steps":
        learner_evals, step = env_step_grid(learner_evals)
    per_point = stats.seed_means(learner_evals, by=["algorithm", x_column])
    table = stats.summarize(per_point, by=["algorithm", x_column])
    final = final_eval_rows(episodes)
    base_table = stats.summarize(
        stats.seed_means(final[final["algorithm"].isin(baselines)], by=["algorithm"]),
        by=["algorithm"],
    )
    baseline_refs = []
    for row in base_table.itertuples():
        baseline_refs.append(
            {
                "algorithm": row.algorithm,
                "label": LABELS.get(row.algorithm, row.algorithm),
                "mean": float(row.mean),
                "ci_low": float(row.ci_low),
                "ci_high": float(row.ci_high),
                "n_seeds": int(row.n_seeds),
                "few_seeds": bool(row.few_seeds),
                "seeds": list(row.seeds),
                "identical_seeds": bool(row.identical_seeds),
            }
        )
    eval_episodes = per_point.groupby("algorithm")["episodes"].max().to_dict()
    return {
        "figure": "convergence",
        # training episodes at each learner's runs' ends: one value unless a floor of env
        # steps (RunConfig.min_env_steps) ended its seeds at different episodes
        "final_episodes": {
            str(a): [int(r["min"]), int(r["max"])] for a, r in last.to_dict("index").items()
        },
        "env_step_grid": step,
        "x_axis": x_column,
        "fixed": {k: _plain(v) for k, v in fixed.items()},
        "series": [_series(table, x_column, a) for a in learners],
        "baselines": baseline_refs,
        "bound": {"value": _bound(int(fixed["pairs"]), float(fixed["detection_accuracy"]))},
        "tight_bound": {
            "value": _tight_bound(fixed, _preset(episodes), scenarios),
            "assumes": TIGHT_BOUND_TEXT,
        },
        "eval_episodes_per_seed": {a: int(n) for a, n in sorted(eval_episodes.items())},
    }


def trajectory_data(
    trajectories: pd.DataFrame,
    maps: pd.DataFrame,
    cells: Sequence[dict[str, Any]],
    algorithms: Sequence[str] = ("ma_sd3", "greedy"),
    seed: int | None = None,
) -> dict[str, Any]:
    """Paths and final map of one evaluation episode per algorithm (lowest common seed), all
    at the one grid point of ``cells`` (a spec that crosses an axis is refused: its panels
    would show different scenarios side by side)."""
    drawn = [c for c in cells if c["algorithm"] in algorithms]
    for axis in (*SCENARIO_AXES, "softmax_beta"):
        values = sorted({c[axis] for c in drawn if axis in c and c[axis] == c[axis]})  # not NaN
        if len(values) > 1:
            raise ResultsError(
                "spec",
                f"the trajectory figure draws one grid point, but its cells cross {axis} ("
                + ", ".join(f"{v:g}" for v in values)
                + "); pass a spec with one point, e.g. sweeps/convergence.toml",
            )
    by_algo: dict[str, dict[int, str]] = {}
    for cell in drawn:
        by_algo.setdefault(cell["algorithm"], {})[cell["seed"]] = cell["cell_id"]
    absent = [a for a in algorithms if a not in by_algo]
    if absent:
        raise ResultsError(
            "results",
            f"the trajectory figure needs cells of {', '.join(absent)} in the spec's cells",
        )
    common = sorted(set.intersection(*(set(by_algo[a]) for a in algorithms)))
    if seed is not None:
        if seed not in common:
            raise UserInputError(
                "seed",
                f"{seed} has no cell for all of {', '.join(algorithms)}; choose one of "
                + (", ".join(map(str, common)) or "none"),
            )
        common = [seed]
    if not common:
        raise ResultsError("results", f"no seed has cells for all of {', '.join(algorithms)}")
    chosen = common[0]
    panels = []
    for algorithm in algorithms:
        cell_id = by_algo[algorithm][chosen]
        traj = trajectories[trajectories["cell_id"] == cell_id]
        grid = maps[maps["cell_id"] == cell_id]
        if traj.empty or grid.empty:
            raise ResultsError(
                "results",
                f"cell {cell_id} ({algorithm} seed {chosen}) has no _trajectories/_maps part; "
                "it was written without the final-evaluation trajectory",
            )
        n_y, n_x = int(grid["iy"].max()) + 1, int(grid["ix"].max()) + 1
        uncertainty = np.full((n_y, n_x), np.nan)  # [iy, ix]: rows along y, columns along x
        uncertainty[grid["iy"].to_numpy(), grid["ix"].to_numpy()] = grid["uncertainty"]
        pairs = []
        for k, path in traj[traj["entity"] == "pair"].groupby("entity_index", sort=True):
            path = path.sort_values("slot")
            pairs.append({"index": int(k), "xyz": path[["x_m", "y_m", "z_m"]].to_numpy().tolist()})
        jam = traj[traj["entity"] == "jammer"].sort_values("slot")
        panels.append(
            {
                "algorithm": algorithm,
                "label": LABELS.get(algorithm, algorithm),
                "cell_id": cell_id,
                "seed": chosen,
                "eval_seed": int(traj["eval_seed"].iloc[0]),
                "slots": int(traj["slot"].max()) + 1,
                "uncertainty": uncertainty.tolist(),
                "avg_uncertainty": float(np.nanmean(uncertainty)),
                "pairs": pairs,
                "jammer_xy": jam[["x_m", "y_m"]].to_numpy().tolist(),
            }
        )
    return {"figure": "trajectory", "seed": chosen, "panels": panels}


# ----------------------------------------------------------------------------- captions


def _seed_note(series: Sequence[dict[str, Any]]) -> tuple[str, list[str]]:
    """'seeds per algorithm' text and the list of flagged (algorithm, x) groups."""
    parts, flagged = [], []
    for s in series:
        counts = _per_point(s, "n_seeds")
        alike = _per_point(s, "identical_seeds")
        seeds = s.get("seeds", [])
        all_alike = bool(alike) and all(alike) and bool(seeds)
        if all_alike:  # the seeds run (every one gave the same value)
            counts = [len(r) for r in (seeds if isinstance(seeds[0], list) else [seeds])]
        lo, hi = min(counts), max(counts)
        text = f"{s['label']} {lo}" if lo == hi else f"{s['label']} {lo}-{hi}"
        parts.append(text + (" (all alike: n = 1)" if all_alike else ""))
        flags = _per_point(s, "few_seeds")
        xs = s.get("x", [None] * len(flags))
        flagged += [
            f"{s['label']}@{x}" if x is not None else s["label"]
            for x, f in zip(xs, flags, strict=True)
            if f
        ]
    return ", ".join(parts), flagged


def _per_point(series: dict[str, Any], key: str, default: Any = ()) -> list[Any]:
    """``series[key]`` as a list (one value per x; a convergence series stores a scalar)."""
    value = series.get(key, list(default))
    return value if isinstance(value, list) else [value]


def _identical_note(series: Sequence[dict[str, Any]]) -> str:
    """Caption text naming the series whose seeds all gave the same evaluation (n = 1)."""
    names = []
    for s in series:
        flags = _per_point(s, "identical_seeds")
        if flags and any(flags):
            names.append(s["label"] if all(flags) else f"{s['label']} (at some x)")
    if not names:
        return ""
    return (
        f" {', '.join(names)}: every seed gives the same evaluation (a deterministic policy on "
        "the fixed evaluation seeds, or runs that all ended alike), so n = 1 and no interval."
    )


def _point_count(series: Sequence[dict[str, Any]]) -> int:
    return sum(len(s["n_seeds"]) if isinstance(s["n_seeds"], list) else 1 for s in series)


def _interval_text() -> str:
    d = stats.method_description()
    return (
        f"mean over seeds of the per-seed mean; {d['interval']}, {d['bootstrap_resamples']} "
        f"resamples, bootstrap seed {d['bootstrap_seed']}"
    )


def caption_for(data: dict[str, Any]) -> str:
    """The caption drawn under the figure and stored in the manifest."""
    figure = data["figure"]
    fixed = data.get("fixed", {})
    fixed_text = ", ".join(f"{k}={v}" for k, v in fixed.items())
    if figure == "trajectory":
        panels = data["panels"]
        return (
            f"Paths of the pairs (3D, altitude z) and of the jammer (ground, red dashed; dotted: ground tracks of the pairs) in evaluation "
            f"episode eval_seed={panels[0]['eval_seed']} after training (deterministic policy), "
            f"seed {data['seed']}, drawn over the final uncertainty map u (log colour scale); "
            "o: start, v: the UAV's battery is exhausted (z = 0, its GV searches on). "
            + "; ".join(f"{p['label']}: avg_uncertainty {p['avg_uncertainty']:.3g}" for p in panels)
            + ". One episode of one seed: an illustration, not a statistic."
        )
    series = list(data["series"]) + list(data.get("baselines", []))
    seeds_text, flagged = _seed_note(series)
    eval_eps = data["eval_episodes_per_seed"]
    eval_text = f"{min(eval_eps.values())}" if eval_eps else "?"
    if eval_eps and min(eval_eps.values()) != max(eval_eps.values()):
        eval_text = f"{min(eval_eps.values())}-{max(eval_eps.values())}"
    if figure == "convergence":
        against = "training episodes completed"
        if data.get("x_axis") == "train_env_steps":
            against = (
                "training env steps (at every multiple of "
                f"{data['env_step_grid']:,} steps, each seed's latest evaluation at or before "
                "it, up to the first multiple at or after the seed's end)"
            )
        what = (
            f"Evaluation episodes ({eval_text} per seed at each evaluation point, deterministic "
            f"policy, fixed eval seeds) against {against}; training episodes "
            "(with exploration) are not plotted. Lines: learners; dashed: baselines (final "
            "evaluation); dotted: analytic lower bound (env_model §5, zero delay: one cell per "
            "pair per slot, at most 180 slots); dash-dot: " + TIGHT_BOUND_TEXT
        )
        ends = data.get("final_episodes", {})
        if len({tuple(v) for v in ends.values()}) > 1 or any(lo != hi for lo, hi in ends.values()):
            labels = {s["algorithm"]: s["label"] for s in data["series"]}
            spans = [
                f"{labels.get(a, a)} {lo}" if lo == hi else f"{labels.get(a, a)} {lo}-{hi}"
                for a, (lo, hi) in ends.items()
            ]
            what += (
                "; the runs end after different numbers of training episodes (a floor of "
                f"training env steps: {', '.join(spans)}), so the last points hold fewer seeds"
            )
    else:
        done = data["train_episodes_done"]
        after = ", ".join(map(str, done))
        if len(done) > 3:  # runs under a floor of env steps end at many episodes
            after = f"{min(done)}-{max(done)} (each run's last evaluation)"
        what = (
            f"Final evaluation ({eval_text} evaluation episodes per seed, deterministic policy, "
            f"fixed eval seeds, after {after} training episodes; baselines "
            "evaluate only). Dotted: analytic lower bound (env_model §5, zero delay: one cell "
            "per pair per slot, at most 180 slots) at each x; dash-dot: " + TIGHT_BOUND_TEXT
        )
    if not flagged:
        flag_text = f" Every point has at least {stats.FEW_SEEDS} seeds."
    elif len(flagged) == _point_count(series):
        flag_text = (
            f" {FEW_SEEDS_MARK} EVERY point has fewer than {stats.FEW_SEEDS} seeds (hollow "
            "markers): the intervals are rough and the bootstrap under-covers."
        )
    else:
        flag_text = (
            f" {FEW_SEEDS_MARK} fewer than {stats.FEW_SEEDS} seeds (hollow markers): "
            + ", ".join(flagged[:12])
            + (f" +{len(flagged) - 12} more" if len(flagged) > 12 else "")
            + "."
        )
    learners = [c for c in data.get("comparisons", []) if not _is_baseline(c["baseline"])]
    tests_text = ""
    if learners:
        tests_text = (
            f" MA-SD3 vs each learner, paired t-test on log U over matched seeds, Holm across x "
            f"(α={ALPHA}): lower at / significantly lower at / significantly higher at: "
            + "; ".join(
                f"{c['label']} {c['lower_at']}/{c['significant_lower']}/"
                f"{c['significant_worse']} of {c['n_values']}"
                for c in learners
            )
            + " (all numbers in the manifest and claims.md)."
        )
    missing = data.get("missing_cells", 0)
    missing_text = (
        f" INCOMPLETE: {missing} cell{'' if missing == 1 else 's'} of the spec "
        f"{'has' if missing == 1 else 'have'} no results (failed or unfinished; "
        "listed in the manifest)."
        if missing
        else ""
    )
    return (
        f"{METRIC_TEXT}. {what}; {fixed_text}. Statistic: {_interval_text()}. "
        f"Seeds: {seeds_text}.{_identical_note(series)}{flag_text}{tests_text}{missing_text}"
    )


# ----------------------------------------------------------------------------- drawing


def _new_figure(width: float, height: float, caption: str) -> tuple[Figure, float]:
    """A figure with room for a wrapped caption under the axes; returns it and the bottom."""
    lines = textwrap.wrap(caption, width=int(width * 17))
    fig = Figure(figsize=(width, height + 0.13 * len(lines)))
    bottom = (0.13 * len(lines) + 0.55) / (height + 0.13 * len(lines))
    fig.text(0.01, 0.005, "\n".join(lines), ha="left", va="bottom", fontsize=6.5, wrap=False)
    return fig, bottom


def _yerr(series: dict[str, Any]) -> np.ndarray:
    mean = np.asarray(series["mean"])
    low = np.nan_to_num(mean - np.asarray(series["ci_low"]), nan=0.0)
    high = np.nan_to_num(np.asarray(series["ci_high"]) - mean, nan=0.0)
    return np.vstack([low, high])


def _label(series: dict[str, Any]) -> str:
    counts = _per_point(series, "n_seeds")
    few = _per_point(series, "few_seeds", [min(counts) < stats.FEW_SEEDS])
    mark = FEW_SEEDS_MARK if any(few) else ""  # identical seeds run on >= 5 seeds: not few
    n = f"{min(counts)}" if min(counts) == max(counts) else f"{min(counts)}-{max(counts)}"
    flags = _per_point(series, "identical_seeds")
    if flags and all(flags):
        why = "deterministic" if _is_baseline(series["algorithm"]) else "identical seeds"
        return f"{series['label']} (n=1: {why}{mark})"
    return f"{series['label']} (n={n}{mark})"


def draw_sweep(data: dict[str, Any], caption: str) -> Figure:
    """Final avg_uncertainty against the sweep axis: error bars = 95 % CI over seeds."""
    fig, bottom = _new_figure(6.4, 4.4, caption)
    ax = fig.add_axes((0.1, bottom, 0.54, 0.93 - bottom))
    xs = np.asarray(data["x"], dtype=float)
    span = float(xs.max() - xs.min()) if xs.size > 1 else 1.0
    log_x = data["x_axis"] == "softmax_beta"  # beta spans decades
    n = len(data["series"])
    for i, s in enumerate(data["series"]):
        x = np.asarray(s["x"], dtype=float)
        if not log_x:
            x = x + (i - (n - 1) / 2) * 0.006 * span  # dodge overlapping error bars
        color = COLORS.get(s["algorithm"], "black")
        style = "--" if _is_baseline(s["algorithm"]) else "-"
        container = ax.errorbar(
            x,
            s["mean"],
            yerr=_yerr(s),
            color=color,
            linestyle=style,
            marker="o",
            markersize=4,
            capsize=2.5,
            linewidth=1.3,
            label=_label(s),
            gid=f"series:{s['algorithm']}",
        )
        few = np.asarray(s["few_seeds"], dtype=bool)
        if few.any():
            ax.plot(
                x[few],
                np.asarray(s["mean"])[few],
                linestyle="none",
                marker="o",
                markersize=4,
                markerfacecolor="white",
                markeredgecolor=color,
                zorder=5,
            )
        container.lines[0].set_gid(f"mean:{s['algorithm']}")
    ax.plot(
        data["bound"]["x"],
        data["bound"]["value"],
        color="black",
        linestyle=":",
        marker="x",
        markersize=4,
        label="lower bound (§5)",
        gid="bound",
    )
    if data.get("tight_bound"):
        ax.plot(
            data["tight_bound"]["x"],
            data["tight_bound"]["value"],
            color="black",
            linestyle="-.",
            marker="+",
            markersize=4,
            linewidth=1.0,
            label="tight bound (min slot)",
            gid="tight_bound",
        )
    ax.set_yscale("log")
    ax.set_xlabel(AXIS_LABELS[data["x_axis"]])
    ax.set_ylabel("final average uncertainty (eval)")
    if data["x_axis"] == "pairs":
        ax.set_xticks(data["x"])
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0, fontsize=6.5)
    if log_x:
        ax.set_xscale("log")
        ax.set_xticks(data["x"], [f"{v:g}" for v in data["x"]])
    titles = {"accuracy": "Fig. 3", "pairs": "Fig. 4", "jammer": "new", "beta": "new"}
    ax.set_title(
        f"average uncertainty vs {AXIS_LABELS[data['x_axis']]} ({titles[data['figure']]})",
        fontsize=9,
    )
    return fig


def draw_convergence(data: dict[str, Any], caption: str) -> Figure:
    """Eval avg_uncertainty against training episodes (or env steps): band = 95 % CI over
    seeds."""
    fig, bottom = _new_figure(6.4, 4.4, caption)
    ax = fig.add_axes((0.1, bottom, 0.54, 0.93 - bottom))
    for s in data["series"]:
        color = COLORS.get(s["algorithm"], "black")
        x = np.asarray(s["x"], dtype=float)
        mean = np.asarray(s["mean"])
        low = np.where(np.isnan(s["ci_low"]), mean, s["ci_low"])
        high = np.where(np.isnan(s["ci_high"]), mean, s["ci_high"])
        ax.fill_between(
            x, low, high, color=color, alpha=0.2, linewidth=0, gid=f"band:{s['algorithm']}"
        )
        ax.plot(x, mean, color=color, linewidth=1.4, label=_label(s), gid=f"mean:{s['algorithm']}")
        few = np.asarray(s["few_seeds"], dtype=bool)
        if few.any():
            ax.plot(
                x[few],
                mean[few],
                linestyle="none",
                marker="o",
                markersize=3,
                markerfacecolor="white",
                markeredgecolor=color,
            )
    for b in data["baselines"]:
        color = COLORS.get(b["algorithm"], "gray")
        ax.axhline(
            b["mean"],
            color=color,
            linestyle="--",
            linewidth=1.1,
            label=_label(b),
            gid=f"mean:{b['algorithm']}",
        )
        if not math.isnan(b["ci_low"]):
            ax.axhspan(b["ci_low"], b["ci_high"], color=color, alpha=0.1, linewidth=0)
    ax.axhline(
        data["bound"]["value"],
        color="black",
        linestyle=":",
        linewidth=1.2,
        label="lower bound (§5)",
        gid="bound",
    )
    if data.get("tight_bound"):
        ax.axhline(
            data["tight_bound"]["value"],
            color="black",
            linestyle="-.",
            linewidth=1.0,
            label="tight bound (min slot)",
            gid="tight_bound",
        )
    ax.set_yscale("log")
    steps = data.get("x_axis") == "train_env_steps"
    ax.set_xlabel("training env steps" if steps else "training episodes completed")
    if steps:  # 17500 and 20000 side by side overlap
        ax.xaxis.set_major_formatter(FuncFormatter(_steps_label))
    ax.set_ylabel("average uncertainty (eval)")
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0, fontsize=6.5)
    ax.set_title("convergence: average uncertainty during training (Fig. 2)", fontsize=9)
    return fig


def _steps_label(value: float, _position: Any = None) -> str:
    """Env-step ticks: 0, 500, 2k, 12.5k (below 1,000 as they are: '0.001k' read badly)."""
    if not value:
        return "0"
    return f"{value:g}" if abs(value) < 1000 else f"{value / 1000:g}k"


def draw_trajectory(data: dict[str, Any], caption: str) -> Figure:
    """Side-by-side 3D paths over the final uncertainty map (log colour scale)."""
    panels = data["panels"]
    fig, bottom = _new_figure(4.2 * len(panels) + 0.8, 4.4, caption)
    maps = [np.asarray(p["uncertainty"], dtype=float) for p in panels]
    positive = np.concatenate([m[m > 0] for m in maps]) if maps else np.array([1.0])
    vmin = float(positive.min()) if positive.size else 1e-6
    norm = LogNorm(vmin=min(vmin, 0.99), vmax=1.0)
    cmap = matplotlib.colormaps["viridis"]
    width = 0.84 / len(panels)
    for i, (panel, grid) in enumerate(zip(panels, maps, strict=True)):
        ax = cast(
            Axes3D,
            fig.add_axes((0.02 + i * width, bottom, width, 0.95 - bottom), projection="3d"),
        )
        ax.computed_zorder = False  # draw paths above the map, in call order
        n_y, n_x = grid.shape
        cell_m = 20.0  # 200 m / 10 cells (env_model §1)
        gx, gy = np.meshgrid(np.arange(n_x + 1) * cell_m, np.arange(n_y + 1) * cell_m)
        colors = cmap(norm(np.clip(grid, norm.vmin, 1.0)))
        ax.plot_surface(
            gx,
            gy,
            np.zeros_like(gx),
            facecolors=colors,
            shade=False,
            rstride=1,
            cstride=1,
            linewidth=0,
            antialiased=False,
            zorder=0,
        )
        for pair in panel["pairs"]:
            xyz = np.asarray(pair["xyz"], dtype=float)  # [slots, 3]
            line = ax.plot(
                xyz[:, 0],
                xyz[:, 1],
                xyz[:, 2],
                linewidth=1.3,
                zorder=4,
                label=f"pair {pair['index']}",
                gid=f"pair:{panel['algorithm']}:{pair['index']}",
            )
            color = line[0].get_color()
            ax.plot(
                xyz[:, 0],
                xyz[:, 1],
                np.zeros(len(xyz)),
                color=color,
                linewidth=0.6,
                linestyle=":",
                zorder=3,
            )  # ground track
            ax.scatter(xyz[:1, 0], xyz[:1, 1], xyz[:1, 2], marker="o", s=12, color=color, zorder=5)
            down = np.flatnonzero(xyz[:, 2] <= 0.0)  # z = 0: the UAV's battery is exhausted (A1)
            if down.size:
                first = down[:1]
                ax.scatter(
                    xyz[first, 0],
                    xyz[first, 1],
                    xyz[first, 2],
                    marker="v",
                    s=22,
                    color=color,
                    zorder=5,
                )
        jam = np.asarray(panel["jammer_xy"], dtype=float)  # [slots, 2]
        if jam.size:
            ax.plot(
                jam[:, 0],
                jam[:, 1],
                np.zeros(len(jam)),
                color="red",
                linewidth=1.6,
                linestyle="--",
                zorder=6,
                label="jammer",
                gid=f"jammer:{panel['algorithm']}",
            )
            ax.scatter(jam[-1:, 0], jam[-1:, 1], [0.0], marker="x", s=20, color="red", zorder=6)
        ax.set_xlabel("x (m)", fontsize=7)
        ax.set_ylabel("y (m)", fontsize=7)
        ax.set_zlabel("z (m)", fontsize=7)
        ax.tick_params(labelsize=6)
        ax.set_title(
            f"{panel['label']}: avg_uncertainty {panel['avg_uncertainty']:.3g}", fontsize=8
        )
        ax.view_init(elev=32, azim=-60)
        if i == 0:
            ax.legend(loc="upper left", fontsize=6)
    cax = fig.add_axes((0.9, bottom + 0.1, 0.02, 0.7 - bottom))
    from matplotlib.cm import ScalarMappable

    fig.colorbar(ScalarMappable(norm=norm, cmap=cmap), cax=cax, label="final uncertainty u")
    return fig


# ----------------------------------------------------------------------------- provenance


def sha256_file(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def package_versions() -> dict[str, str]:
    return provenance.package_versions(MANIFEST_PACKAGES)


def code_revision(ignore: Sequence[str | Path] = ()) -> dict[str, Any]:
    """``git rev-parse HEAD`` of the checkout and whether tracked files differ from it.

    Changes under the ``ignore`` folders (the output folder a render writes into, the results
    folder) do not make the checkout dirty: they are outputs, not code.
    """
    commit, dirty = provenance.git_revision(ignore=ignore)
    return {"commit": commit, "dirty": dirty}


def parquet_parts(
    results_dir: Path, cells: Sequence[dict[str, Any]], side: bool = False
) -> list[dict[str, str]]:
    """sha256 of each Parquet part read for ``cells`` (episodes; plus trajectories and maps)."""
    paths = []
    for cell in cells:
        name = f"part-{cell['cell_id']}.parquet"
        paths.append(results_dir / f"{results.PARTITION_COLUMN}={cell['algorithm']}" / name)
        if side:
            paths += [results_dir / "_trajectories" / name, results_dir / "_maps" / name]
    return [
        {"path": p.relative_to(results_dir).as_posix(), "sha256": sha256_file(p)}
        for p in sorted(paths)
        if p.is_file()
    ]


def training_revisions(results_dir: Path, cells: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """The code revisions that trained ``cells``: one entry per (revision, dirty) with the
    number of cells it trained (all or part of), most cells first. From each episode part's
    ``trained_by`` (several revisions where a run resumed another's checkpoint), else its
    writer's ``git``. The manifest's ``code_revision`` is the checkout that rendered; a figure
    may draw cells of several."""
    counts: dict[tuple[Any, Any], int] = {}
    for cell in cells:
        part = (
            results_dir
            / f"{results.PARTITION_COLUMN}={cell['algorithm']}"
            / f"part-{cell['cell_id']}.parquet"
        )
        meta = results.read_metadata(part)
        entries = meta.get("trained_by") or [meta.get("git") or {}]
        for key in {(e.get("revision"), e.get("dirty")) for e in entries}:
            counts[key] = counts.get(key, 0) + 1
    ranked = sorted(counts.items(), key=lambda kv: (-kv[1], str(kv[0])))
    return [{"revision": rev, "dirty": dirty, "cells": n} for (rev, dirty), n in ranked]


def build_manifest(
    name: str,
    inputs: FigureInputs,
    data: dict[str, Any],
    caption: str,
    files: dict[str, bytes],
    command: str,
    used_cell_ids: Sequence[str] | None = None,
    revision: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Every field a reader needs to trace a figure back to code, spec, data and statistic.

    ``revision``: the code revision to record (default: now, ignoring the results folder).
    """
    used = set(used_cell_ids) if used_cell_ids is not None else {c["cell_id"] for c in inputs.cells}
    cells = [c for c in inputs.cells if c["cell_id"] in used]
    seeds: dict[str, list[int]] = {}
    for c in cells:
        seeds.setdefault(c["algorithm"], []).append(c["seed"])
    spec = None
    if inputs.spec_path is not None:
        spec = {"path": str(inputs.spec_path), "sha256": sha256_file(inputs.spec_path)}
    flagged = _seed_note(list(data.get("series", [])) + list(data.get("baselines", [])))[1]
    return {
        "figure": name,
        "files": {
            ext: {"path": f"{name}.{ext}", "sha256": hashlib.sha256(blob).hexdigest()}
            for ext, blob in files.items()
        },
        "command": command,
        "code_revision": revision if revision is not None else code_revision([inputs.results_dir]),
        "training_revisions": training_revisions(inputs.results_dir, cells),
        "spec": spec,
        "scale": inputs.scale,
        **provenance.folder_record(inputs.results_dir),
        "metric": METRIC_TEXT,
        "episodes_used": (
            "one evaluation episode (illustration)"
            if name == "trajectory"
            else "evaluation episodes at each evaluation point"
            if name == "convergence"
            else "evaluation episodes at the end of training"
        ),
        "cells": cells,
        "seeds": {a: sorted(set(s)) for a, s in sorted(seeds.items())},
        "missing_cells": inputs.missing,
        "few_seed_groups": flagged,
        "package_versions": package_versions(),
        "parquet_parts": parquet_parts(inputs.results_dir, cells, side=name == "trajectory"),
        "statistics": stats.method_description(),
        "bound": {
            "function": "uavsearch.baselines.uncertainty_lower_bound(pairs, detection_accuracy)",
            "definition": "env_model §5: mean over cells of the smallest reachable uncertainty "
            "with K pairs visiting one cell per slot for at most 180 slots",
            **(data.get("bound") or {}),
            "tight": data.get("tight_bound"),
        }
        if name != "trajectory"
        else None,
        "caption": caption,
        "data": data,
    }


# ----------------------------------------------------------------------------- overwriting


def _same_parts(recorded_parts: Any, current: str | Path) -> bool:
    """Every Parquet part the old output read is in ``current`` with the same sha256."""
    if not recorded_parts:
        return False
    root = Path(current)
    for part in recorded_parts:
        path = root / part["path"]
        if not path.is_file() or sha256_file(path) != part["sha256"]:
            return False
    return True


def _spec_key(path: str | Path) -> str:
    """A spec's identity across checkouts: its folder's name and its file name
    (``sweeps/accuracy.toml`` and ``sweeps/recipe_v3_tuned/accuracy.toml`` differ; the same
    spec rendered from a worktree elsewhere does not). A bare file name is in the working
    directory: its folder is that directory's name (it read ``/acc.toml``)."""
    p = Path(path)
    return f"{p.parent.name or p.resolve().parent.name}/{p.name}"


def _recorded_specs(record: Mapping[str, Any]) -> dict[str, str]:
    """{output or sweep name: spec key} recorded by a figure (``spec``) or claims (``specs``)."""
    out = {}
    if isinstance(record.get("spec"), Mapping) and record["spec"].get("path"):
        out[""] = _spec_key(record["spec"]["path"])
    for sweep, entry in (record.get("specs") or {}).items():
        if isinstance(entry, Mapping) and entry.get("path"):
            out[sweep] = _spec_key(entry["path"])
    return out


def check_overwrite(
    out_dir: str | Path,
    names: Sequence[str],
    results_dir: str | Path,
    scale: str,
    overwrite: bool = False,
    specs: Mapping[str, Mapping[str, str | Path]] | None = None,
) -> None:
    """Refuse to replace outputs made from another dataset, scale or spec (unless ``overwrite``).

    For each output ``name`` (a figure; ``claims``; ``reproduce_timing``) already in
    ``out_dir``, its JSON record says which results folder and scale it was made from. It is
    the same dataset when the scale matches and the folder is the same (same path, or every
    Parquet part the old figure read is there unchanged). PNG/PDF without a record are
    refused too: where they came from is unknown. ``specs`` maps an output name to the spec
    files it is about to be made from ({"": path} for a figure, {sweep: path} for the claims):
    an output recorded from another spec (by folder and file name, so the paper-literal
    ``sweeps/accuracy.toml`` and ``sweeps/recipe_v3_tuned/accuracy.toml`` differ) is refused
    as well. A new output is refused in a folder whose other records come from another
    dataset or scale (one folder, one dataset: ``figure diagnostics --results results/smoke``
    with the default ``--out figures/`` added smoke files beside the committed quick figures).
    Raises :class:`UserInputError` ("out").
    """
    if overwrite:
        return
    out = Path(out_dir)
    if any(not (out / f"{name}.json").exists() for name in names):  # a new output: read once
        _check_same_dataset_as_the_folder(out, results_dir, scale)
    for name in names:
        record_path = out / f"{name}.json"
        drawn = [
            out / f"{name}.{ext}"
            for ext in ("png", "pdf", "md")
            if (out / f"{name}.{ext}").exists()
        ]
        if not record_path.exists():
            if drawn:
                raise UserInputError(
                    "out",
                    f"{drawn[0]} exists without its record {record_path.name}, so it may come "
                    f"from another dataset; {OVERWRITE_HINT}",
                )
            continue
        try:
            record = json.loads(record_path.read_text())
        except (OSError, ValueError):
            record = {}
        recorded_dir, recorded_scale = record.get("results_dir"), record.get("scale")
        if not _same_dataset(record, results_dir, scale, out):
            raise UserInputError(
                "out",
                f"{record_path} was made from {recorded_dir or 'an unknown dataset'} at scale "
                f"{recorded_scale or '?'}, not {results_dir} at scale {scale}; {OVERWRITE_HINT}",
            )
        recorded_specs = _recorded_specs(record)
        for key, path in (specs or {}).get(name, {}).items():
            if key in recorded_specs and recorded_specs[key] != _spec_key(path):
                raise UserInputError(
                    "out",
                    f"{record_path} was made from the spec {recorded_specs[key]}, not "
                    f"{_spec_key(path)}; {OVERWRITE_HINT}",
                )


def _same_dataset(
    record: Mapping[str, Any], results_dir: str | Path, scale: str, out: Path
) -> bool:
    """Whether an output record was made from ``results_dir`` at ``scale``: the same scale and
    the same folder (same path, or every Parquet part the record read is there unchanged)."""
    return record.get("scale") == scale and (
        provenance.same_folder(record, results_dir, out)
        or _same_parts(record.get("parquet_parts"), results_dir)
    )


def _check_same_dataset_as_the_folder(out: Path, results_dir: str | Path, scale: str) -> None:
    """Refuse a new output in ``out`` when an output record there names another dataset or
    scale (records without ``results_dir`` / ``scale`` are not outputs of this module)."""
    if not out.is_dir():
        return
    for path in sorted(out.glob("*.json")):
        try:
            record = json.loads(path.read_text())
        except (OSError, ValueError):
            continue
        if not isinstance(record, dict) or "results_dir" not in record or "scale" not in record:
            continue
        recorded_dir, recorded_scale = record["results_dir"], record["scale"]
        if not _same_dataset(record, results_dir, scale, out):
            raise UserInputError(
                "out",
                f"{out} holds outputs made from {recorded_dir} at scale {recorded_scale} "
                f"({path.name}), not {results_dir} at scale {scale}: one folder, one dataset; "
                "choose another --out, or pass --overwrite to add to it anyway",
            )


# ----------------------------------------------------------------------------- rendering


def json_safe(obj: Any) -> Any:
    """NaN / inf -> None (strict JSON), numpy scalars -> Python numbers, tuples -> lists."""
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def _to_bytes(fig: Figure) -> dict[str, bytes]:
    """PNG and PDF bytes with no timestamps or version strings that would vary."""
    out = {}
    for ext, meta in (
        ("png", {"Software": None}),
        ("pdf", {"CreationDate": None, "Producer": None, "Creator": None}),
    ):
        buf = io.BytesIO()
        fig.savefig(buf, format=ext, metadata=meta)
        out[ext] = buf.getvalue()
    return out


def _data_for(
    name: str, inputs: FigureInputs, seed: int | None, x_axis: str = "episodes"
) -> tuple[dict[str, Any], list[str]]:
    """The plotted data of figure ``name`` and the cell ids it used."""
    if name == "convergence":
        data = convergence_data(inputs.episodes, x_axis, inputs.scenarios)
        return data, [c["cell_id"] for c in inputs.cells]
    if name in SWEEP_FIGURES:
        data = sweep_data(inputs.episodes, name, inputs.scenarios)
        return data, [c["cell_id"] for c in inputs.cells]
    trajectories = results.load_trajectories(inputs.results_dir)
    maps = results.load_maps(inputs.results_dir)
    present = {c["algorithm"] for c in inputs.cells}
    algorithms = ("ma_sd3", "greedy", *(("greedy_local",) if "greedy_local" in present else ()))
    data = trajectory_data(trajectories, maps, inputs.cells, algorithms, seed=seed)
    return data, [p["cell_id"] for p in data["panels"]]


_DRAW: dict[str, Callable[[dict[str, Any], str], Figure]] = {
    "convergence": draw_convergence,
    "accuracy": draw_sweep,
    "pairs": draw_sweep,
    "jammer": draw_sweep,
    "beta": draw_sweep,
    "trajectory": draw_trajectory,
}


def render(
    name: str,
    results_dir: str | Path,
    out_dir: str | Path = "figures",
    spec_path: str | Path | None = None,
    scale: str = "quick",
    command: str = "",
    allow_missing: bool = False,
    seed: int | None = None,
    *,
    overwrite: bool = False,
    revision: dict[str, Any] | None = None,
    x_axis: str = "episodes",
) -> RenderedFigure:
    """Render figure ``name``: PNG, PDF and ``<name>.json`` in ``out_dir``.

    ``x_axis``: the convergence figure's axis, ``episodes`` or ``env-steps``
    (:func:`convergence_data`).

    Everything is validated and drawn in memory first; nothing is written on any error.
    Outputs in ``out_dir`` made from another dataset or scale are never replaced unless
    ``overwrite`` (:func:`check_overwrite`). ``revision``: the code revision to record (default:
    now, ignoring changes inside ``out_dir`` and ``results_dir``; ``reproduce`` passes the one
    taken at its start).
    """
    check_figure(name)
    if x_axis not in CONVERGENCE_X:
        raise UserInputError("x-axis", f"must be one of {', '.join(CONVERGENCE_X)}, got {x_axis!r}")
    if x_axis != "episodes" and name != "convergence":
        raise UserInputError("x-axis", "only the convergence figure takes --x-axis")
    spec = Path(spec_path) if spec_path is not None else default_spec_path(name)
    results.check_writable(out_dir, "out")
    check_overwrite(out_dir, [name], results_dir, scale, overwrite, specs={name: {"": spec}})
    inputs = load_inputs(results_dir, spec, scale, allow_missing, figure=name)
    with (
        matplotlib.rc_context(),
        matplotlib.style.context("default"),
        matplotlib.rc_context(cast(Any, _STYLE)),
    ):
        data, used = _data_for(name, inputs, seed, x_axis)
        data["missing_cells"] = len(inputs.missing)
        caption = caption_for(data)
        fig = _DRAW[name](data, caption)
        blobs = _to_bytes(fig)
    if revision is None:
        revision = code_revision([out_dir, results_dir])
    manifest = build_manifest(name, inputs, data, caption, blobs, command, used, revision)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {ext: out / f"{name}.{ext}" for ext in blobs}
    manifest_path = out / f"{name}.json"
    text = json.dumps(json_safe(manifest), indent=2, sort_keys=True, allow_nan=False)
    # all or none, the manifest last: a figure never stands beside another one's manifest
    write_files(
        {**{paths[ext]: blob for ext, blob in blobs.items()}, manifest_path: (text + "\n").encode()}
    )
    return RenderedFigure(name, paths["png"], paths["pdf"], manifest_path, data)


# ----------------------------------------------------------------------------- diagnostics

DIRECTIONS = ("N", "NE", "E", "SE", "S", "SW", "W", "NW")
DIAGNOSTICS_TEXT = (
    "Learning diagnostics at each evaluation point (deterministic policy, fixed eval seeds), "
    "mean over the selected cells and seeds: (a) share of actor outputs saturated at +-1 per "
    "proxy action dimension d0-d6; (b) share of moves per compass direction at the last "
    "evaluation; (c) share of moves that reverse the previous move; (d) distinct cells visited "
    "per pair and cells searched per slot, with the number of slots; (e) the critic's Q at "
    "t = 0 against the Monte-Carlo return of the episode (critic units; until the first "
    "update, the untrained critic's); (f) share of episodes that end in a discarded slot (the "
    "slot that cannot complete ends the episode) and mean offloading rates."
)


def diagnostics_data(diagnostics: pd.DataFrame) -> dict[str, Any]:
    """Mean over cells and seeds of every diagnostic at each ``train_episodes_done``."""
    from uavsearch.train import DIAGNOSTIC_COLUMNS

    numeric = [
        c
        for c in DIAGNOSTIC_COLUMNS
        if c not in ("cell_id", "algorithm", "seed", "evaluation", "train_episodes_done")
    ]
    table = diagnostics.groupby("train_episodes_done", sort=True)[numeric].mean()
    counts = diagnostics.groupby("train_episodes_done", sort=True)["seed"].size()
    return {
        "figure": "diagnostics",
        "x": [int(x) for x in table.index],
        "rows_per_point": [int(n) for n in counts],
        "columns": {c: [float(v) for v in table[c]] for c in numeric},
        "algorithms": sorted(str(a) for a in diagnostics["algorithm"].unique()),
        "seeds": sorted(int(v) for v in diagnostics["seed"].unique()),
        "cells": sorted(str(c) for c in diagnostics["cell_id"].unique()),
    }


def draw_diagnostics(data: dict[str, Any], caption: str) -> Figure:
    """Six panels of learning diagnostics against training episodes."""
    fig, bottom = _new_figure(9.6, 6.0, caption)
    x = np.asarray(data["x"], dtype=float)
    col = {k: np.asarray(v, dtype=float) for k, v in data["columns"].items()}
    height = (0.93 - bottom) / 2 - 0.06
    axes = [
        fig.add_axes((0.07 + j * 0.32, bottom + (1 - i) * (height + 0.09), 0.25, height))
        for i in range(2)
        for j in range(3)
    ]
    ax = axes[0]
    for d in range(7):
        ax.plot(x, col[f"saturated_share_d{d}"], marker=".", label=f"d{d}", gid=f"saturation:d{d}")
    ax.set_title("(a) saturated share per action dim", fontsize=8)
    ax.set_ylim(-0.02, 1.02)
    ax.legend(fontsize=5, ncol=2)
    ax = axes[1]
    last = [col[f"direction_share_{d}"][-1] if len(x) else math.nan for d in DIRECTIONS]
    ax.bar(DIRECTIONS, last, color="#1f77b4", gid="directions")
    ax.set_title("(b) move directions, last evaluation", fontsize=8)
    ax = axes[2]
    ax.plot(x, col["reversal_share"], marker=".", color="#d62728", gid="reversal")
    ax.set_title("(c) reversal share of moves", fontsize=8)
    ax = axes[3]
    ax.plot(x, col["cells_per_pair"], marker=".", label="cells per pair", gid="cells_per_pair")
    ax.plot(x, col["cells_per_slot"], marker=".", label="cells per slot", gid="cells_per_slot")
    twin = ax.twinx()
    twin.plot(
        x, col["slots"], color="gray", linestyle="--", label="slots (right axis)", gid="slots"
    )
    twin.tick_params(labelsize=6)  # no y label: between (d) and (e) it read as (e)'s
    ax.set_title("(d) cells visited vs slots", fontsize=8)
    lines = ax.get_lines() + twin.get_lines()
    ax.legend(lines, [str(line.get_label()) for line in lines], fontsize=5, loc="upper left")
    ax = axes[4]
    ax.plot(x, col["q_t0"], marker=".", label="Q(t=0)", gid="q_t0")
    ax.plot(x, col["mc_return_t0"], marker=".", label="MC return", gid="mc_return_t0")
    ax.set_title("(e) Q(t=0) vs Monte-Carlo return", fontsize=8)
    ax.legend(fontsize=5)
    ax = axes[5]
    ax.plot(
        x, col["discard_rate"], marker=".", label="ends in a discarded slot", gid="discard_rate"
    )
    ax.plot(x, col["mean_offload_uav"], marker=".", label="offload UAV", gid="offload_uav")
    ax.plot(x, col["mean_offload_gv"], marker=".", label="offload GV", gid="offload_gv")
    ax.set_title("(f) discards and offloading", fontsize=8)
    ax.legend(fontsize=5)
    for a in axes:
        a.tick_params(labelsize=6)
        if a is not axes[1]:
            a.set_xlabel("training episodes completed", fontsize=7)
    # a baseline has no actor (saturation) nor critic (Q): say so instead of an empty panel
    for a, names in ((axes[0], [f"saturated_share_d{d}" for d in range(7)]),
                     (axes[4], ["q_t0", "mc_return_t0"])):  # fmt: skip
        if not any(np.isfinite(col[name]).any() for name in names):
            legend = a.get_legend()
            if legend is not None:
                legend.remove()
            a.text(0.5, 0.5, "not defined here\n(no learned policy or critic)", ha="center",
                   va="center", fontsize=7, color="gray", transform=a.transAxes)  # fmt: skip
            a.set_xlim(axes[2].get_xlim())  # the episodes of the other panels
    return fig


def _cells_scale(root: Path, cell_ids: Sequence[str]) -> str:
    """The scale the cells' rows record ("a+b" if they differ; "unknown" without rows)."""
    try:
        frame = results.load(root, include=set(cell_ids))
    except ResultsError:  # none of them in the folder: the diagnostics check says so
        return "unknown"
    scales = sorted({str(v) for v in frame["scale"].unique()}) if len(frame) else []
    return "+".join(scales) if scales else "unknown"


def render_diagnostics(
    results_dir: str | Path,
    out_dir: str | Path = "figures",
    spec_path: str | Path | None = None,
    scale: str | None = None,
    cell_ids: Sequence[str] = (),
    algorithm: str | None = None,
    command: str = "",
    *,
    overwrite: bool = False,
) -> RenderedFigure:
    """``diagnostics.png/.pdf/.json``: the learning diagnostics of a spec's cells or of cells.

    Selection: the cells of ``spec_path`` at ``scale`` (default quick) and/or the given
    ``cell_ids``; then only ``algorithm`` (required when the selection holds several learners).
    Without a spec and ``scale`` the scale recorded is the cells' own. Reads the diagnostics
    parts stored beside the rows (``results.load_diagnostics``). Nothing is written on error.
    """
    root = Path(results_dir)
    results.check_writable(out_dir, "out")
    check_results_folder(root)
    if spec_path is None and not cell_ids:
        raise UserInputError("cell", "give --spec (a sweep's cells) or --cell ID (one or more)")
    if cell_ids:
        held = results.finished_cells(root)
        absent = [c for c in cell_ids if c not in held]
        if absent:
            raise ResultsError(
                "cell",
                f"{root} holds no finished cell {', '.join(absent[:5])}"
                + (f" and {len(absent) - 5} more" if len(absent) > 5 else "")
                + " (its cells are the algorithm=<name>/part-<cell_id>.parquet files)",
            )
    if scale is None:
        scale = "quick" if spec_path is not None else _cells_scale(root, cell_ids)
    check_overwrite(out_dir, ["diagnostics"], root, scale, overwrite)
    wanted: set[str] = set(cell_ids)
    if spec_path is not None:
        wanted |= {c.cell_id() for c in load_spec_cells(Path(spec_path), scale)}
    diagnostics = results.load_diagnostics(root)
    if len(diagnostics):
        diagnostics = diagnostics[diagnostics["cell_id"].isin(wanted)]
    if diagnostics.empty:
        raise ResultsError(
            "results",
            f"{root} holds no learning diagnostics for the {len(wanted)} selected cells "
            "(cells written before diagnostics existed have none; check the cell ids)",
        )
    learners = sorted(str(a) for a in diagnostics["algorithm"].unique())
    if algorithm is not None:
        if algorithm not in learners:
            raise UserInputError("algorithm", f"must be one of {', '.join(learners)}")
        diagnostics = diagnostics[diagnostics["algorithm"] == algorithm]
    elif len(learners) > 1:
        raise UserInputError(
            "algorithm", f"the selection holds {', '.join(learners)}; choose one with --algo"
        )
    with (
        matplotlib.rc_context(),
        matplotlib.style.context("default"),
        matplotlib.rc_context(cast(Any, _STYLE)),
    ):
        data = diagnostics_data(diagnostics)
        caption = (
            f"{DIAGNOSTICS_TEXT} Algorithm {', '.join(data['algorithms'])}; "
            f"{len(data['cells'])} cell{'s' * (len(data['cells']) != 1)}, seeds {data['seeds']}; "
            f"{results_dir}, scale {scale}."
        )
        fig = draw_diagnostics(data, caption)
        blobs = _to_bytes(fig)
    out = Path(out_dir)
    manifest = {
        "figure": "diagnostics",
        "files": {
            ext: {"path": f"diagnostics.{ext}", "sha256": hashlib.sha256(b).hexdigest()}
            for ext, b in blobs.items()
        },
        "command": command,
        "code_revision": code_revision([out_dir, results_dir]),
        "spec": None
        if spec_path is None
        else {"path": str(spec_path), "sha256": sha256_file(Path(spec_path))},
        "scale": scale,
        **provenance.folder_record(results_dir),
        "package_versions": package_versions(),
        "caption": caption,
        "data": data,
    }
    out.mkdir(parents=True, exist_ok=True)
    paths = {ext: out / f"diagnostics.{ext}" for ext in blobs}
    manifest_path = out / "diagnostics.json"
    text = json.dumps(json_safe(manifest), indent=2, sort_keys=True, allow_nan=False)
    write_files(
        {**{paths[ext]: blob for ext, blob in blobs.items()}, manifest_path: (text + "\n").encode()}
    )
    return RenderedFigure("diagnostics", paths["png"], paths["pdf"], manifest_path, data)
