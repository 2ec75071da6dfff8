"""Sweep specs: one TOML file per figure -> a validated :class:`SweepSpec` -> cells per scale.

A spec names the algorithms, the fixed scenario values, the grid axes and one section per scale::

    name = "accuracy"
    preset = "paper"
    algorithms = ["ma_sd3", "ma_td3", "greedy"]
    seeds = 10                       # a count (0..9) or an explicit list [0, 3, 7]
    recipe = "v3"                    # optional: the learners' recipe (tuned = true: its tune)
    [scenario]                       # fixed ScenarioConfig fields
    pairs = 4
    [learner]                        # optional: LearnerConfig settings over the recipe, for
    batch_size = 128                 #   every learner that uses them (as `train --set`)
    [grid]                           # axes: detection_accuracy, pairs, jammer_power_w, softmax_beta
    detection_accuracy = [0.3, 0.6, 0.9]
    [scales.smoke]                   # may override seeds, algorithms, grid values, run budget
    seeds = 1
    grid.detection_accuracy = [0.3, 0.6]
    run.budget = 2                   # training episodes
    run.min_env_steps = 500          # optional: train on past budget until this many env steps

A cell is one ``uavsearch.train.RunConfig`` (algorithm x grid point x seed). By default its run
budget is ``uavsearch.train.SCALES[scale]`` (via ``RunConfig.from_scale``), so a cell shared by
two specs (the convergence cell lies inside the accuracy, pairs and jammer grids) has the same
cell_id and is computed once. Every problem in a file raises
:class:`~uavsearch.errors.UserInputError` with field ``<file>:<key>`` before anything runs.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import tomllib
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any, NoReturn

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    PrivateAttr,
    StrictBool,
    StrictFloat,
    StrictInt,
    ValidationError,
    field_validator,
)

from uavsearch.baselines import BASELINES
from uavsearch.config import PRESETS, SEED_MAX, ScenarioConfig
from uavsearch.errors import UserInputError, did_you_mean
from uavsearch.learner_config import LearnerConfig
from uavsearch.train import ENV_ALGORITHMS, SCALES, SD3_FAMILY, UNUSED_SETTINGS, RunConfig

#: Algorithms a uavsearch sweep may list: the env learners and the non-learning baselines.
ALGORITHMS: tuple[str, ...] = ENV_ALGORITHMS
#: Learners with a softmax_beta: the only ones a softmax_beta axis may cross.
SD3_ALGORITHMS: tuple[str, ...] = tuple(a for a in ENV_ALGORITHMS if a in SD3_FAMILY)
#: RunConfig budget settings a scale section may override (``run.<name>``).
RUN_OVERRIDES: tuple[str, ...] = (
    "budget",
    "min_env_steps",
    "eval_every",
    "eval_episodes",
    "checkpoint_every",
)
#: Grid axes: three ScenarioConfig fields and one LearnerConfig field.
SCENARIO_AXES: tuple[str, ...] = ("detection_accuracy", "pairs", "jammer_power_w")
LEARNER_AXES: tuple[str, ...] = ("softmax_beta",)
AXES: tuple[str, ...] = SCENARIO_AXES + LEARNER_AXES
#: Most cells :meth:`SweepSpec.cells` builds unless its ``max_cells`` raises the limit
#: (``uavsearch sweep --max-cells``): a typo such as 1000 grid values fails fast instead of
#: filling memory and a night of compute.
MAX_CELLS = 10_000

Number = StrictInt | StrictFloat
#: ``bad(key, message)`` raises UserInputError(f"{file}:{key}", message).
Bad = Callable[[str, str], NoReturn]


class ScaleSection(BaseModel):
    """``[scales.<name>]``: what this scale changes relative to the top level."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    seeds: StrictInt | list[StrictInt] | None = Field(
        None, description="seed count (0..n-1) or explicit seeds; default: the top-level seeds"
    )
    algorithms: list[str] | None = Field(None, description="default: the top-level algorithms")
    grid: dict[str, list[Number]] = Field(
        default_factory=dict, description="axis values replacing the top-level grid's"
    )
    run: dict[str, StrictInt] = Field(
        default_factory=dict,
        description=(
            "RunConfig budget overrides: budget (episodes), min_env_steps (a floor of training "
            "env steps, learners only), eval_every, eval_episodes, checkpoint_every"
        ),
    )

    @field_validator("grid", mode="before")
    @classmethod
    def _misplaced_keys(cls, grid: Any) -> Any:
        # other names are checked against the spec's own axes (_check_semantics)
        return _check_axis_names(grid, set(cls.model_fields), unknown=False)


