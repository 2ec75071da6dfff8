"""Learner settings (one validated model, per-scale presets) and the environment spec.

All noise scales are in proxy-action units: actions live in [-1, 1] (max_action = 1), the train
loop rescales to a task's bounds, so ``exploration_noise=0.1`` is SD3's ``0.1 * max_action``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from uavsearch.errors import UserInputError, from_pydantic

Scale = Literal["smoke", "quick", "paper"]
SCALES: tuple[str, ...] = ("smoke", "quick", "paper")


@dataclass(frozen=True)
class EnvSpec:
    """Sizes a learner is built for.

    ``n_agents`` pairs, each with a local observation of ``obs_dim`` values and a proxy action of
    ``action_dim`` values in [-1, 1]; centralized critics see a global state of ``state_dim``
    values. Gymnasium tasks use ``n_agents=1`` and ``obs_dim == state_dim``.
    """

    n_agents: int
    obs_dim: int
    state_dim: int
    action_dim: int

    def __post_init__(self) -> None:
        for name in ("n_agents", "obs_dim", "state_dim", "action_dim"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise UserInputError(f"spec.{name}", f"must be an integer >= 1, got {value!r}")

    def to_dict(self) -> dict[str, int]:
        """Plain dict (for state dicts and manifests)."""
        return asdict(self)


class LearnerConfig(BaseModel):
    """Hyper-parameters shared by every learner (DESIGN.md decision 5: same recipe for all).

    Defaults are the ``quick`` scale. Fields not used by an algorithm are ignored by it
    (``policy_delay`` is TD3 only; ``softmax_*`` and ``importance_sampling`` are SD3 only).
    """

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    hidden_sizes: tuple[int, ...] = Field(
        (64, 64, 64), description="hidden layer widths of actors and critics (paper: 3 layers)"
    )
    actor_lr: float = Field(1e-3, gt=0.0, le=1.0, description="Adam learning rate of actors")
    critic_lr: float = Field(1e-3, gt=0.0, le=1.0, description="Adam learning rate of critics")
    batch_size: int = Field(64, ge=1, le=65536, description="minibatch size (per agent, per half)")
    buffer_size: int = Field(
        20_000, ge=1, le=10_000_000, description="replay capacity (transitions)"
    )
    gamma: float = Field(0.99, ge=0.0, le=1.0, description="discount factor")
    tau: float = Field(
        0.005, gt=0.0, le=1.0, description="Polyak rate: target <- tau*online + (1-tau)*target"
    )
    warmup_steps: int = Field(
        256,
        ge=0,
        description="stored transitions before learning; actions are uniform until then",
    )
    exploration_noise: float = Field(
        0.1, ge=0.0, le=10.0, description="Gaussian std added to actions"
    )
    target_noise: float = Field(0.2, ge=0.0, le=10.0, description="target policy smoothing std")
    target_noise_clip: float = Field(0.5, ge=0.0, le=10.0, description="clip of target noise")
    softmax_beta: float = Field(1.0, gt=0.0, le=1e6, description="SD3 softmax inverse temperature")
    softmax_samples: int = Field(8, ge=1, le=1024, description="SD3 noise samples K per next state")
    importance_sampling: bool = Field(
        False, description="SD3 importance weights (official default off)"
    )
    policy_delay: int = Field(2, ge=1, le=100, description="TD3: critic updates per actor update")
    update_every: int = Field(2, ge=1, le=10_000, description="learn on every n-th update() call")
    # ---- learning-recipe levers (issue 8 item 3; DESIGN.md decision 8: the same for every
    # learner). Defaults are paper-literal (off); `from_scale(..., recipe=...)` sets them.
    actor_preact_penalty: float = Field(
        0.0,
        ge=0.0,
        le=10.0,
        description="coefficient of mean(pre-tanh actor output^2) added to every actor loss "
        "(MADDPG's regulariser against saturated tanh); 0 = off",
    )
    actor_pretrain_steps: int = Field(
        0,
        ge=0,
        le=10_000_000,
        description="behaviour cloning: for this many learning updates after warm-up the actor "
        "loss is the MSE to the buffer's own actions (with warmup='heuristic': imitation of the "
        "heuristic, domain knowledge) instead of -Q; the critics learn as usual; 0 = off",
    )
    actor_bc_weight: float = Field(
        0.0,
        ge=0.0,
        le=1e6,
        description="after the pretraining steps, this times the MSE to the buffer's own actions "
        "is added to the actor loss (TD3+BC-style regularisation toward the replay data); 0 = off",
    )
    reward_scale: float = Field(
        1.0,
        gt=0.0,
        le=1e6,
        description="rewards are multiplied by this in the critic target (Q is in scaled units)",
    )
    codec: Literal["landed", "unbiased", "ranked"] = Field(
        "landed",
        description="proxy-action decoder used by the train loop / env: 'landed' (the first "
        "one, paper-literal), 'unbiased' (unbiased direction map, dead-zone offloading) or "
        "'ranked' (unbiased, association bins = GBSs by distance rank from the next cell)",
    )
    observation: Literal["paper", "egocentric", "sectors"] = Field(
        "paper",
        description="observation encoding used by the env: the paper's 105 values, plus the "
        "5x5 map window centred on the pair ('egocentric'), plus also 8 sector means of u "
        "around the pair ('sectors')",
    )
    warmup: Literal["uniform", "local_offload", "heuristic"] = Field(
        "uniform",
        description="warm-up actions of the train loop: uniform proxies (paper-literal / SD3), "
        "uniform with local computing, or a heuristic policy (uses domain knowledge)",
    )

    @field_validator("hidden_sizes")
    @classmethod
    def _check_hidden(cls, value: tuple[int, ...]) -> tuple[int, ...]:
        if not 1 <= len(value) <= 6 or any(h < 1 or h > 8192 for h in value):
            raise ValueError("1 to 6 layer widths, each in [1, 8192]")
        return value

    @model_validator(mode="after")
    def _check_importance_sampling(self) -> LearnerConfig:
        if self.importance_sampling and self.target_noise == 0:
            raise ValueError("importance_sampling needs target_noise > 0 (the density divides)")
        if self.buffer_size < self.batch_size:  # every minibatch would repeat the same rows
            raise ValueError(
                f"buffer_size: must be >= batch_size, got buffer_size {self.buffer_size} < "
                f"batch_size {self.batch_size}"
            )
        return self

    @classmethod
    def from_scale(
        cls, scale: str = "quick", recipe: str = "paper", **overrides: Any
    ) -> LearnerConfig:
        """Preset for ``scale`` (smoke, quick, paper) and learning ``recipe`` (RECIPES: paper,
        v1, v2) with field ``overrides`` (overrides win over the recipe, the recipe over the
        scale; ``recipe_settings`` is what the recipe sets at that scale)."""
        fixed = recipe_settings(recipe, scale)  # validates scale and recipe
        unknown = sorted(set(overrides) - set(cls.model_fields))
        if unknown:
            raise UserInputError(
                f"learner:{unknown[0]}",
                f"unknown field; allowed: {', '.join(cls.model_fields)}",
            )
        try:
            return cls(**{**_SCALE_PRESETS[scale], **fixed, **overrides})
        except ValidationError as exc:
            raise from_pydantic(exc, "learner") from None

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict (tuples become lists)."""
        return self.model_dump(mode="json")


