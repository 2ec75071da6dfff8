"""``uavsearch simulate`` and ``uavsearch bound``: parsing only, the work is in the env layer."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import typer

from uavsearch.cli._common import user_errors
from uavsearch.errors import UserInputError

#: Most episodes one ``simulate`` call runs (about a day of greedy episodes on one core).
MAX_EPISODES = 1_000_000


def simulate_cmd(
    policy: str | None = typer.Option(
        None, help="Baseline policy: random, lawnmower, greedy or greedy_local (default greedy)."
    ),
    checkpoint: Path | None = typer.Option(
        None,
        "--checkpoint",
        help="A trained policy instead: a `train --checkpoint` folder or its checkpoint.pt; "
        "deterministic actions in the run's scenario, codec and observation.",
    ),
    cell: str | None = typer.Option(
        None, "--cell", metavar="CELL_ID", help="The cell of a --checkpoint folder of several."
    ),
    seed: int = typer.Option(0, help="Episode seed (episode i uses seed + i)."),
    episodes: int = typer.Option(1, help="Number of episodes to average."),
    preset: str | None = typer.Option(
        None, help="Scenario preset: paper or extended (not with --checkpoint; default paper)."
    ),
    pairs: int | None = typer.Option(None, help="Number of UAV-GV pairs (1..6; default 4)."),
    detection_accuracy: float | None = typer.Option(
        None, help="Detection accuracy in (0, 1) (with --checkpoint: the run's; default 0.6)."
    ),
    jammer_power_w: float | None = typer.Option(
        None, help="Jammer power [W], 0..100 (with --checkpoint: the run's; default 0.15)."
    ),
) -> None:
    """Run baseline (or trained-policy) episodes and print the final average uncertainty and
    slot statistics."""
    with user_errors():
        from uavsearch.baselines import BASELINES
        from uavsearch.config import SEED_MAX, ScenarioConfig
        from uavsearch.env import simulate

        if policy is not None and policy not in BASELINES:
            raise UserInputError("policy", f"must be one of {', '.join(BASELINES)}, got {policy!r}")
        if checkpoint is not None and policy is not None:
            raise UserInputError("policy", "give --policy or --checkpoint, not both")
        if checkpoint is None and cell is not None:
            raise UserInputError("cell", "picks the cell of a --checkpoint folder; give one")
        if checkpoint is not None and preset is not None:
            raise UserInputError("preset", "a --checkpoint policy runs in its run's scenario")
        if not 1 <= episodes <= MAX_EPISODES:
            raise UserInputError("episodes", f"must be in 1..{MAX_EPISODES:,}, got {episodes}")
        top = SEED_MAX - episodes + 1  # episode i uses seed + i
        if not 0 <= seed <= top:
            uses = f" (episode i uses seed + i, up to {SEED_MAX})" if episodes > 1 else ""
            raise UserInputError("seed", f"must be in 0..{top}{uses}, got {seed}")
        overrides = {
            name: value
            for name, value in (
                ("pairs", pairs),
                ("detection_accuracy", detection_accuracy),
                ("jammer_power_w", jammer_power_w),
            )
            if value is not None
        }
        seeds = [seed + i for i in range(episodes)]
        if checkpoint is None:
            policy = policy or "greedy"
            scenario = ScenarioConfig.from_preset(preset or "paper", **overrides)
            rows = [simulate(policy, scenario, s) for s in seeds]
            label = f"policy={policy} preset={preset or 'paper'}"
        else:
            from uavsearch.policy import load_policy

            try:
                trained = load_policy(checkpoint, cell)
            except UserInputError as exc:  # the option names, not load_policy's arguments
                field = {"cell_id": "cell", "checkpoint_dir": "checkpoint"}.get(exc.field)
                if field is None:
                    raise
                raise UserInputError(field, exc.message) from None
            if trained.config.scenario is None:  # a Gymnasium run's checkpoint
                raise UserInputError(
                    "checkpoint",
                    f"a {trained.config.task} run: simulate runs uavsearch policies only "
                    "(evaluate it with load_policy and gymnasium.make)",
                )
            scenario = trained.config.scenario.model_copy(update=overrides)  # the env checks it
            rows = trained.evaluate(seeds, scenario)
            done = "finished" if trained.finished else "not finished"
            label = (
                f"policy={trained.config.algorithm} (cell {trained.config.cell_id()}, after "
                f"{trained.train_episodes_done} training episodes, {done})"
            )
        mean = {key: float(np.mean([r[key] for r in rows])) for key in rows[0]}
        slot_s = mean_slot_duration(rows)
        typer.echo(
            f"{label} pairs={scenario.pairs} "
            f"detection_accuracy={scenario.detection_accuracy} "
            f"jammer_power_w={scenario.jammer_power_w} episodes={episodes} seed={seed}"
        )
        typer.echo(f"final average uncertainty: {mean['avg_uncertainty']:.4f}")
        typer.echo(f"slots: {mean['slots']:.1f}")
        typer.echo(
            "mean slot duration [s]: "
            + ("n/a (no episode completed a slot)" if math.isnan(slot_s) else f"{slot_s:.3f}")
        )
        typer.echo(f"UAV energy [J] (mean over UAVs): {mean['uav_energy_j']:.0f}")
        typer.echo(f"battery depletions: {mean['battery_depletions']:.2f}")
        typer.echo(f"episode return: {mean['episode_return']:.3f}")


def bound_cmd(
    detection_accuracy: float = typer.Option(0.6, help="Detection accuracy in (0, 1)."),
    pairs: int = typer.Option(4, help="Number of UAV-GV pairs (1..6)."),
    mean_slot_s: float | None = typer.Option(
        None,
        help="Mean slot length [s]; default: none, one straight move (4/3 s) per slot and zero "
        "delay (at the paper's 240 s the 180-slot cap binds), plus the tight bound.",
    ),
    mission_time_s: float = typer.Option(240.0, help="Mission time [s], finite and > 0."),
) -> None:
    """Print the analytic lower bound on the final average uncertainty (env_model §5)."""
    with user_errors():
        from uavsearch.baselines import bound_slots, tight_lower_bound, uncertainty_lower_bound
        from uavsearch.config import ScenarioConfig

        # the same ranges as every other command (pairs 1..6, accuracy in (0, 1), ...)
        scenario = ScenarioConfig.from_preset(
            "paper",
            pairs=pairs,
            detection_accuracy=detection_accuracy,
            mission_time_s=mission_time_s,
        )
        if mean_slot_s is not None and not (mean_slot_s > 0 and math.isfinite(mean_slot_s)):
            raise UserInputError("mean_slot_s", f"must be a finite number > 0, got {mean_slot_s}")

        cap = scenario.max_slots
        joint = uncertainty_lower_bound(
            pairs, detection_accuracy, mean_slot_s, mission_time_s, max_slots=cap
        )
        two = uncertainty_lower_bound(
            pairs,
            detection_accuracy,
            mean_slot_s,
            mission_time_s,
            joint_detection=False,
            max_slots=cap,
        )
        slot_text = (
            f"{mean_slot_s:g}"
            if mean_slot_s is not None
            else "none (one straight move of 4/3 s per slot, zero delay)"
        )
        slots = bound_slots(mean_slot_s, mission_time_s, cap)  # the bound's own count
        typer.echo(
            f"pairs={pairs} detection_accuracy={detection_accuracy} "
            f"mission_time_s={mission_time_s:g} mean_slot_s={slot_text} slots={slots}"
            + (f" (the {cap}-slot cap binds)" if slots == cap else "")
        )
        typer.echo(f"lower bound on average uncertainty (A, joint detection): {joint:.4e}")
        typer.echo(f"lower bound, two independent detections (B): {two:.4e}")
        if mean_slot_s is None:  # the figures' dash-dot line (paper preset otherwise)
            typer.echo(
                "tight lower bound (A; every slot at least the shortest the model allows, "
                f"paper preset): {tight_lower_bound(scenario):.4e}"
            )


def mean_slot_duration(rows: list[dict[str, float]]) -> float:
    """Mean slot duration over all slots of all episodes (episodes with 0 slots add nothing).

    NaN only when no episode has a slot. A plain mean of per-episode means would be NaN as soon
    as one episode ends before its first slot completes.
    """
    slots = np.array([r["slots"] for r in rows], dtype=float)
    durations = np.array([r["mean_slot_duration_s"] for r in rows], dtype=float)
    has = slots > 0
    if not has.any():
        return math.nan
    return float(np.sum(durations[has] * slots[has]) / np.sum(slots[has]))


def register(app: typer.Typer) -> None:
    """Add ``simulate`` and ``bound`` to the app."""
    app.command("simulate")(simulate_cmd)
    app.command("bound")(bound_cmd)
