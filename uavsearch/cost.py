"""Sweep cost model: estimated wall time of a sweep from measured costs (``sweep --dry-run``).

Inputs, all read from ``benchmarks/results/`` (nothing is invented: a missing number makes the
estimate "unknown", naming what is missing):

- ``reproduce.json`` ``cell_seconds_by_algorithm``: the measured mean wall seconds of one cell
  per algorithm in the committed quick reproduction (``results/quick``, 1 CPU per trial); the
  reference RunConfig of each algorithm (budget, evaluation schedule, update_every) is read
  from one of that folder's parts.
- ``update.json``: measured CPU milliseconds per learner update (1 thread, batched learner) per
  (algorithm, scale); rows with ``"device": "cuda"`` give GPU costs, as do the rows of
  ``update_cuda.json`` (``benchmarks/bench_gpu.py --device cuda``, wall ms with the GPU
  synchronised).
- ``update_costs.json`` (``benchmarks/bench_update_costs.py``): the same per-update CPU costs
  (rows and stacked rows as in ``update.json``) for every learner at quick and paper sizes;
  ``update.json``'s rows take precedence where both have a key.
- ``update.json`` ``stacked_rows``: ``stacked_seeds_ratio`` r_S, the measured speed-up of S
  seeds stacked over S seeds alone, per (algorithm, scale); a stack of n seeds gains
  r(n) = 1 + (r_S - 1)(n - 1)/(S - 1) below S, r_S from S on (:func:`stack_gain`). Otherwise a
  top-level ``stacked_seeds_ratio`` in any ``benchmarks/results/*.json``; without either a
  stack costs the sum of its seeds (no gain assumed, and the text says so).

Formula, for a cell of algorithm a (reference cell r of the same algorithm):

    learner:  t = t_r * (budget / budget_r) * (u(a, scale, device) / update_every)
                                            / (u(a, scale_r, cpu) / update_every_r)
    baseline: t = t_r * (evaluation episodes / evaluation episodes_r)

(the update ratio is 1 at the reference scale on CPU, so only ``update_every`` enters). t_r
is the reference cell's time at the current code: ``reference_costs.json``
(``benchmarks/bench_reference.py``: the paper-literal default cells retimed now) scales it by
the learner's ratio now / committed. At another scale or device the reference cell's time is
split: its updates (its env steps past warm-up / update_every, at u(a, scale_r, cpu) each) and
the rest (env steps, acting, storing, evaluation), which scales with the env steps; the cell's
own updates (its predicted env steps past its own warm-up, over its own update_every) cost
u(a, scale, device) each (:func:`_split_reference`; without the reference cell's env steps the
whole cell scales by the update ratio as in the formula). A cell's env steps
(:func:`predicted_env_steps`): its warm-up of uniform actions at its scenario's steps per
uniform-action episode (``warmup_lengths.json``, ``benchmarks/warmup_lengths.py``), then the
reference cells' steps per episode after their warm-up; at paper scale most paper-literal
cells never end their 10,000-step warm-up within 2000 episodes (the dry run counts them). Under a
``min_env_steps`` floor, ``budget`` is the training episodes the floor takes, read off the
cumulative env steps of committed parts of the same recipe (:meth:`PartCost.episodes_for`). A
baseline without a reference cell costs its committed parts' seconds per evaluation episode,
those of its own scale where committed, else of any scale (a baseline's episode does not
depend on the scale, which only sets how many run).

A learning recipe changes the cost per episode (recipe v3's episodes run ~60-90 slots against
the paper recipe's 4-6), so a learner cell whose recipe (its RECIPE_FIELDS and
RECIPE_SCALE_FIELDS) differs from the reference cell's is costed from the committed parts of
``results/quick`` with the same algorithm, scale and recipe instead: their measured wall
seconds (a stacked part's wall time is its stack's, the largest ``wall_s`` of the parts that
trained together, since each seed's clock stops at its own last row; it is multiplied by
r(n) / n) for
``budget`` training episodes (:meth:`PartCost.seconds`: up to the part's own episodes its own
clock at that episode plus its final evaluation; beyond them the part's total plus its second half's seconds per
episode for each further episode, plus the updates of the steps past warm-up the part never
reached, at ``update_stack_size.json``'s cost of one update alone), median over parts (the
parts of the cell itself, i.e. of its stack key, where committed: its own episode lengths),
times the ``update_every`` ratio; the part's clock (not the added updates, measured at the
current code already) times the calibration of that (algorithm, scale, recipe) where
``stack_costs.json`` has one (``benchmarks/bench_stacks.py``: committed cells' stacks retimed at
the current code, 2 at a time; the factor is their per-episode cost over the committed
parts'). Without such
parts the reference formula is used and the estimate names the recipe as unmeasured (likely an
underestimate). A stack of n seeds costs ``sum(t) / r(n)``. Wall time with
W parallel trials: ``max(sum of stack costs / W, longest stack)``; W = the trials that run at
once on this machine's cores (:func:`concurrent_trials`: one CPU per trial by default; 1 for the
serial backend), or on N times them for an N-node cluster of such machines, the stacks first
split as a Ray sweep on CPUs splits them (``sweep.fill_workers``: until there are W, then while
that lowers this wall time); one GPU runs the stacks one after another. Check: the quick
reproduction's cells sum to 6394 s, / 2 cores = 3197 s against the measured 3237 s sweep
stage.
"""

from __future__ import annotations

import contextlib
import functools
import json
import math
import os
import statistics
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from uavsearch.config import ScenarioConfig
from uavsearch.schedule import episodes_to_floor, evaluation_count
from uavsearch.train import RunConfig

_ROOT = Path(__file__).resolve().parent.parent
BENCH_DIR = _ROOT / "benchmarks" / "results"
REFERENCE_RESULTS = _ROOT / "results" / "quick"


def updates_past_warmup(learner: Any, steps: float) -> float:
    """Updates of a run of ``steps`` training env steps: one per ``update_every`` steps past
    ``warmup_steps`` (``learner``: a LearnerConfig)."""
    return max(0.0, steps - learner.warmup_steps) / learner.update_every


#: a scenario as the cost model matches it: the canonical JSON of its full ScenarioConfig
Scenario = str
#: ``warmup_lengths.json`` columns: (trajectory-only, column) (MA-SD3-TP's warm-up: uniform
#: trajectories, its fixed association and offloading)
WARMUP_COLUMNS = (
    (False, "env_steps_per_episode"),
    (True, "trajectory_only_env_steps_per_episode"),
)


