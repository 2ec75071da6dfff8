"""The paper's claims against our results: relative reductions by MA-SD3 with paired tests.

Paper Sec. IV (Fig. 3): MA-SD3 "consistently shows lower average uncertainty compared to
MA-TD3, MA-DDPG, SD3 and MA-SD3-TP, with reductions of up to 19 %, 34 %, 27 % and 32 %". For
every baseline and every value of each sweep present in the results (accuracy; the default cell
of the convergence spec, pairs and jammer when their cells exist) this module computes, over
seeds matched between MA-SD3 and the baseline: the reduction
``1 - mean(U_ma_sd3) / mean(U_baseline)`` of the final evaluation avg_uncertainty with a
paired-bootstrap CI, the paired t-test on log uncertainty and the exact Wilcoxon test,
Holm-corrected across the sweep's values, and a one-line verdict that states disagreement as
plainly as agreement.

Beside the comparisons, the report checks issue 8's "every learner searches" from the stored
learning diagnostics: distinct cells per pair over slots at each seed's last evaluation, at
least :data:`SEARCH_SHARE` (:func:`search_table`).

Shapes: one :class:`ComparisonRow` per (sweep, baseline, x); per-seed arrays are ``[S]``.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from uavsearch import figures, provenance, results, stats
from uavsearch.atomic import write_files
from uavsearch.errors import ResultsError, UserInputError

TREATMENT = "ma_sd3"
#: baseline -> the paper's "up to" reduction by MA-SD3 over the accuracy sweep (Sec. IV, Fig. 3)
PAPER_REDUCTIONS = {"ma_td3": 0.19, "ma_ddpg": 0.34, "sd3_joint": 0.27, "ma_sd3_tp": 0.32}
#: non-learning baselines MA-SD3 is also compared with (no claim in the paper: context)
CONTEXT_BASELINES = ("greedy", "greedy_local", "lawnmower")
COMPARED = (*PAPER_REDUCTIONS, *CONTEXT_BASELINES)
#: the sweeps compared, in report order; "convergence" is the default cell (every learner there)
CLAIM_SWEEPS = ("convergence", "accuracy", "pairs", "jammer")
#: sweep -> the scenario axis its rows are keyed by (the convergence spec holds one cell)
CLAIM_AXES = {**figures.SWEEP_AXES, "convergence": "detection_accuracy"}
ALPHA = 0.05
#: issue 8, "every learner searches": distinct cells per pair >= this share of its slots at the
#: end of training (diagnostics column ``cells_per_slot`` of the last evaluation)
SEARCH_SHARE = 0.6
_VALUE_WORDS = {
    "convergence": ("cell", "cells"),
    "accuracy": ("accuracy", "accuracies"),
    "pairs": ("pair count", "pair counts"),
    "jammer": ("jammer power", "jammer powers"),
}


def _heading(sweep: str) -> str:
    """How claims.md names a sweep ("convergence" is the default cell)."""
    return "default cell" if sweep == "convergence" else f"{sweep} sweep"


def _words(sweep: str, n: int) -> str:
    singular, plural = _VALUE_WORDS[sweep]
    return singular if n == 1 else plural


@dataclass(frozen=True)
class ComparisonRow:
    """MA-SD3 against one baseline at one sweep value, over matched seeds."""

    sweep: str
    axis: str
    baseline: str
    x: float
    seeds: list[int]
    treatment_mean: float
    baseline_mean: float
    reduction: stats.Interval
    test: stats.PairedTest
    holm_p: float
    p_improvement: float
    #: every seed of the baseline gave the same value here (deterministic: n = 1)
    baseline_identical: bool = False

    @property
    def significant(self) -> bool:
        return not math.isnan(self.holm_p) and self.holm_p < ALPHA

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["reduction"] = self.reduction.to_dict()
        out["test"] = self.test.to_dict()
        out["significant"] = self.significant
        return out


@dataclass(frozen=True)
class ClaimVerdict:
    """The summary of one (sweep, baseline) comparison against the paper's number."""

    sweep: str
    baseline: str
    paper_reduction: float | None
    n_values: int
    lower_at: int
    worse_at: int
    significant_lower: int
    significant_worse: int
    best_x: float | None
    best_reduction: stats.Interval | None
    min_seeds: int
    verdict: str

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["best_reduction"] = (
            None if self.best_reduction is None else self.best_reduction.to_dict()
        )
        return out