_MISPLACED = "is a key of the section above"


def _numbers(value: Any) -> bool:
    """A list of (non-bool) numbers: what an axis holds."""
    return isinstance(value, list) and all(
        isinstance(v, int | float) and not isinstance(v, bool) for v in value
    )


def _check_axis_names(grid: Any, section_keys: set[str], unknown: bool = True) -> Any:
    """Axis names first, before their values' types: a key of the section written below its
    ``[grid]`` table (TOML puts it in the table) is named as such, not as a bad axis value;
    ``unknown``: any other name that is not an axis is refused too."""
    if not isinstance(grid, dict):
        return grid  # pydantic's type error
    for axis in grid:
        if axis in AXES:
            continue
        hint = did_you_mean(axis, [*AXES, *section_keys])
        message = f"unknown axis {axis!r}; {hint}allowed axes: {', '.join(AXES)}"
        section = (
            "scenario"
            if axis in ScenarioConfig.model_fields
            else "learner"
            if axis in LearnerConfig.model_fields
            else None
        )
        if section is not None and axis not in section_keys:
            message = (
                f"{axis!r} is a {section} setting, not a grid axis (the grid crosses only "
                f"{', '.join(AXES)}): fix it in [{section}], one spec per value"
            )
        if axis in section_keys:
            message += (
                f" ({axis!r} {_MISPLACED}: TOML reads every key after a [table] header into "
                "that table, so write it before [grid])"
            )
        elif not unknown and _numbers(grid[axis]):
            continue  # a list of numbers: named against the spec's own axes later
        raise ValueError(message)
    return grid


