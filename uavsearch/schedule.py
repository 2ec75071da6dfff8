"""A run's training schedule on plain numbers (no torch, no pandas): when a run is done under
its episode budget and its floor of env steps (``RunConfig.budget_spent``), how many episodes
that takes, and how many evaluations a run of so many episodes has. Shared by the training
loop, the results check (``results.expected_episode_rows``) and the cost model."""

from __future__ import annotations

from collections.abc import Sequence


def floor_reached(budget: int, min_env_steps: int | None, episodes: int, env_steps: int) -> bool:
    """Done: ``budget`` episodes trained and, with a floor, ``min_env_steps`` steps taken
    (``RunConfig.budget_spent``)."""
    return episodes >= budget and (min_env_steps is None or env_steps >= min_env_steps)


def episodes_to_floor(
    budget: int, min_env_steps: int | None, cumulative_steps: Sequence[int]
) -> int | None:
    """The training episodes a run takes (``RunConfig.budget_spent``) whose cumulative
    training env steps after each episode are ``cumulative_steps``: the first episode from
    ``budget`` on that reaches the floor; None when the steps given never get there."""
    for episodes in range(max(budget, 1), len(cumulative_steps) + 1):
        if floor_reached(budget, min_env_steps, episodes, cumulative_steps[episodes - 1]):
            return episodes
    return None


def evaluation_count(episodes: int, eval_every: int) -> int:
    """Evaluations of a run of ``episodes`` training episodes: one before training, one every
    ``eval_every`` episodes and one at the end (``episodes`` not a multiple of ``eval_every``)."""
    return 1 + episodes // eval_every + (1 if episodes % eval_every else 0)
