"""Equal-budget hyper-parameter tuning on Ray Tune, and the committed tuned settings (issue 8).

Fairness rules (DESIGN.md decision 8), enforced here rather than by convention:

- every learner is searched over the same space (:data:`SEARCH_SPACE`), with the same number of
  trials, the same training budget per trial, the same scheduler and the same search seed;
- trials train on *tuning seeds* (:data:`TUNING_SEEDS`, 100 and up) that are disjoint from the
  reporting seeds of the sweep specs (0-99): :func:`check_tuning_seeds` refuses an overlap;
- the metric is the mean over the tuning seeds of the final-evaluation average uncertainty
  (lower is better), reported to Tune after every evaluation so ASHA (opt-in) can stop weak
  trials early. The default scheduler is FIFO, every trial to its whole budget: on the quick
  search of recipe v3 (4 points, 2 tuning seeds) ASHA's rung at half the budget stopped the
  point that ranked first at the end for MA-SD3 and MA-TD3, and which trials it stopped
  depended on which reached the rung first (docs/recipe_tuning.md).

The chosen settings are written to ``sweeps/tuned/<scale>.toml`` (one table per learner plus a
``[meta]`` table that records the budget and the recipe the search started from);
:func:`tuned_settings` reads them, and ``RunConfig.from_scale(..., tuned=True)`` applies them
(explicit overrides win). Tuned settings are opt-in (``train --tuned``, a spec's
``tuned = true``): committing a tuned file never changes what an existing spec or command runs,
and a run asks for them only with the recipe they were tuned on. Ray is imported only inside
:func:`tune_learner`, like :mod:`uavsearch.sweep`.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import functools
import importlib.util
import logging
import math
import os
import re
import shutil
import tempfile
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from uavsearch.errors import UserInputError

#: Seeds the tuner trains on; the sweep specs report seeds below this (checked).
TUNING_SEEDS: tuple[int, ...] = (100, 101, 102)
REPORTING_SEED_LIMIT = 100
#: The folder of the committed per-scale files (``<repo>/sweeps/tuned``).
TUNED_DIR = Path(__file__).resolve().parent.parent / "sweeps" / "tuned"
#: Environment variable that points at another folder of tuned files (or "off" for none).
TUNED_DIR_ENV = "UAVSEARCH_TUNED_DIR"

#: The search space, the same for every learner: (kind, low, high) or ("choice", values).
SEARCH_SPACE: dict[str, tuple[Any, ...]] = {
    "actor_lr": ("loguniform", 1e-4, 3e-3),
    "critic_lr": ("loguniform", 1e-4, 3e-3),
    "actor_preact_penalty": ("loguniform", 1e-4, 3e-2),
    "exploration_noise": ("uniform", 0.05, 0.3),
    "gamma": ("choice", (0.9, 0.95, 0.99)),
    "update_every": ("choice", (1, 2)),
    "actor_bc_weight": ("loguniform", 3.0, 100.0),
}
SEARCHERS = ("random", "optuna")


def recipe_point(recipe_fields: Mapping[str, Any], scale: str) -> dict[str, Any]:
    """The recipe's own values of the fields it is searched over: the first trial of every
    search. A :data:`SEARCH_SPACE` field whose recipe value lies outside its range (the paper
    recipe's penalty 0, the cloning weight 0 of recipes without cloning) is not searched, so a
    search never switches a recipe element on."""
    from uavsearch.learner_config import LearnerConfig

    at_recipe = LearnerConfig.from_scale(scale, **recipe_fields)
    point = {}
    for name, spec in SEARCH_SPACE.items():
        value = getattr(at_recipe, name)
        inside = value in spec[1] if spec[0] == "choice" else spec[1] <= value <= spec[2]
        if inside:
            point[name] = value
    return point


def search_space(recipe_fields: Mapping[str, Any], scale: str) -> dict[str, tuple[Any, ...]]:
    """The part of :data:`SEARCH_SPACE` searched from a recipe (the fields of
    :func:`recipe_point`), so the recipe's own point is always inside the space."""
    return {name: SEARCH_SPACE[name] for name in recipe_point(recipe_fields, scale)}


SCHEDULERS = ("asha", "fifo")
METRIC = "eval_avg_uncertainty"


def check_tuning_seeds(seeds: Sequence[int], field: str = "tuning_seeds") -> tuple[int, ...]:
    """Tuning seeds must be >= :data:`REPORTING_SEED_LIMIT` (disjoint from reporting seeds)."""
    seeds = tuple(int(s) for s in seeds)
    if not seeds:
        raise UserInputError(field, "needs at least one seed")
    low = [s for s in seeds if s < REPORTING_SEED_LIMIT]
    if low:
        raise UserInputError(
            field,
            f"must be >= {REPORTING_SEED_LIMIT} (seeds below are reporting seeds), got {low}",
        )
    return seeds


# ----------------------------------------------------------------------------- tuned files


def tuned_dir() -> Path | None:
    """The folder of tuned files in use (None when ``UAVSEARCH_TUNED_DIR=off``)."""
    value = os.environ.get(TUNED_DIR_ENV)
    if value is None:
        return TUNED_DIR
    return None if value.lower() == "off" else Path(value)


@functools.lru_cache(maxsize=16)
def _read(path: Path, mtime_ns: int) -> dict[str, Any]:
    try:
        with open(path, "rb") as handle:
            return tomllib.load(handle)
    except tomllib.TOMLDecodeError as exc:
        raise UserInputError("tuned", f"{path} is not valid TOML ({exc})") from None


def infer_recipe(algorithm: str, scale: str, learner: Mapping[str, Any] | None) -> str:
    """The learning recipe a stored learner config runs, as the ``results`` summary names it:
    ``paper``, ``v3``, ``v3 tuned`` (the committed ``uavsearch tune`` choices for it), and
    ``v3 +2`` for the nearest of those with 2 other settings changed (``--set``; the
    ``softmax_beta`` axis not counted); ``-`` for a baseline."""
    from pydantic import ValidationError

    from uavsearch.learner_config import LearnerConfig

    if not learner:
        return "-"
    try:
        given = LearnerConfig.model_validate(dict(learner)).to_dict()
        folder = tuned_dir()
        path = None if folder is None else folder / f"{scale}.toml"
        stamp = path.stat().st_mtime_ns if path is not None and path.is_file() else None
        candidates = _recipe_candidates(algorithm, scale, str(folder), stamp)
    except (ValidationError, UserInputError):
        return "?"

    def changed(expected: Mapping[str, Any]) -> int:
        return sum(1 for k, v in given.items() if k != "softmax_beta" and expected.get(k) != v)

    name, preset = min(candidates, key=lambda c: changed(c[1]))  # first of equals: untuned
    n = changed(preset)
    return name if n == 0 else f"{name} +{n}"


@functools.lru_cache(maxsize=64)
def _recipe_candidates(
    algorithm: str, scale: str, folder: str, stamp: int | None
) -> tuple[tuple[str, dict[str, Any]], ...]:
    """(name, learner dict) of every recipe at ``scale`` and, where a tuned file holds
    ``algorithm`` for it, its tuned form: computed once per summary, not per group
    (``folder`` / ``stamp``: the tuned folder in use and its file's mtime, so a changed or
    switched-off file is read again)."""
    from pydantic import ValidationError

    from uavsearch.learner_config import RECIPES, LearnerConfig

    candidates = []
    for recipe in RECIPES:
        preset = LearnerConfig.from_scale(scale, recipe).to_dict()
        candidates.append((recipe, preset))
        with contextlib.suppress(UserInputError, ValidationError):  # no (valid) tuned file
            tuned = LearnerConfig(**{**preset, **tuned_settings(scale, algorithm, recipe)})
            candidates.append((f"{recipe} tuned", tuned.to_dict()))
    return tuple(candidates)


def tuned_settings(scale: str, algorithm: str, recipe: str = "paper") -> dict[str, Any]:
    """LearnerConfig values ``uavsearch tune`` chose for ``algorithm`` at ``scale``.

    The file must exist, hold ``algorithm`` and have been tuned from ``recipe`` (its
    ``[meta] recipe``); otherwise one clear :class:`UserInputError` (field ``tuned``) says which.
    """
    folder = tuned_dir()
    if folder is None:
        raise UserInputError("tuned", f"{TUNED_DIR_ENV}=off: no tuned settings in use")
    path = folder / f"{scale}.toml"
    if not path.is_file():
        raise UserInputError(
            "tuned",
            f"no tuned settings for scale {scale!r} ({path} does not exist); run "
            f"'uavsearch tune --algo all --scale {scale} --recipe {recipe}' first",
        )
    data = _read(path, path.stat().st_mtime_ns)
    meta = data.get("meta")
    tuned_on = meta.get("recipe") if isinstance(meta, dict) else None
    if tuned_on is None:
        raise UserInputError(
            "tuned", f"{path} has no [meta] recipe: not a file written by 'uavsearch tune'"
        )
    if tuned_on != recipe:
        raise UserInputError(
            "tuned",
            f"{path} was tuned on recipe {tuned_on!r}, this run uses recipe {recipe!r}; "
            f"use recipe {tuned_on!r} (--recipe {tuned_on}) or tune recipe {recipe}",
        )
    if not isinstance(data.get(algorithm), dict):
        held = sorted(k for k, v in data.items() if k != "meta" and isinstance(v, dict))
        raise UserInputError(
            "tuned",
            f"{path} has no settings for {algorithm!r}; it holds {', '.join(held) or 'none'}",
        )
    settings = {k: v for k, v in data[algorithm].items() if not isinstance(v, dict)}
    if "hidden_sizes" in settings:
        settings["hidden_sizes"] = tuple(settings["hidden_sizes"])
    return settings


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else ("nan" if value != value else "inf")
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, Mapping):  # an inline table (rows of a list)
        items = (f"{_toml_key(k)} = {_toml_value(v)}" for k, v in value.items())
        return "{ " + ", ".join(items) + " }" if value else "{}"
    raise TypeError(f"cannot write {value!r} to TOML")