_SCALE_PRESETS: dict[str, dict[str, Any]] = {
    # seconds, for CI: tiny nets, almost no warm-up
    "smoke": dict(
        hidden_sizes=(16, 16, 16),
        batch_size=16,
        buffer_size=5_000,
        warmup_steps=64,
        softmax_samples=4,
        update_every=1,
    ),
    # a 2-core machine: every quick figure (~160 learner runs) in well under an hour. A quick
    # run is 240 episodes = ~3-4k env steps; warm-up episodes of uniform actions last ~3 slots,
    # so a short warm-up (256 steps, ~90 episodes). One update every 2 env steps: one ma_sd3
    # update (4 pairs, batch 64) costs ~15 ms of one core (benchmarks/results/update.md).
    "quick": dict(
        hidden_sizes=(64, 64, 64),
        batch_size=64,
        buffer_size=20_000,
        warmup_steps=256,
        softmax_samples=8,
        update_every=2,
    ),
    # paper-size nets (3 hidden layers), SD3 official K=50 and batch 100; buffer below SD3's 1e6
    # (1e6 joint 4-pair transitions would take ~4.4 GB of float32)
    "paper": dict(
        hidden_sizes=(256, 256, 128),
        batch_size=100,
        buffer_size=200_000,
        warmup_steps=10_000,
        softmax_samples=50,
        update_every=1,
    ),
}