@dataclass
class ClaimsReport:
    results_dir: str
    scale: str
    specs: dict[str, dict[str, str]]
    rows: list[ComparisonRow]
    verdicts: list[ClaimVerdict]
    missing_cells: dict[str, int] = field(default_factory=dict)
    absent_sweeps: list[str] = field(default_factory=list)
    #: sweep -> one entry per x: mean final U per algorithm next to both lower bounds
    bounds: dict[str, list[dict[str, Any]]] = field(default_factory=dict)
    #: sweep -> one entry per (algorithm, x): cells per slot at the last evaluation over seeds
    search: dict[str, list[dict[str, Any]]] = field(default_factory=dict)
    #: sweep -> algorithms of the sweep with no stored diagnostics (parts written before them)
    search_missing: dict[str, list[str]] = field(default_factory=dict)
    #: sweep -> the code revisions that trained its cells (figures.training_revisions)
    training_revisions: dict[str, list[dict[str, Any]]] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {
            **provenance.folder_record(self.results_dir),
            "scale": self.scale,
            "specs": self.specs,
            "treatment": TREATMENT,
            "paper_reductions": PAPER_REDUCTIONS,
            "alpha": ALPHA,
            "statistics": stats.method_description(),
            "missing_cells": self.missing_cells,
            "absent_sweeps": self.absent_sweeps,
            "bounds": self.bounds,
            "tight_bound_assumes": figures.TIGHT_BOUND_TEXT,
            "search_share": SEARCH_SHARE,
            "search": self.search,
            "search_missing": self.search_missing,
            "training_revisions": self.training_revisions,
            "verdicts": [v.to_dict() for v in self.verdicts],
            "rows": [r.to_dict() for r in self.rows],
        }


# ----------------------------------------------------------------------------- computation


def compare_sweep(
    per_seed: pd.DataFrame,
    sweep: str,
    treatment: str = TREATMENT,
    baselines: tuple[str, ...] = COMPARED,
) -> list[ComparisonRow]:
    """Rows for every baseline present and every x; Holm across x per baseline.

    ``per_seed``: one row per (algorithm, axis value, seed) with ``avg_uncertainty`` (the
    per-seed mean of the final evaluation episodes, :func:`stats.seed_means`).
    """
    axis = CLAIM_AXES[sweep]
    present = set(per_seed["algorithm"])
    if treatment not in present:
        raise ResultsError("results", f"the {sweep} sweep has no {treatment} cells to compare")
    rows: list[ComparisonRow] = []
    for baseline in baselines:
        if baseline not in present:
            continue
        for c in stats.compare_along_axis(per_seed, axis, treatment, baseline):
            at_x = per_seed[(per_seed["algorithm"] == baseline) & (per_seed[axis] == c.x)]
            rows.append(
                ComparisonRow(
                    sweep=sweep,
                    axis=axis,
                    baseline=baseline,
                    x=c.x,
                    seeds=c.seeds,
                    treatment_mean=c.treatment_mean,
                    baseline_mean=c.baseline_mean,
                    reduction=c.reduction,
                    test=c.test,
                    holm_p=c.holm_p,
                    p_improvement=c.p_improvement,
                    baseline_identical=stats.identical_seeds(at_x["avg_uncertainty"].to_numpy()),
                )
            )
    return rows


def _pct(x: float) -> str:
    return "n/a" if math.isnan(x) else f"{100 * x:.1f}%"


def _ci_text(r: stats.Interval) -> str:
    if math.isnan(r.low):
        return f"{_pct(r.estimate)} (no CI: 1 seed)"
    return f"{_pct(r.estimate)} [{_pct(r.low)}, {_pct(r.high)}]"