def _toml_key(key: str) -> str:
    return key if re.fullmatch(r"[A-Za-z0-9_-]+", key) else _toml_value(str(key))


def write_tuned(
    path: Path, meta: Mapping[str, Any], chosen: Mapping[str, Mapping[str, Any]]
) -> None:
    """Write (atomically) ``[meta]`` and one table per learner; nested dicts become subtables."""
    lines = [
        "# Written by `uavsearch tune`; read by `train --tuned` and specs with `tuned = true`.",
        "",
    ]

    def table(name: str, values: Mapping[str, Any]) -> None:
        lines.append(f"[{name}]")
        subtables = {k: v for k, v in values.items() if isinstance(v, Mapping)}
        for key, value in values.items():
            if key not in subtables:
                lines.append(f"{key} = {_toml_value(value)}")
        lines.append("")
        for key, value in subtables.items():
            table(f"{name}.{key}", value)

    table("meta", meta)
    for algorithm in sorted(chosen):
        table(algorithm, chosen[algorithm])
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text("\n".join(lines))
    os.replace(tmp, path)


# ----------------------------------------------------------------------------- tuning


@dataclass
class TuneOutcome:
    """What one learner's search found."""

    algorithm: str
    best: dict[str, Any]
    best_metric: float
    trials: int
    trials_stopped_early: int
    table: list[dict[str, Any]] = field(default_factory=list)


