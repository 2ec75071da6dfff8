"""Learners: SD3 / TD3 / DDPG and their CTDE multi-agent variants, batched over agents and seeds.

``make_stacked_learner(algorithm, spec, config, seeds, device)`` builds S independent seeds as
one tensor program; ``make_learner(algorithm, spec, config, seed, device)`` is one seed (a stack
with S = 1, the same code path). See docs/ARCHITECTURE.md ("agents") for the act / store /
update / state_dict contract the train loop relies on.

Decisions where algorithms.md leaves a choice (section h):

- Actors see the local obs, critics the global state + joint action (c.1); each agent's critics
  learn its own reward r_k. Noise scales are in proxy units (max_action = 1).
- MA-SD3 (c.2): the other agents' next actions come from their target actors of the *same* half
  i; the softmax runs over the updating agent's own K perturbed actions only. A fresh minibatch
  per (agent, half). Acting: each agent takes the better of its two actors, each scored by its
  own critic with the other agents at their actor-1 actions; exploration noise after the choice.
- All agents of one half update synchronously: every agent's target uses the other agents'
  target actors as they were before that half's Polyak step (tests/reference_learners.py
  implements exactly this with per-agent loops).
- MA-TD3 (c.3): smoothing noise on the own target action only; policy_delay = 2; actor on Q^1.
  MA-DDPG (c.4): single critic, everything every step, no target noise.
- sd3_joint (c.5): one SD3 agent over the global state and the joint action, reward sum_k r_k.
  ma_sd3_tp (c.6): MA-SD3 with TRAJECTORY_ACTION_DIM = 3 actions; the loop expands them.
- Importance sampling is off by default (official SD3); when on, the density is computed in log
  space on the unclipped noise. ``done`` must be 1 only at true terminals (the loop decides).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np
import torch

from uavsearch.agents.base import Learner, StackedLearner
from uavsearch.agents.ddpg import DDPGLearner, StackedDDPG
from uavsearch.agents.sd3 import (
    JointSD3Learner,
    SD3Learner,
    StackedJointSD3,
    StackedSD3,
    softmax_value,
)
from uavsearch.agents.td3 import StackedTD3, TD3Learner
from uavsearch.errors import UserInputError
from uavsearch.learner_config import RECIPE_FIELDS, RECIPES, SCALES, EnvSpec, LearnerConfig

MULTI_AGENT_LEARNERS: tuple[str, ...] = ("ma_sd3", "ma_td3", "ma_ddpg", "sd3_joint", "ma_sd3_tp")
SINGLE_AGENT_LEARNERS: tuple[str, ...] = ("sd3", "td3", "ddpg")  # Gymnasium tasks (n_agents=1)
LEARNERS: tuple[str, ...] = MULTI_AGENT_LEARNERS + SINGLE_AGENT_LEARNERS
# must equal uavsearch.baselines.BASELINES (kept literal so agents do not import the env layer)
BASELINES: tuple[str, ...] = ("random", "lawnmower", "greedy", "greedy_local")
ALGORITHMS: tuple[str, ...] = LEARNERS + BASELINES
TRAJECTORY_ACTION_DIM = 3  # ma_sd3_tp: (hx, hy, z); the train loop expands it to the 7-value proxy
DEVICES = ("cpu", "cuda", "auto")

_STACKS: dict[str, type[StackedLearner]] = {
    "ma_sd3": StackedSD3,
    "ma_sd3_tp": StackedSD3,
    "ma_td3": StackedTD3,
    "ma_ddpg": StackedDDPG,
    "sd3_joint": StackedJointSD3,
    "sd3": StackedSD3,
    "td3": StackedTD3,
    "ddpg": StackedDDPG,
}
_SINGLE: dict[type[StackedLearner], type[Learner]] = {
    StackedSD3: SD3Learner,
    StackedTD3: TD3Learner,
    StackedDDPG: DDPGLearner,
    StackedJointSD3: JointSD3Learner,
}

AnyLearner = Learner


def resolve_device(device: str) -> torch.device:
    """ "auto" -> cuda if available else cpu; "cuda" without a GPU is a UserInputError."""
    if device not in DEVICES:
        raise UserInputError("device", f"unknown device {device!r}; allowed: {', '.join(DEVICES)}")
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if device == "cuda" and not torch.cuda.is_available():
        raise UserInputError(
            "device", "cuda requested but no CUDA device is available; allowed: cpu, auto"
        )
    return torch.device(device)


def _checked(
    algorithm: str, spec: EnvSpec, config: LearnerConfig, device: str
) -> tuple[type[StackedLearner], EnvSpec, torch.device]:
    if algorithm not in LEARNERS:
        raise UserInputError(
            "algorithm", f"unknown learner {algorithm!r}; allowed: {', '.join(LEARNERS)}"
        )
    if not isinstance(spec, EnvSpec):
        raise UserInputError("spec", f"expected an EnvSpec, got {type(spec).__name__}")
    if not isinstance(config, LearnerConfig):
        raise UserInputError("config", f"expected a LearnerConfig, got {type(config).__name__}")
    if algorithm in SINGLE_AGENT_LEARNERS and spec.n_agents != 1:
        raise UserInputError(
            "algorithm",
            f"{algorithm} is single-agent and needs spec.n_agents == 1 (got {spec.n_agents}); "
            f"multi-agent learners: {', '.join(MULTI_AGENT_LEARNERS)}",
        )
    torch_device = resolve_device(device)
    if algorithm == "ma_sd3_tp":
        spec = dataclasses.replace(spec, action_dim=TRAJECTORY_ACTION_DIM)
    return _STACKS[algorithm], spec, torch_device


def _check_seed(seed: object, field: str = "seed") -> int:
    if not isinstance(seed, int | np.integer) or isinstance(seed, bool) or not 0 <= seed < 2**63:
        raise UserInputError(field, f"must be an integer in [0, 2**63), got {seed!r}")
    return int(seed)


def make_stacked_learner(
    algorithm: str,
    spec: EnvSpec,
    config: LearnerConfig,
    seeds: Sequence[int],
    device: str = "cpu",
    *,
    dtype: torch.dtype = torch.float32,
) -> StackedLearner:
    """Build ``len(seeds)`` independent learners ``algorithm`` as one stack (one forward /
    backward and one optimiser step per update for all seeds).

    Seed s gives the same actions, losses and parameters alone (``make_learner``) or stacked
    (DESIGN.md decision 9; CPU, one torch thread, tested bit-for-bit). Shapes carry a leading
    seed axis: act(obs [S,B,N,O], state [S,B,Ds]) -> [S,B,N,A]; see docs/ARCHITECTURE.md.
    """
    stack_class, spec, torch_device = _checked(algorithm, spec, config, device)
    if isinstance(seeds, int | np.integer) or not isinstance(seeds, Sequence | np.ndarray):
        raise UserInputError("seeds", f"expected a list of seeds, got {seeds!r}")
    checked = [_check_seed(s, "seeds") for s in seeds]
    if not checked:
        raise UserInputError("seeds", "needs at least one seed")
    return stack_class(spec, config, checked, device=torch_device, dtype=dtype, algorithm=algorithm)


def make_learner(
    algorithm: str,
    spec: EnvSpec,
    config: LearnerConfig,
    seed: int,
    device: str = "cpu",
    *,
    dtype: torch.dtype = torch.float32,
) -> Learner:
    """Build the single-seed learner ``algorithm`` (one of LEARNERS) for ``spec``: a stack of
    one seed behind the [B, N, ...] API.

    ``ma_sd3_tp`` acts with ``TRAJECTORY_ACTION_DIM`` values per agent whatever
    ``spec.action_dim`` says; ``sd3``/``td3``/``ddpg`` need ``spec.n_agents == 1``.
    """
    stack_class, spec, torch_device = _checked(algorithm, spec, config, device)
    seed = _check_seed(seed)
    return _SINGLE[stack_class](
        spec, config, seed, device=torch_device, dtype=dtype, algorithm=algorithm
    )


__all__ = [
    "ALGORITHMS",
    "BASELINES",
    "DEVICES",
    "LEARNERS",
    "MULTI_AGENT_LEARNERS",
    "SCALES",
    "SINGLE_AGENT_LEARNERS",
    "TRAJECTORY_ACTION_DIM",
    "DDPGLearner",
    "EnvSpec",
    "JointSD3Learner",
    "Learner",
    "LearnerConfig",
    "RECIPES",
    "RECIPE_FIELDS",
    "SD3Learner",
    "StackedDDPG",
    "StackedJointSD3",
    "StackedLearner",
    "StackedSD3",
    "StackedTD3",
    "TD3Learner",
    "make_learner",
    "make_stacked_learner",
    "resolve_device",
    "softmax_value",
]