#: parts with fewer training episodes are extrapolated at their mean cost per episode
LATE_MIN_EPISODES = 40


@dataclass(frozen=True)
class PartCost:
    """One committed part's measured cost, in alone-equivalent seconds (a stack's wall time
    times r(n) / n), and what is needed to extrapolate it to a longer budget.

    A learner's episodes get dearer as it trains: the first ``warmup_steps`` env steps run no
    updates, and its episodes lengthen as it learns to search. So a budget beyond the part's is
    costed at the part's *late* rate (its second half's seconds per episode), not its mean,
    plus the updates of the steps that pass ``warmup_steps`` when the part never did (e.g.
    MA-SD3-TP: ~7 slots per episode, warm-up over around episode 520). Measured on the
    960-episode stacks of ``results/budget_960`` against their own first 240 episodes: the mean
    rate was 1.37-1.81x low at 960 episodes, the late rate 1.04-1.40x low
    (``docs/probes/cost_extrapolation.py``)."""

    episodes: int  # training episodes of the part (baselines: evaluation episodes)
    total_s: float  # the whole part: its training, evaluations and final evaluation
    late_s: float = 0.0  # s per training episode over its second half (0: use the mean)
    steps: int = 0  # env steps at its last training episode
    late_steps: float = 0.0  # env steps per training episode over its second half
    warmup_steps: int = 0
    update_every: int = 1
    #: alone-equivalent seconds at the end of each training episode (empty: not kept)
    curve: tuple[float, ...] = ()
    #: cumulative env steps at the end of each training episode (empty: not kept)
    step_curve: tuple[int, ...] = ()

    @property
    def per_episode(self) -> float:
        return self.total_s / self.episodes

    def episodes_for(self, budget: int, min_env_steps: int | None = None) -> int:
        """Training episodes a run of this part's cell takes: ``budget``, or under a floor of
        env steps the first episode from ``budget`` on whose cumulative steps reach it (read
        off the part's steps; beyond them at its late steps per episode, else its mean)."""
        if min_env_steps is None or self.episodes < 1:
            return budget
        if len(self.step_curve) == self.episodes:
            reached = episodes_to_floor(budget, min_env_steps, self.step_curve)
            if reached is not None:
                return reached
        mean = self.steps / self.episodes
        if self.steps >= min_env_steps:  # the part reaches the floor
            if budget >= self.episodes or mean <= 0:
                return budget
            return max(budget, math.ceil(min_env_steps / mean))  # no curve: the mean rate
        rate = self.late_steps if self.late_steps > 0 else mean
        if rate <= 0:
            return budget
        return max(budget, self.episodes + math.ceil((min_env_steps - self.steps) / rate))

    def seconds(self, budget: int, update_ms: float | None = None) -> float:
        """Alone-equivalent seconds of ``budget`` training episodes of this part's cell.

        A shorter budget is read off the part's own curve, plus its final evaluation (the
        mean times ``budget`` would count the part's dearer late episodes: 1.4-1.8x too much at
        half the budget for four of the five learners in ``results/budget_960``, MA-SD3-TP
        1.0x); without a curve, the mean. ``update_ms``: the CPU ms of one update alone, for
        the updates past warm-up (unknown: not added, an underestimate)."""
        return sum(self.seconds_parts(budget, update_ms))

    def seconds_parts(self, budget: int, update_ms: float | None = None) -> tuple[float, float]:
        """:meth:`seconds` as (what the part's own clock gives, the updates past warm-up it
        never reached at ``update_ms``): a calibration of committed parts to the current code
        scales the first only, ``update_ms`` being measured at the current code already."""
        if 1 <= budget <= self.episodes and len(self.curve) == self.episodes:
            return self.curve[budget - 1] + max(0.0, self.total_s - self.curve[-1]), 0.0
        if budget <= self.episodes or self.late_s <= 0:
            return self.per_episode * budget, 0.0
        extra = budget - self.episodes
        updates = 0.0
        if update_ms is not None and self.steps < self.warmup_steps:
            past = self.steps + extra * self.late_steps - self.warmup_steps
            updates = max(0.0, past) / self.update_every * update_ms / 1000.0
        return self.total_s + extra * self.late_s, updates


#: the columns of a part that its cost is read from
PART_COLUMNS = ("phase", "episode", "wall_s", "env_steps")
_Rows = list[tuple[int, float, int]]  # a part's (episode, wall s, env steps) rows
#: the stack a part trained in: (its stack key, the seeds that trained together)
_Stack = tuple[str, tuple[int, ...]]


def part_rows(path: Path, phase: str = "train") -> tuple[_Rows, float]:
    """A part's ``phase`` rows as (episode, wall s, env steps) in episode order, and its whole
    wall time (the largest ``wall_s`` of any row; 0 for none): what :func:`part_cost` reads."""
    import pyarrow.parquet as pq

    table = pq.read_table(path, columns=list(PART_COLUMNS)).to_pydict()
    wall = max((v for v in table["wall_s"] if v is not None), default=0.0)
    rows = [
        (e, w, s)
        for p, e, w, s in zip(*(table[c] for c in PART_COLUMNS), strict=True)
        if p == phase and w is not None
    ]
    return sorted(rows, key=lambda r: (r[0], r[1])), wall


def part_cost(train_rows: _Rows, total_s: float, scale: float, learner: dict) -> PartCost:
    """A learner part's :class:`PartCost` from its training rows (episode, wall s, env steps),
    the part's whole wall time and ``scale`` = r(n) / n (alone-equivalent)."""
    rows = sorted(train_rows)
    episodes = len(rows)
    warmup = int(learner.get("warmup_steps", 0) or 0)
    every = int(learner.get("update_every", 1) or 1)
    steps = int(rows[-1][2] or 0)
    if episodes < LATE_MIN_EPISODES:
        return PartCost(episodes, total_s * scale, 0.0, steps, 0.0, warmup, every)
    half = episodes // 2
    (_, wall_half, steps_half), (_, wall_end, _) = rows[half - 1], rows[-1]
    late = (wall_end - wall_half) * scale / (episodes - half)
    late_steps = (steps - int(steps_half or 0)) / (episodes - half)
    one_per_episode = [e for e, _, _ in rows] == list(range(rows[0][0], rows[0][0] + episodes))

    def cumulative(values: tuple[Any, ...]) -> tuple[Any, ...]:
        """``values`` if one per episode and never falling, else () (the mean instead)."""
        rising = all(b >= a for a, b in zip(values, values[1:], strict=False))
        return values if one_per_episode and rising else ()

    curve = cumulative(tuple(w * scale for _, w, _ in rows))
    step_curve = cumulative(tuple(int(s or 0) for _, _, s in rows))
    return PartCost(
        episodes,
        total_s * scale,
        max(0.0, late),
        steps,
        late_steps,
        warmup,
        every,
        curve,
        step_curve,
    )