def _param_space(tune: Any, searched: Mapping[str, tuple[Any, ...]]) -> dict[str, Any]:
    space: dict[str, Any] = {}
    for name, spec in searched.items():
        kind = spec[0]
        if kind == "loguniform":
            space[name] = tune.loguniform(spec[1], spec[2])
        elif kind == "uniform":
            space[name] = tune.uniform(spec[1], spec[2])
        else:
            space[name] = tune.choice(list(spec[1]))
    return space


def trial_configs(config: Mapping[str, Any]) -> list[Any]:
    """The RunConfigs one trial trains (one per tuning seed) for a point of the param space;
    bad values raise :class:`UserInputError` (seed errors name ``seeds``)."""
    from uavsearch import train

    learner = {k: config[k] for k in config["searched"]}
    cfgs = []
    for s in config["seeds"]:
        try:
            cfg = train.RunConfig.from_scale(
                config["algorithm"],
                config["scale"],
                seed=int(s),
                budget=int(config["budget"]),
                eval_every=int(config["eval_every"]),
                **config["scenario"],
                **{**config["recipe_fields"], **learner},  # the sampled values win
            )
        except UserInputError as exc:
            if exc.field == "seed":
                raise UserInputError("seeds", f"seed {s}: {exc.message}") from None
            raise
        cfgs.append(cfg)
    return cfgs


