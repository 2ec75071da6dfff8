"""A trained policy back from its run's checkpoint, to roll out or inspect.

``uavsearch train --checkpoint DIR`` keeps each run's networks in ``checkpoint.pt`` (a sweep
removes its checkpoints once a cell is written). :func:`load_policy` rebuilds the learner from
it together with the run's config, and :class:`TrainedPolicy` builds the environment the policy
was trained on: its scenario, action codec and observation layout (a recipe-v3 policy reads
138 observation values, the paper's 105), and expands MA-SD3-TP's 3 trajectory values to the
env's 7 proxies::

    policy = load_policy("runs/ma_sd3/checkpoint.pt")
    env = policy.env(batch_size=5)
    obs, state = env.reset([1_000_000 + i for i in range(5)])
    while not env.done.all():
        step = env.step(policy.act(env, obs, state))
        obs, state = step.obs, step.state
    env.episode_metrics()["avg_uncertainty"]

Acting is deterministic (``explore=False``, the evaluation policy). For the PettingZoo API,
``policy.parallel_env()`` gives the matching env; its ``state()`` is the critic's state.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from uavsearch import train
from uavsearch.agents import EnvSpec, Learner, make_learner
from uavsearch.config import ScenarioConfig
from uavsearch.env import BatchedSearchEnv, parallel_env
from uavsearch.errors import UserInputError

__all__ = ["TrainedPolicy", "load_policy"]

#: Episodes :meth:`TrainedPolicy.evaluate` steps together (one batched env).
EVAL_BATCH = 256


@dataclass
class TrainedPolicy:
    """A learner restored from a checkpoint, with the run's :class:`train.RunConfig`."""

    config: train.RunConfig
    learner: Learner
    #: training episodes done when the checkpoint was written (``budget`` once finished)
    train_episodes_done: int
    finished: bool

    def _env_settings(self) -> dict[str, Any]:
        cfg, lc = self.config, self.config.learner
        if cfg.is_gym or cfg.scenario is None or lc is None:
            raise UserInputError(
                "checkpoint", f"a {cfg.task} run: build its env with gymnasium.make"
            )
        return {"codec": lc.codec, "observation": lc.observation}

    def env(self, batch_size: int = 1, scenario: ScenarioConfig | None = None) -> BatchedSearchEnv:
        """The batched env of the run's scenario (or ``scenario``: e.g. another detection
        accuracy or jammer power; the same pair count), codec and observation."""
        settings = self._env_settings()
        trained = self.config.scenario
        assert trained is not None
        if scenario is not None and scenario.pairs != trained.pairs:
            raise UserInputError(
                "pairs",
                f"the policy was trained with {trained.pairs} pairs (its networks' sizes); "
                f"got {scenario.pairs}",
            )
        env = BatchedSearchEnv(scenario or trained, batch_size, **settings)
        if scenario is None:  # the run's own scenario fits its networks
            return env
        spec = self.learner.spec
        sizes = {
            "obs_dim": (env.obs_dim, spec.obs_dim),
            "state_dim": (env.state_dim, spec.state_dim),
        }
        wrong = [
            f"{name} {got} (the networks take {want})"
            for name, (got, want) in sizes.items()
            if got != want
        ]
        if wrong:
            differ = [
                k for k, v in scenario.model_dump().items() if trained.model_dump().get(k) != v
            ]
            raise UserInputError(
                "scenario",
                f"its observations do not fit the policy: {', '.join(wrong)}; it differs from "
                f"the trained scenario in {', '.join(differ) or 'nothing named'} (keep the "
                "grid and the observation settings the policy was trained with)",
            )
        return env

    def evaluate(
        self, seeds: Sequence[int], scenario: ScenarioConfig | None = None
    ) -> list[dict[str, float]]:
        """One deterministic episode per env seed (``env.episode_metrics()`` of each, as
        ``env.simulate`` gives a baseline's), in batches of at most ``EVAL_BATCH`` episodes."""
        out: list[dict[str, float]] = []
        for start in range(0, len(seeds), EVAL_BATCH):
            chunk = [int(s) for s in seeds[start : start + EVAL_BATCH]]
            env = self.env(len(chunk), scenario)
            obs, state = env.reset(chunk)
            while not env.done.all():
                step = env.step(self.act(env, obs, state))
                obs, state = step.obs, step.state
            metrics = env.episode_metrics()
            out += [{k: float(v[i]) for k, v in metrics.items()} for i in range(len(chunk))]
        return out

    def parallel_env(self, **keywords: Any) -> Any:
        """The PettingZoo parallel env of the run's scenario, codec and observation."""
        settings = self._env_settings()
        return parallel_env(scenario=self.config.scenario, **settings, **keywords)

    def act(self, env: BatchedSearchEnv, obs: np.ndarray, state: np.ndarray) -> np.ndarray:
        """Deterministic proxies [B, K, 7] for ``env``'s rows (MA-SD3-TP's 3 trajectory values
        expanded as in training: nearest GBS, offloading 0.5)."""
        actions = self.learner.act(obs, state, explore=False)
        if self.config.algorithm == "ma_sd3_tp":
            return env.trajectory_only_actions(actions)
        return actions