@dataclass
class Measurements:
    """What the cost model knows, from benchmarks/results/ (see the module docstring)."""

    cell_s: dict[str, float] = field(default_factory=dict)
    reference: dict[str, dict[str, Any]] = field(default_factory=dict)  # algorithm -> config
    #: algorithm -> env steps of its reference cell's parts (paper recipe, reference scale)
    reference_steps: dict[str, list[int]] = field(default_factory=dict)
    update_ms: dict[tuple[str, str, str], float] = field(default_factory=dict)
    stacked_seeds_ratio: float | None = None
    #: (algorithm, scale) -> (seeds S, measured speed-up of S stacked seeds over S alone)
    stacked: dict[tuple[str, str], tuple[int, float]] = field(default_factory=dict)
    #: (algorithm, scale, recipe signature) -> the committed parts with that recipe (learners:
    #: alone-equivalent costs per training episode; baselines, signature "": per evaluation
    #: episode)
    recipe_cells: dict[tuple[str, str, str], list[PartCost]] = field(default_factory=dict)
    #: cell id -> its committed part's alone-equivalent s per training episode (learners)
    part_costs: dict[str, float] = field(default_factory=dict)
    #: stack key -> the part costs of that stack's committed cells (the same cell, other seeds)
    same_cell_costs: dict[str, list[PartCost]] = field(default_factory=dict)
    #: (algorithm, scale) -> CPU ms of one update alone (1 thread) at the recipe reproduction's
    #: settings (``update_stack_size.json``, S = 1): the updates a longer run adds past warm-up
    recipe_update_ms: dict[tuple[str, str], float] = field(default_factory=dict)
    #: (algorithm, scale, recipe signature) -> now / committed, from ``stack_costs.json``
    calibration: dict[tuple[str, str, str], float] = field(default_factory=dict)
    #: algorithm -> (scenario, (env steps per episode in warm-up, after it)) of each of its
    #: reference cells with a step curve (paper recipe, reference scale; :func:`_phase_rates`,
    #: read by :func:`predicted_env_steps`)
    reference_rates: dict[str, list[tuple[Scenario, tuple[float, float]]]] = field(
        default_factory=dict
    )
    #: algorithm -> now / committed per env step of its reference cells (``reference_costs.json``)
    reference_factor: dict[str, float] = field(default_factory=dict)
    #: algorithm -> ms per env step of all but the updates, of its reference cells retimed now
    reference_rest_ms: dict[str, float] = field(default_factory=dict)
    #: (scenario, trajectory-only) -> env steps per uniform-action (warm-up) episode
    #: (``warmup_lengths.json``; trajectory-only: MA-SD3-TP's warm-up)
    warmup_lengths: dict[tuple[Scenario, bool], float] = field(default_factory=dict)
    sources: list[str] = field(default_factory=list)


def load_measurements(
    bench_dir: Path = BENCH_DIR, reference_results: Path = REFERENCE_RESULTS, calibrate: bool = True
) -> Measurements:
    """Read every measured number the model uses; missing files leave gaps (never raise).
    ``calibrate``: scale recipe costs by ``stack_costs.json`` (:func:`_calibrate`)."""
    m = Measurements()
    reproduce = _read_json(bench_dir / "reproduce.json")
    for row in (reproduce or {}).get("cell_seconds_by_algorithm", []):
        with contextlib.suppress(KeyError, TypeError, ValueError):
            m.cell_s[str(row["algorithm"])] = float(row["mean"])
    if m.cell_s:
        m.sources.append(str(bench_dir / "reproduce.json"))
    # bench_update_costs.py, then bench_update.py (overriding its keys), bench_gpu.py on a GPU
    for name in ("update_costs.json", "update.json", "update_cuda.json"):
        update = _read_json(bench_dir / name)
        found = False
        for run in (update or {}).get("runs", []):
            if int(run.get("threads", 1)) != 1:
                continue
            for row in run.get("rows", []):
                with contextlib.suppress(KeyError, TypeError, ValueError):
                    device = str(row.get("device", "cpu"))
                    key = (str(row["algorithm"]), str(row["scale"]), device)
                    timing = row["batched_ms"]
                    ms = (
                        timing["cpu_median_ms"]
                        if "cpu_median_ms" in timing
                        else timing["median_ms"]
                    )
                    m.update_ms[key] = float(ms)
                    found = True
            for row in run.get("stacked_rows", []):
                if str(row.get("device", "cpu")) != "cpu":
                    continue  # the CPU stacking gain (a GPU's stacks are costed alone)
                with contextlib.suppress(KeyError, TypeError, ValueError):
                    key2 = (str(row["algorithm"]), str(row["scale"]))
                    m.stacked[key2] = (int(row["seeds"]), float(row["stacked_seeds_ratio"]))
        if found:
            m.sources.append(str(bench_dir / name))
    for path in sorted(bench_dir.glob("*.json")) if bench_dir.is_dir() else []:
        data = _read_json(path)
        ratio = data.get("stacked_seeds_ratio") if isinstance(data, dict) else None
        if isinstance(ratio, int | float) and ratio > 0:
            m.stacked_seeds_ratio = float(ratio)
            m.sources.append(str(path))
            break
    lengths = _read_json(bench_dir / "warmup_lengths.json")  # warmup_lengths.py
    rows = lengths.get("rows") if isinstance(lengths, dict) else None
    for row in rows if isinstance(rows, list) else []:
        with contextlib.suppress(AttributeError, KeyError, TypeError, ValueError):
            scenario = _scenario(row["scenario"])
            for tp, name in WARMUP_COLUMNS:  # a row without the second: the first only
                value = float(row[name])
                if scenario is not None and math.isfinite(value) and value > 0:
                    m.warmup_lengths[(scenario, tp)] = value
    if m.warmup_lengths:
        m.sources.append(str(bench_dir / "warmup_lengths.json"))
    sizes = _read_json(bench_dir / "update_stack_size.json")  # bench_stack_size.py
    for run in (sizes or {}).get("runs", []) if isinstance(sizes, dict) else []:
        with contextlib.suppress(KeyError, TypeError, ValueError, StopIteration):
            alone = next(r for r in run["rows"] if int(r["seeds"]) == 1)
            m.recipe_update_ms[(str(run["algorithm"]), "quick")] = float(alone["cpu_median_ms"])
    if m.recipe_update_ms:
        m.sources.append(str(bench_dir / "update_stack_size.json"))
    _scan_parts(m, reference_results)
    if calibrate:
        _calibrate(m, bench_dir / "stack_costs.json")
        reference = _read_json(bench_dir / "reference_costs.json")  # bench_reference.py
        reference = reference if isinstance(reference, dict) else {}
        for name, into in (
            ("factors", m.reference_factor),
            ("rest_ms_per_step", m.reference_rest_ms),
        ):
            values = reference.get(name)
            for a, v in values.items() if isinstance(values, dict) else ():
                with contextlib.suppress(TypeError, ValueError):
                    if math.isfinite(float(v)) and float(v) > 0:
                        into[str(a)] = float(v)
        if m.reference_factor:
            m.sources.append(str(bench_dir / "reference_costs.json"))
    return m


