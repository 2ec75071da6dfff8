"""Training runs: (algorithm, scenario, seed) -> one row per episode (no Ray here).

Shapes (env layer convention): B episodes in a batch, K pairs (agents), O local observation
size, S global state size, A action size. ``obs [B,K,O]``, ``state [B,S]``, actions
``[B,K,A]`` in [-1, 1], ``rewards [B,K]``, ``done [B]``.

The loop follows the official SD3 ``main.py`` (algorithms.md §a.6): evaluate the untrained
policy, then per env step act (uniform during the learner's warm-up), step, store, call
``learner.update()`` once; evaluate every ``eval_every`` training episodes (env steps for
Gymnasium tasks) and at the end. Baselines run the same schedule with evaluation episodes only.
For task ``uavsearch`` every run goes through :func:`run_stack` (``uavsearch/stacked.py``): S
seeds of one cell train as the S rows of one batched env with one stacked learner, and a seed's
rows do not depend on the other seeds (DESIGN.md decision 9); :func:`run` is a stack of one.
Gymnasium tasks keep their own single-seed loop (:class:`_GymLoop`).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from uavsearch import provenance
from uavsearch.agents import (
    DEVICES,
    MULTI_AGENT_LEARNERS,
    SINGLE_AGENT_LEARNERS,
    EnvSpec,
    LearnerConfig,
    make_learner,
)
from uavsearch.atomic import atomic_file
from uavsearch.baselines import BASELINES
from uavsearch.config import PRESETS, SEED_MAX, ScenarioConfig
from uavsearch.errors import DivergenceError, UserInputError, from_pydantic, value_error_field
from uavsearch.learner_config import RECIPE_FIELDS
from uavsearch.schedule import floor_reached

SCHEMA_VERSION = 1  # must equal results.SCHEMA_VERSION (checked in tests)

#: Learners on the uavsearch env (ARCHITECTURE.md "agents").
ENV_LEARNERS: tuple[str, ...] = MULTI_AGENT_LEARNERS
#: Single-agent learners for Gymnasium tasks.
GYM_LEARNERS: tuple[str, ...] = SINGLE_AGENT_LEARNERS
ENV_ALGORITHMS: tuple[str, ...] = ENV_LEARNERS + tuple(BASELINES)
ALGORITHMS: tuple[str, ...] = ENV_ALGORITHMS + GYM_LEARNERS
#: Algorithms whose rows carry the SD3 softmax beta (NaN for the others).
SD3_FAMILY = frozenset({"ma_sd3", "sd3_joint", "ma_sd3_tp", "sd3"})
_SD3_ONLY = ("softmax_beta", "softmax_samples", "importance_sampling")
_DDPG_UNUSED = (*_SD3_ONLY, "policy_delay", "target_noise", "target_noise_clip")
#: LearnerConfig fields a learner never reads (SD3 has no delayed actor step, TD3 no softmax,
#: DDPG no target smoothing either). ``RunConfig.from_scale`` refuses them as overrides: they
#: would only give a new cell id with the same rows as the cell without them.
UNUSED_SETTINGS: dict[str, tuple[str, ...]] = {
    **dict.fromkeys(sorted(SD3_FAMILY), ("policy_delay",)),
    "ma_td3": _SD3_ONLY,
    "td3": _SD3_ONLY,
    "ma_ddpg": _DDPG_UNUSED,
    "ddpg": _DDPG_UNUSED,
}

#: LearnerConfig fields only the uavsearch task reads (its action codec, observation, warm-up)
UAVSEARCH_ONLY_SETTINGS = ("codec", "observation", "warmup")

#: Columns of ``RunResult.diagnostics``: one row per evaluation point of a seed (issue 8, item 1).
#: ``saturated_share_d<i>``: share of the deterministic eval actions with |a| > 0.99 in proxy
#: dim i (NaN for baselines and for dims a learner does not output; ma_sd3_tp's 3 values are
#: dims 4-6). ``direction_share_<X>``: share of the executed moves. ``reversal_share``: moves
#: that reverse the same pair's previous move, over moves that have one. ``cells_per_pair``:
#: mean distinct cells per pair per episode (start cell included); ``cells_per_slot`` =
#: cells_per_pair / slots (mean). ``discard_rate``: share of episodes whose last slot was
#: discarded. ``critic_loss`` / ``actor_loss``: mean update losses since the previous evaluation
#: (NaN if none). ``q_t0``: the critic's Q at t = 0 for the eval actions; ``mc_return_t0``: the
#: discounted return from t = 0 with the learner's gamma, in the learner's reward units (x
#: reward_scale; sd3_joint: the team return); both means over agents and episodes;
#: ``q_return_corr``: their correlation over episodes x agents (NaN if undefined).
DIAGNOSTIC_COLUMNS: tuple[str, ...] = (
    "cell_id",
    "algorithm",
    "seed",
    "evaluation",
    "train_episodes_done",
    "env_steps",
    *(f"saturated_share_d{i}" for i in range(7)),
    *(f"direction_share_{d}" for d in ("N", "NE", "E", "SE", "S", "SW", "W", "NW")),
    "reversal_share",
    "cells_per_pair",
    "cells_per_slot",
    "slots",
    "discard_rate",
    "mean_offload_uav",
    "mean_offload_gv",
    "critic_loss",
    "actor_loss",
    "q_t0",
    "mc_return_t0",
    "q_return_corr",
)

EVAL_SEED_BASE = 1_000_000
_TRAIN_SEED_BASE = 1 << 24  # training reset seeds are >= this, so never an eval seed
CHECKPOINT_NAME = "checkpoint.pt"
#: the most seeds one stack trains: ``train --seeds`` refuses more, a sweep trains a cell's
#: seeds beyond it as several stacks (``sweep.group_stacks``)
MAX_STACK_SEEDS = 1_000
_CHECKPOINT_FORMAT = 2  # 2: per-seed checkpoints of the stacked loop


class ScaleBudget(BaseModel):
    """Run-length defaults of one scale (the learner sizes live in ``LearnerConfig``)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    episodes: int = Field(ge=1, description="training episodes (uavsearch)")
    eval_every: int = Field(ge=1, description="training episodes between evaluations")
    eval_episodes: int = Field(ge=1, description="evaluation episodes per evaluation")
    checkpoint_every: int = Field(ge=1, description="training episodes between checkpoints")
    gym_steps: int = Field(ge=1, description="training env steps (Gymnasium tasks)")
    gym_eval_every: int = Field(ge=1, description="env steps between evaluations (Gymnasium)")
    gym_eval_episodes: int = Field(ge=1, description="evaluation episodes (Gymnasium)")


