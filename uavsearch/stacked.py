"""The stacked uavsearch training loop behind ``train.run_stack`` (and ``train.run``).

S runs that differ only in their seed train together: seed s's training episodes are row s of
one ``BatchedSearchEnv(B=S)`` and one stacked learner holds every seed's networks, optimisers,
replay buffer and generators. Per iteration: one ``act`` for the seeds still training, one env
step, one ``store``, one ``update``. A seed whose episode ended resets its own row (reset seed
``train_reset_seed(seed, episode)``); a seed whose budget is spent leaves the learner: the
stack is rebuilt from the per-seed states of the seeds still training (``_compact``), so the
updates of a partly finished stack cost what its training seeds cost (its env row runs a
placeholder episode that nothing reads).

Each seed keeps the single-run schedule of ``train`` (evaluate before training, every
``eval_every`` of *its* training episodes and at its end, checkpoint every ``checkpoint_every``
of its episodes) and its own counters, rows and checkpoint, so its rows do not depend on the
other seeds of the stack (DESIGN.md decision 9; tests/test_train_stack.py). Evaluations that
fall due in the same iteration run together in one batched eval env (rows ``j * E + i`` =
evaluation episode i of the j-th due seed) with ``act(seed_mask=those seeds)``.

Shapes: S seeds, B episodes per seed, N agents (pairs), O obs, Ds state, A stored action size
(7, or 3 for ma_sd3_tp), E evaluation episodes.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from uavsearch import train as _train
from uavsearch.agents import TRAJECTORY_ACTION_DIM, EnvSpec, make_stacked_learner
from uavsearch.baselines import make_policy
from uavsearch.env import codec
from uavsearch.env.core import BatchedSearchEnv
from uavsearch.errors import DivergenceError

#: ``warmup="local_offload"``: share of warm-up steps whose offloading proxies are forced to -1.
LOCAL_OFFLOAD_SHARE = 0.9
#: ``warmup="heuristic"``: Gaussian std added to the greedy_local proxies during warm-up.
HEURISTIC_NOISE = 0.3
#: |a| above this counts as a saturated tanh output (diagnostics).
SATURATION = 0.99
HEURISTIC_POLICY = "greedy_local"
_OFFLOAD_DIMS = (2, 3)  # u_lamU, u_lamV in the 7-value proxy
_TP_DIMS = (4, 5, 6)  # ma_sd3_tp's (hx, hy, z) are proxy dims 4..6
_WARMUP_STREAM = 0x776D  # "wm": the loop's warm-up generator, seeded [seed, this]
_CRITIC_KEY = re.compile(r"critic\d*_loss")
_ACTOR_KEY = re.compile(r"actor\d*_loss")


# ----------------------------------------------------------------------------- entry point


def run_stack(
    cfgs: Sequence[_train.RunConfig],
    checkpoint_dirs: Sequence[Path | None],
    progress: _train.ProgressCallback | None,
    on_seed_done: Callable[[_train.RunResult], None] | None,
    stop_on_divergence: bool = False,
) -> list[_train.RunResult]:
    """Train the uavsearch runs ``cfgs`` (same stack key) together; see ``train.run_stack``."""
    return _Stack(cfgs, checkpoint_dirs, stop_on_divergence).run(progress, on_seed_done)


# ----------------------------------------------------------------------------- one seed


class _Seed(_train._Loop):
    """One seed's bookkeeping: rows, counters, schedule, loss means, warm-up generator."""

    def __init__(self, cfg: _train.RunConfig, index: int, folder: Path | None) -> None:
        super().__init__(cfg)
        self.index = index
        self.folder = folder
        self.diagnostics: list[dict[str, Any]] = []
        self.warmup_rng = np.random.default_rng([cfg.seed, _WARMUP_STREAM])
        self.loss_sums = {"critic": 0.0, "actor": 0.0}
        self.loss_counts = {"critic": 0, "actor": 0}
        self.policy: Any = None  # baselines: the seed's policy on its eval env
        self.resumed_from: int | None = None
        self.diverged: str | None = None  # why it stopped (NaN or inf): it leaves the stack

    @property
    def budget_spent(self) -> bool:
        """Its ``budget`` episodes trained (and its ``min_env_steps`` taken, with a floor): asked
        at the end of one of its episodes only (in lockstep with the stack, a seed may pass the
        floor mid-episode and must finish that episode)."""
        return self.cfg.budget_spent(self.train_episodes_done, self.env_steps)

    @property
    def training(self) -> bool:
        """Until :meth:`_Stack._episodes_ended` finds its budget spent (or its checkpoint did),
        or it diverged."""
        return not self.finished and self.diverged is None

    def add_losses(self, stats: dict[str, float]) -> None:
        for kind, pattern in (("critic", _CRITIC_KEY), ("actor", _ACTOR_KEY)):
            values = [v for k, v in stats.items() if pattern.fullmatch(k)]
            if values:
                self.loss_sums[kind] += float(np.mean(values))
                self.loss_counts[kind] += 1

    def take_losses(self) -> tuple[float, float]:
        """Mean critic / actor loss since the previous evaluation (NaN if none), then reset."""
        out = tuple(
            self.loss_sums[k] / self.loss_counts[k] if self.loss_counts[k] else math.nan
            for k in ("critic", "actor")
        )
        self.loss_sums = {"critic": 0.0, "actor": 0.0}
        self.loss_counts = {"critic": 0, "actor": 0}
        return out[0], out[1]

    def result(self) -> _train.RunResult:
        res = self._result(self.resumed_from)
        res.diagnostics = self.diagnostics
        return res