def _calibrate(m: Measurements, path: Path) -> None:
    """Recipe costs now: ``benchmarks/bench_stacks.py`` timed stacks of committed cells at the
    current code (2 at a time, as a sweep runs them); the ratio of their per-episode cost to the
    committed parts' scales every committed cost of that (algorithm, scale, recipe)."""
    data = _read_json(path)
    for row in (data or {}).get("stacks", []) if isinstance(data, dict) else []:
        with contextlib.suppress(KeyError, TypeError, ValueError, ZeroDivisionError):
            committed = [m.part_costs[c] for c in row["cell_ids"]]
            n, algorithm, scale = int(row["seeds"]), str(row["algorithm"]), str(row["scale"])
            gain = _gain(algorithm, scale, n, m) or 1.0
            now = float(row["wall_s"]) * gain / n / int(row["train_episodes"])
            key = (algorithm, scale, str(row["recipe_signature"]))
            m.calibration[key] = now / _median(committed)
    if m.calibration:
        m.sources.append(str(path))


def _paper_recipe(learner: dict[str, Any] | None) -> bool:
    """Whether a learner config (a part's, or a cell's dump) runs the paper-literal recipe.

    Only the recipe fields count: the recipe-scale fields (warm-up steps) of the paper recipe
    are the scale preset's, which the update-cost ratio already covers."""
    from uavsearch.learner_config import RECIPES

    # a field missing from an older part is at its default (as for the cell id)
    return not learner or all(learner.get(f, v) == v for f, v in RECIPES["paper"].items())


#: recipe fields that change what a learner learns but not what an episode costs: in the
#: recipe signature only whether they are on counts (a tuned penalty or cloning weight is
#: costed from the parts of its recipe); reward_scale does not count at all
_ON_OFF_FIELDS = ("actor_preact_penalty", "actor_bc_weight")
_COSTLESS_FIELDS = ("reward_scale",)


def recipe_signature(learner: dict[str, Any] | None) -> str:
    """The recipe a learner config runs (its recipe and recipe-scale fields), as a stable key.

    :data:`_ON_OFF_FIELDS` enter as on/off and :data:`_COSTLESS_FIELDS` not at all, so the key
    groups the parts whose episodes cost the same."""
    from uavsearch.learner_config import RECIPE_FIELDS, RECIPE_SCALE_FIELDS, LearnerConfig

    if not learner:
        return ""
    fields = (set(RECIPE_FIELDS) | set(RECIPE_SCALE_FIELDS)) - set(_COSTLESS_FIELDS)
    key = {}
    for f in fields:
        value = learner.get(f, LearnerConfig.model_fields[f].default)
        key[f] = bool(value) if f in _ON_OFF_FIELDS else value
    return json.dumps(key, sort_keys=True)


def _scan_parts(m: Measurements, reference_results: Path) -> None:
    """One read of the committed parts: each timed algorithm's reference cell (the first
    paper-recipe part: the cell the reproduction timed, a folder may also hold recipe runs) and
    the per-episode measured costs by recipe (module docstring)."""
    from uavsearch import results

    parts = sorted(reference_results.glob("algorithm=*/part-*.parquet"))
    read: list[tuple[dict[str, Any], dict[str, Any], _Rows, float, _Stack | None]] = []
    # a stack ends with its last seed: each seed's clock stops at its own last row, so a stack
    # costs its slowest seed's wall (its middle seed's was 0.82-0.99 of it, median 0.95, over
    # the 74 learner stacks of results/quick)
    stack_walls: dict[_Stack, float] = {}
    for part in parts:
        with contextlib.suppress(KeyError, TypeError, ValueError, AttributeError, OSError):
            meta = results.read_metadata(part)
            config = meta["config"]
            learner = config.get("learner")
            algorithm = str(config["algorithm"])
            if algorithm in m.cell_s and algorithm not in m.reference and _paper_recipe(learner):
                m.reference[algorithm] = config
            # a baseline: seconds per eval episode
            rows, wall = part_rows(part, "train" if learner else "eval")
            if wall <= 0 or not rows or config.get("task", "uavsearch") != "uavsearch":
                continue
            stack: _Stack | None = None
            with contextlib.suppress(KeyError, TypeError, ValueError):
                stack = _stack_of(meta, config)
                stack_walls[stack] = max(wall, stack_walls.get(stack, 0.0))
            read.append((meta, config, rows, wall, stack))
    for meta, config, rows, wall, stack in read:
        with contextlib.suppress(KeyError, TypeError, ValueError, AttributeError):
            learner = config.get("learner")
            algorithm = str(config["algorithm"])
            scale = str(config["scale"])
            if stack is not None:
                wall = stack_walls[stack]
            # the stack's wall shared over its n seeds; baselines gain nothing from stacking
            n = len((meta.get("cell_meta") or {}).get("stack_seeds") or [0])
            gain = (_gain(algorithm, scale, n, m) or 1.0) if learner else 1.0
            key = (algorithm, scale, recipe_signature(learner))
            if not learner:
                m.recipe_cells.setdefault(key, []).append(PartCost(len(rows), wall / n))
                continue
            cost = part_cost(rows, wall, gain / n, learner)
            ref = m.reference.get(algorithm)
            if ref is not None and _paper_recipe(learner) and scale == str(ref["scale"]):
                m.reference_steps.setdefault(algorithm, []).append(cost.steps)
                rates = _phase_rates(cost)
                if rates is not None:
                    scenario = _scenario(config.get("scenario") or {}) or ""
                    m.reference_rates.setdefault(algorithm, []).append((scenario, rates))
            m.recipe_cells.setdefault(key, []).append(cost)
            m.part_costs[str(meta["cell_id"])] = cost.per_episode
            if stack is not None:
                m.same_cell_costs.setdefault(stack[0], []).append(cost)
    if m.recipe_cells:
        m.sources.append(str(reference_results))


