"""The simulator layer: ``BatchedSearchEnv`` (numpy core), ``parallel_env`` (PettingZoo) and
``simulate`` (one baseline episode)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from uavsearch.config import ScenarioConfig
from uavsearch.env.core import BatchedSearchEnv, FastSingleEnv, StepResult

if TYPE_CHECKING:
    from uavsearch.env.parallel import SearchParallelEnv

#: parallel_env's own keywords (the others are ScenarioConfig fields)
_ENV_KEYWORDS = ("preset", "render_mode", "scenario", "codec", "observation")


def parallel_env(
    *,
    preset: str | None = None,
    scenario: ScenarioConfig | None = None,
    codec: str = "landed",
    observation: str = "paper",
    render_mode: str | None = None,
    **scenario_overrides: Any,
) -> SearchParallelEnv:
    """PettingZoo ``ParallelEnv`` (B = 1) of ``ScenarioConfig.from_preset(preset, **overrides)``
    (``preset`` default "paper"; keywords: ScenarioConfig fields, e.g. ``pairs=3``), or of a
    ready ``scenario`` (then neither); ``codec`` (``codec.CODECS``: "landed" | "unbiased" |
    "ranked"), ``observation`` ("paper" | "egocentric" | "sectors"), ``render_mode`` (None |
    "rgb_array")."""
    from uavsearch.env.parallel import SearchParallelEnv

    allowed = [*_ENV_KEYWORDS, *ScenarioConfig.model_fields]
    for name in scenario_overrides:
        if name not in allowed:  # before ScenarioConfig's error, which lists its fields only
            from uavsearch.errors import UserInputError, did_you_mean

            raise UserInputError(
                name,
                f"unknown keyword; {did_you_mean(name, allowed)}allowed: "
                f"{', '.join(_ENV_KEYWORDS)} or a ScenarioConfig field "
                f"({', '.join(ScenarioConfig.model_fields)})",
            )
    if preset is not None:
        scenario_overrides["preset"] = preset
    if scenario is None:
        scenario = ScenarioConfig.from_preset(**scenario_overrides)
    elif scenario_overrides:  # before: silently ignored in favour of the scenario's values
        from uavsearch.errors import UserInputError

        raise UserInputError(
            next(iter(scenario_overrides)),
            "give scenario settings either in scenario= or as keywords, not both "
            "(e.g. scenario.model_copy(update={...}), which the env checks again)",
        )
    return SearchParallelEnv(
        scenario, render_mode=render_mode, codec=codec, observation=observation
    )


def simulate(
    policy_name: str, scenario: ScenarioConfig, seed: int, *, codec: str = "landed"
) -> dict[str, float]:
    """Run one episode with a baseline policy; ``env.episode_metrics()`` plus ``episode_return``."""
    from uavsearch.baselines import make_policy  # baselines sit above the env layer

    env = BatchedSearchEnv(scenario, batch_size=1, codec=codec)
    policy = make_policy(policy_name, env, seed)
    env.reset([seed])
    policy.reset([seed])
    while not env.done[0]:
        env.step(policy.act(env))
    return {name: float(value[0]) for name, value in env.episode_metrics().items()}


__all__ = ["BatchedSearchEnv", "FastSingleEnv", "StepResult", "parallel_env", "simulate"]