def verdict_for(
    rows: list[ComparisonRow], sweep: str, baseline: str, why_none: str | None = None
) -> ClaimVerdict:
    """One plain sentence: where MA-SD3 is lower/worse, and the best reduction vs the paper.
    ``why_none``: what to say when there are no rows (default: no seed has both)."""
    paper = PAPER_REDUCTIONS.get(baseline) if sweep == "accuracy" else None
    label_a = figures.LABELS[TREATMENT]
    label_b = figures.LABELS.get(baseline, baseline)
    n = len(rows)
    words = _words(sweep, n)
    if n == 0:
        return ClaimVerdict(
            sweep,
            baseline,
            paper,
            0,
            0,
            0,
            0,
            0,
            None,
            None,
            0,
            f"cannot compare: {why_none or f'no seed has both {label_a} and {label_b}'}",
        )
    lower = sum(r.reduction.estimate > 0 for r in rows)
    worse = sum(r.reduction.estimate < 0 for r in rows)
    sig_lower = sum(r.significant and r.reduction.estimate > 0 for r in rows)
    sig_worse = sum(r.significant and r.reduction.estimate < 0 for r in rows)
    best = max(rows, key=lambda r: r.reduction.estimate)
    min_seeds = min(len(r.seeds) for r in rows)
    sig_text = f"significant after Holm (paired t on log U, α={ALPHA}) at {sig_lower} of {n}"
    best_text = f"max reduction {_ci_text(best.reduction)} at {best.axis}={best.x:g}"
    if baseline in CONTEXT_BASELINES:
        text = (
            f"context (no claim in the paper): {label_a} is lower than {label_b} at {lower} of "
            f"{n} {words} ({sig_lower} significantly) and higher at {worse} ({sig_worse} "
            f"significantly); {best_text}"
        )
        if any(r.baseline_identical for r in rows):
            text += (
                f"; {label_b} is deterministic (every seed gives the same evaluation, n = 1): "
                f"the interval reflects {label_a}'s seeds only"
            )
    elif worse:
        text = (
            f"not reproduced: {label_a} is worse than {label_b} at {worse} of {n} {words} "
            f"({sig_worse} significantly); lower at {lower}, {sig_text}; {best_text}"
        )
    elif lower < n:
        text = (
            f"not reproduced: {label_a} ties {label_b} at {n - lower} of {n} {words}; {best_text}"
        )
    elif sig_lower == 0:
        text = (
            f"not shown: {label_a} is lower at all {n} {words} but at none significantly "
            f"(Holm, α={ALPHA}); {best_text}"
        )
    elif paper is None:
        text = f"direction reproduced: {label_a} lower at all {n} {words}, {sig_text}; {best_text}"
    else:
        low, high = best.reduction.low, best.reduction.high
        if math.isnan(low):
            low = high = best.reduction.estimate
        paper_text = f"the paper's 'up to {100 * paper:.0f}%'"
        if low <= paper <= high:
            head = (
                f"reproduced: {label_a} lower at all {n} {words}; {best_text} covers {paper_text}"
            )
        elif low > paper:
            head = (
                f"direction reproduced, magnitude larger: {label_a} lower at all {n} {words}; "
                f"{best_text} exceeds {paper_text}"
            )
        else:
            head = (
                f"direction reproduced, magnitude smaller: {label_a} lower at all {n} {words}; "
                f"{best_text} is below {paper_text}"
            )
        text = f"{head}; {sig_text}"
    if min_seeds < 6:
        text += f" (with {min_seeds} seed{'s' * (min_seeds != 1)} Wilcoxon cannot reach p<0.05)"
    return ClaimVerdict(
        sweep,
        baseline,
        paper,
        n,
        lower,
        worse,
        sig_lower,
        sig_worse,
        best.x,
        best.reduction,
        min_seeds,
        text,
    )


def _expected_algorithms(inputs: figures.FigureInputs) -> set[str]:
    """The algorithms of a spec's cells at its scale, found or missing (``load_inputs`` has
    read the spec: no second read)."""
    return {c["algorithm"] for c in [*inputs.cells, *inputs.missing]}