# Learning recipes (issue 8 item 3): every recipe sets every recipe field, written as the
# paper-literal values (the field defaults, recipe "paper") plus its changes; "v1" is the first recipe of
# ../shared/reference/learning_diagnosis.md (unbiased codec, pair-centred observation, warm-up
# with local computing, a small actor pre-activation penalty).
RECIPE_FIELDS: tuple[str, ...] = (
    "codec",
    "observation",
    "warmup",
    "actor_preact_penalty",
    "reward_scale",
    "actor_pretrain_steps",
    "actor_bc_weight",
)
#: the paper-literal value of every recipe field (the LearnerConfig defaults)
_LITERAL: dict[str, Any] = {f: LearnerConfig.model_fields[f].default for f in RECIPE_FIELDS}
RECIPES: dict[str, dict[str, Any]] = {"paper": dict(_LITERAL)}
RECIPES["v1"] = {
    **_LITERAL,
    "codec": "unbiased",
    "observation": "egocentric",
    "warmup": "local_offload",
    "actor_preact_penalty": 1e-3,
}
# v2 (chosen on tuning seeds 100-104; README "Learning recipe"): association by distance rank,
# the window plus sector means, a warm-up of the heuristic greedy_local (domain knowledge) over
# more steps (RECIPE_SCALE_SETTINGS), the same penalty
RECIPES["v2"] = {
    **RECIPES["v1"],
    "codec": "ranked",
    "observation": "sectors",
    "warmup": "heuristic",
}
# v3 (tuning seeds 100-104; README "Learning recipe"): v2 plus imitation of the heuristic warm-up
# (actor_pretrain_steps per scale: behaviour cloning of the warm-up data, domain knowledge) and
# a TD3+BC-style cloning term toward the replay data afterwards
RECIPES["v3"] = {**RECIPES["v2"], "actor_bc_weight": 10.0}


#: Scale fields a recipe sets per scale (on top of RECIPES[recipe]): a heuristic warm-up is
#: worth more steps than a uniform one (the quick preset's 256 uniform steps are ~90 episodes
#: that end at slot 3; 4000 heuristic steps are ~35 full episodes). Removing the recipe's
#: warm-up element (ablation) sets these back to the scale preset's values.
RECIPE_SCALE_SETTINGS: dict[str, dict[str, dict[str, Any]]] = {
    "v2": {"smoke": {"warmup_steps": 64}, "quick": {"warmup_steps": 4000}, "paper": {}},
    # cloning for ~2000 env steps after the warm-up at quick and paper (update_every 2 and 1)
    "v3": {
        "smoke": {"warmup_steps": 64, "actor_pretrain_steps": 20},
        "quick": {"warmup_steps": 4000, "actor_pretrain_steps": 1000},
        "paper": {"actor_pretrain_steps": 2000},
    },
}
#: fields of RECIPE_SCALE_SETTINGS (any recipe, any scale): where a recipe's scale entry is
#: silent, the scale preset's value if the preset has the field, else the recipe's own value
RECIPE_SCALE_FIELDS: tuple[str, ...] = tuple(
    sorted({f for by_scale in RECIPE_SCALE_SETTINGS.values() for s in by_scale.values() for f in s})
)


def recipe_settings(recipe: str, scale: str) -> dict[str, Any]:
    """Every LearnerConfig value that ``recipe`` fixes at ``scale``: its RECIPE_FIELDS and the
    RECIPE_SCALE_FIELDS (the scale preset's value where the recipe sets none)."""
    if recipe not in RECIPES:
        raise UserInputError("recipe", f"unknown recipe {recipe!r}; allowed: {', '.join(RECIPES)}")
    if scale not in _SCALE_PRESETS:
        raise UserInputError("scale", f"unknown scale {scale!r}; allowed: {', '.join(SCALES)}")
    preset = _SCALE_PRESETS[scale]
    scaled = RECIPE_SCALE_SETTINGS.get(recipe, {}).get(scale, {})
    from_preset = {f: preset[f] for f in RECIPE_SCALE_FIELDS if f in preset}
    return {**RECIPES[recipe], **from_preset, **scaled}
