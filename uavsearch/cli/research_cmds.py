"""``uavsearch ablation`` and ``uavsearch tune``: the learning-recipe research commands.

Parsing only: the ablation is :mod:`uavsearch.ablation` on top of :func:`uavsearch.sweep.run_cells`;
tuning is :mod:`uavsearch.tuning` (Ray Tune search algorithms and schedulers).
"""

from __future__ import annotations

from pathlib import Path

import typer

from uavsearch.cli._common import DEVICE_HELP, check_writable, user_errors
from uavsearch.cli.train_cmds import parse_seeds

EXIT_INCOMPLETE = 1


def ablation(
    algorithm: str = typer.Option("ma_sd3", "--algo", help="The learner to ablate."),
    scale: str = typer.Option("quick", "--scale", help="smoke, quick or paper."),
    seeds: str = typer.Option("0-4", "--seeds", help="Reporting seeds, e.g. 0-4 or 0,2,5-7."),
    recipe: str = typer.Option(
        "v3", "--recipe", help="The recipe preset to ablate (v1, v2 or v3, the current one)."
    ),
    results_dir: Path | None = typer.Option(
        None, "--results", help="Results folder (default results/ablation-<scale>/)."
    ),
    out_dir: Path = typer.Option(Path("figures"), "--out", help="Where ablation.md/.json go."),
    backend: str = typer.Option("ray", "--backend", help="ray or serial."),
    address: str | None = typer.Option(
        None,
        "--address",
        help="Join a Ray cluster ('auto' or head host:port; default RAY_ADDRESS if set, "
        "else a private local Ray). See docs/cluster.md.",
    ),
    device: str = typer.Option("cpu", "--device", help=DEVICE_HELP),
    cpus_per_trial: int = typer.Option(1, "--cpus-per-trial", help="CPUs per trial."),
    quiet: bool = typer.Option(False, "--quiet", help="No per-cell progress lines."),
    overwrite: bool = typer.Option(
        False,
        "--overwrite",
        help="Replace an ablation table in --out of another learner, scale, recipe, seeds "
        "or results folder.",
    ),
) -> None:
    """The recipe with each element removed in turn, on the default scenario, with CIs and tests.

    Runs (or resumes) every variant x seed cell, then writes OUT/ablation.md and ablation.json.
    A table already in OUT made for another learner, scale, recipe, seed set or results
    folder is refused
    before anything runs (--overwrite replaces it).
    """
    with user_errors(interrupt_hint="re-run the same command to resume"):
        from uavsearch import ablation as ab
        from uavsearch import results
        from uavsearch.sweep import check_options, run_cells

        check_options(backend, None, cpus_per_trial, 1, address, device=device)
        seed_list = parse_seeds(seeds)
        variant_cells = ab.cells(algorithm, scale, seed_list, recipe)
        target = results_dir if results_dir is not None else Path("results") / f"ablation-{scale}"
        ab.check_overwrite(out_dir, algorithm, scale, recipe, seed_list, overwrite, target)
        check_writable(target, "results")
        check_writable(out_dir, "out")
        flat = [c for cfgs in variant_cells.values() for c in cfgs]
        typer.echo(
            f"ablation of {algorithm} (recipe {recipe}) at scale {scale}: "
            f"{len(variant_cells)} variants x {len(seed_list)} seed{'s' * (len(seed_list) != 1)} = "
            f"{len(flat)} cells -> {target}",
            err=True,
        )
        names: dict[str, list[str]] = {}  # a cell's variants, named in its progress lines
        for name, cfgs in variant_cells.items():
            for c in cfgs:
                names.setdefault(c.cell_id(), []).append(name)
        summary = run_cells(
            flat,
            target,
            backend=backend,
            cpus_per_trial=cpus_per_trial,
            progress=not quiet,
            device=device,
            address=address,
            labels={cell: f"variant {', '.join(n)}" for cell, n in names.items()},
        )
        typer.echo(summary.format(), err=True)
        if not summary.ok:
            raise typer.Exit(code=EXIT_INCOMPLETE)
        episodes = results.load(target, include={c.cell_id() for c in flat})
        table = ab.ablation_table(episodes, variant_cells, algorithm, scale, recipe)
        sc = flat[0].scenario
        assert sc is not None
        scenario_text = (
            f"K = {sc.pairs}, rho = {sc.detection_accuracy}, P_J = {sc.jammer_power_w} W, "
            f"preset paper; {len(seed_list)} seed{'s' * (len(seed_list) != 1)} ({seeds})"
        )
        for path in ab.write_table(table, out_dir, scenario_text, results_dir=target):
            typer.echo(str(path))