#: Per-scale run budgets. ``smoke``: seconds (CI). ``quick``: one learner run in ~15-30 s on one
#: core, so ~200 runs fit in an hour on 2 cores (measured: benchmarks/results/train_quick.md).
#: ``paper``: paper-sized (the paper does not state N_e; 2000 episodes).
SCALES: dict[str, ScaleBudget] = {
    "smoke": ScaleBudget(
        episodes=2,
        eval_every=1,
        eval_episodes=2,
        checkpoint_every=1,
        gym_steps=300,
        gym_eval_every=150,
        gym_eval_episodes=1,
    ),
    "quick": ScaleBudget(
        episodes=240,
        eval_every=20,
        eval_episodes=5,
        checkpoint_every=50,
        gym_steps=5_000,
        gym_eval_every=1_000,
        gym_eval_episodes=5,
    ),
    "paper": ScaleBudget(
        episodes=2_000,
        eval_every=50,
        eval_episodes=10,
        checkpoint_every=50,
        gym_steps=20_000,  # algorithms.md §e: the Pendulum-v1 reference budget
        gym_eval_every=1_000,
        gym_eval_episodes=10,
    ),
}

Task = str  # "uavsearch" or "gym:<Gymnasium id>"


class RunConfig(BaseModel):
    """One run: algorithm, task, scenario, learner settings, seed and budget.

    ``budget`` is training episodes for ``task="uavsearch"`` and total training env steps for
    ``gym:<id>`` tasks; ``eval_every`` is in the same unit. ``min_env_steps`` (uavsearch
    learners; None: off) is a floor on the training env steps: after ``budget`` episodes a run
    keeps training whole episodes until it has taken that many steps (:meth:`budget_spent`), so
    a learner whose episodes end early still gets the env interactions of the others; the
    evaluations stay every ``eval_every`` episodes and once at the run's end. Baselines carry
    no learner and no floor (both are dropped), Gymnasium tasks no scenario. ``checkpoint_every`` does not change
    results; ``device`` does (CUDA generators are Philox, CPU ones mt19937) but is left out of
    :meth:`cell_id` so that cells finished on one device are not recomputed on another: every
    part records the device that ran it (``cell_meta.device``).
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    algorithm: str
    task: Task = "uavsearch"
    scenario: ScenarioConfig | None = None
    learner: LearnerConfig | None = None
    scale: Literal["smoke", "quick", "paper"] = "quick"
    seed: int = Field(0, ge=0, le=SEED_MAX)
    budget: int = Field(ge=1, le=10**9)
    min_env_steps: int | None = Field(None, ge=1, le=10**9)
    eval_every: int = Field(ge=1, le=10**9)
    eval_episodes: int = Field(ge=1, le=10_000)
    checkpoint_every: int = Field(10, ge=1, le=10**9)
    device: str = "cpu"

    @model_validator(mode="before")
    @classmethod
    def _fill_defaults(cls, data: Any) -> Any:
        if not isinstance(data, Mapping):
            return data
        data = dict(data)
        task, algorithm = data.get("task", "uavsearch"), data.get("algorithm")
        if task == "uavsearch" and data.get("scenario") is None:
            data["scenario"] = ScenarioConfig()
        if isinstance(task, str) and task.startswith("gym:"):
            data["scenario"] = None  # a Gymnasium task has no uavsearch scenario
        if algorithm in BASELINES:
            data["learner"] = None  # baselines have no learner settings
            data["min_env_steps"] = None  # nor training steps
        elif algorithm in ENV_LEARNERS + GYM_LEARNERS and data.get("learner") is None:
            data["learner"] = LearnerConfig.from_scale(data.get("scale", "quick"))
        return data

    @model_validator(mode="after")
    def _check(self) -> RunConfig:
        if self.task == "uavsearch":
            allowed = ENV_ALGORITHMS
        elif self.task.startswith("gym:"):
            allowed = GYM_LEARNERS
            check_gym_id(self.task[4:])
        else:
            raise ValueError(
                f"task: must be 'uavsearch' or 'gym:<Gymnasium id>', got {self.task!r}"
            )
        if self.algorithm not in allowed:
            raise ValueError(
                f"algorithm: {self.algorithm!r} is not available for task {self.task!r}; "
                f"allowed: {', '.join(allowed)}"
            )
        if self.device not in DEVICES:
            raise ValueError(f"device: must be one of {', '.join(DEVICES)}, got {self.device!r}")
        if self.min_env_steps is not None and self.task != "uavsearch":
            raise ValueError(
                "min_env_steps: applies to task 'uavsearch' only (a gym budget is in env steps)"
            )
        return self

    def budget_spent(self, episodes: int, env_steps: int) -> bool:
        """Whether a run that has trained ``episodes`` episodes of ``env_steps`` steps in all is
        done: ``budget`` episodes and, with a floor, ``min_env_steps`` steps (uavsearch)."""
        return floor_reached(self.budget, self.min_env_steps, episodes, env_steps)

    @property
    def is_gym(self) -> bool:
        """True for ``gym:<id>`` tasks (budget and eval_every in env steps)."""
        return self.task.startswith("gym:")

    @property
    def is_baseline(self) -> bool:
        """True for the non-learning policies (random, lawnmower, greedy)."""
        return self.algorithm in BASELINES

    def cell_id(self) -> str:
        """Stable 16-hex sha256 of the config but ``device`` and ``checkpoint_every`` (the
        device changes the rows, see the class doc; the part records it).

        Learning-recipe fields at their paper-literal default are left out (:func:`_identity`),
        so a config that existed before the recipe fields did keeps its cell id.
        """
        return _hash(self._identity({"device", "checkpoint_every"}))

    def stack_key(self) -> str:
        """16-hex hash of everything but ``seed`` / ``device`` / ``checkpoint_every``: configs
        with one stack key can train together in :func:`run_stack`."""
        return _hash(self._identity({"seed", "device", "checkpoint_every"}))

    def config_hash(self) -> str:
        """16-hex hash of the scenario + learner settings (the ``config_hash`` column)."""
        return _hash(
            {
                "scenario": None if self.scenario is None else self.scenario.to_dict(),
                "learner": None if self.learner is None else _learner_identity(self.learner),
            }
        )

    def _identity(self, exclude: set[str]) -> dict[str, Any]:
        payload = self.model_dump(mode="json", exclude=exclude)
        if self.min_env_steps is None:  # cells from before the floor keep their ids
            payload.pop("min_env_steps", None)
        if self.learner is not None:
            payload["learner"] = _learner_identity(self.learner)
        return payload

    @classmethod
    def from_scale(
        cls,
        algorithm: str,
        scale: str = "quick",
        seed: int = 0,
        task: str = "uavsearch",
        *,
        preset: str = "paper",
        budget: int | None = None,
        min_env_steps: int | None = None,
        eval_every: int | None = None,
        eval_episodes: int | None = None,
        checkpoint_every: int | None = None,
        device: str = "cpu",
        recipe: str | None = None,
        tuned: bool = False,
        **overrides: Any,
    ) -> RunConfig:
        """A run with the per-scale defaults; bad input raises :class:`UserInputError`.

        ``overrides`` are routed by name: ScenarioConfig fields (``pairs``,
        ``detection_accuracy``, ``jammer_power_w``, ...) to the scenario built from ``preset``,
        LearnerConfig fields (``softmax_beta``, ``batch_size``, ...) to the learner preset of
        ``scale``. The learner is ``{**LearnerConfig.from_scale(scale, recipe), **tuned
        settings, **learner overrides}``: ``recipe`` (None = the learner preset's default) names
        the learning recipe, ``tuned`` (opt-in) applies ``uavsearch.tuning.tuned_settings(scale,
        algorithm, recipe)`` (the committed ``uavsearch tune`` choices for that recipe; an error
        if there are none). Learner overrides, recipe and tuned settings are ignored for
        baselines (they have no learner).
        """
        if scale not in SCALES:
            raise UserInputError("scale", f"must be one of {', '.join(SCALES)}, got {scale!r}")
        if task != "uavsearch" and not (isinstance(task, str) and task.startswith("gym:")):
            raise UserInputError(
                "task", f"must be 'uavsearch' or 'gym:<Gymnasium id>', got {task!r}"
            )
        gym = task.startswith("gym:")
        allowed = GYM_LEARNERS if gym else ENV_ALGORITHMS
        if algorithm not in allowed:
            raise UserInputError(
                "algorithm",
                f"{algorithm!r} is not available for task {task!r}; allowed: {', '.join(allowed)}",
            )
        if gym:
            check_gym_id(task[4:])
        scenario_kw = {k: v for k, v in overrides.items() if k in ScenarioConfig.model_fields}
        learner_kw = {k: v for k, v in overrides.items() if k in LearnerConfig.model_fields}
        unknown = sorted(set(overrides) - set(scenario_kw) - set(learner_kw))
        if unknown:
            raise UserInputError(
                unknown[0], "unknown setting; use a ScenarioConfig or LearnerConfig field name"
            )
        if gym and scenario_kw:
            raise UserInputError(
                next(iter(scenario_kw)), "scenario settings apply to task 'uavsearch' only"
            )
        if gym and (recipe or "paper") != "paper":  # its warm-up, codec and observation
            raise UserInputError(
                "recipe", "the learning recipes apply to task 'uavsearch' only (use paper)"
            )
        uavsearch_only = [k for k in learner_kw if k in UAVSEARCH_ONLY_SETTINGS]
        if gym and uavsearch_only:  # nothing reads them: a new cell with the same rows
            raise UserInputError(uavsearch_only[0], "applies to task 'uavsearch' only")
        unused = [k for k in learner_kw if k in UNUSED_SETTINGS.get(algorithm, ())]
        if unused:
            users = sorted(
                a
                for a in (*ENV_LEARNERS, *GYM_LEARNERS)
                if unused[0] not in UNUSED_SETTINGS.get(a, ())
            )
            raise UserInputError(
                unused[0],
                f"{algorithm} does not use this setting (it would only make a new cell with the "
                f"same rows); it applies to {', '.join(users)}",
            )
        if gym and preset != "paper":
            raise UserInputError("preset", "scenario presets apply to task 'uavsearch' only")
        scale_budget = SCALES[scale]
        scenario = None if gym else ScenarioConfig.from_preset(preset, **scenario_kw)
        learner = None
        if algorithm not in BASELINES:
            from uavsearch.tuning import tuned_settings

            chosen = tuned_settings(scale, algorithm, recipe or "paper") if tuned else {}
            recipe_kw = {} if recipe is None else {"recipe": recipe}
            learner = LearnerConfig.from_scale(scale, **recipe_kw, **{**chosen, **learner_kw})
        gym_default = (
            scale_budget.gym_steps,
            scale_budget.gym_eval_every,
            scale_budget.gym_eval_episodes,
        )
        env_default = (scale_budget.episodes, scale_budget.eval_every, scale_budget.eval_episodes)
        default_budget, default_eval_every, default_eval_episodes = (
            gym_default if gym else env_default
        )
        data = {
            "algorithm": algorithm,
            "task": task,
            "scenario": scenario,
            "learner": learner,
            "scale": scale,
            "seed": seed,
            "budget": default_budget if budget is None else budget,
            "min_env_steps": min_env_steps,
            "eval_every": default_eval_every if eval_every is None else eval_every,
            "eval_episodes": default_eval_episodes if eval_episodes is None else eval_episodes,
            "checkpoint_every": (
                scale_budget.checkpoint_every if checkpoint_every is None else checkpoint_every
            ),
            "device": device,
        }
        return validate_run_config(data)


def _hash(payload: Mapping[str, Any]) -> str:
    canonical = json.dumps(payload, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(canonical.encode()).hexdigest()[:16]


def _learner_identity(learner: LearnerConfig) -> dict[str, Any]:
    """``learner.to_dict()`` without the recipe fields that hold their paper-literal default.

    The recipe fields came after results were stored; at their defaults they reproduce the
    learners those results were computed with (the code revision is in every part's metadata),
    so leaving them out keeps those cells' identities. A recipe that sets them gets new ids.
    """
    data = learner.to_dict()
    for name in RECIPE_FIELDS:
        default = LearnerConfig.model_fields[name].default
        if name in data and data[name] == default:
            del data[name]
    return data


def validate_run_config(data: Mapping[str, Any]) -> RunConfig:
    """``RunConfig.model_validate`` with errors as one-line :class:`UserInputError`."""
    try:
        return RunConfig.model_validate(dict(data))
    except ValidationError as exc:
        raise _run_config_error(exc) from None


def check_gym_id(env_id: str) -> None:
    """Raise :class:`UserInputError` unless ``env_id`` is a registered Gymnasium id."""
    import gymnasium

    try:
        gymnasium.spec(env_id)
    except gymnasium.error.Error as exc:
        raise UserInputError("task", f"unknown Gymnasium id {env_id!r} ({exc})") from None


def infer_preset(scenario: ScenarioConfig) -> str:
    """``paper`` / ``extended`` if the scenario is that preset with only the sweep axes set,
    else ``custom`` (the ``preset`` column)."""
    axes = {
        "pairs": scenario.pairs,
        "detection_accuracy": scenario.detection_accuracy,
        "jammer_power_w": scenario.jammer_power_w,
    }
    for name in PRESETS:
        if ScenarioConfig.from_preset(name, **axes) == scenario:
            return name
    return "custom"


# ----------------------------------------------------------------------------- results


@dataclass
class RunResult:
    """What one run produced: its config and rows (see results.EPISODE_SCHEMA etc.)."""

    config: RunConfig
    episodes: list[dict[str, Any]]
    trajectories: list[dict[str, Any]] = field(default_factory=list)
    maps: list[dict[str, Any]] = field(default_factory=list)
    wall_s: float = 0.0
    resumed_from: int | None = None  # training episodes already done in the checkpoint used
    diagnostics: list[dict[str, Any]] = field(default_factory=list)  # DIAGNOSTIC_COLUMNS rows
    #: the code revisions that trained it, oldest first: {"revision", "dirty",
    #: "from_train_episode"} (one entry unless it resumed a checkpoint of other code)
    trained_by: list[dict[str, Any]] = field(default_factory=list)


@dataclass(frozen=True)
class Progress:
    """Passed to the ``progress`` callback after each training episode (or schedule tick)."""

    algorithm: str
    seed: int
    unit: str  # "episodes" (uavsearch) or "steps" (gym)
    done: int  # episodes or steps done so far
    total: int
    train_episodes_done: int
    env_steps: int
    steps_per_s: float
    metric: str  # "avg_uncertainty" (uavsearch) or "episode_return" (gym)
    last_train: float  # metric of the last training episode (NaN if none)
    last_eval: float  # mean metric of the last evaluation (NaN if none)


ProgressCallback = Callable[[Progress], None]


def run(
    cfg: RunConfig,
    checkpoint_dir: str | os.PathLike[str] | None = None,
    progress: ProgressCallback | None = None,
) -> RunResult:
    """Run one (algorithm, scenario, seed); resumes from ``checkpoint_dir`` if it holds one.

    ``checkpoint_dir`` is this run's own folder (it holds ``checkpoint.pt``). For task
    ``uavsearch`` this is ``run_stack([cfg])[0]`` (one code path); Gymnasium tasks run
    their own loop. A learner's :class:`DivergenceError` (task ``uavsearch``: also a
    non-finite action) is raised naming the run and the env step. ``torch.set_num_threads`` is
    the caller's job.
    """
    folder = None if checkpoint_dir is None else Path(checkpoint_dir)
    if cfg.is_gym:
        return _GymLoop(cfg).run(folder, progress)
    return run_stack([cfg], progress=progress, checkpoint_dirs=[folder])[0]


def run_stack(
    cfgs: Sequence[RunConfig],
    checkpoint_dir: str | os.PathLike[str] | None = None,
    progress: ProgressCallback | None = None,
    on_seed_done: Callable[[RunResult], None] | None = None,
    *,
    checkpoint_dirs: Sequence[str | os.PathLike[str] | None] | None = None,
    stop_on_divergence: bool = False,
) -> list[RunResult]:
    """Train S runs that differ only in ``seed`` together; one :class:`RunResult` per config.

    Task ``uavsearch`` (learners and baselines): the seeds' training episodes are the rows of
    one batched env and one stacked learner acts, stores and updates for all of them
    (``uavsearch/stacked.py``); each seed keeps its own schedule, rows and checkpoint, and its
    rows equal those of ``run`` on that seed alone (DESIGN.md decision 9). Gymnasium tasks run
    the seeds one after another.

    ``checkpoint_dir`` is a folder: seed s keeps ``checkpoint_dir/<cell_id>/checkpoint.pt``
    (the sweep's ``results/_checkpoints/<cell_id>`` layout); ``checkpoint_dirs`` instead names
    each config's own folder (what :func:`run` passes). Any mix of fresh, part-done and finished
    seeds resumes. ``progress`` gets every seed's :class:`Progress` (``Progress.seed`` says
    which); ``on_seed_done(result)`` is called as soon as a seed has finished (also for seeds
    already finished in their checkpoint), so a caller can write its part at once.

    A seed that diverges (a NaN or inf loss, Q value or action) stops and leaves the stack; the
    others train on as alone, and then one :class:`DivergenceError` names every diverged seed
    (nothing of those reaches ``on_seed_done``; their last checkpoints stay). The error carries
    ``.seeds`` (the diverged seeds) and ``.results`` (the RunResults of the seeds that finished).
    ``stop_on_divergence``: raise at the first divergence instead (a caller that needs every
    seed, e.g. a tuning trial; Gymnasium runs always do).

    Configs that differ in more than ``seed`` / ``device`` / ``checkpoint_every`` (see
    :meth:`RunConfig.stack_key`), repeated seeds, or an empty list raise
    :class:`UserInputError`. The stack runs on the first config's device.
    """
    cfgs = list(cfgs)
    if not cfgs:
        raise UserInputError("cfgs", "needs at least one RunConfig")
    keys = {c.stack_key() for c in cfgs}
    if len(keys) > 1:
        raise UserInputError(
            "cfgs",
            "a stack's configs may differ only in seed, device and checkpoint_every; "
            f"got {len(keys)} different stack keys",
        )
    seeds = [c.seed for c in cfgs]
    if len(set(seeds)) != len(seeds):
        raise UserInputError("cfgs", f"each seed may appear once in a stack, got {seeds}")
    if checkpoint_dirs is not None and checkpoint_dir is not None:
        raise UserInputError("checkpoint_dir", "give checkpoint_dir or checkpoint_dirs, not both")
    if checkpoint_dirs is not None:
        folders = [None if d is None else Path(d) for d in checkpoint_dirs]
        if len(folders) != len(cfgs):
            raise UserInputError(
                "checkpoint_dirs", f"needs one folder per config ({len(cfgs)}), got {len(folders)}"
            )
    elif checkpoint_dir is not None:
        folders = [Path(checkpoint_dir) / c.cell_id() for c in cfgs]
    else:
        folders = [None] * len(cfgs)
    if cfgs[0].is_gym:
        out = []
        for cfg, folder in zip(cfgs, folders, strict=True):
            result = _GymLoop(cfg).run(folder, progress)
            if on_seed_done is not None:
                on_seed_done(result)
            out.append(result)
        return out
    from uavsearch import stacked

    return stacked.run_stack(cfgs, folders, progress, on_seed_done, stop_on_divergence)


# ----------------------------------------------------------------------------- the loops


def train_reset_seed(seed: int, episode: int) -> int:
    """Env reset seed of training episode ``episode`` of run ``seed`` (never an eval seed)."""
    state = np.random.SeedSequence([seed, episode, 0x7472]).generate_state(1, np.uint32)[0]
    return _TRAIN_SEED_BASE + int(state) % (2**31 - _TRAIN_SEED_BASE)


def eval_seeds(n: int) -> list[int]:
    """The fixed evaluation env seeds ``1_000_000 + i``."""
    return [EVAL_SEED_BASE + i for i in range(n)]


class _Loop:
    """Shared bookkeeping: rows, counters, schedule, checkpoints, progress."""

    unit = "episodes"
    metric = "avg_uncertainty"

    def __init__(self, cfg: RunConfig) -> None:
        self.cfg = cfg
        self.cell_id = cfg.cell_id()
        self.rows: list[dict[str, Any]] = []
        self.trajectories: list[dict[str, Any]] = []
        self.maps: list[dict[str, Any]] = []
        self.train_episodes_done = 0
        self.env_steps = 0
        self.eval_episodes_done = 0
        self.evaluations_done = 0
        self.finished = False
        self.wall_offset = 0.0
        self.t0 = time.perf_counter()
        self.trained_before: list[dict[str, Any]] = []  # from a resumed checkpoint
        # (training episodes, env steps) done when this process took over: a gym run's last,
        # budget-cut episode trains steps but completes no episode
        self.trained_from = (0, 0)
        self.learner: Any = None
        self.last_train = math.nan
        self.last_eval = math.nan
        self.base = self._base_columns()

    # --- rows ---------------------------------------------------------------------------
    def _base_columns(self) -> dict[str, Any]:
        cfg = self.cfg
        sc = cfg.scenario
        beta = math.nan
        if cfg.learner is not None and cfg.algorithm in SD3_FAMILY:
            beta = float(cfg.learner.softmax_beta)
        return {
            "schema_version": SCHEMA_VERSION,
            "cell_id": self.cell_id,
            "algorithm": cfg.algorithm,
            "task": cfg.task,
            "seed": cfg.seed,
            "detection_accuracy": math.nan if sc is None else float(sc.detection_accuracy),
            "pairs": -1 if sc is None else int(sc.pairs),
            "jammer_power_w": math.nan if sc is None else float(sc.jammer_power_w),
            "preset": "none" if sc is None else infer_preset(sc),
            "scale": cfg.scale,
            "softmax_beta": beta,
            "config_hash": cfg.config_hash(),
        }

    def _row(self, phase: str, episode: int, eval_seed: int, metrics: Mapping[str, Any]):
        return {
            **self.base,
            "episode": int(episode),
            "phase": phase,
            "eval_seed": int(eval_seed),
            "train_episodes_done": self.train_episodes_done,
            "avg_uncertainty": float(metrics["avg_uncertainty"]),
            "episode_return": float(metrics["episode_return"]),
            "slots": int(metrics["slots"]),
            "mean_slot_duration_s": float(metrics["mean_slot_duration_s"]),
            "uav_energy_j": float(metrics["uav_energy_j"]),
            "battery_depletions": int(metrics["battery_depletions"]),
            "mean_offload_uav": float(metrics["mean_offload_uav"]),
            "mean_offload_gv": float(metrics["mean_offload_gv"]),
            "env_steps": self.env_steps,
            "wall_s": self.wall_s(),
        }

    def wall_s(self) -> float:
        return self.wall_offset + (time.perf_counter() - self.t0)

    # --- learner ------------------------------------------------------------------------
    def _update(self) -> None:
        try:
            self.learner.update()
        except DivergenceError as exc:
            cfg = self.cfg
            raise DivergenceError(
                f"run {cfg.algorithm} seed {cfg.seed} (cell {self.cell_id}, task {cfg.task}) "
                f"diverged at env step {self.env_steps}: {exc}"
            ) from exc

    # --- checkpoints ----------------------------------------------------------------------
    def _checkpoint_path(self, folder: Path | None) -> Path | None:
        return None if folder is None else folder / CHECKPOINT_NAME

    def _save(self, folder: Path | None) -> None:
        path = self._checkpoint_path(folder)
        if path is None:
            return
        payload = {
            "format": _CHECKPOINT_FORMAT,
            "cell_id": self.cell_id,
            "config": self.cfg.model_dump_json(),
            "trained_by": self.trained_by(),
            "learner": None if self.learner is None else _encode(self.learner.state_dict()),
            "rows": self.rows,
            "trajectories": self.trajectories,
            "maps": self.maps,
            "counters": {
                "train_episodes_done": self.train_episodes_done,
                "env_steps": self.env_steps,
                "eval_episodes_done": self.eval_episodes_done,
                "evaluations_done": self.evaluations_done,
                "finished": self.finished,
                "wall_s": self.wall_s(),
            },
            "rng": {
                "torch": torch.get_rng_state(),
            },
        }
        atomic_torch_save(payload, path)

    def _load(self, folder: Path | None) -> bool:
        """Restore from ``folder``'s checkpoint; False if there is none."""
        payload = read_checkpoint(self._checkpoint_path(folder), self.cell_id)
        if payload is None:
            return False
        if self.learner is not None:
            self.learner.load_state_dict(_decode(payload["learner"]))
        restore_progress(self, payload)
        rng = payload["rng"]
        torch.set_rng_state(rng["torch"])
        return True

    def _progress(self, callback: ProgressCallback | None, done: int, total: int) -> None:
        if callback is None:
            return
        elapsed = max(self.wall_s(), 1e-9)
        callback(
            Progress(
                algorithm=self.cfg.algorithm,
                seed=self.cfg.seed,
                unit=self.unit,
                done=done,
                total=total,
                train_episodes_done=self.train_episodes_done,
                env_steps=self.env_steps,
                steps_per_s=self.env_steps / elapsed,
                metric=self.metric,
                last_train=self.last_train,
                last_eval=self.last_eval,
            )
        )

    # --- trajectory / map rows of eval-env row `row` ----------------------------------
    def _snapshot_rows(self, env: Any, row: int, slot: int, eval_seed: int) -> list[dict[str, Any]]:
        snap = env.snapshot()
        common = {
            "cell_id": self.cell_id,
            "algorithm": self.cfg.algorithm,
            "seed": self.cfg.seed,
            "eval_seed": eval_seed,
            "slot": slot,
        }
        out = []
        for k, (x, y, z) in enumerate(np.asarray(snap["pairs_xyz"][row], dtype=np.float64)):
            out.append(
                {**common, "entity": "pair", "entity_index": k, "x_m": x, "y_m": y, "z_m": z}
            )
        jx, jy = np.asarray(snap["jammer_xy"][row], dtype=np.float64)
        out.append(
            {**common, "entity": "jammer", "entity_index": 0, "x_m": jx, "y_m": jy, "z_m": 0.0}
        )
        return [
            {k: (float(v) if isinstance(v, np.floating) else v) for k, v in r.items()} for r in out
        ]

    def _map_rows(self, env: Any, row: int, eval_seed: int) -> list[dict[str, Any]]:
        grid = np.asarray(env.snapshot()["uncertainty"][row], dtype=np.float64)  # [iy, ix]
        return [
            {
                "cell_id": self.cell_id,
                "algorithm": self.cfg.algorithm,
                "seed": self.cfg.seed,
                "eval_seed": eval_seed,
                "ix": ix,
                "iy": iy,
                "uncertainty": float(grid[iy, ix]),
            }
            for iy in range(grid.shape[0])
            for ix in range(grid.shape[1])
        ]

    def _result(self, resumed_from: int | None) -> RunResult:
        return RunResult(
            config=self.cfg,
            episodes=self.rows,
            trajectories=self.trajectories,
            maps=self.maps,
            wall_s=self.wall_s(),
            resumed_from=resumed_from,
            trained_by=self.trained_by(),
        )

    def trained_by(self) -> list[dict[str, Any]]:
        """The code revisions that trained this run so far (:attr:`RunResult.trained_by`)."""
        revision, dirty = provenance.git_revision_cached()
        here = {"revision": revision, "dirty": dirty}
        history = [dict(entry) for entry in self.trained_before]
        if history and (
            {k: history[-1].get(k) for k in here} == here
            or (self.train_episodes_done, self.env_steps) == self.trained_from
        ):
            return history  # resumed under the same code, or nothing trained since
        return [*history, {**here, "from_train_episode": self.trained_from[0]}]


def make_gym_env(env_id: str) -> Any:
    """``gymnasium.make(env_id)``, refused with a one-line UserInputError unless it has Box
    observation and action spaces (the learners act in continuous actions)."""
    import gymnasium
    from gymnasium.spaces import Box

    try:
        env = gymnasium.make(env_id)
    except (gymnasium.error.Error, ImportError) as exc:  # e.g. a missing mujoco/box2d extra
        raise UserInputError("task", f"cannot make Gymnasium env {env_id!r}: {exc}") from None
    for kind, space in (("action", env.action_space), ("observation", env.observation_space)):
        if not isinstance(space, Box):
            env.close()
            raise UserInputError(
                "task", f"{env_id} has a {type(space).__name__} {kind} space; only Box works"
            )
    actions = env.action_space
    assert isinstance(actions, Box)  # checked above
    if not (np.all(np.isfinite(actions.low)) and np.all(np.isfinite(actions.high))):
        env.close()
        raise UserInputError("task", f"{env_id}'s action space must have finite bounds")
    return env


class _GymLoop(_Loop):
    """A Gymnasium task with a Box action space: K=1 agent, obs_dim = state_dim."""

    unit = "steps"
    metric = "episode_return"

    def __init__(self, cfg: RunConfig) -> None:
        super().__init__(cfg)
        env_id = cfg.task[4:]
        self.env = make_gym_env(env_id)
        self.eval_env = make_gym_env(env_id)
        act_space, obs_space = self.env.action_space, self.env.observation_space
        self.low = np.asarray(act_space.low, dtype=np.float64).reshape(-1)
        self.high = np.asarray(act_space.high, dtype=np.float64).reshape(-1)
        self.action_shape = act_space.shape
        obs_dim = int(np.prod(obs_space.shape))
        spec = EnvSpec(n_agents=1, obs_dim=obs_dim, state_dim=obs_dim, action_dim=self.low.size)
        assert cfg.learner is not None  # RunConfig fills it for learners
        self.learner = make_learner(cfg.algorithm, spec, cfg.learner, cfg.seed, cfg.device)

    def _to_env(self, action: np.ndarray) -> np.ndarray:
        """[-1, 1]^A -> the Box bounds."""
        a = np.clip(np.asarray(action, dtype=np.float64).reshape(-1), -1.0, 1.0)
        scaled = self.low + (a + 1.0) * 0.5 * (self.high - self.low)
        return scaled.reshape(self.action_shape).astype(self.env.action_space.dtype)

    @staticmethod
    def _obs(x: Any) -> tuple[np.ndarray, np.ndarray]:
        flat = np.asarray(x, dtype=np.float32).reshape(1, -1)
        return flat[:, None, :], flat  # obs [1,1,O], state [1,O]

    def run(self, checkpoint_dir: Path | None, progress: ProgressCallback | None) -> RunResult:
        cfg = self.cfg
        resumed = self._load(checkpoint_dir)
        resumed_from = self.train_episodes_done if resumed else None
        if self.finished:
            return self._result(resumed_from)
        if self.evaluations_done == 0:
            self._evaluate()
        while self.env_steps < cfg.budget:
            completed = self._train_episode()
            if completed:
                self.train_episodes_done += 1
            if self.env_steps >= cfg.budget:
                if self.env_steps % cfg.eval_every != 0:
                    self._evaluate()  # the final evaluation (unless one just ran)
                self.finished = True
            if self.finished or self.train_episodes_done % cfg.checkpoint_every == 0:
                self._save(checkpoint_dir)
            self._progress(progress, self.env_steps, cfg.budget)
        return self._result(resumed_from)

    def _train_episode(self) -> bool:
        """One episode (cut at the step budget); True if it ended by termination/truncation."""
        cfg = self.cfg
        episode = self.train_episodes_done
        raw, _ = self.env.reset(seed=train_reset_seed(cfg.seed, episode))
        obs, state = self._obs(raw)
        episode_return, length = 0.0, 0
        while True:
            action = self.learner.act(obs, state, explore=True)  # [1,1,A]
            raw, reward, terminated, truncated, _ = self.env.step(self._to_env(action))
            next_obs, next_state = self._obs(raw)
            rewards = np.array([[reward]], dtype=np.float32)
            # done = true termination only; a time-limit truncation bootstraps (official TD3/SD3)
            done = np.array([bool(terminated)])
            self.learner.store(obs, state, action, rewards, next_obs, next_state, done)
            self.env_steps += 1
            self._update()
            episode_return += float(reward)
            length += 1
            obs, state = next_obs, next_state
            if self.env_steps % cfg.eval_every == 0:
                self._evaluate()
            if terminated or truncated:
                break
            if self.env_steps >= cfg.budget:
                return False  # the budget cut this episode: no row for a partial episode
        self.rows.append(self._row("train", episode, -1, _gym_metrics(episode_return, length)))
        self.last_train = episode_return
        return True

    def _evaluate(self) -> None:
        returns = []
        for seed in eval_seeds(self.cfg.eval_episodes):
            raw, _ = self.eval_env.reset(seed=seed)
            obs, state = self._obs(raw)
            total, length = 0.0, 0
            while True:
                action = self.learner.act(obs, state, explore=False)
                raw, reward, terminated, truncated, _ = self.eval_env.step(self._to_env(action))
                obs, state = self._obs(raw)
                total += float(reward)
                length += 1
                if terminated or truncated:
                    break
            self.rows.append(
                self._row("eval", self.eval_episodes_done, seed, _gym_metrics(total, length))
            )
            self.eval_episodes_done += 1
            returns.append(total)
        self.last_eval = float(np.mean(returns))
        self.evaluations_done += 1


# ----------------------------------------------------------------------------- helpers


def _gym_metrics(episode_return: float, length: int) -> dict[str, Any]:
    return {
        "avg_uncertainty": math.nan,
        "episode_return": episode_return,
        "slots": length,
        "mean_slot_duration_s": math.nan,
        "uav_energy_j": math.nan,
        "battery_depletions": -1,
        "mean_offload_uav": math.nan,
        "mean_offload_gv": math.nan,
    }


_ENV_METRICS = (
    "avg_uncertainty",
    "episode_return",
    "slots",
    "mean_slot_duration_s",
    "uav_energy_j",
    "battery_depletions",
    "mean_offload_uav",
    "mean_offload_gv",
)


def _scalars(metrics: Mapping[str, np.ndarray], i: int) -> dict[str, Any]:
    """Episode ``i`` of ``env.episode_metrics()`` as Python scalars."""
    return {name: np.asarray(metrics[name])[i].item() for name in _ENV_METRICS}


_NDARRAY_TAG = "__ndarray__"


def _encode(obj: Any) -> Any:
    """numpy arrays -> tagged tensors, numpy scalars -> Python, so weights_only loads work."""
    if isinstance(obj, np.ndarray):
        return {_NDARRAY_TAG: torch.from_numpy(np.ascontiguousarray(obj).copy())}
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Mapping):
        return {k: _encode(v) for k, v in obj.items()}
    if isinstance(obj, tuple):
        return tuple(_encode(v) for v in obj)
    if isinstance(obj, list):
        return [_encode(v) for v in obj]
    return obj


