"""Test hooks on the stacked trainer's learners: every learner ``uavsearch.stacked`` builds
(at the start and at each compaction) is wrapped so a test can change what ``act`` or
``update`` return, e.g. to make one seed diverge."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from uavsearch import stacked

ActHook = Callable[[Any, np.ndarray, bool], np.ndarray]  # (learner, actions, explore)
UpdateHook = Callable[[Any, list, Any], list]  # (learner, per-seed stats, seed_mask)


def hook_learner(
    monkeypatch, *, act: ActHook | None = None, update: UpdateHook | None = None
) -> list[list[int]]:
    """Wrap the learners; returns the seeds of every learner built, in order."""
    real = stacked.make_stacked_learner
    built: list[list[int]] = []

    class Hooked:
        def __init__(self, inner: Any) -> None:
            self.inner = inner

        def __getattr__(self, name: str) -> Any:
            return getattr(self.inner, name)

        def act(self, obs, state, explore=False, seed_mask=None):
            out = self.inner.act(obs, state, explore=explore, seed_mask=seed_mask)
            return out if act is None else act(self.inner, np.array(out), explore)

        def update(self, seed_mask=None):
            out = self.inner.update(seed_mask=seed_mask)
            return out if update is None else update(self.inner, out, seed_mask)

    def make(*args: Any, **kwargs: Any) -> Hooked:
        inner = real(*args, **kwargs)
        built.append(list(inner.seeds))
        return Hooked(inner)

    monkeypatch.setattr(stacked, "make_stacked_learner", make)
    return built


def nan_actions(monkeypatch, when: Callable[[int, bool, int], bool]) -> list[list[int]]:
    """NaN actions for a seed where ``when(seed, explore, learn_steps)`` holds (a diverged
    policy, seen only in its actions)."""

    def act(learner: Any, out: np.ndarray, explore: bool) -> np.ndarray:
        for j, seed in enumerate(learner.seeds):
            if when(seed, explore, int(learner.learn_steps[j])):
                out[j] = np.nan
        return out

    return hook_learner(monkeypatch, act=act)