# ----------------------------------------------------------------------------- the stack


class _Stack:
    """S seeds of one stack key: a training env of S rows, one stacked learner."""

    def __init__(
        self,
        cfgs: Sequence[_train.RunConfig],
        folders: Sequence[Path | None],
        stop_on_divergence: bool = False,
    ) -> None:
        self.cfgs = list(cfgs)
        cfg = self.cfg = self.cfgs[0]
        assert cfg.scenario is not None  # RunConfig fills it for task uavsearch
        self.scenario = cfg.scenario
        self.n_seeds = s = len(self.cfgs)
        self.seeds = [_Seed(c, i, f) for i, (c, f) in enumerate(zip(cfgs, folders, strict=True))]
        self.is_baseline = cfg.is_baseline
        self.trajectory_only = cfg.algorithm == "ma_sd3_tp"
        lc = cfg.learner
        # the learner's recipe fields; baselines run the landed codec and paper observation
        self.codec = "landed" if lc is None else lc.codec
        self.observation = "paper" if lc is None else lc.observation
        self.warmup = "uniform" if lc is None else lc.warmup
        self.gamma = math.nan if lc is None else float(lc.gamma)
        self.reward_scale = 1.0 if lc is None else float(lc.reward_scale)
        self._eval_envs: dict[int, BatchedSearchEnv] = {}
        self.stop_on_divergence = stop_on_divergence  # raise at the first diverged seed
        probe = self._env(1)
        self.n_agents, self.obs_dim, self.state_dim = probe.n_agents, probe.obs_dim, probe.state_dim
        self.action_dim = TRAJECTORY_ACTION_DIM if self.trajectory_only else probe.action_dim
        self.learner: Any = None
        self.live = list(range(s))  # seed indices in the learner, in its slot order
        self.slot = {i: i for i in self.live}  # seed index -> learner slot
        self._spec = None
        if self.is_baseline:
            for seed in self.seeds:
                seed.policy = make_policy(cfg.algorithm, self._eval_env(1), seed.cfg.seed)
        else:
            assert lc is not None
            self._spec = EnvSpec(self.n_agents, self.obs_dim, self.state_dim, probe.action_dim)
            self.learner = self._make_learner(self.live)
        self.train_env = None if self.is_baseline else self._env(s)
        self.heuristic = None
        if self.warmup == "heuristic" and self.train_env is not None:
            self.heuristic = make_policy(HEURISTIC_POLICY, self.train_env, 0)

    # ------------------------------------------------------------------ the learner
    def _make_learner(self, indices: list[int]) -> Any:
        cfg = self.cfg
        assert cfg.learner is not None and self._spec is not None
        seeds = [self.cfgs[i].seed for i in indices]
        return make_stacked_learner(cfg.algorithm, self._spec, cfg.learner, seeds, cfg.device)

    def _compact(self) -> None:
        """Drop the seeds that no longer train from the learner (DESIGN.md decision 9).

        The new stack holds the training seeds' per-seed states (``seed_state_dict``, the
        checkpoint's exact state), so each seed continues bit for bit: a seed's numbers do not
        depend on which other seeds share the stack.
        """
        keep = [i for i in self.live if self.seeds[i].training]
        if not keep or len(keep) == len(self.live):
            return
        old, new = self.learner, self._make_learner(keep)
        for j, i in enumerate(keep):
            new.load_seed_state_dict(j, old.seed_state_dict(self.slot[i]))
        self.learner, self.live = new, keep
        self.slot = {i: j for j, i in enumerate(keep)}

    def _live_mask(self, mask: np.ndarray) -> np.ndarray:
        """[S] bool over seeds -> [S_live] over the learner's slots."""
        return np.asarray(mask, dtype=bool)[self.live]

    # ------------------------------------------------------------------ envs
    def _env(self, batch: int) -> BatchedSearchEnv:
        return BatchedSearchEnv(
            self.scenario, batch, codec=self.codec, observation=self.observation
        )

    def _eval_env(self, seeds: int) -> BatchedSearchEnv:
        rows = seeds * self.cfg.eval_episodes
        if rows not in self._eval_envs:
            self._eval_envs[rows] = self._env(rows)
        return self._eval_envs[rows]

    # ------------------------------------------------------------------ main loop
    def run(
        self,
        progress: _train.ProgressCallback | None,
        on_seed_done: Callable[[_train.RunResult], None] | None,
    ) -> list[_train.RunResult]:
        for seed in self.seeds:
            self._load(seed)
        for seed in self.seeds:
            if seed.finished and on_seed_done is not None:
                on_seed_done(seed.result())
        if all(seed.finished for seed in self.seeds):
            return [seed.result() for seed in self.seeds]
        self._evaluate([s for s in self.seeds if not s.finished and s.evaluations_done == 0])
        if self.is_baseline:
            self._run_baseline(progress, on_seed_done)
        else:
            self._run_learner(progress, on_seed_done)
        if any(seed.diverged is not None for seed in self.seeds):
            raise self._divergence_error()  # the others finished, handed to on_seed_done
        return [seed.result() for seed in self.seeds]

    def _divergence_error(self) -> DivergenceError:
        """One error naming every diverged seed, with ``.seeds`` and ``.results`` (the
        RunResults of the seeds that finished)."""
        diverged = [seed for seed in self.seeds if seed.diverged is not None]
        error = DivergenceError("; ".join(str(seed.diverged) for seed in diverged))
        error.seeds = [seed.cfg.seed for seed in diverged]  # type: ignore[attr-defined]
        error.results = [  # type: ignore[attr-defined]
            seed.result() for seed in self.seeds if seed.finished
        ]
        return error

    def _run_baseline(self, progress, on_seed_done) -> None:
        """No training: the schedule's episode counter advances, evaluations run on time."""
        while any(s.training for s in self.seeds):
            ended = [s for s in self.seeds if s.training]
            for seed in ended:
                seed.train_episodes_done += 1
            self._episodes_ended(ended, progress, on_seed_done)

    def _run_learner(self, progress, on_seed_done) -> None:
        env = self.train_env
        assert env is not None
        training = np.array([seed.training for seed in self.seeds])
        rows = np.flatnonzero(training)
        if rows.size == 0:
            return
        self._compact()  # seeds finished in their checkpoints
        # rows of seeds that do not train (finished) run a placeholder episode that nothing
        # reads (not in the learner, or masked out of act / store / update)
        obs, state = env.reset(
            [self._reset_seed(seed) if seed.training else 0 for seed in self.seeds]
        )
        while training.any():
            learner, live = self.learner, self.live
            warm = np.zeros(self.n_seeds, dtype=bool)
            warm[live] = np.asarray(learner.in_warmup, dtype=bool)
            warm &= training
            stored = self._act_train(obs, state, training, warm)
            training &= self._not_diverged()  # a policy that output NaN or inf
            executed = env.trajectory_only_actions(stored) if self.trajectory_only else stored
            step = env.step(executed)
            terminal = step.done & ~np.asarray(step.info["truncated"], dtype=bool)
            learner.store(
                obs[live, None],
                state[live, None],
                stored[live, None],
                step.rewards[live, None],
                step.obs[live, None],
                step.state[live, None],
                terminal[live, None],
                training[live, None],
            )
            for i in np.flatnonzero(training):
                self.seeds[i].env_steps += 1
            try:
                stats = learner.update(seed_mask=self._live_mask(training))
            except DivergenceError as exc:
                stats = self._drop_diverged(exc, training)
                training &= self._not_diverged()
            for j, index in enumerate(live):
                if stats[j]:
                    self.seeds[index].add_losses(stats[j])
            obs, state = step.obs, step.state
            # every seed in the learner trains at the top of an iteration (_compact), so one
            # that does not now diverged in this step: it leaves the learner
            if not training[live].all() and training.any():
                self._compact()
            ended_rows = np.flatnonzero(step.done & training)
            if ended_rows.size == 0:
                continue
            metrics = env.episode_metrics()
            ended = []
            for i in ended_rows:
                seed = self.seeds[i]
                m = _train._scalars(metrics, int(i))
                seed.rows.append(seed._row("train", seed.train_episodes_done, -1, m))
                seed.last_train = m["avg_uncertainty"]
                seed.train_episodes_done += 1
                ended.append(seed)
            self._episodes_ended(ended, progress, on_seed_done)
            training = np.array([seed.training for seed in self.seeds])
            again = np.array([i for i in ended_rows if training[i]], dtype=np.int64)
            if again.size:
                obs, state = env.reset_rows(again, [self._reset_seed(self.seeds[i]) for i in again])
            rows = np.flatnonzero(training)
            if rows.size:
                self._compact()

    def _episodes_ended(self, ended: list[_Seed], progress, on_seed_done) -> None:
        """Schedule after a training episode of each seed in ``ended``: eval, checkpoint, report."""
        due = [s for s in ended if s.train_episodes_done % s.cfg.eval_every == 0 or s.budget_spent]
        self._evaluate(due)
        for seed in ended:
            if seed.diverged is not None:  # in its evaluation: nothing of it is written
                continue
            done, cfg = seed.train_episodes_done, seed.cfg
            last = seed.budget_spent
            seed.finished = last
            if done % cfg.checkpoint_every == 0 or last:
                self._save(seed)
            # past ``budget`` (a floor of env steps not yet reached) one more episode is due
            seed._progress(progress, done, max(cfg.budget, done + (not last)))
            if last and on_seed_done is not None:
                on_seed_done(seed.result())

    def _reset_seed(self, seed: _Seed) -> int:
        return _train.train_reset_seed(seed.cfg.seed, seed.train_episodes_done)

    # ------------------------------------------------------------------ acting
    def _act_train(
        self, obs: np.ndarray, state: np.ndarray, training: np.ndarray, warm: np.ndarray
    ) -> np.ndarray:
        """Stored actions [S, N, A] of the training rows (zeros elsewhere), warm-up recipe applied."""
        s, n, a = self.n_seeds, self.n_agents, self.action_dim
        heuristic = warm if self.heuristic is not None else np.zeros(s, dtype=bool)
        mask = training & ~heuristic
        actions = np.zeros((s, n, a), dtype=np.float32)
        if mask.any():
            live = self.live
            out = self.learner.act(
                obs[live, None], state[live, None], explore=True, seed_mask=mask[live]
            )
            out = np.asarray(out, dtype=np.float32)[:, 0]
            out[self._check_actions(out, mask[live], "training")] = 0.0
            actions[live] = out
        if self.warmup == "local_offload" and not self.trajectory_only:
            for i in np.flatnonzero(warm):
                force = self.seeds[i].warmup_rng.random((n, len(_OFFLOAD_DIMS)))
                dims = actions[i][:, list(_OFFLOAD_DIMS)]
                actions[i][:, list(_OFFLOAD_DIMS)] = np.where(
                    force < LOCAL_OFFLOAD_SHARE, -1.0, dims
                )
        if heuristic.any():
            assert self.heuristic is not None and self.train_env is not None
            proxies = np.asarray(self.heuristic.act(self.train_env), dtype=np.float64)
            if self.trajectory_only:
                proxies = proxies[..., list(_TP_DIMS)]
            for i in np.flatnonzero(heuristic):
                noise = self.seeds[i].warmup_rng.normal(0.0, HEURISTIC_NOISE, (n, a))
                actions[i] = np.clip(proxies[i] + noise, -1.0, 1.0)
        return actions

    # ------------------------------------------------------------------ divergence
    # A seed whose loss, Q value or action is NaN or inf stops there and leaves the stack; the
    # others go on as they would alone (DESIGN.md decision 9), are written as they finish, and
    # ``run`` then raises a DivergenceError naming the diverged seeds. Nothing of a diverged
    # seed is written; its last checkpoint stays.
    @staticmethod
    def _divergence_text(named: list[_Seed], reason: object) -> str:
        cfg = named[0].cfg
        seeds = ", ".join(str(s.cfg.seed) for s in named)
        cells = ", ".join(s.cell_id for s in named)
        steps = ", ".join(str(s.env_steps) for s in named)
        return (
            f"run {cfg.algorithm} seed {seeds} (cell {cells}, task {cfg.task}) "
            f"diverged at env step {steps}: {reason}"
        )

    def _diverge(self, seed: _Seed, reason: object) -> None:
        seed.diverged = self._divergence_text([seed], reason)
        if self.stop_on_divergence:
            raise self._divergence_error()

    def _not_diverged(self) -> np.ndarray:
        return np.array([seed.diverged is None for seed in self.seeds])

    def _drop_diverged(self, exc: DivergenceError, training: np.ndarray) -> list[dict[str, float]]:
        """The seeds an update's DivergenceError names diverge; the stats of all learner slots
        (``{}`` for the diverged ones). An error that names no seed stops the whole stack."""
        diverged = getattr(exc, "diverged", None)
        if diverged is None:
            index = getattr(exc, "seed_index", None)  # a learner slot
            if index is None:
                named = [s for s, t in zip(self.seeds, training, strict=True) if t]
                raise DivergenceError(self._divergence_text(named, exc)) from exc
            diverged = {int(index): str(exc)}
        stats = getattr(exc, "stats", None)
        out = [{} for _ in self.live] if stats is None else list(stats)
        for slot, reason in diverged.items():
            self._diverge(self.seeds[self.live[slot]], reason)
            out[slot] = {}
        return out

    def _check_actions(self, actions: np.ndarray, slots: np.ndarray, when: str) -> np.ndarray:
        """actions [S_live, ...] of the learner; a seed in ``slots`` [S_live] bool with a
        non-finite action diverges. Returns [S_live] bool: the slots that diverged."""
        if np.isfinite(actions).all():  # the usual case
            return np.zeros(len(actions), dtype=bool)
        bad = slots & ~np.isfinite(actions).reshape(len(actions), -1).all(axis=1)
        for slot in np.flatnonzero(bad):
            seed = self.seeds[self.live[slot]]
            if seed.diverged is None:  # an evaluation goes on to its end: named once
                self._diverge(seed, f"its policy's {when} action is not finite")
        return bad

    # ------------------------------------------------------------------ evaluation
    def _evaluate(self, due: list[_Seed]) -> None:
        if not due:
            return
        if self.is_baseline:  # each baseline seed acts with its own policy on its own env
            for seed in due:
                self._evaluate_group([seed])
        else:
            self._evaluate_group(due)

    def _evaluate_group(self, group: list[_Seed]) -> None:
        """``eval_episodes`` deterministic episodes of every seed in ``group`` at once."""
        e = self.cfg.eval_episodes
        env = self._eval_env(len(group))
        eval_seeds = _train.eval_seeds(e)
        obs, state = env.reset(eval_seeds * len(group))
        record = [seed.budget_spent for seed in group]
        first_rows = [j * e for j in range(len(group))]
        trajectories: list[list[list[dict[str, Any]]]] = [
            [seed._snapshot_rows(env, first_rows[j], 0, eval_seeds[0])] if record[j] else []
            for j, seed in enumerate(group)
        ]
        slot = [0] * len(group)
        stats = _EvalStats(env, self.action_dim, self.gamma)
        policy = group[0].policy
        if policy is not None:
            policy.reset(eval_seeds)
        seed_mask = np.zeros(len(self.live), dtype=bool)  # over the learner's slots
        if policy is None:
            for seed in group:
                seed_mask[self.slot[seed.index]] = True
        t = 0
        while not bool(np.all(env.done)):
            running = ~env.done
            if policy is not None:
                stored = np.asarray(policy.act(env), dtype=np.float64)
                executed = stored
            else:
                stored = self._act_eval(obs, state, group, seed_mask)
                executed = env.trajectory_only_actions(stored) if self.trajectory_only else stored
                if t == 0:
                    stats.q0 = self._q_values(obs, state, stored, group)
            step = env.step(executed)
            stats.add_step(running, stored, step, env)
            obs, state = step.obs, step.state
            # a discarded last slot (complete-or-discard, env_model §6) moves nobody
            completed = step.info.get("completed")
            for j, seed in enumerate(group):
                r = first_rows[j]
                if record[j] and running[r] and (completed is None or bool(completed[r])):
                    slot[j] += 1
                    trajectories[j].append(seed._snapshot_rows(env, r, slot[j], eval_seeds[0]))
            t += 1
        metrics = env.episode_metrics()
        for j, seed in enumerate(group):
            means = []
            for i, eval_seed in enumerate(eval_seeds):
                m = _train._scalars(metrics, j * e + i)
                seed.rows.append(seed._row("eval", seed.eval_episodes_done, eval_seed, m))
                seed.eval_episodes_done += 1
                means.append(m["avg_uncertainty"])
            seed.last_eval = float(np.mean(means))
            rows = slice(j * e, (j + 1) * e)
            seed.diagnostics.append(self._diagnostic_row(seed, stats, rows, metrics))
            seed.evaluations_done += 1
            if record[j]:
                seed.trajectories = [row for rows_ in trajectories[j] for row in rows_]
                seed.maps = seed._map_rows(env, first_rows[j], eval_seeds[0])

    def _full(self, x: np.ndarray, group: list[_Seed]) -> np.ndarray:
        """Eval-env rows [G*E, ...] -> the learner's layout [S_live, E, ...] (zeros for other
        seeds)."""
        e = self.cfg.eval_episodes
        out = np.zeros((len(self.live), e, *x.shape[1:]), dtype=x.dtype)
        for j, seed in enumerate(group):
            out[self.slot[seed.index]] = x[j * e : (j + 1) * e]
        return out

    def _rows_of(self, x: np.ndarray, group: list[_Seed]) -> np.ndarray:
        """The learner's [S_live, E, ...] -> eval-env rows [G*E, ...]."""
        return np.concatenate([x[self.slot[seed.index]] for seed in group])

    def _act_eval(
        self, obs: np.ndarray, state: np.ndarray, group: list[_Seed], seed_mask: np.ndarray
    ) -> np.ndarray:
        out = self.learner.act(
            self._full(obs, group), self._full(state, group), explore=False, seed_mask=seed_mask
        )
        out = np.asarray(out, dtype=np.float32)
        out[self._check_actions(out, seed_mask, "evaluation")] = 0.0
        return self._rows_of(out, group)

    def _q_values(
        self, obs: np.ndarray, state: np.ndarray, actions: np.ndarray, group: list[_Seed]
    ) -> np.ndarray:
        q = self.learner.q_values(
            self._full(obs, group), self._full(state, group), self._full(actions, group)
        )
        return self._rows_of(np.asarray(q, dtype=np.float64), group)

    def _diagnostic_row(
        self, seed: _Seed, stats: _EvalStats, rows: slice, metrics: dict[str, np.ndarray]
    ) -> dict[str, Any]:
        critic, actor = seed.take_losses()
        row: dict[str, Any] = {
            "cell_id": seed.cell_id,
            "algorithm": seed.cfg.algorithm,
            "seed": seed.cfg.seed,
            "evaluation": seed.evaluations_done,
            "train_episodes_done": seed.train_episodes_done,
            "env_steps": seed.env_steps,
        }
        sat = stats.saturated_share(rows)  # [A]
        dims = list(_TP_DIMS) if self.trajectory_only else list(range(self.action_dim))
        for d in range(codec.ACTION_DIM):
            value = math.nan
            if not self.is_baseline and d in dims:
                value = float(sat[dims.index(d)])
            row[f"saturated_share_d{d}"] = value
        shares = stats.direction_shares(rows)
        for name, share in zip(codec.DIRECTION_NAMES, shares, strict=True):
            row[f"direction_share_{name}"] = float(share)
        slots = float(np.mean(metrics["slots"][rows]))
        cells = stats.cells_per_pair(rows)
        row["reversal_share"] = stats.reversal_share(rows)
        row["cells_per_pair"] = cells
        row["cells_per_slot"] = cells / slots if slots > 0 else math.nan
        row["slots"] = slots
        row["discard_rate"] = float(np.mean(stats.discarded[rows]))
        row["mean_offload_uav"] = float(np.mean(metrics["mean_offload_uav"][rows]))
        row["mean_offload_gv"] = float(np.mean(metrics["mean_offload_gv"][rows]))
        row["critic_loss"] = critic
        row["actor_loss"] = actor
        q, mc = math.nan, math.nan
        corr = math.nan
        if not self.is_baseline and stats.q0 is not None:
            q_rows = stats.q0[rows]  # [E, N]
            g_rows = stats.returns[rows] * self.reward_scale  # [E, N], learner reward units
            if self.cfg.algorithm == "sd3_joint":  # one critic of the team reward
                g_rows = np.broadcast_to(g_rows.sum(1, keepdims=True), g_rows.shape)
            q, mc = float(q_rows.mean()), float(g_rows.mean())
            corr = _correlation(q_rows.ravel(), g_rows.ravel())
        row["q_t0"] = q
        row["mc_return_t0"] = mc
        row["q_return_corr"] = corr
        assert tuple(row) == _train.DIAGNOSTIC_COLUMNS
        return row

    # ------------------------------------------------------------------ checkpoints
    def _save(self, seed: _Seed) -> None:
        path = None if seed.folder is None else seed.folder / _train.CHECKPOINT_NAME
        if path is None:
            return
        learner = None
        if self.learner is not None:
            learner = _train._encode(self.learner.seed_state_dict(self.slot[seed.index]))
        payload = {
            "format": _train._CHECKPOINT_FORMAT,
            "cell_id": seed.cell_id,
            "config": seed.cfg.model_dump_json(),
            "trained_by": seed.trained_by(),
            "learner": learner,
            "rows": seed.rows,
            "trajectories": seed.trajectories,
            "maps": seed.maps,
            "diagnostics": seed.diagnostics,
            "counters": {
                "train_episodes_done": seed.train_episodes_done,
                "env_steps": seed.env_steps,
                "eval_episodes_done": seed.eval_episodes_done,
                "evaluations_done": seed.evaluations_done,
                "finished": seed.finished,
                "wall_s": seed.wall_s(),
            },
            "loop": {
                "warmup_rng": json.dumps(seed.warmup_rng.bit_generator.state),
                "loss_sums": dict(seed.loss_sums),
                "loss_counts": dict(seed.loss_counts),
            },
        }
        _train.atomic_torch_save(payload, path)

    def _load(self, seed: _Seed) -> None:
        path = None if seed.folder is None else seed.folder / _train.CHECKPOINT_NAME
        payload = _train.read_checkpoint(path, seed.cell_id)
        if payload is None:
            return
        if self.learner is not None:
            self.learner.load_seed_state_dict(
                self.slot[seed.index], _train._decode(payload["learner"])
            )
        _train.restore_progress(seed, payload)
        loop = payload["loop"]
        seed.warmup_rng.bit_generator.state = json.loads(loop["warmup_rng"])
        seed.loss_sums = {k: float(v) for k, v in loop["loss_sums"].items()}
        seed.loss_counts = {k: int(v) for k, v in loop["loss_counts"].items()}
        seed.resumed_from = seed.train_episodes_done
        if seed.evaluations_done:  # the last evaluation's mean (Progress.last_eval)
            evals = [r["avg_uncertainty"] for r in seed.rows if r["phase"] == "eval"]
            seed.last_eval = float(np.mean(evals[-seed.cfg.eval_episodes :]))