def _decode(obj: Any) -> Any:
    if isinstance(obj, dict):
        if set(obj) == {_NDARRAY_TAG}:
            return obj[_NDARRAY_TAG].numpy()
        return {k: _decode(v) for k, v in obj.items()}
    if isinstance(obj, tuple):
        return tuple(_decode(v) for v in obj)
    if isinstance(obj, list):
        return [_decode(v) for v in obj]
    return obj


def atomic_torch_save(payload: Mapping[str, Any], path: Path) -> None:
    """``torch.save`` to a temp name starting with ``.``, fsync, then rename over ``path``."""
    with atomic_file(path) as handle:
        torch.save(dict(payload), handle)


def restore_progress(target: Any, payload: Mapping[str, Any]) -> None:
    """A checkpoint's rows and loop counters onto ``target`` (a run loop or a stacked seed)."""
    for key in ("rows", "trajectories", "maps", "diagnostics"):
        if key in payload:
            setattr(target, key, list(payload[key]))
    counters = payload["counters"]
    target.train_episodes_done = int(counters["train_episodes_done"])
    target.env_steps = int(counters["env_steps"])
    target.eval_episodes_done = int(counters["eval_episodes_done"])
    target.evaluations_done = int(counters["evaluations_done"])
    target.finished = bool(counters["finished"])
    target.wall_offset = float(counters["wall_s"])
    target.t0 = time.perf_counter()
    # checkpoints from before the record: which code trained their episodes is not known
    unknown = [{"revision": None, "dirty": None, "from_train_episode": 0}]
    target.trained_before = list(payload.get("trained_by") or unknown)
    target.trained_from = (target.train_episodes_done, target.env_steps)