def build_claims(
    results_dir: str | Path,
    scale: str = "quick",
    spec_paths: dict[str, Path] | None = None,
) -> ClaimsReport:
    """Compare MA-SD3 with each baseline over every sweep present in ``results_dir``.

    ``spec_paths``: sweep -> spec file (default ``sweeps/<sweep>.toml``). The accuracy sweep is
    required; convergence (the default cell), pairs and jammer are used when their spec file
    exists and any of their cells are in the folder. Missing cells are counted in the report,
    not fatal. A spec that trains only MA-SD3 off the default cell gives "cannot compare" for
    the learners on its grid and their comparison at the default cell.
    """
    paths = dict(spec_paths or {})
    for sweep in CLAIM_SWEEPS:
        paths.setdefault(sweep, figures.default_spec_path(sweep))
    rows: list[ComparisonRow] = []
    verdicts: list[ClaimVerdict] = []
    specs: dict[str, dict[str, str]] = {}
    missing: dict[str, int] = {}
    absent: list[str] = []
    bounds: dict[str, list[dict[str, Any]]] = {}
    revisions: dict[str, list[dict[str, Any]]] = {}
    finals: dict[str, pd.DataFrame] = {}
    accuracy = Path(paths["accuracy"])
    if not accuracy.is_file():
        raise UserInputError(
            "sweeps",
            f"{accuracy.parent} has no {accuracy.name}: the claims need the accuracy sweep's "
            "spec (convergence, pairs and jammer are optional)",
        )
    for sweep in CLAIM_SWEEPS:
        spec = Path(paths[sweep])
        if sweep != "accuracy" and not spec.is_file():
            absent.append(sweep)
            continue
        try:
            inputs = figures.load_inputs(results_dir, spec, scale, allow_missing=True)
        except ResultsError as exc:
            if sweep != "accuracy" and "none of the spec's" in str(exc):
                absent.append(sweep)
                continue
            raise
        specs[sweep] = {"path": str(spec), "sha256": figures.sha256_file(spec)}
        revisions[sweep] = figures.training_revisions(Path(results_dir), inputs.cells)
        missing[sweep] = len(inputs.missing)
        final = figures.final_eval_rows(inputs.episodes)
        per_seed = stats.seed_means(final, by=["algorithm", CLAIM_AXES[sweep]])
        sweep_rows = compare_sweep(per_seed, sweep)
        rows += sweep_rows
        try:
            bounds[sweep] = bound_table(final, per_seed, sweep, inputs.scenarios)
        except ResultsError:  # the other axes are not fixed in this sweep: no single bound
            bounds[sweep] = []
        finals[sweep] = final
        listed = _expected_algorithms(inputs)
        for baseline in COMPARED:
            mine = [r for r in sweep_rows if r.baseline == baseline]
            if mine or (sweep == "accuracy" and baseline in PAPER_REDUCTIONS):
                why = None
                for name in (TREATMENT, baseline):
                    if name not in listed:  # not "no seed has both": the spec never ran it
                        label = figures.LABELS.get(name, name)
                        why = f"{spec.name} has no {label} at scale {scale}"
                        break
                verdicts.append(verdict_for(mine, sweep, baseline, why))
    # read once the folder is known to hold the sweeps (its errors come from load_inputs)
    diagnostics = results.load_diagnostics(results_dir, strict=False)
    search = {sweep: search_table(f, diagnostics, CLAIM_AXES[sweep]) for sweep, f in finals.items()}
    shown = {sweep: {e["algorithm"] for e in entries} for sweep, entries in search.items()}
    search_missing = {
        sweep: [a for a in figures._ordered(f["algorithm"].unique()) if a not in shown[sweep]]
        for sweep, f in finals.items()
    }
    return ClaimsReport(
        str(results_dir),
        scale,
        specs,
        rows,
        verdicts,
        missing,
        absent,
        bounds,
        search,
        search_missing,
        revisions,
    )


