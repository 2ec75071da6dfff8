"""Learners: SD3 / TD3 / DDPG and their CTDE multi-agent variants, batched over agents.

``make_learner(algorithm, spec, config, seed, device)`` builds one; see docs/ARCHITECTURE.md
("agents") for the act / store / update / state_dict contract the train loop relies on.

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

import torch

from uavsearch.agents.base import Learner
from uavsearch.agents.config import SCALES, EnvSpec, LearnerConfig
from uavsearch.agents.ddpg import DDPGLearner
from uavsearch.agents.sd3 import JointSD3Learner, SD3Learner, softmax_value
from uavsearch.agents.td3 import TD3Learner
from uavsearch.errors import UserInputError

MULTI_AGENT_LEARNERS: tuple[str, ...] = ("ma_sd3", "ma_td3", "ma_ddpg", "sd3_joint", "ma_sd3_tp")
SINGLE_AGENT_LEARNERS: tuple[str, ...] = ("sd3", "td3", "ddpg")  # Gymnasium tasks (n_agents=1)
LEARNERS: tuple[str, ...] = MULTI_AGENT_LEARNERS + SINGLE_AGENT_LEARNERS
# must equal uavsearch.baselines.BASELINES (kept literal so agents do not import the env layer)
BASELINES: tuple[str, ...] = ("random", "lawnmower", "greedy")
ALGORITHMS: tuple[str, ...] = LEARNERS + BASELINES
TRAJECTORY_ACTION_DIM = 3  # ma_sd3_tp: (hx, hy, z); the train loop expands it to the 7-value proxy
DEVICES = ("cpu", "cuda", "auto")

_CLASSES: dict[str, type[Learner]] = {
    "ma_sd3": SD3Learner,
    "ma_sd3_tp": SD3Learner,
    "ma_td3": TD3Learner,
    "ma_ddpg": DDPGLearner,
    "sd3": SD3Learner,
    "td3": TD3Learner,
    "ddpg": DDPGLearner,
}

AnyLearner = Learner | JointSD3Learner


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


def make_learner(
    algorithm: str,
    spec: EnvSpec,
    config: LearnerConfig,
    seed: int,
    device: str = "cpu",
    *,
    dtype: torch.dtype = torch.float32,
) -> AnyLearner:
    """Build the learner ``algorithm`` (one of LEARNERS) for ``spec``.

    ``ma_sd3_tp`` acts with ``TRAJECTORY_ACTION_DIM`` values per agent whatever
    ``spec.action_dim`` says; ``sd3``/``td3``/``ddpg`` need ``spec.n_agents == 1``.
    """
    if algorithm not in LEARNERS:
        raise UserInputError(
            "algorithm", f"unknown learner {algorithm!r}; allowed: {', '.join(LEARNERS)}"
        )
    if not isinstance(spec, EnvSpec):
        raise UserInputError("spec", f"expected an EnvSpec, got {type(spec).__name__}")
    if not isinstance(config, LearnerConfig):
        raise UserInputError("config", f"expected a LearnerConfig, got {type(config).__name__}")
    if not isinstance(seed, int) or isinstance(seed, bool) or not 0 <= seed < 2**63:
        raise UserInputError("seed", f"must be an integer in [0, 2**63), got {seed!r}")
    if algorithm in SINGLE_AGENT_LEARNERS and spec.n_agents != 1:
        raise UserInputError(
            "algorithm",
            f"{algorithm} is single-agent and needs spec.n_agents == 1 (got {spec.n_agents}); "
            f"multi-agent learners: {', '.join(MULTI_AGENT_LEARNERS)}",
        )
    torch_device = resolve_device(device)
    if algorithm == "sd3_joint":
        return JointSD3Learner(spec, config, seed, device=torch_device, dtype=dtype)
    if algorithm == "ma_sd3_tp":
        spec = dataclasses.replace(spec, action_dim=TRAJECTORY_ACTION_DIM)
    return _CLASSES[algorithm](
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
    "SD3Learner",
    "TD3Learner",
    "make_learner",
    "resolve_device",
    "softmax_value",
]