def _trial(config: dict[str, Any]) -> None:
    """Tune function trainable: train the tuning seeds as one stack, report after evaluations."""
    from ray import tune

    from uavsearch import train
    from uavsearch.sweep import _limit_torch_threads

    _limit_torch_threads(int(config["cpus"]))
    cfgs = trial_configs(config)
    every = int(config["eval_every"])
    # each seed's evaluation at each evaluated episode not reported yet: the seeds of a stack
    # reach an episode at their own pace, so the mean at episode e waits for every seed's own
    # evaluation at e (a seed's latest evaluation may be from a later episode)
    evals: dict[int, dict[int, float]] = {cfg.seed: {} for cfg in cfgs}
    reported = [-1]

    def progress(p: Any) -> None:
        done = p.train_episodes_done
        if math.isnan(p.last_eval) or done % every or done <= reported[0]:
            return
        evals[p.seed][done] = p.last_eval
        complete = set.intersection(*(set(e) for e in evals.values()))
        for episode in sorted(complete):
            reported[0] = episode
            values = [e.pop(episode) for e in evals.values()]
            tune.report({METRIC: sum(values) / len(values), "train_episodes": episode})
        for e in evals.values():  # an episode below a reported one is never reported
            for episode in [x for x in e if x <= reported[0]]:
                del e[episode]

    # a diverged seed fails the trial at once (its metric needs every seed)
    results = train.run_stack(cfgs, progress=progress, stop_on_divergence=True)
    finals = []
    for result in results:
        rows = [r for r in result.episodes if r["phase"] == "eval"]
        end = max(r["train_episodes_done"] for r in rows)
        finals.append(
            sum(r["avg_uncertainty"] for r in rows if r["train_episodes_done"] == end)
            / sum(1 for r in rows if r["train_episodes_done"] == end)
        )
    tune.report({METRIC: sum(finals) / len(finals), "train_episodes": int(config["budget"])})


def check_search(searcher: str, scheduler: str) -> None:
    """:class:`UserInputError` unless ``searcher`` and ``scheduler`` are known names."""
    if searcher not in SEARCHERS:
        raise UserInputError("search", f"must be one of {', '.join(SEARCHERS)}, got {searcher!r}")
    if scheduler not in SCHEDULERS:
        raise UserInputError(
            "scheduler", f"must be one of {', '.join(SCHEDULERS)}, got {scheduler!r}"
        )


def read_tuned_file(path: Path, field: str = "out") -> dict[str, Any]:
    """The tables of a tuned-settings file written by ``uavsearch tune`` (it has a [meta]
    table); anything else at ``path`` is a :class:`UserInputError` naming ``field``."""
    try:
        data = tomllib.loads(path.read_text())
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise UserInputError(
            field, f"{path} is not a tuned-settings file ({exc}); give another path or remove it"
        ) from None
    if not isinstance(data.get("meta"), dict):
        raise UserInputError(
            field,
            f"{path} is not a tuned-settings file (no [meta] table); give another path or "
            "remove it",
        )
    return data


