"""The simulator layer: ``BatchedSearchEnv`` (numpy core), ``parallel_env`` (PettingZoo) and
``simulate`` (one baseline episode)."""

from __future__ import annotations

from typing import Any

from uavsearch.config import ScenarioConfig
from uavsearch.env.core import BatchedSearchEnv, FastSingleEnv, StepResult

#: parallel_env's own keywords (the others are ScenarioConfig fields)
_ENV_KEYWORDS = ("preset", "render_mode", "scenario", "codec", "observation")


def parallel_env(**scenario_overrides: Any):
    """PettingZoo ``ParallelEnv`` (B = 1) for ``ScenarioConfig.from_preset(**overrides)``;
    ``preset=``, ``render_mode=``, ``scenario=`` (a ready ScenarioConfig), ``codec=``
    (``codec.CODECS``: "landed" | "unbiased" | "ranked") and ``observation=`` ("paper" |
    "egocentric" | "sectors") are also accepted."""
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
    render_mode = scenario_overrides.pop("render_mode", None)
    scenario = scenario_overrides.pop("scenario", None)
    codec = scenario_overrides.pop("codec", "landed")
    observation = scenario_overrides.pop("observation", "paper")
    if scenario is None:
        scenario = ScenarioConfig.from_preset(**scenario_overrides)
    elif scenario_overrides:  # before: silently ignored in favour of the scenario's values
        from uavsearch.errors import UserInputError

        raise UserInputError(
            next(iter(scenario_overrides)),
            "give scenario settings either in scenario= or as keywords, not both "
            "(e.g. scenario.model_copy(update={...}))",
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
