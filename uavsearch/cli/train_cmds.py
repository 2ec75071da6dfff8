"""``uavsearch train`` (one run -> one results cell) and ``uavsearch results DIR`` (summary).

Parsing only: the run is :func:`uavsearch.train.run`, the writing
:func:`uavsearch.results.write_cell`, the summary :func:`uavsearch.results.summary`. Heavy
imports (torch, the env) happen inside the commands so ``uavsearch --help`` stays fast.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path
from typing import Any, get_origin

import typer

from uavsearch.cli._common import (
    EXIT_INTERRUPTED,
    check_results_dir,
    check_writable,
    table_console,
    user_errors,
)
from uavsearch.errors import UserInputError, did_you_mean

#: Exit status of a run that diverged (not a user-input error, so not 2).
EXIT_DIVERGED = 1

#: the most torch threads ``--threads`` takes (99,999 ended in a MemoryError in torch)
THREADS_MAX = 1024


def train(
    algo: str = typer.Option(
        ...,
        "--algo",
        help="ma_sd3, ma_td3, ma_ddpg, sd3_joint, ma_sd3_tp, greedy, greedy_local, "
        "lawnmower, random; sd3, td3, ddpg for --task gym:<id>.",
    ),
    task: str = typer.Option("uavsearch", "--task", help="uavsearch or gym:<Gymnasium id>."),
    scale: str = typer.Option("quick", "--scale", help="smoke, quick or paper."),
    seed: int | None = typer.Option(
        None, "--seed", help="Run seed (the replication unit), >= 0 (default 0)."
    ),
    seeds: str | None = typer.Option(
        None,
        "--seeds",
        help="Several seeds trained together as one stack, e.g. 0-9 or 0,2,5-7; each seed's "
        "cell is written as soon as it finishes (same rows as training it alone).",
    ),
    episodes: int | None = typer.Option(
        None,
        "--episodes",
        help="Training episodes (task uavsearch; default: the scale's, smoke 2, quick 240, "
        "paper 2000).",
    ),
    steps: int | None = typer.Option(
        None,
        "--steps",
        help="Training env steps (gym tasks; default: the scale's, smoke 300, quick 5000, "
        "paper 20000).",
    ),
    min_env_steps: int | None = typer.Option(
        None,
        "--min-env-steps",
        help="Floor of training env steps: past --episodes, train whole episodes until this "
        "many steps (task uavsearch, learners only; default: none).",
    ),
    eval_every: int | None = typer.Option(
        None,
        "--eval-every",
        help="Episodes between evaluations (default: the scale's, smoke 1, quick 20, paper 50;"
        " gym tasks: env steps, smoke 150, quick 1000, paper 1000).",
    ),
    eval_episodes: int | None = typer.Option(
        None,
        "--eval-episodes",
        help="Evaluation episodes per evaluation (default: the scale's, smoke 2, quick 5, paper "
        "10; gym tasks: smoke 1, quick 5, paper 10).",
    ),
    results_dir: Path = typer.Option(
        Path("results/train"), "--results", help="Results dataset folder the cell is written to."
    ),
    device: str = typer.Option("cpu", "--device", help="auto, cpu or cuda."),
    preset: str = typer.Option("paper", "--preset", help="Scenario preset: paper or extended."),
    pairs: int | None = typer.Option(None, "--pairs", help="UAV-GV pairs K (1..6; default 4)."),
    detection_accuracy: float | None = typer.Option(
        None, "--detection-accuracy", help="Detection accuracy rho in (0, 1) (default 0.6)."
    ),
    jammer_power_w: float | None = typer.Option(
        None, "--jammer-power-w", help="Jammer transmit power [W], 0..100 (default 0.15)."
    ),
    beta: float | None = typer.Option(
        None, "--beta", help="SD3 softmax inverse temperature (SD3 algorithms only)."
    ),
    recipe: str | None = typer.Option(
        None,
        "--recipe",
        help="Learning recipe preset: paper (literal, the default), v1, v2 or v3 (README: "
        "learning recipe). Learners only.",
    ),
    tuned: bool = typer.Option(
        False,
        "--tuned",
        help="Apply the committed `uavsearch tune` choices (sweeps/tuned/<scale>.toml) made for "
        "this recipe. Learners only.",
    ),
    learner_set: list[str] | None = typer.Option(
        None,
        "--set",
        metavar="FIELD=VALUE",
        help="A learner setting FIELD=VALUE on top of the recipe (repeatable), e.g. --set "
        "codec=ranked --set warmup_steps=4000; FIELD is a LearnerConfig field. Learners only.",
    ),
    threads: int = typer.Option(1, "--threads", help="torch CPU threads (1..1024)."),
    checkpoint_dir: Path | None = typer.Option(
        None,
        "--checkpoint",
        help="Checkpoint folder: each seed keeps <checkpoint>/<cell_id>/, saved every few "
        "episodes; rerunning (with --seed or --seeds) resumes from it; kept after the run (it "
        "holds the trained networks).",
    ),
    quiet: bool = typer.Option(
        False, "--quiet", help="No header line and no progress bar (summaries and errors print)."
    ),
    overwrite: bool = typer.Option(
        False,
        "--overwrite",
        help="Train and rewrite seeds whose cell --results already holds finished (otherwise "
        "they are skipped).",
    ),
) -> None:
    """Train (or evaluate a baseline) for one seed (or a stack of --seeds); write each cell.

    With --checkpoint, seed s keeps <checkpoint>/<cell_id>/ and a rerun resumes every seed;
    finished seeds are written at once, so an interruption loses none of them.
    """
    with user_errors():
        if seed is not None and seeds is not None:
            raise UserInputError("seeds", "give --seed N or --seeds LIST, not both")
        seed_list = parse_seeds(seeds) if seeds is not None else [0 if seed is None else seed]
        options = dict(
            algo=algo,
            task=task,
            scale=scale,
            episodes=episodes,
            steps=steps,
            min_env_steps=min_env_steps,
            eval_every=eval_every,
            eval_episodes=eval_episodes,
            device=device,
            preset=preset,
            pairs=pairs,
            detection_accuracy=detection_accuracy,
            jammer_power_w=jammer_power_w,
            beta=beta,
            recipe=recipe,
            tuned=tuned,
            learner_set=learner_set,
        )
        cfgs = [_build_config(seed=s, **options) for s in seed_list]  # type: ignore[arg-type]
        cfg = cfgs[0]
        if not 1 <= threads <= THREADS_MAX:  # torch would try to start them all
            raise UserInputError("threads", f"must be in 1..{THREADS_MAX}, got {threads}")
        from uavsearch.cost import available_cores

        cores = available_cores()
        if threads > cores:  # allowed, but oversubscribed threads only slow it down
            typer.echo(
                f"warning: --threads {threads} is more than the {cores} cores this process may "
                "use; the run will be slower, not faster",
                err=True,
            )
        # every output location is checked before any work: a run is never lost at the end
        check_results_dir(results_dir, "results")
        if checkpoint_dir is not None:
            check_writable(checkpoint_dir, "checkpoint")
            _check_checkpoint_outside(checkpoint_dir, results_dir)
        folders = checkpoint_folders(checkpoint_dir, cfgs)  # a damaged checkpoint: refused here
        if not overwrite:  # as a sweep does: a finished cell is not retrained (nor replaced)
            kept = _skip_finished(cfgs, results_dir)
            if not kept:
                return
            folders = [f for c, f in zip(cfgs, folders, strict=True) if c in kept]
            cfgs, cfg = kept, kept[0]

        import torch

        from uavsearch import results, train
        from uavsearch.agents import resolve_device
        from uavsearch.errors import DivergenceError
        from uavsearch.runtime import keep_freed_memory

        # before any output, for baselines too (they would run on CPU): "cuda" without a GPU
        # is a one-line error; the device that ran is recorded with every part
        ran_on = resolve_device(device).type
        if cfg.is_baseline:  # a baseline acts on the CPU whatever the device
            ran_on = "cpu"
        if cfg.is_gym:  # a task the learners cannot run is refused before the header
            train.make_gym_env(cfg.task[4:]).close()
        keep_freed_memory()
        torch.set_num_threads(threads)
        from uavsearch.sweep import exclusive

        with exclusive(results_dir):  # one sweep or train run at a time per results folder
            if seeds is not None:
                _train_stack(cfgs, results_dir, checkpoint_dir, folders, quiet, ran_on)
                return
            if not quiet:
                typer.echo(
                    f"{cfg.algorithm} on {cfg.task}, seed {cfg.seed}, scale {cfg.scale}: "
                    f"{_budget_text(cfg)}, cell {cfg.cell_id()}",
                    err=True,
                )
            try:
                with _ProgressBar(enabled=not quiet) as bar:
                    result = train.run(cfg, checkpoint_dir=folders[0], progress=bar.update)
            except DivergenceError as exc:
                typer.echo(f"error: {exc}", err=True)
                typer.echo("nothing was written", err=True)
                raise typer.Exit(code=EXIT_DIVERGED) from None
            except KeyboardInterrupt:
                hint = (
                    "rerun the same command to resume" if checkpoint_dir else "nothing was written"
                )
                typer.echo(f"interrupted; {hint}", err=True)
                raise typer.Exit(code=EXIT_INTERRUPTED) from None
            meta = {"command": "uavsearch train", "device": ran_on, "torch_threads": threads}
            meta["resumed_from"] = result.resumed_from  # as a sweep's parts record it
            part = results.write_cell(results_dir, result, meta)
            typer.echo(_run_summary(result, part))


def _check_checkpoint_outside(checkpoint_dir: Path, results_dir: Path) -> None:
    """A checkpoint folder inside the dataset would put checkpoint.pt files where
    ``pd.read_parquet(results)`` reads every file; a folder whose name starts with ``_`` (as a
    sweep's ``_checkpoints``) or ``.`` is skipped by Parquet readers, so it may."""
    ck, res = checkpoint_dir.expanduser().resolve(), results_dir.expanduser().resolve()
    if ck != res and res not in ck.parents:
        return
    inside = ck.relative_to(res).parts
    if not inside or not inside[0].startswith(("_", ".")):
        raise UserInputError(
            "checkpoint",
            f"{checkpoint_dir} is inside the results folder {results_dir}, where Parquet "
            f"readers would read its checkpoint files; use e.g. {results_dir / '_checkpoints'}"
            " (a name starting with _ is skipped) or a folder elsewhere",
        )


def checkpoint_folders(checkpoint_dir: Path | None, cfgs: list[Any]) -> list[Path | None]:
    """Each seed's folder under ``--checkpoint``: ``<checkpoint>/<cell_id>/``, for one seed as
    for a stack, so a run started with ``--seed 0`` resumes under ``--seeds 0-4`` (and back).

    A ``checkpoint.pt`` directly in ``<checkpoint>`` (where a one-seed run kept it before)
    stays the checkpoint of the seed whose run it holds, so its progress is not lost."""
    from uavsearch import train

    if checkpoint_dir is None:
        return [None] * len(cfgs)
    # an unreadable file or an old format is refused as before (read_checkpoint's message)
    flat = train.read_checkpoint(checkpoint_dir / train.CHECKPOINT_NAME, None, mmap=True)
    held = None if flat is None else flat["cell_id"]
    return [checkpoint_dir if c.cell_id() == held else checkpoint_dir / c.cell_id() for c in cfgs]


def _skip_finished(cfgs: list[Any], results_dir: Path) -> list[Any]:
    """``cfgs`` without the cells ``results_dir`` already holds finished (each one named)."""
    from uavsearch import results

    if not results_dir.is_dir():
        return cfgs
    finished = results.scan(results_dir, [c.cell_id() for c in cfgs]).finished
    for c in cfgs:
        if c.cell_id() in finished:
            typer.echo(
                f"seed {c.seed}: cell {c.cell_id()} is already finished in {results_dir}; "
                "skipped (--overwrite trains it again)",
                err=True,
            )
    return [c for c in cfgs if c.cell_id() not in finished]


_DIGITS = re.compile(r"[0-9]+")


def parse_seeds(text: str) -> list[int]:
    """``"0-9"`` or ``"0,2,5-7"`` -> sorted distinct seeds; bad text raises UserInputError."""
    from uavsearch.config import SEED_MAX
    from uavsearch.train import MAX_STACK_SEEDS

    seeds: list[int] = []
    for part in text.replace(" ", "").split(","):
        low, dash, high = part.partition("-")
        # ASCII digits only: int() would also take "1_0" (10), "+1" and other scripts' digits
        if not _DIGITS.fullmatch(low) or (dash and not _DIGITS.fullmatch(high)):
            raise UserInputError(
                "seeds", f"{text!r} is not a seed list; use e.g. 0-9 or 0,2,5-7 (seeds >= 0)"
            )
        first = int(low)
        last = int(high) if dash else first
        if last < first:
            raise UserInputError("seeds", f"range {part} is empty; write low-high, e.g. 0-9")
        if last > SEED_MAX:
            raise UserInputError("seeds", f"seeds must be in 0..{SEED_MAX}, got {last}")
        if last - first + 1 + len(seeds) > MAX_STACK_SEEDS:
            raise UserInputError("seeds", f"at most {MAX_STACK_SEEDS} seeds in one stack")
        seeds.extend(range(first, last + 1))
    repeated = sorted({s for s in seeds if seeds.count(s) > 1})
    if repeated:
        raise UserInputError("seeds", f"seed(s) {repeated} given twice in {text!r}")
    return sorted(seeds)


def _budget_text(cfg: Any) -> str:
    """'240 episodes', '20000 steps' (gym) or '240 episodes and >= 16728 env steps'; for a
    baseline, the schedule it is evaluated on."""
    unit = "step" if cfg.is_gym else "episode"
    text = f"{cfg.budget} {unit}{'' if cfg.budget == 1 else 's'}"
    if cfg.is_baseline:  # it does not learn: its evaluations follow a learner's schedule
        return f"a baseline (no training), evaluated on the schedule of {text}"
    if cfg.min_env_steps is not None:
        text += f" and >= {cfg.min_env_steps} env steps"
    return text


def _train_stack(
    cfgs: list[Any],
    results_dir: Path,
    checkpoint_dir: Path | None,
    folders: list[Path | None],
    quiet: bool,
    ran_on: str,
):
    """Train one stack of seeds (``train.run_stack``), writing each cell as its seed finishes."""
    import torch

    from uavsearch import results, train
    from uavsearch.errors import DivergenceError

    cfg = cfgs[0]
    if not quiet:
        typer.echo(
            f"{cfg.algorithm} on {cfg.task}, seeds {', '.join(str(c.seed) for c in cfgs)} "
            f"(one stack), scale {cfg.scale}: {_budget_text(cfg)} each",
            err=True,
        )
    written: list[int] = []
    # every seed's part records the stack's elapsed time (wall_s): say which seeds shared it,
    # as a sweep's parts do (the cost model divides by them)
    meta = {
        "command": "uavsearch train --seeds",
        "device": ran_on,
        "torch_threads": torch.get_num_threads(),
        "stack_seeds": [c.seed for c in cfgs],
    }

    def on_seed_done(result: Any) -> None:
        part = results.write_cell(
            results_dir, result, {**meta, "resumed_from": result.resumed_from}
        )
        written.append(result.config.seed)
        typer.echo(
            f"seed {result.config.seed}: " + _run_summary(result, part).replace("\n", "\n  ")
        )

    try:
        with _ProgressBar(enabled=not quiet) as bar:
            train.run_stack(
                cfgs,
                checkpoint_dirs=folders,
                progress=bar.update,
                on_seed_done=on_seed_done,
            )
    except DivergenceError as exc:
        typer.echo(f"error: {exc}", err=True)
        others = "the others were not" if written else "nothing was written"
        typer.echo(f"{_written_text(written)}; {others}", err=True)
        raise typer.Exit(code=EXIT_DIVERGED) from None
    except KeyboardInterrupt:
        hint = "rerun the same command to resume" if checkpoint_dir else "the others were not"
        if not written and not checkpoint_dir:
            hint = "nothing was written"
        typer.echo(f"interrupted; {_written_text(written)}; {hint}", err=True)
        raise typer.Exit(code=EXIT_INTERRUPTED) from None


def _written_text(seeds: list[int]) -> str:
    """'written: seeds 0, 3' or 'no seed had finished' (a stack's seeds end one by one)."""
    if not seeds:
        return "no seed had finished"
    return f"written: seed{'s' * (len(seeds) > 1)} {', '.join(map(str, sorted(seeds)))}"


#: Exit status of ``results`` when some parts cannot be read.
EXIT_DAMAGED = 1


def results_cmd(
    dataset: Path | None = typer.Argument(
        None, help="Results dataset folder (the same as --results; kept for old scripts)."
    ),
    results_dir: Path | None = typer.Option(
        None, "--results", help="Results dataset folder (like every other command)."
    ),
    spec_file: Path | None = typer.Option(
        None, "--spec", help="Sweep spec (sweeps/X.toml): also list its missing cells."
    ),
    scale: str | None = typer.Option(
        None, "--scale", help="Scale of --spec's cells (default quick; needs --spec)."
    ),
    as_json: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
) -> None:
    """Summarise a results folder: cells, seeds per group, episodes, failed and missing cells.

    A group is the cells that differ only by seed; its recipe column names the learning recipe
    (paper, v3, "v3 tuned", "v3 +2" = 2 other settings changed). The folder is given with
    --results (as for train, sweep, figure); a positional folder still works.
    """
    with user_errors():
        from uavsearch import results

        if dataset is not None and results_dir is not None and dataset != results_dir:
            raise UserInputError(
                "results", f"two folders given ({dataset} and --results {results_dir}); give one"
            )
        dataset = dataset if dataset is not None else results_dir
        if dataset is None:
            raise UserInputError("results", "give the results folder: --results DIR")

        from uavsearch.train import SCALES

        if scale is not None and scale not in SCALES:  # a typo is not silently ignored
            raise UserInputError("scale", f"must be one of {', '.join(SCALES)}, got {scale!r}")
        if scale is not None and spec_file is None:  # the summary lists every scale's groups
            raise UserInputError(
                "scale", "applies with --spec only (the summary shows every scale's groups)"
            )
        scale = scale or "quick"
        expected = None
        if spec_file is not None:
            from uavsearch.spec import load_spec

            expected = load_spec(spec_file).cells(scale)
        try:
            info = results.summary(dataset, expected)
        except UserInputError as exc:  # the library names the folder; the user typed --results
            if exc.field != str(dataset):
                raise
            raise UserInputError("results", f"{dataset}: {exc.message}") from None
        nothing = not info["cells"] and not info["failed"] and not info["bad_parts"]
        # with --spec, a sweep's folder before its first cell finished (empty, or only its
        # lock and _checkpoints) lists every cell missing; any other folder is a wrong path
        if nothing and (expected is None or not _started_folder(dataset)):
            raise UserInputError(
                "dataset", f"{dataset} holds no results (no algorithm=<name>/part-*.parquet)"
            )
        if as_json:
            typer.echo(json.dumps(_strict_json(info), indent=2, sort_keys=True, allow_nan=False))
        else:
            if info["groups"]:
                table_console().print(results.summary_table(info))
            typer.echo(results.format_summary(info, groups=False))
    if info["bad_parts"]:  # damaged parts are not results: say so and fail
        typer.echo(
            f"error: {len(info['bad_parts'])} part(s) cannot be read; `uavsearch sweep` moves them "
            "to _damaged/ and recomputes their cells",
            err=True,
        )
        raise typer.Exit(code=EXIT_DAMAGED)


def _started_folder(folder: Path) -> bool:
    """Empty, or holding only what a sweep or train run writes before a cell is finished
    (``.sweep.lock``, ``_checkpoints``, ``_tune``, ``_damaged``, hidden files, ``algorithm=``
    folders without a part, e.g. a part being written): its cells have not finished yet."""

    def unfinished(p: Path) -> bool:
        if p.name.startswith((".", "_")):
            return True
        return p.is_dir() and p.name.startswith("algorithm=") and not any(p.glob("part-*"))

    return all(unfinished(p) for p in folder.iterdir())


def register(app: typer.Typer) -> None:
    """Add the ``train`` and ``results`` commands to the uavsearch app."""
    app.command("train")(train)
    app.command("results")(results_cmd)


# ----------------------------------------------------------------------------- helpers


def _build_config(
    *,
    algo: str,
    task: str,
    scale: str,
    seed: int,
    episodes: int | None,
    steps: int | None,
    eval_every: int | None,
    eval_episodes: int | None,
    min_env_steps: int | None,
    device: str,
    preset: str,
    pairs: int | None,
    detection_accuracy: float | None,
    jammer_power_w: float | None,
    beta: float | None,
    recipe: str | None = None,
    learner_set: list[str] | None = None,
    tuned: bool = False,
):
    """Validate every option and build the RunConfig (raises UserInputError, writes nothing)."""
    from uavsearch import train
    from uavsearch.config import SEED_MAX

    gym = task.startswith("gym:")
    if gym and episodes is not None:
        raise UserInputError("episodes", "gym tasks are budgeted in env steps; use --steps")
    if not gym and steps is not None:
        raise UserInputError("steps", "task uavsearch is budgeted in episodes; use --episodes")
    budget = steps if gym else episodes
    if budget is not None and budget < 1:
        raise UserInputError("steps" if gym else "episodes", f"must be >= 1, got {budget}")
    if min_env_steps is not None:
        if gym:
            raise UserInputError(
                "min-env-steps", "gym tasks are budgeted in env steps; use --steps"
            )
        if algo in train.BASELINES:
            raise UserInputError(
                "min-env-steps", "applies to learners only (a baseline does not train)"
            )
        if min_env_steps < 1:
            raise UserInputError("min-env-steps", f"must be >= 1, got {min_env_steps}")
    if eval_every is not None and eval_every < 1:
        raise UserInputError("eval-every", f"must be >= 1, got {eval_every}")
    if eval_episodes is not None and eval_episodes < 1:
        raise UserInputError("eval-episodes", f"must be >= 1, got {eval_episodes}")
    if not 0 <= seed <= SEED_MAX:
        raise UserInputError("seed", f"must be in 0..{SEED_MAX}, got {seed}")
    if beta is not None and algo not in train.SD3_FAMILY:
        raise UserInputError(
            "beta", f"applies to the SD3 algorithms only: {', '.join(sorted(train.SD3_FAMILY))}"
        )
    overrides: dict[str, Any] = {}
    for name, value in (
        ("pairs", pairs),
        ("detection_accuracy", detection_accuracy),
        ("jammer_power_w", jammer_power_w),
    ):
        if value is not None:
            if gym:
                raise UserInputError(name, "applies to task uavsearch only")
            overrides[name] = value
    if beta is not None:
        overrides["softmax_beta"] = beta
    if gym and preset != "paper":
        raise UserInputError("preset", "applies to task uavsearch only")
    if recipe is not None and algo in train.BASELINES:
        raise UserInputError("recipe", "applies to learners only (baselines have no recipe)")
    if tuned and (algo in train.BASELINES or gym):
        raise UserInputError("tuned", "applies to uavsearch learners only")
    settings: dict[str, Any] = {}
    if learner_set:
        if algo in train.BASELINES:
            raise UserInputError("set", "applies to learners only (baselines have no learner)")
        settings = parse_learner_settings(learner_set)
        if "softmax_beta" in settings and beta is not None:
            raise UserInputError("set", "softmax_beta is given twice (--beta and --set)")
    try:
        return train.RunConfig.from_scale(
            algo,
            scale,
            seed,
            task,
            preset=preset,
            budget=budget,
            min_env_steps=min_env_steps,
            eval_every=eval_every,
            eval_episodes=eval_episodes,
            device=device,
            recipe=recipe,
            tuned=tuned,
            **overrides,
            **settings,
        )
    except UserInputError as exc:
        name = exc.field.removeprefix("learner:").split(".")[0]  # hidden_sizes.0: the list
        if name == "buffer_size" and name not in settings and "batch_size" in settings:
            got = exc.message.partition(", got ")[2]  # the setting given of the two that clash
            item = f"batch_size={settings['batch_size']!r}"
            raise UserInputError("set", f"{item}: must be <= buffer_size, got {got}") from None
        if name in settings:  # name the --set item the value came from
            raise UserInputError("set", f"{name}={settings[name]!r}: {exc.message}") from None
        if name == "budget":  # the option it came from
            raise UserInputError("steps" if gym else "episodes", exc.message) from None
        raise


def parse_learner_settings(items: list[str]) -> dict[str, Any]:
    """``["codec=ranked", "warmup_steps=4000", "hidden_sizes=128,128"]`` -> field values:
    integers, floats, true/false and comma lists of numbers are converted, anything else stays
    a string; LearnerConfig validates the values (UserInputError "learner:<field>")."""
    from uavsearch.learner_config import LearnerConfig

    out: dict[str, Any] = {}
    for item in items:
        name, sep, text = item.partition("=")
        name = name.strip().replace("-", "_")
        if not sep or not name:
            raise UserInputError("set", f"expected FIELD=VALUE, got {item!r}")
        if name not in LearnerConfig.model_fields:
            hint = did_you_mean(name, LearnerConfig.model_fields)
            allowed = ", ".join(LearnerConfig.model_fields)
            raise UserInputError("set", f"unknown learner field {name!r}; {hint}allowed: {allowed}")
        if not text.strip():
            raise UserInputError("set", f"{name}: no value after '=' in {item!r}")
        if name in out:
            raise UserInputError("set", f"{name} is given twice")
        value = _setting_value(text.strip())
        annotation = LearnerConfig.model_fields[name].annotation
        if isinstance(value, bool) and annotation is not bool:
            value = text.strip()  # true/false for a number: LearnerConfig refuses the text
        if get_origin(annotation) is tuple and not isinstance(value, tuple):
            value = (value,)  # hidden_sizes=64: one layer
        out[name] = value
    return out


def _setting_value(text: str) -> Any:
    if text.lower() in ("true", "false"):
        return text.lower() == "true"
    if len(text) >= 2 and (text[0], text[-1]) in (("[", "]"), ("(", ")")):
        text = text[1:-1].strip()  # hidden_sizes=[64,64] or (64, 64) as 64,64
    parts = [p.strip() for p in text.split(",")]
    values: list[Any] = []
    for part in parts:
        for kind in (int, float):
            try:
                values.append(kind(part))
                break
            except ValueError:
                continue
        else:
            if len(parts) > 1:
                return text  # not a list of numbers: let LearnerConfig judge the string
            values.append(part)
    return tuple(values) if len(parts) > 1 else values[0]


class _ProgressBar:
    """Progress on stderr fed by ``train.Progress`` callbacks.

    On a terminal: a rich progress bar. Elsewhere (a log file, a pipe, CI): one plain line at
    the start, at every tenth of the budget and at the end, never bar fragments.
    """

    #: plain mode: lines at every 1/PLAIN_LINES of the budget
    PLAIN_LINES = 10

    def __init__(self, enabled: bool, terminal: bool | None = None) -> None:
        self.enabled = enabled
        self._terminal = terminal
        self._progress: Any = None
        self._tasks: dict[int, Any] = {}
        self._plain = False
        self._last_tenth: dict[int, int] = {}

    def __enter__(self) -> _ProgressBar:
        if self.enabled:
            from rich.console import Console

            console = Console(stderr=True)
            terminal = console.is_terminal if self._terminal is None else self._terminal
            if not terminal:
                self._plain = True
                return self
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )

            self._progress = Progress(
                TextColumn("[bold]{task.description}"),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn("{task.fields[unit]}"),
                TextColumn("{task.fields[metrics]}"),
                TimeElapsedColumn(),
                TimeRemainingColumn(),
                console=console,
                transient=False,
            )
            self._progress.__enter__()
        return self

    def __exit__(self, *exc: object) -> None:
        if self._progress is not None:
            self._progress.__exit__(*exc)

    def update(self, p: Any) -> None:
        if self._plain:
            self._plain_line(p)
            return
        if self._progress is None:
            return
        if p.seed not in self._tasks:
            self._tasks[p.seed] = self._progress.add_task(
                f"{p.algorithm} seed {p.seed}", total=p.total, unit=p.unit, metrics=""
            )
        metrics = "  ".join(_progress_parts(p))
        # a min_env_steps floor moves the total past the episode budget, one episode at a time
        self._progress.update(self._tasks[p.seed], completed=p.done, total=p.total, metrics=metrics)

    def _plain_line(self, p: Any) -> None:
        tenth = self.PLAIN_LINES * p.done // max(p.total, 1)
        if tenth == self._last_tenth.get(p.seed):
            return
        self._last_tenth[p.seed] = tenth
        typer.echo(
            f"{p.algorithm} seed {p.seed}: {p.done}/{p.total} {p.unit}, "
            + ", ".join(_progress_parts(p)),
            err=True,
        )