def _stack_of(meta: dict[str, Any], config: dict[str, Any]) -> _Stack:
    """The stack a committed part trained in: its stack key and the seeds that trained
    together (a part without ``stack_seeds`` trained alone)."""
    seeds = (meta.get("cell_meta") or {}).get("stack_seeds") or [config["seed"]]
    return RunConfig.model_validate(config).stack_key(), tuple(int(s) for s in seeds)


def stack_gain(stack: Sequence[RunConfig], m: Measurements) -> float | None:
    """Speed-up of training ``stack`` together over its seeds one by one (1 for one seed or a
    baseline); None when no stacked benchmark covers it.

    From ``update.json`` ``stacked_rows`` (ratio r_S measured with S seeds, per algorithm and
    scale): r(n) = 1 + (r_S - 1) (n - 1) / (S - 1) for n < S, r_S for n >= S (no
    extrapolation above what was measured); else a top-level ``stacked_seeds_ratio``."""
    cfg = stack[0]
    if cfg.learner is None:
        return 1.0
    return _gain(cfg.algorithm, cfg.scale, len(stack), m)


def _gain(algorithm: str, scale: str, n: int, m: Measurements) -> float | None:
    if n == 1:
        return 1.0
    measured = m.stacked.get((algorithm, scale))
    if measured is not None:
        seeds, ratio = measured
        if n >= seeds or seeds <= 1:
            return ratio
        return 1.0 + (ratio - 1.0) * (n - 1) / (seeds - 1)
    return m.stacked_seeds_ratio


def cell_seconds(cfg: RunConfig, m: Measurements, device: str = "cpu") -> tuple[float | None, str]:
    """Estimated wall seconds of one cell (1 CPU, or one GPU), and why when unknown."""
    a = cfg.algorithm
    if cfg.is_gym:
        return None, f"no measured cost for gym tasks ({cfg.task})"
    base, ref = m.cell_s.get(a), m.reference.get(a)
    if cfg.learner is None:  # evaluation episodes only, on the CPU whatever the device
        if base is not None and ref is not None:
            return base * _eval_episodes(cfg.model_dump()) / _eval_episodes(ref), ""
        per_eval = m.recipe_cells.get((a, cfg.scale, "")) or _any_scale(m, a)
        if per_eval:  # a baseline the reproduction did not time: its committed parts
            episodes = _eval_episodes(cfg.model_dump())
            return _median([p.per_episode for p in per_eval]) * episodes, ""
        return None, f"no measured cell time for {a} (benchmarks/results/reproduce.json)"
    key = _recipe_key(cfg)
    own = _own_recipe_cells(cfg, m, key)
    if own and device == "cpu":
        factor = m.calibration.get(key, 1.0)
        u = m.recipe_update_ms.get((a, cfg.scale), m.update_ms.get((a, cfg.scale, "cpu")))
        same_cell = m.same_cell_costs.get(cfg.stack_key())
        every = cfg.learner.update_every

        def calibrated(p: PartCost, ratio: float) -> float:  # the part's clock to the code now
            clock, updates = p.seconds_parts(p.episodes_for(cfg.budget, cfg.min_env_steps), u)
            return (clock * factor + updates) * ratio

        if same_cell:  # this cell committed (other seeds, or this one): its own episodes
            return _median([calibrated(p, 1.0) for p in same_cell]), ""
        return _median([calibrated(p, p.update_every / every) for p in own]), ""
    if base is None or ref is None:
        return None, f"no measured cell time for {a} (benchmarks/results/reproduce.json)"
    base *= m.reference_factor.get(a, 1.0)  # the reference cell at the current code
    episodes = cfg.budget
    if cfg.min_env_steps is not None:  # the episodes the floor takes, from this recipe's parts
        parts = m.recipe_cells.get(_recipe_key(cfg))
        if not parts:
            return None, f"no committed part of {a}'s recipe to cost min_env_steps from"
        episodes = int(_median([p.episodes_for(cfg.budget, cfg.min_env_steps) for p in parts]))
    ref_scale = str(ref.get("scale", "quick"))
    ref_every = int((ref.get("learner") or {}).get("update_every", 1))
    ratio = ref_every / cfg.learner.update_every
    if cfg.scale == ref_scale and device == "cpu":
        return base * episodes / int(ref["budget"]) * ratio, ""
    mine = m.update_ms.get((a, cfg.scale, device))
    theirs = m.update_ms.get((a, ref_scale, "cpu"))
    if mine is None or theirs is None:
        missing = (a, cfg.scale, device) if mine is None else (a, ref_scale, "cpu")
        return None, _MissingUpdate(*missing)
    steps = m.reference_steps.get(a)
    if not steps:  # the reference cell's env steps unknown: the whole cell scales
        return base * episodes / int(ref["budget"]) * ratio * mine / theirs, ""
    ref_steps = _median(steps)
    mine_steps = predicted_env_steps(cfg, m, episodes)
    assert mine_steps is not None  # the reference's steps are known
    rest_ms = m.reference_rest_ms.get(a)
    return _split_reference(cfg, base, ref, ref_steps, mine_steps, mine, theirs, rest_ms), ""


def _split_reference(
    cfg: RunConfig,
    base: float,
    ref: dict[str, Any],
    ref_steps: float,
    steps: float,
    mine_ms: float,
    theirs_ms: float,
    rest_ms: float | None = None,
) -> float:
    """A learner cell of ``steps`` predicted training env steps (:func:`predicted_env_steps`)
    at another scale or device than its reference cell: the reference cell's updates (its env
    steps past warm-up / update_every, at ``theirs_ms`` each) and the rest of its time (env
    steps, acting, storing, evaluation) scale apart. The rest scales with the env steps (the
    same per step at every network size, on the CPU whatever the device); the cell's updates
    are its steps past its own warm-up over its own update_every, at ``mine_ms`` each. Scaling
    the whole cell by the update-cost ratio instead counted the rest at the update's ratio too;
    and a cell's steps are not its reference's steps per episode times its episodes: a
    paper-scale warm-up of 10,000 uniform-action steps lasts ~2,500 episodes of ~4 slots under
    the greedy jammer, longer than the paper's 2000 episodes (measured:
    ``benchmarks/results/reference_costs.md``). ``rest_ms``: the rest per env step measured
    at the current code (the retimed reference cells less their updates at ``theirs_ms``),
    used instead of the reference cell's when given."""
    assert cfg.learner is not None
    updates = updates_past_warmup(cfg.learner, steps)
    if rest_ms is not None:
        return (rest_ms * steps + updates * mine_ms) / 1e3
    ref_learner = ref.get("learner") or {}
    past_r = max(0.0, ref_steps - int(ref_learner.get("warmup_steps", 0)))
    ref_updates_s = min(base, past_r / int(ref_learner.get("update_every", 1)) * theirs_ms / 1e3)
    rest = (base - ref_updates_s) * steps / ref_steps if ref_steps > 0 else 0.0
    return rest + updates * mine_ms / 1e3