def _checkpoint_file(path: Path, cell_id: str | None) -> Path:
    """``path`` itself, its ``checkpoint.pt``, or (``train --checkpoint DIR``'s layout)
    ``DIR/<cell_id>/checkpoint.pt``: the one cell there, or ``cell_id``'s."""
    if not path.is_dir():
        return path
    if cell_id is not None:
        return path / cell_id / train.CHECKPOINT_NAME
    if (path / train.CHECKPOINT_NAME).is_file():
        return path / train.CHECKPOINT_NAME
    cells = sorted(p.parent.name for p in path.glob(f"*/{train.CHECKPOINT_NAME}"))
    if len(cells) > 1:
        raise UserInputError(
            "cell_id", f"{path} holds the checkpoints of {len(cells)} cells; name one of {cells}"
        )
    return path / (cells[0] if cells else "") / train.CHECKPOINT_NAME


def load_policy(
    checkpoint: str | os.PathLike[str], cell_id: str | None = None, device: str | None = None
) -> TrainedPolicy:
    """The learner of a run checkpoint: a ``checkpoint.pt``, or a ``train --checkpoint`` folder
    (``<folder>/<cell_id>/checkpoint.pt``; ``cell_id`` picks one where it holds several).
    ``device``: where the learner lives, by default the device type it trained on (a CUDA
    run's generators resume on CUDA only; its deterministic actions load on either).

    A checkpoint is written at the run's episode boundaries, so a run stopped early gives the
    policy of its last checkpoint (``finished`` False). Baselines have no networks: refused.
    """
    path = _checkpoint_file(Path(checkpoint), cell_id)
    try:
        payload = train.read_checkpoint(path, None)
    except UserInputError as exc:  # its advice (delete it to start afresh) is for a run
        raise UserInputError(exc.field, exc.message.removesuffix(train.DAMAGED_ADVICE)) from None
    if payload is None:
        raise UserInputError("checkpoint", f"{path} does not exist")
    cfg = train.RunConfig.model_validate_json(payload["config"])
    state = payload.get("learner")
    if cfg.learner is None or state is None:
        raise UserInputError(
            "checkpoint", f"{path} is a run of {cfg.algorithm}, which has no learned policy"
        )
    state = train._decode(state)
    trained_on = str(state.get("device", "cpu"))
    where = trained_on if device is None else device
    learner = make_learner(cfg.algorithm, EnvSpec(**state["spec"]), cfg.learner, cfg.seed, where)
    if where != trained_on:  # tensors move; generator states exist per device type: fresh ones
        fresh = learner.state_dict()
        state = {**state, "device": fresh["device"], "generators": fresh["generators"]}
    learner.load_state_dict(state)
    counters = payload["counters"]
    return TrainedPolicy(
        cfg, learner, int(counters["train_episodes_done"]), bool(counters["finished"])
    )