def search_table(final: pd.DataFrame, diagnostics: pd.DataFrame, axis: str) -> list[dict[str, Any]]:
    """Per (algorithm, x): ``cells_per_slot`` (distinct cells per pair / slots) at each seed's
    last evaluation, its range and mean over seeds, and how many seeds reach SEARCH_SHARE.

    ``final``: the sweep's final-evaluation rows (their cells and axis values); cells without
    stored diagnostics (parts written before diagnostics existed) are left out, so an entry's
    ``seeds`` can be fewer than the sweep's, and a sweep with none gives ``[]``."""
    cells = final[["cell_id", "algorithm", "seed", axis]].drop_duplicates("cell_id")
    diag = diagnostics[diagnostics["cell_id"].isin(cells["cell_id"])]
    if diag.empty:
        return []
    last = diag[diag.groupby("cell_id")["evaluation"].transform("max") == diag["evaluation"]]
    last = last[["cell_id", "cells_per_slot"]].merge(cells, on="cell_id").dropna()
    order = {a: i for i, a in enumerate(figures._ordered(last["algorithm"].unique()))}
    out: list[dict[str, Any]] = []
    for (algorithm, x), group in last.groupby(["algorithm", axis]):
        share = group.sort_values("seed")["cells_per_slot"].to_numpy(dtype=float)
        out.append(
            {
                "algorithm": str(algorithm),
                "x": float(x),
                "seeds": int(share.size),
                "min": float(share.min()),
                "mean": float(share.mean()),
                "max": float(share.max()),
                "seeds_met": int((share >= SEARCH_SHARE).sum()),
            }
        )
    out.sort(key=lambda e: (order[e["algorithm"]], e["x"]))
    return out


def bound_table(
    final: pd.DataFrame,
    per_seed: pd.DataFrame,
    sweep: str,
    scenarios: dict[tuple[int, float, float], Any] | None = None,
) -> list[dict[str, Any]]:
    """At each x: the mean over seeds of every algorithm, the zero-delay and the tight bound
    (of the cells' scenario there, ``scenarios`` as in ``figures.FigureInputs``)."""
    axis = CLAIM_AXES[sweep]
    fixed = {c: figures._single_value(final, c, sweep) for c in figures.SCENARIO_AXES if c != axis}
    preset = figures._preset(final)
    means = per_seed.groupby(["algorithm", axis])["avg_uncertainty"].mean()
    out = []
    for x in sorted(per_seed[axis].unique()):
        point = {**fixed, axis: x}
        out.append(
            {
                "x": float(x),
                "mean_u": {
                    str(a): float(means[(a, x)])
                    for a in figures._ordered(per_seed["algorithm"].unique())
                    if (a, x) in means.index
                },
                "bound": figures._bound(point["pairs"], point["detection_accuracy"]),
                "tight_bound": figures._tight_bound(point, preset, scenarios),
            }
        )
    return out


# ----------------------------------------------------------------------------- output


def _p(x: float) -> str:
    return "n/a" if math.isnan(x) else f"{x:.3g}"