def _scenario(scenario: dict[str, Any] | None) -> Scenario | None:
    """A scenario's key: every field of its ScenarioConfig, defaults filled (the jammer's mode,
    the slot cap and the mission time set how long an episode lasts, not only K, rho and P_J);
    None for a dict that is not a valid scenario."""
    from pydantic import ValidationError

    if not isinstance(scenario, dict):
        return None
    known = {k: v for k, v in scenario.items() if k in ScenarioConfig.model_fields}
    try:
        return _scenario_key(ScenarioConfig.model_validate(known))
    except (ValidationError, ValueError, TypeError):
        return None


@functools.lru_cache(maxsize=4096)
def _scenario_key(scenario: ScenarioConfig) -> Scenario:
    """:func:`_scenario` of a validated scenario (a dry run asks once per cell and split)."""
    return json.dumps(scenario.model_dump(mode="json"), sort_keys=True)


def _cell_scenario(cfg: RunConfig) -> Scenario:
    return "" if cfg.scenario is None else _scenario_key(cfg.scenario)


def _phase_rates(part: PartCost) -> tuple[float, float] | None:
    """A reference part's env steps per episode during its warm-up (uniform actions, until its
    cumulative steps reach ``warmup_steps``) and after it; None without a step curve."""
    curve = part.step_curve
    if not curve or curve[-1] <= 0:
        return None
    ends = next((i + 1 for i, s in enumerate(curve) if s >= part.warmup_steps), len(curve))
    warm = curve[ends - 1] / ends
    after = (curve[-1] - curve[ends - 1]) / (len(curve) - ends) if len(curve) > ends else warm
    return warm, after


def predicted_env_steps(
    cfg: RunConfig, m: Measurements, episodes: int | None = None
) -> float | None:
    """Training env steps of a paper-recipe learner cell of ``episodes`` (default: its budget)
    episodes: its warm-up (``warmup_steps`` uniform-action steps) at the env steps per
    uniform-action episode of its scenario (``warmup_lengths.json``: 3.0-44 across the
    reproduction's scenarios, MA-SD3-TP's own 4.1-72; a scenario not listed: its reference
    cells' steps per warm-up episode), the episodes after it at its reference cells' steps per
    episode after their warm-up. Reference cells of the same scenario (:func:`_scenario`) where
    committed, else all of them. Without step curves, the reference cells' steps per episode.
    None for a baseline or without reference cells."""
    if cfg.learner is None:
        return None
    episodes = cfg.budget if episodes is None else episodes
    known = m.reference_rates.get(cfg.algorithm, [])
    here = _cell_scenario(cfg)
    rates = [r for s, r in known if s == here] or [r for _, r in known]
    if not rates:
        steps, ref = m.reference_steps.get(cfg.algorithm), m.reference.get(cfg.algorithm)
        if not steps or ref is None:
            return None
        return _median(steps) / int(ref["budget"]) * episodes
    tp = cfg.algorithm == "ma_sd3_tp"  # its warm-up: uniform trajectories, the rest fixed
    warm = m.warmup_lengths.get((here, tp)) or _median([r[0] for r in rates])
    after = _median([r[1] for r in rates])
    warmup_episodes = cfg.learner.warmup_steps / warm if warm > 0 else 0.0
    if episodes <= warmup_episodes:
        return episodes * warm
    return cfg.learner.warmup_steps + (episodes - warmup_episodes) * after


def _any_scale(m: Measurements, algorithm: str) -> list[PartCost]:
    """A baseline's committed parts at every scale (its cost per evaluation episode does not
    depend on the scale)."""
    return [
        part
        for (a, _, signature), parts in sorted(m.recipe_cells.items())
        if a == algorithm and signature == ""
        for part in parts
    ]


class _MissingUpdate(str):
    """The reason "no measured update cost for A at SCALE on DEVICE", keeping its parts so that
    :func:`_join_missing` names one (scale, device) once for all its algorithms."""

    def __new__(cls, algorithm: str, scale: str, device: str) -> _MissingUpdate:
        text = super().__new__(
            cls, f"no measured update cost for {algorithm} at {scale} on {device}"
        )
        text.algorithm, text.scale, text.device = algorithm, scale, device
        return text

    algorithm: str
    scale: str
    device: str


@dataclass
class Estimate:
    """Estimated wall seconds (None: unknown, ``why`` says what is missing); ``known_s`` /
    ``known_cells``: the same estimate over the cells whose cost is known."""

    seconds: float | None
    why: str = ""
    parallel: int = 1
    known_s: float = 0.0
    known_cells: int = 0
    cells: int = 0
    no_stack_gain: str = ""  # stacks costed as the sum of their seeds (no measurement)
    unmeasured_recipes: str = ""  # learners whose recipe has no committed cell (see module doc)


def stack_seconds(
    stack: Sequence[RunConfig], m: Measurements | None = None, device: str = "cpu"
) -> float | None:
    """Estimated wall seconds of one stack trained as one trial (the sum of its cells' costs
    over its stacking gain; no gain where none is measured); None when a cell's is unknown.
    ``m``: default the committed measurements (:func:`committed_measurements`)."""
    return _stack_cost(stack, committed_measurements() if m is None else m, device)[0]


def _stack_cost(
    stack: Sequence[RunConfig], m: Measurements, device: str
) -> tuple[float | None, list[str], bool]:
    """(:func:`stack_seconds`, why each unknown cell is unknown, whether no stacking gain was
    measured for it)."""
    times = [cell_seconds(cfg, m, device) for cfg in stack]
    whys = [why for t, why in times if t is None]
    gain = stack_gain(stack, m) if device == "cpu" else None
    if whys or not times:
        return None, whys, gain is None
    return sum(t for t, _ in times if t is not None) / (gain or 1.0), [], gain is None