# ----------------------------------------------------------------------------- diagnostics


class _EvalStats:
    """Per-row accumulators of one batched evaluation (rows [R] of the eval env)."""

    def __init__(self, env: BatchedSearchEnv, action_dim: int, gamma: float) -> None:
        r, k = env.batch_size, env.n_agents
        n = env.cfg.cells_per_side
        self.n = n
        self.gamma = gamma
        self.saturated = np.zeros((r, action_dim))
        self.decisions = np.zeros(r)
        self.directions = np.zeros((r, len(codec.DIRECTION_NAMES)))
        self.previous = np.full((r, k), -1, dtype=np.int64)
        self.reversals = np.zeros(r)
        self.follow_ups = np.zeros(r)  # moves that have a previous move of the same pair
        self.visited = np.zeros((r, k, n * n), dtype=bool)
        self._visit(env.cells, np.ones(r, dtype=bool))
        self.discarded = np.zeros(r, dtype=bool)
        self.returns = np.zeros((r, k))
        self.discount = 1.0
        self.q0: np.ndarray | None = None  # [R, N] critic estimate at t = 0

    def _visit(self, cells: np.ndarray, rows: np.ndarray) -> None:
        flat = cells[..., 1] * self.n + cells[..., 0]  # [R, K]
        r_idx, k_idx = np.nonzero(np.broadcast_to(rows[:, None], flat.shape))
        self.visited[r_idx, k_idx, flat[r_idx, k_idx]] = True

    def add_step(self, running: np.ndarray, stored: np.ndarray, step: Any, env: Any) -> None:
        """One eval slot: ``running`` [R] rows that took part, ``stored`` [R, N, A] actions."""
        run = running.astype(float)
        self.saturated += (np.abs(stored) > SATURATION).sum(1) * run[:, None]
        self.decisions += stored.shape[1] * run
        direction = np.asarray(step.info["direction"], dtype=np.int64)  # [R, K]
        moved = (direction >= 0) & running[:, None]
        for d in range(self.directions.shape[1]):
            self.directions[:, d] += ((direction == d) & moved).sum(1)
        has_prev = moved & (self.previous >= 0)
        self.follow_ups += has_prev.sum(1)
        self.reversals += (has_prev & (direction == (self.previous + 4) % 8)).sum(1)
        self.previous = np.where(moved, direction, self.previous)
        self._visit(env.cells, running)
        self.discarded |= np.asarray(step.info["discarded"], dtype=bool) & running
        if math.isfinite(self.gamma):
            self.returns += self.discount * np.asarray(step.rewards, np.float64) * run[:, None]
            self.discount *= self.gamma

    def saturated_share(self, rows: slice) -> np.ndarray:
        return self.saturated[rows].sum(0) / max(self.decisions[rows].sum(), 1.0)

    def direction_shares(self, rows: slice) -> np.ndarray:
        counts = self.directions[rows].sum(0)
        total = counts.sum()
        return counts / total if total > 0 else np.full(counts.shape, math.nan)

    def reversal_share(self, rows: slice) -> float:
        den = self.follow_ups[rows].sum()
        return float(self.reversals[rows].sum() / den) if den > 0 else math.nan

    def cells_per_pair(self, rows: slice) -> float:
        return float(self.visited[rows].sum(-1).mean())


def _correlation(x: np.ndarray, y: np.ndarray) -> float:
    """Pearson correlation; NaN when fewer than 2 points or a constant side."""
    if x.size < 2 or np.ptp(x) == 0 or np.ptp(y) == 0:
        return math.nan
    return float(np.corrcoef(x, y)[0, 1])


__all__ = ["run_stack"]