def claims_markdown(report: ClaimsReport) -> str:
    """``claims.md``: a summary table of verdicts, then every (sweep, baseline, x) row."""
    lines = [
        "# Claims: MA-SD3 against the paper's reported reductions",
        "",
        f"Results `{report.results_dir}`, scale `{report.scale}`. Metric: final evaluation "
        "avg_uncertainty (mean over cells of u at episode end; evaluation episodes at the end of "
        "training, averaged per seed). Reduction = 1 - mean(U_MA-SD3) / mean(U_baseline) over "
        "seeds matched between the two, with a 95% paired percentile bootstrap CI "
        f"({stats.N_RESAMPLES} resamples, seed {stats.BOOTSTRAP_SEED}). Test: paired t-test on "
        "log U, two-sided, Holm-corrected across the values of each sweep; exact Wilcoxon "
        "signed-rank alongside (its smallest two-sided p with n seeds is 2/2^n, so n < 6 "
        "cannot reach 0.05). Paper (Sec. IV, Fig. 3): reductions of up to 19% (MA-TD3), 34% "
        "(MA-DDPG), 27% (SD3), 32% (MA-SD3-TP) over the detection-accuracy sweep.",
        "",
    ]
    for sweep, spec in report.specs.items():
        lines.append(
            f"- {sweep}: spec `{spec['path']}` (sha256 {spec['sha256'][:12]}), "
            f"missing cells: {report.missing_cells.get(sweep, 0)}"
        )
    for sweep in report.absent_sweeps:
        lines.append(f"- {sweep}: no results in this folder (skipped)")
    lines += [
        "",
        "## Summary",
        "",
        "| sweep | baseline | paper | best reduction [95% CI] | MA-SD3 lower at | significant | verdict |",
        "|---|---|---|---|---|---|---|",
    ]
    for v in report.verdicts:
        paper = "–" if v.paper_reduction is None else f"up to {100 * v.paper_reduction:.0f}%"
        best = "–" if v.best_reduction is None else f"{_ci_text(v.best_reduction)} at {v.best_x:g}"
        lines.append(
            f"| {v.sweep} | {figures.LABELS.get(v.baseline, v.baseline)} | {paper} | {best} | "
            f"{v.lower_at}/{v.n_values} | {v.significant_lower}/{v.n_values} | {v.verdict} |"
        )
    for sweep in report.specs:
        sweep_rows = [r for r in report.rows if r.sweep == sweep]
        if not sweep_rows:
            continue
        axis = sweep_rows[0].axis
        lines += [
            "",
            f"## {_heading(sweep)} ({'convergence spec' if sweep == 'convergence' else axis})",
            "",
            f"| baseline | {axis} | seeds | U MA-SD3 | U baseline | reduction [95% CI] | t p | "
            "Holm p | Wilcoxon p | P(MA-SD3 < baseline) | d_z (log U) |",
            "|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for r in sweep_rows:
            lines.append(
                f"| {figures.LABELS.get(r.baseline, r.baseline)} | {r.x:g} | {len(r.seeds)} | "
                f"{r.treatment_mean:.4g} | {r.baseline_mean:.4g} | {_ci_text(r.reduction)} | "
                f"{_p(r.test.t_p_value)} | {_p(r.holm_p)} | {_p(r.test.wilcoxon_p_value)} | "
                f"{r.p_improvement:.2f} | {r.test.effect_size_dz:.2f} |"
            )
    for sweep, entries in report.bounds.items():
        if not entries:
            continue
        algorithms = list(entries[0]["mean_u"])
        lines += [
            "",
            f"## {_heading(sweep)}: mean final U next to the lower bounds",
            "",
            "Zero-delay bound: env_model §5 (one cell per pair per slot, at most 180 slots). "
            f"Tight bound: {figures.TIGHT_BOUND_TEXT}.",
            "",
            f"| {CLAIM_AXES[sweep]} | "
            + " | ".join(figures.LABELS.get(a, a) for a in algorithms)
            + " | zero-delay bound | tight bound |",
            "|---" * (len(algorithms) + 3) + "|",
        ]
        for e in entries:
            values = " | ".join(
                f"{e['mean_u'][a]:.4g}" if a in e["mean_u"] else "–" for a in algorithms
            )
            lines.append(f"| {e['x']:g} | {values} | {e['bound']:.3g} | {e['tight_bound']:.3g} |")
    lines += _search_markdown(report)
    return "\n".join(lines) + "\n"


def _search_markdown(report: ClaimsReport) -> list[str]:
    """The "every learner searches" section: a table per sweep, algorithms x values."""
    if not any(report.search.values()):
        return []
    lines = [
        "",
        "## Every learner searches? Cells per pair over slots at the end of training",
        "",
        f"Target (issue 8): distinct cells per pair >= {SEARCH_SHARE:g} x its slots, at each "
        "seed's last evaluation (diagnostics column `cells_per_slot`, "
        "`results.load_diagnostics`). Entries: min-max over seeds (seeds at or above the "
        "target / seeds); bold where every seed reaches it. The start cell counts, so episodes of "
        "a few slots can exceed 1; on the 100-cell map the share falls with the episode's "
        "length (a pair that flies more slots than there are cells left must revisit), so it "
        "compares runs of similar length only.",
    ]
    for sweep, entries in report.search.items():
        if not entries:
            continue
        xs = sorted({e["x"] for e in entries})
        by = {(e["algorithm"], e["x"]): e for e in entries}
        algorithms = list(dict.fromkeys(e["algorithm"] for e in entries))
        met = [a for a in algorithms if all(by[(a, x)]["seeds_met"] == by[(a, x)]["seeds"]
                                            for x in xs if (a, x) in by)]  # fmt: skip
        lines += [
            "",
            f"### {_heading(sweep)} ({CLAIM_AXES[sweep]})",
            "",
            "Every seed at every value: "
            + (", ".join(figures.LABELS.get(a, a) for a in met) if met else "none")
            + ".",
        ]
        if report.search_missing.get(sweep):
            lines += [
                "",
                "No stored diagnostics (cells written before diagnostics existed), so not "
                "shown: "
                + ", ".join(figures.LABELS.get(a, a) for a in report.search_missing[sweep])
                + ".",
            ]
        lines += [
            "",
            "| algorithm | " + " | ".join(f"{x:g}" for x in xs) + " |",
            "|---" * (len(xs) + 1) + "|",
        ]
        for a in algorithms:
            cells = []
            for x in xs:
                e = by.get((a, x))
                if e is None:
                    cells.append("–")
                    continue
                text = f"{e['min']:.2f}-{e['max']:.2f} ({e['seeds_met']}/{e['seeds']})"
                cells.append(f"**{text}**" if e["seeds_met"] == e["seeds"] else text)
            lines.append(f"| {figures.LABELS.get(a, a)} | " + " | ".join(cells) + " |")
    return lines


def write_claims(
    report: ClaimsReport,
    out_dir: str | Path,
    *,
    overwrite: bool = False,
    revision: dict[str, Any] | None = None,
) -> tuple[Path, Path]:
    """Write ``claims.md`` and ``claims.json`` into ``out_dir``.

    Claims made from another results folder or scale are never replaced unless ``overwrite``
    (:func:`uavsearch.figures.check_overwrite`). ``revision``: the code revision to record
    (default: now, ignoring changes inside ``out_dir`` and the results folder).
    """
    results.check_writable(out_dir, "out")
    specs = {"claims": {sweep: entry["path"] for sweep, entry in report.specs.items()}}
    figures.check_overwrite(
        out_dir, ["claims"], report.results_dir, report.scale, overwrite, specs=specs
    )
    if revision is None:
        revision = figures.code_revision([out_dir, report.results_dir])
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    md = out / "claims.md"
    md_bytes = claims_markdown(report).encode()
    js = out / "claims.json"
    payload = report.to_dict()
    payload["claims_md_sha256"] = hashlib.sha256(md_bytes).hexdigest()
    payload["code_revision"] = revision
    payload["package_versions"] = figures.package_versions()
    text = json.dumps(figures.json_safe(payload), indent=2, sort_keys=True, allow_nan=False)
    write_files({md: md_bytes, js: (text + "\n").encode()})  # both or neither
    return md, js


def short_verdict(verdict: str) -> str:
    """The head of a verdict ("not reproduced", "direction reproduced, magnitude smaller")."""
    return verdict.split(":", 1)[0]


def rich_table(report: ClaimsReport):  # -> rich.table.Table
    """The summary table for the terminal: short verdicts, so it fits 80 columns.

    The full verdict sentences are in ``claims.md``.
    """
    from rich.table import Table

    table = Table(
        title=f"MA-SD3 vs the paper's claims ({report.results_dir}, {report.scale})",
        caption="full verdicts: claims.md",
    )
    for name in (
        "sweep",
        "baseline",
        "paper",
        "best reduction [95% CI]",
        "lower",
        "sig.",
        "verdict",
    ):
        table.add_column(name, overflow="fold", no_wrap=name in ("lower", "sig."))
    for v in report.verdicts:
        table.add_row(
            v.sweep,
            figures.LABELS.get(v.baseline, v.baseline),
            "–" if v.paper_reduction is None else f"≤{100 * v.paper_reduction:.0f}%",
            "–" if v.best_reduction is None else f"{_ci_text(v.best_reduction)} @ {v.best_x:g}",
            f"{v.lower_at}/{v.n_values}",
            f"{v.significant_lower}/{v.n_values}",
            short_verdict(v.verdict),
        )
    return table