@functools.lru_cache(maxsize=1)
def committed_measurements() -> Measurements:
    """The committed measurements (``load_measurements()``), read once per process (a process
    that outlives a change to ``benchmarks/results/`` keeps the old numbers): a Ray sweep asks
    for them to balance its trials (``sweep.fill_workers``), the dry run to cost them."""
    return load_measurements()


def estimate(
    stacks: Sequence[Sequence[RunConfig]],
    m: Measurements,
    *,
    workers: int,
    device: str = "cpu",
    multiplicity: Sequence[int] | None = None,
    split: bool = True,
) -> Estimate:
    """Wall time of running ``stacks`` (each one trial), ``workers`` at a time (a GPU: 1). On
    a CPU with ``split`` (a Ray sweep's trials) the stacks are split first as the sweep splits
    them (``sweep.fill_workers``; the serial backend never splits).

    ``multiplicity[i]``: stack i stands for that many identical stacks (the dry run of a grid
    too big to build counts them instead)."""
    if split and device == "cpu" and multiplicity is None:  # as a Ray sweep forms its trials
        from uavsearch.sweep import fill_workers

        stacks = fill_workers(stacks, workers, lambda stack: stack_seconds(stack, m))
    total, longest, cells, known_cells = 0.0, 0.0, 0, 0
    no_gain: set[tuple[str, str]] = set()
    unmeasured: set[str] = set()
    missing: list[str] = []
    for i, stack in enumerate(stacks):
        if not recipe_measured(stack[0], m, device):
            unmeasured.add(stack[0].algorithm)
        seconds, whys, gainless = _stack_cost(stack, m, device)
        copies = 1 if multiplicity is None else multiplicity[i]
        cells += len(stack) * copies
        missing += [why for why in dict.fromkeys(whys) if why not in missing]
        if seconds is None:
            continue
        if gainless:  # no stacked measurement: the seeds' sum (no gain assumed)
            no_gain.add((stack[0].algorithm, stack[0].scale))
        known_cells += len(stack) * copies
        total += seconds * copies
        longest = max(longest, seconds)
    wall = max(total / workers, longest)
    note = ", ".join(f"{a} at {sc}" for a, sc in sorted(no_gain))
    recipes = ", ".join(sorted(unmeasured))
    if missing:
        why = _join_missing(missing)
        return Estimate(None, why, workers, wall, known_cells, cells, note, recipes)
    return Estimate(wall, "", workers, wall, known_cells, cells, note, recipes)


def _join_missing(missing: Sequence[str]) -> str:
    """The reasons, the missing update costs of one (scale, device) named once with all their
    algorithms (and, for a GPU, the benchmark that measures them)."""
    grouped: dict[tuple[str, str], list[str]] = {}
    reasons: list[str | tuple[str, str]] = []
    for why in missing:
        if not isinstance(why, _MissingUpdate):
            reasons.append(why)
            continue
        algorithm, where = why.algorithm, (why.scale, why.device)
        if where not in grouped:
            grouped[where] = []
            reasons.append(where)
        grouped[where].append(algorithm)
    texts = []
    for reason in reasons:
        if isinstance(reason, str):
            texts.append(reason)
            continue
        scale, device = reason
        hint = "; run benchmarks/bench_gpu.py --device cuda on a GPU" if device == "cuda" else ""
        names = ", ".join(grouped[reason])
        texts.append(f"no measured update cost at {scale} on {device} for {names}{hint}")
    return "; ".join(texts)


def _own_recipe_cells(
    cfg: RunConfig, m: Measurements, key: tuple[str, str, str] | None = None
) -> list[PartCost] | None:
    """The measured parts of ``cfg``'s recipe when it is not its reference cell's recipe ([] if
    none is committed); None when the reference formula applies (same recipe, or a baseline)."""
    if cfg.learner is None:
        return None
    learner = cfg.learner.model_dump(mode="json")
    if cfg.algorithm in m.reference and _paper_recipe(learner):  # the reference cells' recipe
        return None
    return m.recipe_cells.get(key or _recipe_key(cfg), [])


def _recipe_key(cfg: RunConfig) -> tuple[str, str, str]:
    learner = None if cfg.learner is None else cfg.learner.model_dump(mode="json")
    return (cfg.algorithm, cfg.scale, recipe_signature(learner))


def recipe_measured(cfg: RunConfig, m: Measurements, device: str = "cpu") -> bool:
    """False when a learner runs a recipe other than its reference cell's and no committed part
    measured that recipe (its estimate then comes from the reference cells' short episodes)."""
    if cfg.algorithm not in m.reference:
        return True  # no reference: cell_seconds says what is missing
    own = _own_recipe_cells(cfg, m)
    return own is None or (device == "cpu" and bool(own))


def format_duration(seconds: float | None) -> str:
    """``3h12m``, ``4m05s``, ``12s``, ``<1s`` (more than nothing, less than half a second);
    "unknown" for None."""
    if seconds is None or not math.isfinite(seconds):
        return "unknown"
    if 0 < seconds < 0.5:  # a smoke-scale baseline cell: "0s" read as "no estimate"
        return "<1s"
    seconds = int(round(seconds))
    days, rest = divmod(seconds, 86400)
    hours, rest = divmod(rest, 3600)
    minutes, secs = divmod(rest, 60)
    if days:
        return f"{days}d{hours:02d}h"
    if hours:
        return f"{hours}h{minutes:02d}m"
    return f"{minutes}m{secs:02d}s" if minutes else f"{secs}s"