def trial_space(
    algorithm: str,
    scale: str,
    *,
    budget: int,
    eval_every: int,
    recipe_fields: Mapping[str, Any],
    scenario: Mapping[str, Any] | None = None,
    seeds: Sequence[int] = TUNING_SEEDS,
    searcher: str = "random",
    cpus_per_trial: int = 1,
) -> tuple[dict[str, Any], dict[str, Any]]:
    """(start point, fixed part of the param space) of a search, checked before Ray starts:
    the trial configs of the start point and of every searched field at each end of its range
    (each value of a choice) must build, and the searcher must be installed
    (:class:`UserInputError` otherwise).

    The first trial is the recipe itself (the same start point for every learner), so a
    search whose trials all run to the end never reports a choice worse than the untuned recipe
    on its own seeds; with ASHA the recipe's trial may itself be stopped at a rung, and the
    choice is then the best of the trials that ran to the end."""
    if searcher == "optuna" and importlib.util.find_spec("optuna") is None:
        # Ray's OptunaSearch imports without optuna and only asserts once constructed
        raise UserInputError(
            "search", "optuna is not installed; pip install optuna, or use --search random"
        )
    start = recipe_point(recipe_fields, scale)
    fixed: dict[str, Any] = {
        "searched": list(start),
        "algorithm": algorithm,
        "scale": scale,
        "budget": budget,
        "eval_every": eval_every,
        "seeds": list(seeds),
        "scenario": dict(scenario or {}),
        "recipe_fields": dict(recipe_fields),
        "cpus": cpus_per_trial,
    }
    trial_configs({**fixed, **start})
    for name in start:  # the space's corners, one field at a time (the checks are per field)
        kind, *values = SEARCH_SPACE[name]
        for value in values[0] if kind == "choice" else values:
            trial_configs({**fixed, **start, name: value, "seeds": fixed["seeds"][:1]})
    return start, fixed