def tune(
    algorithms: str = typer.Option(
        "all", "--algo", help="Learners to tune, comma-separated, or 'all' (every env learner)."
    ),
    scale: str = typer.Option("quick", "--scale", help="smoke, quick or paper."),
    recipe: str = typer.Option("v3", "--recipe", help="Recipe preset the search starts from."),
    trials: int = typer.Option(8, "--trials", help="Trials per learner (the same for all)."),
    budget: int | None = typer.Option(
        None, "--budget", help="Training episodes per trial (default: the scale's budget)."
    ),
    eval_every: int | None = typer.Option(
        None, "--eval-every", help="Episodes between evaluations (default: the scale's)."
    ),
    seeds: str = typer.Option(
        "100-102", "--seeds", help="Tuning seeds (>= 100; disjoint from reporting seeds)."
    ),
    search: str = typer.Option("random", "--search", help="random or optuna (Ray Tune search)."),
    scheduler: str = typer.Option(
        "fifo",
        "--scheduler",
        help="fifo (every trial runs its whole budget) or asha (stops trials at rungs from "
        "their partway score: cheaper, and with several trials at once its stops depend on "
        "timing; see docs/recipe_tuning.md).",
    ),
    search_seed: int = typer.Option(0, "--search-seed", help="Seed of the search algorithm."),
    grace: int | None = typer.Option(
        None,
        "--grace",
        help="ASHA's first rung in episodes (default a quarter of the budget).",
    ),
    max_concurrent: int | None = typer.Option(
        None,
        "--max-concurrent",
        help="Trials at once (default: one per CPU). ASHA judges a trial against those that "
        "reached its rung first, so with several at once its stops depend on timing; 1 makes "
        "the search repeatable.",
    ),
    out: Path | None = typer.Option(
        None, "--out", help="Tuned settings file (default sweeps/tuned/<scale>.toml)."
    ),
    overwrite: bool = typer.Option(
        False,
        "--overwrite",
        help="Replace a --out file made with another search (otherwise refused before any "
        "trial runs); a file of the same search is resumed, not replaced.",
    ),
) -> None:
    """Tune every learner with the same Ray Tune search, trials and budget; write the choices.

    The file is read by `train --tuned` and specs with `tuned = true` that use the same recipe:
    the learner's settings at that scale become the chosen ones. Learners not tuned in this
    call keep their entry from an earlier file only if it was made with the same search (scale,
    recipe, trials, budget, seeds, searcher, scheduler, search seed, space); else the call is
    refused: every learner must get the same search. The file is written after every learner,
    and a rerun of the same search keeps the learners already in it (an interrupted search
    resumes); a new search needs another --out, or --overwrite to replace the old file.
    """
    with user_errors(
        interrupt_hint="re-run the same command to resume (learners already written are kept)"
    ):
        from uavsearch import tuning
        from uavsearch.errors import UserInputError
        from uavsearch.learner_config import RECIPES, recipe_settings
        from uavsearch.train import ENV_LEARNERS, SCALES

        if scale not in SCALES:
            raise UserInputError("scale", f"must be one of {', '.join(SCALES)}, got {scale!r}")
        if recipe not in RECIPES:
            raise UserInputError(
                "recipe", f"unknown recipe {recipe!r}; allowed: {', '.join(RECIPES)}"
            )
        names = (
            list(ENV_LEARNERS)
            if algorithms == "all"
            else [a.strip() for a in algorithms.split(",")]
        )
        bad = [a for a in names if a not in ENV_LEARNERS]
        if bad or not names or not all(names):
            shown = ", ".join(repr(a) for a in bad) if bad else repr(algorithms)
            raise UserInputError("algo", f"{shown}: allowed {', '.join(ENV_LEARNERS)} or all")
        twice = sorted({a for a in names if names.count(a) > 1})
        if twice:
            raise UserInputError("algo", f"lists {', '.join(twice)} twice")
        if not 0 <= search_seed <= 2**32 - 1:  # numpy's and Optuna's seed range
            raise UserInputError("search-seed", f"must be in 0..{2**32 - 1}, got {search_seed}")
        seed_list = tuning.check_tuning_seeds(parse_seeds(seeds), field="seeds")
        if trials < 1 or trials > 1000:
            raise UserInputError("trials", f"must be in 1..1000, got {trials}")
        budget = SCALES[scale].episodes if budget is None else budget
        eval_every = SCALES[scale].eval_every if eval_every is None else eval_every
        if budget < 1:
            raise UserInputError("budget", f"must be >= 1, got {budget}")
        if not 1 <= eval_every <= budget:
            raise UserInputError(
                "eval-every", f"must be in 1..{budget} (the budget), got {eval_every}"
            )
        if max_concurrent is not None and max_concurrent < 1:
            raise UserInputError("max-concurrent", f"must be >= 1, got {max_concurrent}")
        if grace is not None and not 1 <= grace <= budget:
            raise UserInputError("grace", f"must be in 1..{budget} (the budget), got {grace}")
        tuning.check_search(search, scheduler)
        if grace is not None and scheduler != "asha":
            raise UserInputError("grace", "applies to --scheduler asha only")
        if grace is not None and grace < eval_every:  # it was raised to eval_every silently
            raise UserInputError(
                "grace",
                f"must be >= --eval-every ({eval_every}): ASHA judges a trial at its "
                f"evaluations only, got {grace}",
            )
        # where train --tuned reads ($UAVSEARCH_TUNED_DIR or sweeps/tuned)
        target = (
            out if out is not None else (tuning.tuned_dir() or tuning.TUNED_DIR) / (f"{scale}.toml")
        )
        check_writable(target.parent, "out")
        recipe_fields = recipe_settings(recipe, scale)
        meta = {
            "scale": scale,
            "recipe": recipe,
            "trials": trials,
            "budget_episodes": budget,
            "eval_every": eval_every,
            "tuning_seeds": list(seed_list),
            "search": search,
            "scheduler": scheduler,
            "search_seed": search_seed,
            "metric": "final avg uncertainty, mean over tuning seeds (lower is better)",
            "space": {
                k: [str(x) for x in v] for k, v in tuning.search_space(recipe_fields, scale).items()
            },
        }
        if scheduler == "asha":  # the first rung ASHA uses
            meta["grace_episodes"] = max(eval_every, budget // 4 if grace is None else grace)
        if max_concurrent is not None:  # ASHA's stops depend on it (files without: none given)
            meta["max_concurrent"] = max_concurrent
        chosen: dict[str, dict] = {}
        if target.exists() and not target.is_file():
            raise UserInputError("out", f"{target} is a folder; give a .toml file")
        if target.is_file():
            old = tuning.read_tuned_file(target, "out")
            before = old.get("meta", {})
            differ = [
                k
                for k in (
                    "scale",
                    "recipe",
                    "trials",
                    "budget_episodes",
                    "eval_every",
                    "tuning_seeds",
                    "search",
                    "scheduler",
                    "search_seed",
                    "grace_episodes",
                    "max_concurrent",
                    "space",
                )
                if before.get(k) != meta.get(k)
            ]
            same = not differ
            if not same and not overwrite:
                changes = "; ".join(_change(k, before.get(k), meta.get(k)) for k in differ)
                raise UserInputError(
                    "out",
                    f"{target} holds the settings of another search ({changes}); give another "
                    "--out, or --overwrite to replace it (specs with tuned = true read this file)",
                )
            if not same:  # --overwrite: a new search keeps nothing of the old file
                old = {}
            kept = {a: v for a, v in old.items() if a in ENV_LEARNERS and a not in names}
            if same:  # an interrupted search resumes: learners already done are kept
                done = [a for a in names if a in old and isinstance(old[a], dict)]
                kept.update({a: old[a] for a in done})
                names = [a for a in names if a not in done]
                for a in done:
                    typer.echo(f"{a}: kept from {target} (same search)", err=True)
            chosen.update(kept)
        for name in names:  # every learner's trials must build before the first search starts
            tuning.trial_space(
                name,
                scale,
                budget=budget,
                eval_every=eval_every,
                recipe_fields=recipe_fields,
                seeds=seed_list,
                searcher=search,
            )
        for name in names:
            typer.echo(
                f"tuning {name}: {trials} trials x {budget} episodes x {len(seed_list)} "
                f"seed{'s' * (len(seed_list) != 1)}",
                err=True,
            )
            outcome = tuning.tune_learner(
                name,
                scale,
                trials=trials,
                budget=budget,
                eval_every=eval_every,
                recipe_fields=recipe_fields,
                seeds=seed_list,
                searcher=search,
                scheduler=scheduler,
                search_seed=search_seed,
                grace_period=grace,
                max_concurrent=max_concurrent,
            )
            chosen[name] = {
                **recipe_fields,
                **outcome.best,
                "result": {
                    "best_avg_uncertainty": outcome.best_metric,
                    "trials": outcome.trials,
                    "trials_stopped_early": outcome.trials_stopped_early,
                    **_code_revision(),
                    # every trial, best first: its point, its last score, where it stopped
                    "table": outcome.table,
                },
            }
            typer.echo(f"  best {outcome.best_metric:.4f}: {outcome.best}", err=True)
            tuning.write_tuned(target, meta, chosen)  # after every learner: nothing is lost
        if not names:
            tuning.write_tuned(target, meta, chosen)
        typer.echo(str(target))


def _code_revision() -> dict[str, object]:
    """The commit that ran a learner's search (and whether the checkout differed from it)."""
    from uavsearch import provenance

    revision, dirty = provenance.git_revision()
    out: dict[str, object] = {"code_revision": revision or "unknown"}
    if dirty is not None:
        out["code_dirty"] = dirty
    return out


def _change(key: str, old: object, new: object) -> str:
    """``trials 1 in the file, 2 here``; for the search space, the settings whose ranges
    differ (the whole space is long)."""
    if isinstance(old, dict) and isinstance(new, dict):
        keys = sorted(k for k in {*old, *new} if old.get(k) != new.get(k))
        return f"{key}: the ranges of {', '.join(keys)} differ"

    def short(value: object) -> str:
        text = "none" if value is None else str(value)
        return text if len(text) <= 40 else text[:37] + "..."

    return f"{key} {short(old)} in the file, {short(new)} here"


def register(app: typer.Typer) -> None:
    """Add the research commands to the uavsearch app."""
    app.command("ablation")(ablation)
    app.command("tune")(tune)