class SweepSpec(BaseModel):
    """One figure's sweep: algorithms x grid x seeds, per scale. Build with :func:`load_spec`."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    name: str = Field(description="short id, e.g. 'accuracy'")
    description: str = ""
    preset: str = Field("paper", description="ScenarioConfig preset: paper or extended")
    recipe: str | None = Field(
        None, description="learning recipe of the learners (learner_config.RECIPES; None: paper)"
    )
    tuned: StrictBool = Field(
        False,
        description="apply the committed `uavsearch tune` settings of the recipe (learners only)",
    )
    algorithms: list[str]
    seeds: StrictInt | list[StrictInt] | None = None
    scenario: dict[str, Any] = Field(
        default_factory=dict, description="fixed ScenarioConfig fields"
    )
    learner: dict[str, Any] = Field(
        default_factory=dict,
        description=(
            "fixed LearnerConfig settings over the recipe (as `train --set`): every learner "
            "that uses a setting gets it (softmax_samples: the SD3 learners); baselines none"
        ),
    )
    grid: dict[str, list[Number]] = Field(default_factory=dict)
    scales: dict[str, ScaleSection]

    _source: str = PrivateAttr(default="<spec>")

    @field_validator("grid", mode="before")
    @classmethod
    def _known_axes(cls, grid: Any) -> Any:
        return _check_axis_names(grid, set(cls.model_fields))

    # ------------------------------------------------------------------------- per scale
    @property
    def source(self) -> str:
        """The file this spec was loaded from (used in error messages)."""
        return self._source

    def scale_names(self) -> list[str]:
        """Scales this spec defines, in file order."""
        return list(self.scales)

    def seeds_for(self, scale: str, first: int | None = None) -> list[int]:
        """Seeds of ``scale`` (a count n means 0..n-1), or the ``first`` of them."""
        seeds = self._seeds(scale)
        if isinstance(seeds, int):
            return list(range(seeds if first is None else min(first, seeds)))
        return list(seeds[:first])

    def seed_count(self, scale: str) -> int:
        """Number of seeds of ``scale``, without building the list (a count may be huge)."""
        seeds = self._seeds(scale)
        return seeds if isinstance(seeds, int) else len(seeds)

    def _seeds(self, scale: str) -> int | list[int]:
        seeds = self._section(scale).seeds
        seeds = self.seeds if seeds is None else seeds
        if seeds is None:  # checked at load; kept for specs built in code
            raise UserInputError(f"{self.source}:scales.{scale}.seeds", "no seeds given")
        return seeds

    def algorithms_for(self, scale: str) -> list[str]:
        """Algorithms of ``scale``."""
        section = self._section(scale)
        return list(self.algorithms if section.algorithms is None else section.algorithms)

    def grid_for(self, scale: str) -> dict[str, list[Any]]:
        """Axis -> values at ``scale`` (the top-level grid with this scale's overrides)."""
        return {**self.grid, **self._section(scale).grid}

    def points(self, scale: str) -> list[dict[str, Any]]:
        """Every grid point at ``scale`` (cartesian product, axes in file order)."""
        return list(self.iter_points(scale))

    def iter_points(self, scale: str) -> Iterator[dict[str, Any]]:
        """The grid points of :meth:`points`, one at a time (nothing is built up front)."""
        grid = self.grid_for(scale)
        axes = list(grid)
        for values in itertools.product(*grid.values()):
            yield dict(zip(axes, values, strict=True))

    def point_count(self, scale: str) -> int:
        """Number of grid points at ``scale``, from the axis lengths alone."""
        return math.prod(len(values) for values in self.grid_for(scale).values())

    def cell_count(self, scale: str) -> int:
        """Number of cells at ``scale`` (algorithms x grid points x seeds), counted from the
        axes without building any cell; :meth:`cells` returns at most this many."""
        return len(self.algorithms_for(scale)) * self.point_count(scale) * self.seed_count(scale)

    def check_size(self, scale: str, max_cells: int | None = MAX_CELLS) -> int:
        """The cell count at ``scale``; UserInputError above ``max_cells`` (None: no limit)."""
        count = self.cell_count(scale)
        if max_cells is not None and count > max_cells:
            raise UserInputError(
                "max_cells",
                f"{self.source} has {count:,} cells at scale {scale}, above the limit of "
                f"{max_cells:,}; check its grid and seeds, or pass --max-cells {count} to run "
                "them all",
            )
        return count

    def cells(self, scale: str, max_cells: int | None = MAX_CELLS) -> list[RunConfig]:
        """One RunConfig per (algorithm, grid point, seed) at ``scale``, without duplicates.

        The count is checked first (:meth:`check_size`): above ``max_cells`` nothing is built.
        """
        self.check_size(scale, max_cells)
        out: dict[str, RunConfig] = {}
        for algorithm in self.algorithms_for(scale):
            for point in self.iter_points(scale):
                for cfg in self.cells_at(scale, algorithm, point):
                    out.setdefault(cfg.cell_id(), cfg)
        return list(out.values())

    def cells_at(
        self,
        scale: str,
        algorithm: str,
        point: dict[str, Any],
        seeds: Sequence[int] | None = None,
    ) -> list[RunConfig]:
        """The cells of one (algorithm, grid point) at ``scale``: one per seed (a stack), or
        one per seed of ``seeds`` (default: all of the scale's seeds)."""
        section = self._section(scale)
        scenario = {**self.scenario, **_pick(point, SCENARIO_AXES)}
        learner = {**self.learner_settings(algorithm), **_pick(point, LEARNER_AXES)}
        try:
            return [
                RunConfig.from_scale(
                    algorithm,
                    scale,
                    seed,
                    preset=self.preset,
                    recipe=self.recipe,
                    tuned=self.tuned,
                    budget=section.run.get("budget"),
                    min_env_steps=section.run.get("min_env_steps"),
                    eval_every=section.run.get("eval_every"),
                    eval_episodes=section.run.get("eval_episodes"),
                    checkpoint_every=section.run.get("checkpoint_every"),
                    **scenario,
                    **learner,
                )
                for seed in (self.seeds_for(scale) if seeds is None else seeds)
            ]
        except UserInputError as exc:
            if exc.field == "tuned":  # the spec's key (no tuned file at this scale, ...)
                raise UserInputError(f"{self.source}:tuned", exc.message) from None
            name = exc.field.removeprefix("learner:")
            if name in self.learner:  # the spec's [learner] key
                raise UserInputError(f"{self.source}:learner.{name}", exc.message) from None
            raise

    def learner_settings(self, algorithm: str) -> dict[str, Any]:
        """The [learner] settings ``algorithm`` uses (``train.UNUSED_SETTINGS``; a baseline's
        are ignored by ``RunConfig.from_scale``)."""
        unused = UNUSED_SETTINGS.get(algorithm, ())
        return {k: v for k, v in self.learner.items() if k not in unused}

    def spec_hash(self) -> str:
        """Stable 16-hex sha256 of the validated content (not of the file's text)."""
        content = self.model_dump(mode="json")
        if content.get("recipe") is None:  # specs written before the field keep their hash
            content.pop("recipe", None)
        if not content.get("tuned"):  # likewise for untuned specs
            content.pop("tuned", None)
        if not content.get("learner"):  # and for specs without a [learner] section
            content.pop("learner", None)
        _floats_as_floats(content)
        canonical = json.dumps(content, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(canonical.encode()).hexdigest()[:16]

    def _section(self, scale: str) -> ScaleSection:
        if scale not in self.scales:
            raise UserInputError(
                "scale",
                f"{self.source} has no [scales.{scale}] section; allowed: {', '.join(self.scales)}",
            )
        return self.scales[scale]


def load_spec(path: str | Path) -> SweepSpec:
    """Read and validate a sweep spec; every problem raises UserInputError naming file and key."""
    path = Path(path)
    source = str(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise UserInputError(source, "no such spec file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise UserInputError(source, f"cannot read the spec file ({exc})") from None
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise UserInputError(source, f"malformed TOML: {exc}") from None
    return spec_from_dict(raw, source)


def spec_from_dict(raw: dict[str, Any], source: str = "<spec>") -> SweepSpec:
    """Validate an already-parsed spec (``source`` names it in errors)."""
    try:
        spec = SweepSpec.model_validate(raw)
    except ValidationError as exc:
        raise _spec_error(exc, raw, source) from None
    spec._source = source
    _check_semantics(spec, source)
    return spec


# ----------------------------------------------------------------------------- validation


def _check_semantics(spec: SweepSpec, source: str) -> None:
    """Everything pydantic's types cannot say: names, ranges, overlaps, per-scale values."""

    def bad(key: str, message: str) -> NoReturn:
        raise UserInputError(f"{source}:{key}", message)

    if spec.preset not in PRESETS:
        bad("preset", f"unknown preset {spec.preset!r}; allowed: {', '.join(PRESETS)}")
    from uavsearch.learner_config import RECIPES

    if spec.recipe is not None and spec.recipe not in RECIPES:
        bad("recipe", f"unknown recipe {spec.recipe!r}; allowed: {', '.join(RECIPES)}")
    if not spec.scales:
        bad("scales", f"needs at least one [scales.<name>] section; allowed: {', '.join(SCALES)}")
    for axis in spec.grid:
        if axis in spec.scenario:
            bad(f"scenario.{axis}", "is also a grid axis; give it in one place only")
    _check_algorithms(spec.algorithms, "algorithms", bad)
    _check_seeds(spec.seeds, "seeds", bad)
    _check_axes(spec.grid, "grid", bad)
    for name in spec.scenario:
        if name not in ScenarioConfig.model_fields:
            bad(
                f"scenario.{name}",
                f"unknown scenario field; allowed: {', '.join(ScenarioConfig.model_fields)}",
            )
    _check_field_types(spec.scenario, bad)
    try:
        ScenarioConfig.from_preset(spec.preset, **spec.scenario)
    except UserInputError as exc:
        bad(f"scenario.{exc.field}", exc.message)
    _check_learner_settings(spec, bad)

    for scale, section in spec.scales.items():
        where = f"scales.{scale}"
        if scale not in SCALES:
            bad(where, f"unknown scale {scale!r}; allowed: {', '.join(SCALES)}")
        if section.seeds is None and spec.seeds is None:
            bad(f"{where}.seeds", "no seeds: give seeds here or at the top level")
        _check_seeds(section.seeds, f"{where}.seeds", bad)
        if section.algorithms is not None:
            _check_algorithms(section.algorithms, f"{where}.algorithms", bad)
        for axis in section.grid:
            if axis not in spec.grid:
                allowed = ", ".join(spec.grid) or "none (the top-level [grid] is empty)"
                bad(f"{where}.grid.{axis}", f"not an axis of this spec; allowed: {allowed}")
        _check_axes(section.grid, f"{where}.grid", bad)
        _check_run_overrides(section.run, f"{where}.run", bad)
        if "min_env_steps" in section.run and all(
            a in BASELINES for a in spec.algorithms_for(scale)
        ):
            bad(f"{where}.run.min_env_steps", "applies to learners only (baselines do not train)")
        grid = spec.grid_for(scale)
        if "softmax_beta" in grid:
            others = [a for a in spec.algorithms_for(scale) if a not in SD3_ALGORITHMS]
            if others:
                bad(
                    f"{where}.algorithms" if section.algorithms else "algorithms",
                    f"a softmax_beta axis needs SD3 learners only ({', '.join(SD3_ALGORITHMS)}); "
                    f"got {', '.join(others)}",
                )
        _check_values(spec, scale, where, bad)
        _check_learner_values(spec, scale, bad)


def _check_algorithms(names: list[str], key: str, bad: Bad) -> None:
    if not names:
        bad(key, f"needs at least one algorithm; allowed: {', '.join(ALGORITHMS)}")
    for name in names:
        if name not in ALGORITHMS:
            bad(key, f"unknown algorithm {name!r}; allowed: {', '.join(ALGORITHMS)}")
    if len(set(names)) != len(names):
        bad(key, "lists an algorithm twice")


def _check_seeds(seeds: int | list[int] | None, key: str, bad: Bad) -> None:
    if seeds is None:
        return
    if isinstance(seeds, int):
        if not 1 <= seeds <= SEED_MAX + 1:  # seeds 0..n-1 must be valid seeds
            bad(key, f"a seed count must be in 1..{SEED_MAX + 1}, got {seeds}")
        return
    if not seeds:
        bad(key, "needs at least one seed")
    if any(not 0 <= s <= SEED_MAX for s in seeds):
        bad(key, f"seeds must be in 0..{SEED_MAX}, got {seeds}")
    if len(set(seeds)) != len(seeds):
        bad(key, "lists a seed twice")


def _check_axes(grid: dict[str, list[Any]], key: str, bad: Bad) -> None:
    for axis, values in grid.items():
        if not values:
            bad(f"{key}.{axis}", "needs at least one value")
        if axis == "pairs" and any(not isinstance(v, int) for v in values):
            bad(f"{key}.{axis}", f"pairs must be integers, got {values}")
        if any(not math.isfinite(v) for v in values):
            bad(f"{key}.{axis}", f"values must be finite numbers, got {values}")
        if len({float(v) for v in values}) != len(values):
            bad(f"{key}.{axis}", f"lists a value twice: {values}")


def _is_float_field(name: str, learner: bool = False) -> bool:
    """Whether scenario field or grid axis ``name`` (``learner``: [learner] setting) holds a
    float (``jammer_power_w = 1`` is 1.0)."""
    if learner or name in LEARNER_AXES:
        setting = LearnerConfig.model_fields.get(name)
        return setting is not None and setting.annotation is float
    field = ScenarioConfig.model_fields.get(name)
    return field is not None and field.annotation is float


def _floats_as_floats(content: dict[str, Any]) -> None:
    """Write the float fields of a dumped spec as floats, in place: ``0`` and ``0.0`` build the
    same cells, so they must give the same spec hash."""

    def canon(name: str, value: Any, learner: bool = False) -> Any:
        is_int = isinstance(value, int) and not isinstance(value, bool)
        return float(value) if is_int and _is_float_field(name, learner) else value

    content["scenario"] = {k: canon(k, v) for k, v in content.get("scenario", {}).items()}
    if "learner" in content:
        content["learner"] = {k: canon(k, v, True) for k, v in content["learner"].items()}
    grids = [content.get("grid", {})] + [s.get("grid", {}) for s in content["scales"].values()]
    for grid in grids:
        for axis, values in grid.items():
            grid[axis] = [canon(axis, v) for v in values]


def _check_field_types(
    scenario: dict[str, Any],
    bad: Bad,
    model: type[BaseModel] = ScenarioConfig,
    section: str = "scenario",
) -> None:
    """Numbers and switches exactly as typed: ``pairs = true`` (pydantic: 1), ``pairs = "4"``
    or ``pairs = 4.0`` would build a cell the spec did not say, or a second spec hash for one
    (also for [learner]: ``model=LearnerConfig``)."""
    for name, value in scenario.items():
        kind = model.model_fields[name].annotation
        if kind is int:
            ok, what = isinstance(value, int) and not isinstance(value, bool), "an integer"
        elif kind is float:
            ok, what = isinstance(value, int | float) and not isinstance(value, bool), "a number"
        elif kind is bool:
            ok, what = isinstance(value, bool), "true or false"
        else:  # choices and coordinates: ScenarioConfig's own validation
            continue
        if not ok:
            bad(f"{section}.{name}", f"must be {what}, got {json.dumps(value)}")


def _check_learner_settings(spec: SweepSpec, bad: Bad) -> None:
    """[learner]: LearnerConfig fields, not a grid axis, each used by some listed learner;
    values are checked when the cells are built (their messages name the spec's key)."""
    fields = LearnerConfig.model_fields
    learners = {
        a for scale in spec.scales for a in spec.algorithms_for(scale) if a not in BASELINES
    }
    for name in spec.learner:
        if name not in fields:
            bad(
                f"learner.{name}",
                f"unknown learner setting; {did_you_mean(name, fields)}"
                f"allowed: {', '.join(fields)}",
            )
        if name in spec.grid or any(name in sec.grid for sec in spec.scales.values()):
            bad(f"learner.{name}", "is also a grid axis; give it in one place only")
        if not any(name not in UNUSED_SETTINGS.get(a, ()) for a in learners):
            listed = ", ".join(sorted(learners)) or "none (baselines only)"
            bad(f"learner.{name}", f"no learner of this spec uses it (learners: {listed})")
    _check_field_types(spec.learner, bad, LearnerConfig, "learner")


def _check_learner_values(spec: SweepSpec, scale: str, bad: Bad) -> None:
    """[learner]'s values over the scale's preset and the recipe, for each listed learner."""
    if not spec.learner:
        return
    recipe = {} if spec.recipe is None else {"recipe": spec.recipe}
    for algorithm in spec.algorithms_for(scale):
        if algorithm in BASELINES:
            continue
        try:
            LearnerConfig.from_scale(scale, **recipe, **spec.learner_settings(algorithm))
        except UserInputError as exc:
            name = exc.field.removeprefix("learner:")
            key = f"learner.{name}" if name in spec.learner else "learner"
            bad(key, f"{exc.message} (scale {scale})")


def _check_run_overrides(run: dict[str, int], key: str, bad: Bad) -> None:
    for name, value in run.items():
        if name not in RUN_OVERRIDES:
            bad(f"{key}.{name}", f"unknown run setting; allowed: {', '.join(RUN_OVERRIDES)}")
        most = _run_field_max(name)
        if not 1 <= value <= most:
            bad(f"{key}.{name}", f"must be an integer in 1..{most:,}, got {value}")


def _run_field_max(name: str) -> int:
    """The upper bound RunConfig puts on ``name`` (its ``le``)."""
    bounds = [m.le for m in RunConfig.model_fields[name].metadata if hasattr(m, "le")]
    return int(bounds[0])


def _check_values(spec: SweepSpec, scale: str, where: str, bad: Bad) -> None:
    """Every axis value (and every grid point) must build a valid scenario / learner config."""
    section = spec.scales[scale]
    grid = spec.grid_for(scale)
    for axis, values in grid.items():
        key = f"{where}.grid.{axis}" if axis in section.grid else f"grid.{axis}"
        for value in values:
            try:
                if axis in SCENARIO_AXES:
                    ScenarioConfig.from_preset(spec.preset, **{**spec.scenario, axis: value})
                else:
                    LearnerConfig.from_scale(scale, **{axis: value})
            except UserInputError as exc:
                bad(key, f"value {value}: {exc}")
    # every combination of the scenario axes must build too; a grid too big to check point by
    # point here is refused by cells() anyway (MAX_CELLS), or built and checked there
    scenario_grid = {axis: v for axis, v in grid.items() if axis in SCENARIO_AXES}
    if math.prod(len(v) for v in scenario_grid.values()) > MAX_CELLS:
        return
    axes = list(scenario_grid)
    for combination in itertools.product(*scenario_grid.values()):
        point = dict(zip(axes, combination, strict=True))
        try:
            ScenarioConfig.from_preset(spec.preset, **{**spec.scenario, **point})
        except UserInputError as exc:
            bad(f"{where}.grid", f"grid point {point}: {exc}")


def _spec_error(exc: ValidationError, raw: Any, source: str) -> UserInputError:
    """The first pydantic error as ``<file>:<key>: <message>``, naming the allowed keys."""
    errors = exc.errors()
    # an unknown key first: a misspelt required key (`algoritms`) is also reported "missing";
    # then a key written below [grid] (a required one is also reported "missing")
    first = next(
        (e for e in errors if e.get("type") == "extra_forbidden"),
        next((e for e in errors if _MISPLACED in str(e.get("msg", ""))), errors[0]),
    )
    loc = _input_path(raw, first.get("loc", ()))
    key = ".".join(loc) or "spec"
    kind = first.get("type", "")
    if kind == "extra_forbidden":
        model: type[BaseModel] = (
            ScaleSection if loc[:1] == ["scales"] and len(loc) >= 3 else SweepSpec
        )
        allowed = list(model.model_fields)
        hint = did_you_mean(str(loc[-1]) if loc else "", allowed)
        return UserInputError(
            f"{source}:{key}", f"unknown key; {hint}allowed keys: {', '.join(allowed)}"
        )
    if kind == "missing":
        return UserInputError(f"{source}:{key}", "required key is missing")
    if loc and loc[-1] == "seeds":
        return UserInputError(
            f"{source}:{key}",
            f"must be a seed count (integer >= 1) or a list of integer seeds, got {first.get('input')!r}",
        )
    message = str(first.get("msg", exc))
    message = message.removeprefix("Value error, ")
    got = first.get("input")
    same_input = {e.get("type") for e in errors if e.get("input") is got}
    if {"int_type", "float_type"} <= same_input:
        # the Number union's first member spoke for both: a grid value or setting is a number
        message = "Input should be a number (an integer or a float)"
    if kind != "value_error" and got is not None and not isinstance(got, dict):
        message = f"{message}, got {got!r}"
    return UserInputError(f"{source}:{key}", message)


def _input_path(raw: Any, loc: tuple[Any, ...]) -> list[str]:
    """The keys of ``loc`` that exist in the input (drops pydantic's union-member tags)."""
    path, node = [], raw
    for i, part in enumerate(loc):
        in_dict = isinstance(node, dict) and part in node
        in_list = isinstance(node, list) and isinstance(part, int) and 0 <= part < len(node)
        if in_dict or in_list:
            node = node[part]
            path.append(str(part))
        elif isinstance(node, dict) and i == len(loc) - 1:
            path.append(str(part))  # a missing key
        # else: a union tag such as "int" or "list[int]"
    return path


def _pick(point: dict[str, Any], axes: tuple[str, ...]) -> dict[str, Any]:
    return {k: v for k, v in point.items() if k in axes}