def tune_learner(
    algorithm: str,
    scale: str,
    *,
    trials: int,
    budget: int,
    eval_every: int,
    recipe_fields: Mapping[str, Any],
    scenario: Mapping[str, Any] | None = None,
    seeds: Sequence[int] = TUNING_SEEDS,
    searcher: str = "random",
    scheduler: str = "fifo",
    search_seed: int = 0,
    grace_period: int | None = None,
    cpus_per_trial: int = 1,
    max_concurrent: int | None = None,
    storage: Path | None = None,
) -> TuneOutcome:
    """Search :func:`search_space` for ``algorithm`` with Ray Tune; return the best trial.

    ``recipe_fields`` are the recipe's values (the sampled ones win; the first trial evaluates
    the recipe's own values of the searched fields); ``grace_period`` is ASHA's
    first rung in episodes (default a quarter of the budget; a recipe that imitates a heuristic
    early should not be judged before the imitation ends); ``max_concurrent`` caps the trials
    run at once (default: as many as the CPUs hold). ASHA is asynchronous: a trial is judged at
    a rung against the trials that reached it before, so with several trials at once which
    ones it stops depends on their timing, and two runs of one search can choose differently;
    ``max_concurrent=1`` (or the ``fifo`` scheduler) makes the choice a function of the
    search alone. ``storage`` is where Tune keeps its own state (default: a temporary folder,
    removed after the search).
    """
    seeds = check_tuning_seeds(seeds)
    check_search(searcher, scheduler)
    if trials < 1:
        raise UserInputError("trials", f"must be >= 1, got {trials}")
    if grace_period is not None and not 1 <= grace_period <= budget:
        raise UserInputError("grace", f"must be in 1..budget ({budget}), got {grace_period}")
    if max_concurrent is not None and max_concurrent < 1:
        raise UserInputError("max_concurrent", f"must be >= 1, got {max_concurrent}")
    if grace_period is not None and grace_period < eval_every:
        raise UserInputError(
            "grace", f"must be >= eval_every ({eval_every}): ASHA judges at evaluations only"
        )
    from uavsearch import sweep

    start, fixed = trial_space(
        algorithm,
        scale,
        budget=budget,
        eval_every=eval_every,
        recipe_fields=recipe_fields,
        scenario=scenario,
        seeds=seeds,
        searcher=searcher,
        cpus_per_trial=cpus_per_trial,
    )
    searched = {name: SEARCH_SPACE[name] for name in start}
    for key, value in sweep._TUNE_ENV.items():
        os.environ.setdefault(key, value)
    import ray
    from ray import tune

    started_here = not ray.is_initialized()
    # Tune's own state is scratch (the choices go to the tuned file, a rerun resumes from it):
    # without ``storage`` it lives in a temporary folder removed after the search, never in
    # the working directory
    scratch = storage is None
    state = Path(tempfile.mkdtemp(prefix="uavsearch-tune-")) if storage is None else storage
    try:
        if started_here:
            sweep._init_ray(ray, None)
        if searcher == "optuna":
            from ray.tune.search.optuna import OptunaSearch

            search_alg: Any = OptunaSearch(
                metric=METRIC, mode="min", seed=search_seed, points_to_evaluate=[start]
            )
        else:
            from ray.tune.search.basic_variant import BasicVariantGenerator

            # Tune ignores max_concurrent_trials for a generator (it warns): the cap goes here
            search_alg = BasicVariantGenerator(
                random_state=search_seed,
                points_to_evaluate=[start],
                max_concurrent=max_concurrent or 0,
            )
        sched: Any = None
        if scheduler == "asha":
            from ray.tune.schedulers import ASHAScheduler

            sched = ASHAScheduler(
                time_attr="train_episodes",
                max_t=budget,
                grace_period=max(eval_every, budget // 4 if grace_period is None else grace_period),
                reduction_factor=3,
            )
        space = {**_param_space(tune, searched), **fixed}
        name = f"tune-{algorithm}-{_dt.datetime.now().strftime('%Y%m%d-%H%M%S')}"
        tuner = tune.Tuner(
            tune.with_resources(_trial, {"cpu": cpus_per_trial}),
            param_space=space,
            tune_config=tune.TuneConfig(
                metric=METRIC,
                mode="min",
                num_samples=trials,
                search_alg=search_alg,
                scheduler=sched,
                # a Searcher (Optuna) takes the cap here; the random generator took it above
                max_concurrent_trials=max_concurrent if searcher == "optuna" else None,
            ),
            run_config=tune.RunConfig(
                name=name,
                # Tune wants an absolute path or URI (a relative one fails in pyarrow)
                storage_path=str(state.resolve()),
                verbose=0,
            ),
        )
        # the per-trial result files are off (sweep._TUNE_ENV: the metrics come through
        # tune.report), so the result grid's "failed to fetch metrics" warning is noise
        with sweep._quiet_loggers("ray.tune.analysis.experiment_analysis", level=logging.ERROR):
            grid = tuner.fit()
    finally:
        if started_here:
            ray.shutdown()
        if scratch:
            shutil.rmtree(state, ignore_errors=True)
    table = []
    stopped = 0
    for i in range(len(grid)):
        res = grid[i]
        if res.metrics is None or METRIC not in res.metrics:
            continue
        episodes = int(res.metrics.get("train_episodes", 0))
        stopped += episodes < budget
        table.append(
            {
                **{k: (res.config or {})[k] for k in searched},
                METRIC: float(res.metrics[METRIC]),
                "train_episodes": episodes,
            }
        )
    complete = [r for r in table if r["train_episodes"] >= budget] or table
    if not complete:
        raise UserInputError("tune", f"no trial of {algorithm} reported a metric")
    best = min(complete, key=lambda r: r[METRIC])
    return TuneOutcome(
        algorithm=algorithm,
        best={k: best[k] for k in searched},
        best_metric=best[METRIC],
        trials=len(table),
        trials_stopped_early=stopped,
        table=sorted(table, key=lambda r: r[METRIC]),
    )