#: what the error of an unreadable checkpoint advises (a sweep moves it aside itself)
DAMAGED_ADVICE = "; a damaged file: delete it (or move it aside) to start the run afresh"


def _load_error_reason(exc: Exception) -> str:
    """One line of why ``torch.load`` failed: its weights-only unpickler's own reason (not the
    advice around it to load with ``weights_only=False``, which would run the file's code)."""
    text = str(exc)
    marker = "WeightsUnpickler error:"
    if marker in text:
        text = text.split(marker, 1)[1]
    line = next((ln.strip() for ln in text.splitlines() if ln.strip()), type(exc).__name__)
    return line if len(line) <= 200 else line[:197] + "..."


def read_checkpoint(
    path: Path | None, cell_id: str | None, *, mmap: bool = False
) -> dict[str, Any] | None:
    """The checkpoint at ``path`` of run ``cell_id`` (None: of whichever run it holds, its
    ``cell_id`` key says); None if there is none.

    Unreadable files, other formats and other runs' checkpoints are a :class:`UserInputError`.
    ``mmap``: map the file instead of reading it (to look at the header only).
    """
    if path is None or not path.is_file():
        return None
    try:
        payload = torch.load(path, weights_only=True, map_location="cpu", mmap=mmap)
    except Exception as exc:  # noqa: BLE001 - any unreadable file is the same user error
        reason = _load_error_reason(exc)
        raise UserInputError(
            "checkpoint_dir", f"{path} is not a readable checkpoint ({reason}){DAMAGED_ADVICE}"
        ) from None
    if not isinstance(payload, dict) or "format" not in payload or "cell_id" not in payload:
        raise UserInputError("checkpoint_dir", f"{path} is not a uavsearch run checkpoint")
    if payload["format"] != _CHECKPOINT_FORMAT:
        raise UserInputError(
            "checkpoint_dir",
            f"{path} has checkpoint format {payload['format']}, this version reads "
            f"{_CHECKPOINT_FORMAT}; delete it to start the run afresh",
        )
    if cell_id is not None and payload["cell_id"] != cell_id:
        raise UserInputError(
            "checkpoint_dir",
            f"{path} holds run {payload['cell_id']}, not {cell_id}; use one folder per run",
        )
    return payload


def _run_config_error(exc: ValidationError) -> UserInputError:
    first = exc.errors()[0]
    error = first.get("ctx", {}).get("error")
    if first.get("type") == "value_error" and isinstance(error, UserInputError):
        return UserInputError(error.field, error.message)
    named = value_error_field(first)
    return UserInputError(*named) if named is not None else from_pydantic(exc)
