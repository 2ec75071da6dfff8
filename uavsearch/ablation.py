"""Ablation of the learning recipe: the recipe with each element removed in turn (issue 8).

A variant is a set of LearnerConfig field values on top of a recipe preset
(``uavsearch.learner_config.RECIPES``):

- ``recipe``: the full recipe;
- ``-<element>``: the recipe with that element set back to its paper-literal value;
- ``paper``: every element paper-literal (the landed learners).

Every variant runs the same learner on the same scenario (default: the paper's default cell,
K = 4, rho = 0.6, P_J = 0.15 W) and the same seeds, through :func:`uavsearch.sweep.run_cells`, so
cells are cached and resumable like any sweep. The table reports, per variant, the mean over seeds
of each seed's final-evaluation average uncertainty with its 95 % percentile-bootstrap interval,
and the paired test the claims use (paired t-test on log uncertainty over matched seeds, exact
Wilcoxon beside it, Holm across the variants) against the full recipe.

Shapes: per-seed tables are one row per (variant, seed).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from uavsearch import provenance, stats
from uavsearch.atomic import write_files
from uavsearch.errors import OVERWRITE_HINT, UserInputError

#: Recipe elements -> the LearnerConfig fields that make them up. Removing an element sets its
#: fields to the values of the paper-literal preset.
RECIPE_ELEMENTS: dict[str, tuple[str, ...]] = {
    "codec": ("codec",),
    "observation": ("observation",),
    "warmup": ("warmup", "warmup_steps"),
    "actor_penalty": ("actor_preact_penalty",),
    "reward_scale": ("reward_scale",),
    "cloning": ("actor_pretrain_steps", "actor_bc_weight"),
}
FULL = "recipe"
PAPER = "paper"


@dataclass(frozen=True)
class Variant:
    """One row of the ablation: a name and the learner field values it runs with."""

    name: str
    learner: Mapping[str, Any]
    removed: tuple[str, ...] = ()


def variants(recipe: str, paper: str = PAPER, scale: str = "quick") -> list[Variant]:
    """The full recipe, the recipe without each element that differs from ``paper``, and ``paper``.

    Elements whose fields already equal the paper preset are skipped (removing them would run
    the full recipe again under another name).
    """
    from uavsearch.learner_config import recipe_settings

    # what each recipe fixes at this scale (recipe fields + per-scale fields such as the
    # warm-up length); unknown names raise UserInputError("recipe", ...)
    full, literal = recipe_settings(recipe, scale), recipe_settings(paper, scale)
    out = [Variant(FULL, full)]
    for element, fields in RECIPE_ELEMENTS.items():
        if all(full.get(f) == literal.get(f) for f in fields):
            continue
        without = {**full, **{f: literal[f] for f in fields if f in literal}}
        out.append(Variant(f"-{element}", without, removed=(element,)))
    if recipe != paper:
        out.append(Variant(PAPER, literal, removed=tuple(RECIPE_ELEMENTS)))
    return out


def cells(
    algorithm: str,
    scale: str,
    seeds: Sequence[int],
    recipe: str,
    scenario: Mapping[str, Any] | None = None,
    **learner_overrides: Any,
) -> dict[str, list[Any]]:
    """Variant name -> its RunConfigs (one per seed). ``learner_overrides`` apply to every variant."""
    from uavsearch.train import ENV_LEARNERS, RunConfig

    if algorithm not in ENV_LEARNERS:
        raise UserInputError(
            "algorithm", f"ablations need a learner; allowed: {', '.join(ENV_LEARNERS)}"
        )
    if not seeds:
        raise UserInputError("seeds", "needs at least one seed")
    if recipe == "paper":  # the paper-literal recipe changes nothing: one row, no ablation
        raise UserInputError(
            "recipe",
            "paper is the recipe-free baseline, there is nothing to ablate; use v1, v2 or v3",
        )
    scenario = dict(scenario or {})
    out: dict[str, list[Any]] = {}
    for variant in variants(recipe, scale=scale):
        settings = {**variant.learner, **learner_overrides}
        out[variant.name] = [
            RunConfig.from_scale(algorithm, scale, seed=int(s), **scenario, **settings)
            for s in seeds
        ]
    return out


@dataclass
class AblationTable:
    """The measured ablation: one row per variant (see :func:`ablation_table`)."""

    algorithm: str
    scale: str
    recipe: str
    rows: list[dict[str, Any]]
    per_seed: pd.DataFrame
    meta: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {
            "algorithm": self.algorithm,
            "scale": self.scale,
            "recipe": self.recipe,
            "rows": self.rows,
            "per_seed": self.per_seed.to_dict(orient="records"),
            **self.meta,
        }


def ablation_table(
    episodes: pd.DataFrame,
    variant_cells: Mapping[str, Sequence[Any]],
    algorithm: str,
    scale: str,
    recipe: str,
) -> AblationTable:
    """Per-seed final-evaluation means per variant, CIs and paired tests against ``recipe``."""
    from uavsearch.figures import final_eval_rows

    per_seed_rows = []
    for name, cfgs in variant_cells.items():
        ids = {c.cell_id(): c.seed for c in cfgs}
        rows = episodes[episodes["cell_id"].isin(list(ids))]
        missing = sorted(set(ids) - set(rows["cell_id"]))
        if missing:
            raise UserInputError(
                "results", f"variant {name!r}: {len(missing)} cell(s) not finished"
            )
        final = final_eval_rows(rows)
        means = final.groupby("seed").agg(
            avg_uncertainty=("avg_uncertainty", "mean"),
            slots=("slots", "mean"),
            mean_offload_gv=("mean_offload_gv", "mean"),
            mean_offload_uav=("mean_offload_uav", "mean"),
        )
        for seed, r in means.iterrows():
            per_seed_rows.append({"variant": name, "seed": int(seed), **r.to_dict()})
    per_seed = pd.DataFrame(per_seed_rows)
    full = per_seed[per_seed["variant"] == FULL].set_index("seed")
    out, p_values = [], []
    for name in variant_cells:
        mine = per_seed[per_seed["variant"] == name].set_index("seed")
        interval = stats.mean_ci(mine["avg_uncertainty"].to_numpy())
        row: dict[str, Any] = {
            "variant": name,
            "n_seeds": interval.n_seeds,
            "mean": interval.estimate,
            "ci_low": interval.low,
            "ci_high": interval.high,
            "slots": float(mine["slots"].mean()),
            "mean_offload_gv": float(mine["mean_offload_gv"].mean()),
        }
        if name != FULL:
            common = sorted(set(mine.index) & set(full.index))
            a = mine.loc[common, "avg_uncertainty"].to_numpy()
            b = full.loc[common, "avg_uncertainty"].to_numpy()
            test = stats.paired_test(a, b)
            row.update(
                change_vs_recipe=float(a.mean() / b.mean() - 1.0) if b.mean() > 0 else math.nan,
                geometric_ratio=test.geometric_ratio,
                t_p_value=test.t_p_value,
                wilcoxon_p_value=test.wilcoxon_p_value,
            )
            p_values.append(test.t_p_value)
        out.append(row)
    adjusted = stats.holm(np.asarray(p_values, dtype=float)) if p_values else np.array([])
    for row, p in zip([r for r in out if r["variant"] != FULL], adjusted, strict=True):
        row["holm_p_value"] = float(p)
    return AblationTable(algorithm, scale, recipe, out, per_seed)


def _num(x: Any, digits: int = 3) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "–"
    return f"{x:.{digits}f}"


def table_markdown(table: AblationTable, scenario_text: str) -> str:
    """The ablation as a Markdown table with a caption that says what was measured."""
    lines = [
        f"# Recipe ablation — {table.algorithm}, scale {table.scale}, recipe {table.recipe!r}",
        "",
        f"Scenario: {scenario_text}. Metric: final average uncertainty (mean over cells of u at "
        "the end of the episode), each seed's mean over its final evaluation episodes, then the "
        "mean over seeds with a 95 % percentile-bootstrap interval over seeds. Test against the "
        "full recipe: paired t-test on log uncertainty over matched seeds (two-sided), Holm "
        "across the variants; exact Wilcoxon beside it.",
        "",
        "| variant | n | final avg u | 95 % CI | vs recipe | p (t) | p (Holm) | p (Wilcoxon) "
        "| slots | GV offload |",
        "|---|---:|---:|---|---:|---:|---:|---:|---:|---:|",
    ]
    for r in table.rows:
        change = r.get("change_vs_recipe")
        lines.append(
            f"| {r['variant']} | {r['n_seeds']} | {_num(r['mean'])} | "
            f"[{_num(r['ci_low'])}, {_num(r['ci_high'])}] | "
            f"{'–' if change is None else f'{change:+.0%}'} | {_num(r.get('t_p_value'))} | "
            f"{_num(r.get('holm_p_value'))} | {_num(r.get('wilcoxon_p_value'))} | "
            f"{_num(r['slots'], 1)} | {_num(r['mean_offload_gv'])} |"
        )
    lines += [
        "",
        "Variants: `recipe` = everything on; `-x` = the recipe without element x "
        "(its fields back to the paper-literal values); `paper` = every element off.",
    ]
    return "\n".join(lines) + "\n"


def _recorded_seeds(record: Mapping[str, Any]) -> list[int] | None:
    """The seeds an ablation.json was made with (from its per-seed rows)."""
    per_seed = record.get("per_seed")
    if isinstance(per_seed, list) and per_seed:
        return sorted({int(r["seed"]) for r in per_seed if "seed" in r})
    return None


def check_overwrite(
    out_dir: str | Path,
    algorithm: str,
    scale: str,
    recipe: str,
    seeds: Sequence[int],
    overwrite: bool = False,
    results_dir: str | Path | None = None,
) -> None:
    """Refuse to replace an ablation table of another learner, scale, recipe, seed set or
    results folder (``results_dir``, when given and recorded; as figures and claims do).

    Called before any cell runs, so a refused command costs nothing. ``ablation.md`` without
    its ``ablation.json`` is refused too (where it came from is unknown). Raises
    :class:`UserInputError` ("out") naming what differs and that ``--overwrite`` forces it.
    """
    out = Path(out_dir)
    md, js = out / "ablation.md", out / "ablation.json"
    if overwrite or not (md.exists() or js.exists()):
        return
    try:
        record = json.loads(js.read_text())
    except (OSError, ValueError):
        raise UserInputError(
            "out", f"{md} exists without a readable {js.name}; {OVERWRITE_HINT}"
        ) from None
    wanted = {"algorithm": algorithm, "scale": scale, "recipe": recipe}
    differs = [
        f"{key} {record.get(key)!r} (not {value!r})"
        for key, value in wanted.items()
        if record.get(key) != value
    ]
    recorded, asked = _recorded_seeds(record), sorted(int(s) for s in seeds)
    if recorded is not None and recorded != asked:
        differs.append(f"seeds {recorded} (not {asked})")
    folder = record.get("results_dir")
    if (
        results_dir is not None
        and folder is not None  # tables from before the folder was recorded: unknown, kept
        and not provenance.same_folder(record, results_dir, out)
    ):
        differs.append(f"results folder {folder!r} (not {str(results_dir)!r})")
    if differs:
        raise UserInputError(
            "out", f"{js} holds the ablation of {', '.join(differs)}; {OVERWRITE_HINT}"
        )


def write_table(
    table: AblationTable,
    out_dir: str | Path,
    scenario_text: str,
    results_dir: str | Path | None = None,
) -> list[Path]:
    """``ablation.md`` and ``ablation.json`` (with provenance) in ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    md, js = out / "ablation.md", out / "ablation.json"
    rev, dirty = provenance.git_revision()
    payload = {
        **table.to_json(),
        **({"results_dir": None} if results_dir is None else provenance.folder_record(results_dir)),
        "scenario": scenario_text,
        "git_revision": rev,
        "git_dirty": dirty,
        "versions": provenance.package_versions(("uavsearch", "torch", "numpy", "ray")),
    }
    text = json.dumps(payload, indent=2, sort_keys=True, default=float) + "\n"
    write_files({md: table_markdown(table, scenario_text).encode(), js: text.encode()})
    return [md, js]