def concurrent_trials(cpus: int, cpus_per_trial: int = 1, max_concurrent: int | None = None) -> int:
    """Trials of ``cpus_per_trial`` CPUs that run at once on ``cpus`` CPUs of same-size nodes
    (at least 1), at most ``max_concurrent``: as a Ray sweep forms its trials."""
    trials = max(1, cpus // max(1, cpus_per_trial))
    return trials if max_concurrent is None else max(1, min(trials, max_concurrent))


def limited_text(cpus: int, cpus_per_trial: int, workers: int) -> str:
    """ ", N at once (--max-concurrent)" where ``--max-concurrent`` holds ``workers`` below
    what the CPUs allow, else ""."""
    if workers < concurrent_trials(cpus, cpus_per_trial):
        return f", {workers} at once (--max-concurrent)"
    return ""


def cost_lines(
    stacks: Sequence[Sequence[RunConfig]],
    *,
    cores: int,
    nodes: int,
    multiplicity: Sequence[int] | None = None,
    m: Measurements | None = None,
    split: bool = True,
    cpus_per_trial: int = 1,
    max_concurrent: int | None = None,
    serial: bool = False,
) -> list[str]:
    """The dry run's estimate lines: this machine, one GPU, an N-node cluster of such machines
    (``split``: as a Ray sweep on CPUs, whose too few stacks are split to fill the cores).

    Trials at once: :func:`concurrent_trials` of the cores (``cpus_per_trial``,
    ``max_concurrent``); ``serial`` (the serial backend): one stack at a time, and no cluster.
    A stack is costed at one thread's speed whatever its ``cpus_per_trial``."""
    m = committed_measurements() if m is None else m
    workers = 1 if serial else concurrent_trials(cores, cpus_per_trial, max_concurrent)
    here = estimate(stacks, m, workers=workers, multiplicity=multiplicity, split=split)
    gpu = estimate(stacks, m, workers=1, device="cuda", multiplicity=multiplicity)
    lines = ["estimated wall time (uavsearch/cost.py, from benchmarks/results/):"]
    if serial:
        trials = "the serial backend: one stack at a time"
    else:
        trials = f"{cpus_per_trial} per trial{limited_text(cores, cpus_per_trial, workers)}"
    rows: list[tuple[str, Estimate | None]] = [
        (f"this machine ({_cores(cores)}, {trials})", here),
        ("one GPU (stacks one after another)", gpu),
    ]
    cluster: Estimate | None = None
    limit = ""
    if not serial:
        cluster_workers = concurrent_trials(cores * nodes, cpus_per_trial, max_concurrent)
        cluster = estimate(
            stacks, m, workers=cluster_workers, multiplicity=multiplicity, split=split
        )
        limit = limited_text(cores * nodes, cpus_per_trial, cluster_workers)
    rows.append((f"{nodes}-node cluster ({_cores(cores * nodes)}{limit})", cluster))
    for label, est in rows:
        if est is None:
            lines.append(f"  {label}: - (the serial backend joins no cluster: --backend ray)")
            continue
        text = format_duration(est.seconds)
        if est.seconds is None:
            text += f" ({est.why})"
            if est.known_cells:
                text += (
                    f"; the {est.known_cells:,} of {est.cells:,} cells with known costs: "
                    f"{format_duration(est.known_s)}"
                )
        lines.append(f"  {label}: {text}")
    if cpus_per_trial > 1:
        lines.append(
            f"  (each stack costed at one torch thread's speed: its {cpus_per_trial} threads may "
            "make it faster; measured, 10 MA-SD3 seeds ran 1.3x faster with 2 threads than with 1)"
        )
    if here.no_stack_gain:
        lines.append(
            f"  (no stacked-seeds measurement for {here.no_stack_gain}: those stacks are costed "
            "as the sum of their seeds)"
        )
    unmeasured = here.unmeasured_recipes or gpu.unmeasured_recipes
    if unmeasured:
        where = "" if here.unmeasured_recipes else " on the GPU"
        lines.append(
            f"  (no committed cell measures the recipe of {unmeasured}{where}: costed from the "
            "reference cells, whose episodes may be much shorter; likely an underestimate)"
        )
    if gpu.seconds is not None:
        lines.append("  (GPU: no stacked-seeds gain assumed, none measured on a GPU)")
    untrained, learners, no_length = warmup_outlasts_budget(stacks, m, multiplicity)
    if untrained:
        lines.append(
            f"  ({untrained:,} of {learners:,} learner cells are expected to end their budget "
            "inside the warm-up: uniform actions and no update, an untrained policy; "
            "benchmarks/results/warmup_lengths.md)"
        )
    if no_length:
        lines.append(
            f"  ({no_length:,} learner cells have a scenario whose warm-up episode length is "
            "not measured: costed at the reference cells' rate, and whether they end inside "
            "their warm-up is not known; `python benchmarks/warmup_lengths.py <spec.toml>` in "
            "the checkout measures it)"
        )
    keys = {_recipe_key(stack[0]) for stack in stacks} if m.calibration else set()
    scaled = {k[0]: f for k, f in m.calibration.items() if k in keys}
    if scaled:
        factors = ", ".join(f"{a} x{f:.2f}" for a, f in sorted(scaled.items()))
        lines.append(
            f"  (CPU recipe costs scaled to the current code by stack_costs.json: {factors})"
        )
    return lines


def warmup_outlasts_budget(
    stacks: Sequence[Sequence[RunConfig]],
    m: Measurements,
    multiplicity: Sequence[int] | None = None,
) -> tuple[int, int, int]:
    """(learner cells whose predicted training env steps stay within their warm-up, learner
    cells, cells at another scale than their reference whose scenario has no measured warm-up
    length: whether those end inside it is not known, so they are not in the first count):
    paper-recipe learner cells costed from their reference cells (:func:`predicted_env_steps`);
    other recipes are costed from their own parts and not counted."""
    untrained = learners = unmeasured = 0
    for i, stack in enumerate(stacks):
        cfg = stack[0]
        if cfg.learner is None or cfg.is_gym:
            continue
        copies = len(stack) * (1 if multiplicity is None else multiplicity[i])
        learners += copies
        if _own_recipe_cells(cfg, m) is not None or cfg.min_env_steps is not None:
            continue  # another recipe, or a floor of env steps past the warm-up
        ref = m.reference.get(cfg.algorithm)
        other_scale = ref is not None and cfg.scale != str(ref.get("scale", "quick"))
        if other_scale and (_cell_scenario(cfg), cfg.algorithm == "ma_sd3_tp") not in (
            m.warmup_lengths
        ):
            unmeasured += copies  # its steps come from another scenario's episodes: unknown
            continue
        steps = predicted_env_steps(cfg, m)
        if steps is not None and steps <= cfg.learner.warmup_steps:
            untrained += copies
    return untrained, learners, unmeasured


def _cores(n: int) -> str:
    return f"{n} core" if n == 1 else f"{n} cores"


def _median(values: Sequence[float]) -> float:
    """The median (of an even count, the mean of the middle two)."""
    return float(statistics.median(values))


def _eval_episodes(config: dict[str, Any]) -> int:
    evaluations = evaluation_count(int(config["budget"]), int(config["eval_every"]))
    return evaluations * int(config["eval_episodes"])


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def available_cores() -> int:
    """CPUs this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1