def _progress_parts(p: Any) -> list[str]:
    """'train u 0.812', 'eval u 0.774', '312 steps/s'; a baseline (which never trains, nor
    steps a training env) shows its evaluation only."""
    from uavsearch.train import BASELINES

    short = "u" if p.metric == "avg_uncertainty" else "return"
    evaluation = f"eval {short} {_fmt(p.last_eval)}"
    if p.algorithm in BASELINES:
        return [evaluation]
    return [f"train {short} {_fmt(p.last_train)}", evaluation, f"{p.steps_per_s:.0f} steps/s"]


def _strict_json(obj: Any) -> Any:
    """NaN/inf -> None (strict JSON), tuples -> lists."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k): _strict_json(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_strict_json(v) for v in obj]
    return obj


def _fmt(x: float) -> str:
    return "-" if math.isnan(x) else f"{x:.3f}" if abs(x) < 10 else f"{x:.1f}"


def _run_summary(result: Any, part: Path) -> str:
    cfg = result.config
    metric = "episode_return" if cfg.is_gym else "avg_uncertainty"
    rows = result.episodes
    final_done = max(r["train_episodes_done"] for r in rows)
    final = [
        r[metric] for r in rows if r["phase"] == "eval" and r["train_episodes_done"] == final_done
    ]
    if cfg.is_gym:  # gym evaluations are keyed by env steps
        last_steps = max(r["env_steps"] for r in rows if r["phase"] == "eval")
        final = [r[metric] for r in rows if r["phase"] == "eval" and r["env_steps"] == last_steps]
    n_train = sum(r["phase"] == "train" for r in rows)
    n_eval = sum(r["phase"] == "eval" for r in rows)
    mean = sum(final) / len(final)
    resumed = (
        "" if result.resumed_from is None else f" (resumed after {result.resumed_from} episodes)"
    )
    return "\n".join(
        [
            f"cell {cfg.cell_id()}: {n_train} train + {n_eval} eval episodes in "
            f"{result.wall_s:.1f} s{resumed}",
            f"final evaluation ({len(final)} episode{'' if len(final) == 1 else 's'}): "
            f"mean {metric} {mean:.4g}",
            f"written: {part}",
        ]
    )
