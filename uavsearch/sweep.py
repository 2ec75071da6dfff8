"""Sweep orchestration: cells -> Ray Tune trials (or a plain loop) -> Parquet parts.

The only module that imports Ray, and only when the ray backend runs (``import ray`` is slow
and the serial backend does not need it). The Parquet dataset is the ledger: a cell is done when
``results.finished_cells`` lists it, so a re-launch after Ctrl-C, a SIGKILLed driver or a crashed
machine runs only what is missing. Tune's own state under ``<results>/_tune/<launch>/`` is for
scheduling only and is never restored (removed once a launch ends with every cell in). A
partly-done cell resumes from its checkpoint in ``<results>/_checkpoints/<cell_id>/``
(``train.run`` resumes from a checkpoint dir that holds one); a checkpoint written on another
device than the launch trains on waits in ``<results>/_checkpoints_<device>/<cell_id>/``
(:func:`_match_checkpoints_to_device`).

One trial = one stack (the seeds of one cell, :func:`group_stacks`; on CPUs the costliest
stacks are split first to fill the cluster's trial slots, :func:`fill_workers`): the
trainable sets torch's
thread count to the trial's CPUs, calls ``train.run_stack`` with the checkpoint dir and a progress
callback that calls ``tune.report`` with a few scalars every ``REPORT_EVERY`` episodes, writes
each seed's cell with ``results.write_cell`` as it finishes and removes its checkpoint dir. A
trial that raises is retried ``max_failures`` times (resuming from the checkpoints), then split
into single seeds once, then recorded with ``results.record_failure``; the sweep goes on. A
seed that diverges leaves its stack and the others are written as they finish
(``train.run_stack``), so only diverged seeds are left to fail; the serial backend records a
``DivergenceError`` at once (deterministic: a retry would diverge again), and so does a Ray
trial (it reports the error under ``DIVERGED_KEY`` and ends instead of raising into Tune's
retries).
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import logging
import math
import os
import shutil
import socket
import sys
import time
import traceback
import uuid
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from uavsearch import cost, results, train

try:
    import fcntl
except ImportError:  # not POSIX: sweeps of one results folder are not locked
    fcntl = None  # type: ignore[assignment]
from uavsearch.atomic import deferred_interrupts
from uavsearch.errors import DivergenceError, UserInputError
from uavsearch.runtime import keep_freed_memory
from uavsearch.spec import SweepSpec, load_spec
from uavsearch.train import SD3_FAMILY, RunConfig

BACKENDS = ("ray", "serial")
#: Where a sweep's stacks train (cuda: one GPU per trial, declared to Tune).
SWEEP_DEVICES = ("cpu", "cuda")
#: What ``device`` accepts: the devices above, or "auto" (:func:`resolve_device`).
DEVICE_CHOICES = (*SWEEP_DEVICES, "auto")
#: Seconds to wait for a TCP answer from ``--address`` before giving up with one line.
CONNECT_TIMEOUT_S = 5.0
#: Trials per ``Tuner.fit``: a sweep of many cells runs as several Tune experiments, so Tune's
#: per-launch state (and the time it takes to save it on Ctrl-C) stays small.
TRIALS_PER_TUNER = 500
#: Training episodes between two ``tune.report`` calls (few scalars, not every episode: Tune's
#: event loop backlogs on frequent reports, framework_anchors §b pitfall 5).
REPORT_EVERY = 5
#: Environment for a quiet Tune: no CSV/JSON/TensorBoard logger per trial (we write Parquet).
_TUNE_ENV = {
    "TUNE_DISABLE_AUTO_CALLBACK_LOGGERS": "1",
    "RAY_AIR_NEW_OUTPUT": "0",
    "RAY_CHDIR_TO_TRIAL_DIR": "0",
    "TUNE_WARN_EXCESSIVE_EXPERIMENT_CHECKPOINT_SYNC_THRESHOLD_S": "1000",
    # the first Ctrl-C raises KeyboardInterrupt at once (Tune's own handler would first save
    # its whole experiment state: 8 minutes for 91k trials); the Parquet ledger and the cell
    # checkpoints are what a re-run resumes from
    "TUNE_DISABLE_SIGINT_HANDLER": "1",
}
#: Reuse trial actors (worker processes) across cells: saves a process start and the torch
#: import per trial (benchmarks/results/ray.md); each cell still builds its env and learner
#: from its own seed (the Ray == serial rows test would catch state leaking between cells).
REUSE_ACTORS = True
_PACKAGE_ROOT = str(Path(__file__).resolve().parent.parent)
_AUTH_LOGGER = "ray._private.authentication.authentication_token_setup"


@dataclass
class SweepSummary:
    """What one launch did. ``ok`` is True when every requested cell is finished."""

    results_dir: Path
    backend: str
    requested: int
    skipped: int
    finished: list[str] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)
    incomplete: list[str] = field(default_factory=list)
    cell_wall_s: dict[str, float] = field(default_factory=dict)
    wall_s: float = 0.0
    launch: str = ""
    #: cells whose parts did not read back complete (cell id -> why), moved to damaged_dir
    damaged: dict[str, str] = field(default_factory=dict)
    damaged_dir: Path | None = None
    #: cells whose checkpoint was swapped for the launch's device (cell id -> what happened)
    checkpoints_moved: dict[str, str] = field(default_factory=dict)
    interrupted: bool = False
    #: where the stacks trained ("cpu" or "cuda"; "auto" resolved)
    device: str = "cpu"

    @property
    def ok(self) -> bool:
        """Every requested cell has its Parquet part."""
        return not self.failed and not self.incomplete and not self.interrupted

    def format(self) -> str:
        """A few lines for the terminal."""
        lines = [
            f"sweep {self.launch or '(nothing to run)'} [{self.backend}, {self.device}] -> "
            f"{self.results_dir}",
            f"cells: {self.requested} requested, {self.skipped} already finished, "
            f"{len(self.finished)} finished now, {len(self.failed)} failed, "
            f"{len(self.incomplete)} unfinished; {self.wall_s:.1f} s",
        ]
        if self.damaged:
            lines.append(
                f"  {len(self.damaged)} damaged parts (not readable in full, or not matching "
                f"their cell) moved to {self.damaged_dir} and recomputed:"
            )
            damaged = {cell_id: _last_line(why) for cell_id, why in self.damaged.items()}
            lines += _first_ten(damaged, f" ({self.damaged_dir}/reasons.json)")
        if self.checkpoints_moved:
            lines.append(
                f"  {len(self.checkpoints_moved)} partly-done cells had a checkpoint of another "
                "device (a checkpoint resumes only on the device it was written on) or one that "
                "does not read back:"
            )
            lines += _first_ten(self.checkpoints_moved)
        for cell_id, error in sorted(self.failed.items()):
            lines.append(f"  failed {cell_id}: {_last_line(error)}")
        if self.failed:
            lines.append(f"  (full errors in {self.results_dir / '_failed'}/<cell_id>.json)")
        if self.interrupted:
            lines.append(
                "  interrupted: re-run the same command to resume (finished cells are kept, "
                "partly-done cells go on from their checkpoints)"
            )
        elif self.incomplete:
            lines.append("  re-run the same command to resume the unfinished cells")
        return "\n".join(lines)


class SweepInterrupted(KeyboardInterrupt):
    """Ctrl-C during :func:`run_cells`; ``summary`` says what was finished before it."""

    def __init__(self, summary: SweepSummary) -> None:
        super().__init__("sweep interrupted")
        self.summary = summary


def run_sweep(
    spec: SweepSpec | str | os.PathLike[str],
    scale: str,
    results_dir: str | os.PathLike[str],
    **options: Any,
) -> SweepSummary:
    """Run every cell of ``spec`` (a loaded spec or its file) at ``scale`` (see
    :func:`run_cells` for the options)."""
    if not isinstance(spec, SweepSpec):
        spec = load_spec(Path(spec))
    return run_cells(spec.cells(scale), results_dir, **options)


def run_cells(
    cells: Sequence[RunConfig],
    results_dir: str | os.PathLike[str],
    *,
    address: str | None = None,
    max_concurrent: int | None = None,
    cpus_per_trial: int = 1,
    max_failures: int = 1,
    backend: str = "ray",
    progress: bool = True,
    connect_timeout_s: float = CONNECT_TIMEOUT_S,
    device: str = "cpu",
    labels: Mapping[str, str] | None = None,
) -> SweepSummary:
    """Run the cells not yet in ``results_dir``; returns what happened.

    Cells that differ only in their seed train together as one stack (``train.run_stack``):
    one trial per stack (on CPUs the costliest stacks are split into stacks of consecutive
    seeds first, to fill the cluster's trial slots and shorten the sweep, :func:`fill_workers`),
    with
    ``cpus_per_trial`` CPUs and, for ``device="cuda"``, one GPU declared to Tune
    (``device="auto"``: :func:`resolve_device`); each seed's
    parts are written as it finishes. ``backend="ray"`` runs the trials on the cluster at
    ``address`` if given
    (``"auto"`` or ``host:port``; else ``RAY_ADDRESS`` if set), else on an embedded local Ray
    with every core (a Ray already initialised in this process is reused and left running).
    ``backend="serial"`` runs the same cells in this process, one after another.

    Options, the results folder (writable) and the cluster address (answers within
    ``connect_timeout_s``) are checked before anything is written. A cell is finished when its
    parts read back complete (:func:`results.scan`); parts that do not are moved to
    ``<results>/_damaged/<stamp>/`` (never deleted) and their cells run again. Ctrl-C raises
    :class:`SweepInterrupted` (a KeyboardInterrupt) carrying the summary so far. ``labels``
    (cell id -> text, e.g. an ablation's variant) are appended to the cells' progress lines.
    """
    check_options(
        backend,
        max_concurrent,
        cpus_per_trial,
        max_failures,
        address,
        device=device,
        connect_timeout_s=connect_timeout_s,
    )
    device = resolve_device(device, backend, address)
    t0 = time.perf_counter()
    root = Path(results_dir).expanduser().resolve()
    results.check_results_dir(root, "results")
    if backend == "ray":
        joined = address or os.environ.get("RAY_ADDRESS") or None
        if joined is not None:
            check_address(joined, connect_timeout_s)
    unique: dict[str, RunConfig] = {}
    for cfg in cells:
        unique.setdefault(cfg.cell_id(), cfg)
    done_before = results.scan(root, unique).finished if root.is_dir() else set()
    pending = [cfg for cid, cfg in unique.items() if cid not in done_before]
    _remove_stale_checkpoints(root, unique.keys() & done_before)
    summary = SweepSummary(
        results_dir=root,
        backend=backend,
        requested=len(unique),
        skipped=len(unique) - len(pending),
        device=device,
    )
    if pending:
        with exclusive(root):
            # another launch may have just finished some; damaged parts move aside under the lock
            scan = results.scan(root, unique)
            if scan.damaged:
                summary.damaged = dict(scan.damaged)
                summary.damaged_dir = results.move_damaged(root, scan.damaged)
            pending = [cfg for cid, cfg in unique.items() if cid not in scan.finished]
            summary.skipped = len(unique) - len(pending)
            summary.checkpoints_moved = _match_checkpoints_to_device(root, pending, device)
            if pending:
                summary.launch = _launch_name()
                tracker = _Progress(len(pending), enabled=progress, labels=labels)
                try:
                    if backend == "serial":
                        _run_serial(
                            pending, root, tracker, summary, cpus_per_trial, max_failures, device
                        )
                    else:
                        _run_ray(
                            pending,
                            root,
                            tracker,
                            summary,
                            address=address,
                            max_concurrent=max_concurrent,
                            cpus=cpus_per_trial,
                            max_failures=max_failures,
                            device=device,
                        )
                except KeyboardInterrupt:
                    summary.interrupted = True
                    _settle(pending, root, summary, record_failures=backend == "ray")
        for folder in _checkpoint_folders(root):
            with contextlib.suppress(OSError):  # only if empty: partly-done cells keep theirs
                folder.rmdir()
    summary.wall_s = time.perf_counter() - t0
    if summary.interrupted:
        raise SweepInterrupted(summary)
    return summary


def _settle(
    pending: Sequence[RunConfig], root: Path, summary: SweepSummary, record_failures: bool
) -> None:
    """Fill ``summary.finished`` / ``incomplete`` from the Parquet ledger (after Tune, or after
    an interrupt); ``record_failures``: write the failures Tune reported to ``_failed/``."""
    finished_now = results.scan(root, [cfg.cell_id() for cfg in pending]).finished
    listed = set(summary.finished)
    for cfg in pending:
        cell_id = cfg.cell_id()
        if cell_id in finished_now:
            if cell_id not in listed:
                summary.finished.append(cell_id)
            summary.failed.pop(cell_id, None)
        elif cell_id in summary.failed:
            if record_failures:
                error = summary.failed[cell_id]
                results.record_failure(root, cell_id, cfg.model_dump_json(), error)
        elif cell_id not in summary.incomplete:
            summary.incomplete.append(cell_id)


# ----------------------------------------------------------------------------- dry run


def stack_key(cfg: RunConfig) -> str:
    """Cells with the same key differ only in their seed: they train as one stack."""
    key = getattr(cfg, "stack_key", None)
    if callable(key):
        return str(key())
    return cfg.model_copy(update={"seed": 0}).cell_id()


def group_stacks(cells: Sequence[RunConfig]) -> list[list[RunConfig]]:
    """Cells grouped by :func:`stack_key`, seeds ascending, groups in first-seen order; a group
    of more than ``train.MAX_STACK_SEEDS`` seeds is cut as :func:`even_stacks` says (a seed's
    rows do not depend on its stack)."""
    groups: dict[str, list[RunConfig]] = {}
    for cfg in cells:
        groups.setdefault(stack_key(cfg), []).append(cfg)
    stacks = []
    for group in groups.values():
        group.sort(key=lambda c: c.seed)
        parts, q, r = even_stacks(len(group))
        start = 0
        for i in range(parts):
            size = q + (i < r)
            stacks.append(group[start : start + size])
            start += size
    return stacks


def even_stacks(seeds: int) -> tuple[int, int, int]:
    """How a cell's ``seeds`` are cut into stacks of consecutive seeds, at most
    ``train.MAX_STACK_SEEDS`` each: (stacks, q, r), the first r of q + 1 seeds, the rest of q
    (counted, not listed: a dry run may cost a seed count far too large to build)."""
    parts = math.ceil(seeds / train.MAX_STACK_SEEDS)
    q, r = divmod(seeds, parts)
    return parts, q, r


def fill_workers(
    stacks: Sequence[Sequence[RunConfig]],
    workers: int,
    seconds: Callable[[Sequence[RunConfig]], float | None] | None = None,
) -> list[list[RunConfig]]:
    """The stacks split so that ``workers`` trials run at once and no single stack holds the
    sweep back (CPU sweeps); each split halves a stack into two of consecutive seeds, in place.

    1. While there are fewer stacks than workers, the costliest stack is split (by ``seconds``,
       a stack's estimated wall time, ``cost.stack_seconds``; unknown costs: the learner stack
       with the most seeds, baselines last).
    2. With all costs known, every stack tied for the longest is then split at once while that
       lowers the estimated wall time ``max(sum of stack times / workers, longest stack)``
       (halves lose some of the stacking gain, so this stops where the share, not the longest,
       binds; splitting one of two tied stacks alone could never lower the longest).

    A stack per core trains its seeds faster than one stack beside idle cores, and faster than
    one stack given the cores as threads: 10 MA-SD3 seeds on this 2-core machine took 99 s as one
    one-thread stack, 86 s with two threads, 69 s as two 5-seed stacks side by side
    (``benchmarks/results/train_stacked_threads1-1+2_split2_v3_tuned.md``). A seed's rows do not
    depend on its stack (DESIGN.md decision 9), so the split changes no result."""
    out = [list(s) for s in stacks]
    if workers < 1:
        return out
    costs = [seconds(s) for s in out] if seconds is not None else []
    if seconds is None or any(c is None for c in costs):
        return _fill_by_seeds(out, workers)
    return _split_by_cost(out, [c for c in costs if c is not None], workers, seconds)


def _halves(stack: list[RunConfig]) -> list[list[RunConfig]]:
    half = (len(stack) + 1) // 2
    return [stack[:half], stack[half:]]


def _fill_by_seeds(out: list[list[RunConfig]], workers: int) -> list[list[RunConfig]]:
    """Costs unknown: halve the learner stack with the most seeds (baselines last) until the
    stacks fill the workers."""
    while len(out) < workers:
        splittable = [i for i, s in enumerate(out) if len(s) > 1]
        if not splittable:
            break
        i = max(splittable, key=lambda j: (not out[j][0].is_baseline, len(out[j])))
        out[i : i + 1] = _halves(out[i])
    return out


def _split_by_cost(
    out: list[list[RunConfig]],
    costs: list[float],
    workers: int,
    seconds: Callable[[Sequence[RunConfig]], float | None],
) -> list[list[RunConfig]]:
    """:func:`fill_workers` with every stack's cost known (``costs[i]`` of ``out[i]``)."""

    def wall(times: list[float]) -> float:
        return max(sum(times) / workers, max(times))

    while True:
        splittable = [i for i, s in enumerate(out) if len(s) > 1]
        if not splittable:
            return out
        if len(out) < workers:  # fill the workers: the costliest first
            targets = {max(splittable, key=costs.__getitem__)}
        else:  # every stack tied for the longest, or none can shorten the sweep
            top = max(costs)
            targets = {i for i, c in enumerate(costs) if c >= top * (1 - 1e-9)}
            if not targets <= set(splittable):
                return out
        new_out: list[list[RunConfig]] = []
        after: list[float] = []
        for i, (stack, c) in enumerate(zip(out, costs, strict=True)):
            parts = _halves(stack) if i in targets else [stack]
            their = [seconds(p) for p in parts] if i in targets else [c]
            if any(t is None for t in their):  # a half's cost is unknown: by seeds only
                return _fill_by_seeds(out, workers)
            new_out += parts
            after += [t for t in their if t is not None]
        if len(out) >= workers and wall(after) >= wall(costs):
            return out
        out, costs = new_out, after


#: grid points a dry run above ``--max-cells`` costs (evenly strided), standing for the rest
DRY_RUN_POINTS = 64


def dry_run_text(
    spec: SweepSpec,
    scale: str,
    results_dir: str | os.PathLike[str],
    max_cells: int | None,
    nodes: int,
    split: bool = True,
    *,
    cpus_per_trial: int = 1,
    max_concurrent: int | None = None,
    serial: bool = False,
) -> str:
    """What ``sweep --dry-run`` prints: cells (finished / damaged / to run), stacks and the
    estimated wall time (:mod:`uavsearch.cost`). Reads the results folder, writes nothing. A
    spec above ``max_cells`` is counted and estimated from its axes without building it.
    ``split``: the run would split too few stacks to fill the cores (a Ray sweep on CPUs);
    ``cpus_per_trial``, ``max_concurrent`` and ``serial`` (the serial backend) as the run's
    options: they set how many trials run at once (:func:`cost.cost_lines`)."""
    count = spec.cell_count(scale)
    cores = cost.available_cores()
    lines = []
    if max_cells is not None and count > max_cells:
        lines.append(
            f"cells: {count:,}, above the limit of {max_cells:,} (a run needs --max-cells "
            f"{count}); none built, results folder not read"
        )
        seeds = spec.seed_count(scale)
        points = spec.point_count(scale)
        stride = math.ceil(points / min(points, DRY_RUN_POINTS))
        chosen = [pt for i, pt in enumerate(spec.iter_points(scale)) if i % stride == 0]
        # each chosen point stands for its share of the grid (the shares sum to its size): a
        # cell's cost depends on its scenario (at paper scale most never end their warm-up)
        share = [points // len(chosen) + (i < points % len(chosen)) for i in range(len(chosen))]
        # a huge seed count: its seeds as the run's `parts` stacks of q + 1 (r of them) and q
        # seeds, each costed from the first seeds (the counts add up to the seeds exactly)
        parts, q, r = even_stacks(seeds)
        sizes = [(None, 1)] if parts == 1 else [(q + 1, r), (q, parts - r)]
        stacks, multiplicity = [], []
        for algorithm in spec.algorithms_for(scale):
            for point, copies in zip(chosen, share, strict=True):
                for size, times in sizes:
                    if times:
                        first = None if size is None else spec.seeds_for(scale, size)
                        stacks.append(spec.cells_at(scale, algorithm, point, first))
                        multiplicity.append(copies * times)
        n_stacks = len(spec.algorithms_for(scale)) * points
        size_text = f"{q:,}" if r == 0 else f"{q:,}-{q + 1:,}"
        of_seeds = "" if parts == 1 else f", each as {parts:,} stacks of {size_text} seeds"
        lines.append(
            f"stacks: {n_stacks:,} of {seeds:,} seeds (costed from {len(chosen):,} of the "
            f"{points:,} grid points, evenly spaced{of_seeds})"
        )
        lines += cost.cost_lines(
            stacks,
            cores=cores,
            nodes=nodes,
            multiplicity=multiplicity,
            cpus_per_trial=cpus_per_trial,
            max_concurrent=max_concurrent,
            serial=serial,
        )
        return "\n".join(lines)
    cells = spec.cells(scale, max_cells=None)
    lines += cells_dry_run_lines(
        cells,
        results_dir,
        cores,
        nodes,
        split=split,
        cpus_per_trial=cpus_per_trial,
        max_concurrent=max_concurrent,
        serial=serial,
    )
    return "\n".join(lines)


def cells_dry_run_lines(
    cells: Sequence[RunConfig],
    results_dir: str | os.PathLike[str],
    cores: int,
    nodes: int,
    *,
    split: bool = True,
    cpus_per_trial: int = 1,
    max_concurrent: int | None = None,
    serial: bool = False,
) -> list[str]:
    """The dry run of a list of cells (one spec's, or ``reproduce``'s union of specs): finished /
    damaged / to run in ``results_dir``, the stacks to run and their estimated wall time
    (``split``: as a Ray sweep on CPUs forms its trials, :func:`fill_workers`; the other
    options as in :func:`dry_run_text`)."""
    lines = []
    root = Path(results_dir).expanduser()
    scan = results.scan(root, [c.cell_id() for c in cells]) if root.is_dir() else results.Scan()
    pending = [c for c in cells if c.cell_id() not in scan.finished]
    stacks = group_stacks(pending)
    lines.append(
        f"cells: {len(cells):,} ({len(scan.finished):,} finished, {len(scan.damaged):,} damaged "
        f"and to be recomputed, {len(pending):,} to run) in {root}"
    )
    sizes = sorted({len(s) for s in stacks})
    size_text = "-".join(str(n) for n in (sizes[0], sizes[-1]) if sizes) if sizes else "0"
    if len(sizes) == 1:
        size_text = str(sizes[0])
    if stacks:
        seeds = "seed" if size_text == "1" else "seeds"
        lines.append(f"stacks: {len(stacks):,} to run, {size_text} {seeds} each")
        trials = len(stacks)
        workers = cost.concurrent_trials(cores, cpus_per_trial, max_concurrent)
        if split and not serial:
            trials = len(fill_workers(stacks, workers, cost.stack_seconds))
        if trials > len(stacks):
            cpus = f"{cpus_per_trial} CPU" + ("s" if cpus_per_trial > 1 else "")
            at_once = cost.limited_text(cores, cpus_per_trial, workers)
            lines[-1] += (
                f" (split into {trials} trials on this machine's {cores} cores, {cpus} each"
                f"{at_once})"
            )
    else:
        lines.append("stacks: none to run")
    for cell_id, why in sorted(scan.damaged.items())[:5]:
        lines.append(f"  damaged {cell_id}: {_last_line(why)}")
    if stacks:
        lines += cost.cost_lines(
            stacks,
            cores=cores,
            nodes=nodes,
            split=split and not serial,
            cpus_per_trial=cpus_per_trial,
            max_concurrent=max_concurrent,
            serial=serial,
        )
    return lines


# ----------------------------------------------------------------------------- one stack


def run_one_stack(
    cell_jsons: Sequence[str],
    results_dir: str,
    cpus: int,
    report: Callable[[dict[str, Any]], None] | None = None,
    cell_meta: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Train and write the seeds of one stack (the body of a trial, both backends).

    ``cell_jsons``: RunConfigs with one stack key. Seeds already finished in the ledger are
    left out (a retried trial goes on with the rest), the others train together in
    ``train.run_stack`` from their checkpoints ``<results>/_checkpoints/<cell_id>/``; each
    seed's parts are written the moment it finishes (``on_seed_done``) and its checkpoint is
    removed. ``results_dir`` must be absolute (a Tune trial may run elsewhere). Returns a few
    scalars, ``cell_wall_s`` per cell written.
    """
    threads = _limit_torch_threads(cpus)
    root = Path(results_dir)
    cfgs = [RunConfig.model_validate_json(text) for text in cell_jsons]
    done = results.scan(root, [c.cell_id() for c in cfgs]).finished
    cfgs = [c for c in cfgs if c.cell_id() not in done]
    t0 = time.perf_counter()
    walls: dict[str, float] = {}
    meta = {
        **(cell_meta or {}),
        "torch_threads": threads,
        "stack_seeds": [c.seed for c in cfgs],
        # results depend on the device type (its random generators): recorded with each part
        "device": "cuda"
        if cfgs and cfgs[0].device == "cuda" and not cfgs[0].is_baseline
        else "cpu",
    }
    if meta["device"] == "cuda":  # CUDA random streams can depend on the GPU model too
        meta["gpu"] = torch.cuda.get_device_name()

    def write(result: train.RunResult) -> None:
        cell_id = result.config.cell_id()
        results.write_cell(root, result, {**meta, "resumed_from": result.resumed_from})
        for folder in _checkpoint_folders(root):
            shutil.rmtree(folder / cell_id, ignore_errors=True)
        walls[cell_id] = time.perf_counter() - t0
        if report is not None:
            report({"cell_done": cell_id, "cell_wall_s": walls[cell_id]})

    if cfgs:
        callback = _progress_callback(report) if report is not None else None
        train.run_stack(
            cfgs, checkpoint_dir=root / "_checkpoints", progress=callback, on_seed_done=write
        )
    return {
        "cells": list(walls),
        "cell_wall_s": walls,
        "stack_wall_s": time.perf_counter() - t0,
        "torch_threads": threads,
    }


def run_one_cell(
    cell_json: str,
    results_dir: str,
    cpus: int,
    report: Callable[[dict[str, Any]], None] | None = None,
    cell_meta: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """One cell as a stack of one seed (see :func:`run_one_stack`)."""
    out = run_one_stack([cell_json], results_dir, cpus, report, cell_meta)
    cell_id = RunConfig.model_validate_json(cell_json).cell_id()
    return {"cell_id": cell_id, "cell_wall_s": out["cell_wall_s"].get(cell_id, 0.0), **out}


def _limit_torch_threads(cpus: int) -> int:
    """torch intra-op threads = the trial's CPUs, inter-op 1 (framework_anchors §b pitfall 4);
    freed tensor memory stays in the process (``runtime.keep_freed_memory``)."""
    keep_freed_memory()
    torch.set_num_threads(cpus)
    with contextlib.suppress(RuntimeError):  # only settable before the first parallel op
        torch.set_num_interop_threads(1)
    return torch.get_num_threads()


def _progress_callback(report: Callable[[dict[str, Any]], None]) -> Callable[[Any], None]:
    """Adapt ``train.run``'s per-episode :class:`train.Progress` to a report every few episodes."""

    def callback(p: Any) -> None:
        if p.done % REPORT_EVERY and p.done < p.total:
            return
        report(
            {
                f"{p.unit}_done": p.done,  # never the key "done": Tune ends a trial on it
                f"{p.unit}_total": p.total,
                "env_steps": p.env_steps,
                f"train_{p.metric}": p.last_train,
                f"eval_{p.metric}": p.last_eval,
            }
        )

    return callback


#: A trial's result key holding the traceback of a DivergenceError (the trial then ends).
DIVERGED_KEY = "diverged"


def _tune_trainable(config: dict[str, Any], jobs: dict[str, list[str]], settings: dict[str, Any]):
    """The Tune function trainable: one stack. The trial's config holds only the stack's id
    (Tune keeps every trial's config in its experiment state); the cell JSONs and the shared
    settings come once per experiment through ``tune.with_parameters``."""
    import ray
    from ray import tune

    node = ray.get_runtime_context().get_node_id()
    try:
        out = run_one_stack(
            jobs[config["stack"]],
            settings["results_dir"],
            int(settings["cpus"]),
            report=tune.report,
            # the node id means nothing once the cluster is gone: the host name does
            cell_meta={
                "launch": settings["launch"],
                "ray_node_id": node,
                "host": socket.gethostname(),
            },
        )
    except DivergenceError:
        # deterministic: a retry by Tune would diverge again. The other seeds are written;
        # the driver records the diverged ones as failed (the callback's on_trial_result)
        tune.report({DIVERGED_KEY: traceback.format_exc()})
        return
    tune.report({"stack_wall_s": out["stack_wall_s"], "cells_written": len(out["cells"])})


# ----------------------------------------------------------------------------- backends


def _jobs(pending: Sequence[RunConfig], device: str) -> list[list[RunConfig]]:
    """The stacks to train: pending cells grouped by stack key, on ``device``."""
    cells = [c if c.device == device else c.model_copy(update={"device": device}) for c in pending]
    return group_stacks(cells)


def _run_serial(
    pending: list[RunConfig],
    root: Path,
    tracker: _Progress,
    summary: SweepSummary,
    cpus: int,
    max_failures: int,
    device: str = "cpu",
) -> None:
    """The same stacks in this process: retries resume from the seeds' checkpoints; a stack
    that still fails is split into single seeds, so one bad seed fails only its own cell."""
    saved_threads = torch.get_num_threads()
    try:
        queue = [(job, True) for job in _jobs(pending, device)]
        while queue:
            job, may_split = queue.pop(0)
            for cfg in job:
                tracker.started(cfg)
            jsons = [c.model_dump_json() for c in job]
            written = _written_reporter(job, summary, tracker)
            error, diverged = "", False
            for attempt in range(max_failures + 1):
                try:
                    out = run_one_stack(
                        jsons, str(root), cpus, written, cell_meta={"launch": summary.launch}
                    )
                except DivergenceError:  # deterministic: a retry would diverge again
                    error, diverged = traceback.format_exc(), True
                except Exception:  # noqa: BLE001 - any trial error is recorded, the sweep goes on
                    error = traceback.format_exc()
                    if attempt < max_failures:
                        for cfg in _unfinished(root, job, summary, tracker):
                            tracker.retrying(cfg, error)
                        continue
                else:
                    error = ""
                    for cfg in job:  # cells the ledger held already (another launch wrote them)
                        cell_id = cfg.cell_id()
                        wall = out["cell_wall_s"].get(cell_id, 0.0)
                        written({"cell_done": cell_id, "cell_wall_s": wall})
                break
            if not error:
                continue
            left = _unfinished(root, job, summary, tracker)
            if may_split and len(left) > 1 and not diverged:  # diverged: only those seeds are left
                queue[:0] = [([cfg], False) for cfg in left]
                continue
            for cfg in left:
                results.record_failure(root, cfg.cell_id(), cfg.model_dump_json(), error)
                summary.failed[cfg.cell_id()] = error
                tracker.failed(cfg, error)
    finally:
        torch.set_num_threads(saved_threads)


def _written_reporter(
    job: Sequence[RunConfig], summary: SweepSummary, tracker: _Progress
) -> Callable[[dict[str, Any]], None]:
    """A serial stack's ``report``: each cell is done, with its wall time, the moment its part
    is written (as a Tune trial reports it), so the stack-mates of a seed that fails later are
    not left without one. Progress reports are ignored."""
    by_id = {cfg.cell_id(): cfg for cfg in job}

    def report(result: dict[str, Any]) -> None:
        cell_id = result.get("cell_done")
        if cell_id in by_id and cell_id not in summary.finished:
            wall = float(result["cell_wall_s"])
            summary.finished.append(cell_id)
            summary.cell_wall_s[cell_id] = wall
            tracker.finished(by_id[cell_id], wall)

    return report


def _unfinished(
    root: Path, job: Sequence[RunConfig], summary: SweepSummary, tracker: _Progress
) -> list[RunConfig]:
    """The cells of a failed stack that have no part yet (the others count as finished)."""
    done = results.scan(root, [c.cell_id() for c in job]).finished
    for cfg in job:
        if cfg.cell_id() in done and cfg.cell_id() not in summary.finished:
            summary.finished.append(cfg.cell_id())
            tracker.finished(cfg, math.nan)
    return [cfg for cfg in job if cfg.cell_id() not in done]


#: Set to 1 to keep Ray Tune's state (``<results>/_tune/``) after a launch that finished every
#: cell (to look at Tune's own files); by default it is removed then.
KEEP_TUNE_STATE_ENV = "UAVSEARCH_KEEP_TUNE_STATE"


def _run_ray(
    pending: list[RunConfig],
    root: Path,
    tracker: _Progress,
    summary: SweepSummary,
    *,
    address: str | None,
    max_concurrent: int | None,
    cpus: int,
    max_failures: int,
    device: str = "cpu",
) -> None:
    for key, value in _TUNE_ENV.items():
        os.environ.setdefault(key, value)
    import ray
    from ray import tune

    started_here = not ray.is_initialized()
    try:
        if started_here:  # inside: a Ctrl-C held until Ray is up still shuts it down
            _init_ray(ray, address)
        cluster = ray.cluster_resources()
        cluster_cpus = int(cluster.get("CPU", 0))
        if cpus > cluster_cpus:
            raise UserInputError(
                "cpus_per_trial",
                f"must be <= the {cluster_cpus} CPUs of the Ray cluster, got {cpus}",
            )
        resources: dict[str, float] = {"cpu": cpus}
        if device == "cuda":
            if int(cluster.get("GPU", 0)) < 1:
                raise UserInputError("device", "cuda needs a GPU in the Ray cluster; it has none")
            resources["gpu"] = 1
        settings = {"results_dir": str(root), "cpus": cpus, "launch": summary.launch}
        jobs = _jobs(pending, device)
        if device == "cpu":  # idle cores would wait for a few big stacks: split them
            workers = _trial_slots(ray.nodes(), cpus) or cluster_cpus // cpus
            jobs = fill_workers(jobs, min(workers, max_concurrent or workers), cost.stack_seconds)
        round_ = 0
        while jobs:
            failed = _tune_round(
                tune, jobs, round_, root, tracker, summary, settings, resources,
                max_concurrent=max_concurrent, max_failures=max_failures,
            )  # fmt: skip
            # a stack that failed after its retries is split into single seeds (once)
            jobs = [[cfg] for job in failed if len(job) > 1 for cfg in job]
            for job in failed:
                for cfg in job if len(job) > 1 else ():
                    summary.failed.pop(cfg.cell_id(), None)
            round_ += 1
    finally:
        if started_here:
            ray.shutdown()
    _settle(pending, root, summary, record_failures=True)
    if summary.ok and os.environ.get(KEEP_TUNE_STATE_ENV, "") in ("", "0"):
        # Tune's state is scheduling only, never restored, and a launch holds the folder's lock
        # alone: once every cell is in, the whole _tune/ goes (it grew by a folder a launch); a
        # launch with failed cells keeps it for the trial logs beside _failed/
        shutil.rmtree(root / "_tune", ignore_errors=True)


def _trial_slots(nodes: Sequence[dict[str, Any]], cpus: int) -> int:
    """Trials of ``cpus`` CPUs that fit at once on the live nodes (``ray.nodes()``): a trial
    lives on one node, so three 3-CPU nodes hold three 2-CPU trials, not four."""
    return sum(
        int(node.get("Resources", {}).get("CPU", 0)) // cpus for node in nodes if node.get("Alive")
    )


def _trial_resources(
    tune: Any, jobs: dict[str, list[RunConfig]], resources: dict[str, float]
) -> dict[str, float] | Callable[[dict[str, Any]], Any]:
    """What a trial asks Tune for: ``resources``, except that a baseline stack (no networks,
    it never touches a GPU) asks for its CPUs only, so it neither holds a GPU that a learner's
    stack waits for nor needs a GPU node."""
    baselines = {sid for sid, job in jobs.items() if job[0].is_baseline}
    if "gpu" not in resources or not baselines:
        return resources
    full = tune.PlacementGroupFactory([{key.upper(): n for key, n in resources.items()}])
    cpus_only = tune.PlacementGroupFactory([{"CPU": resources["cpu"]}])
    return lambda config: cpus_only if config["stack"] in baselines else full


def _tune_round(
    tune: Any,
    jobs: list[list[RunConfig]],
    round_: int,
    root: Path,
    tracker: _Progress,
    summary: SweepSummary,
    settings: dict[str, Any],
    resources: dict[str, float],
    *,
    max_concurrent: int | None,
    max_failures: int,
) -> list[list[RunConfig]]:
    """Run ``jobs`` (stacks) as Tune trials, at most TRIALS_PER_TUNER per Tuner; returns the
    stacks with cells left unfinished after a trial error."""
    by_stack = {f"r{round_}-{i}": job for i, job in enumerate(jobs)}
    ids = list(by_stack)
    errored: list[str] = []
    for batch, start in enumerate(range(0, len(ids), TRIALS_PER_TUNER)):
        chunk = ids[start : start + TRIALS_PER_TUNER]
        trainable = tune.with_parameters(
            _tune_trainable,
            jobs={sid: [c.model_dump_json() for c in by_stack[sid]] for sid in chunk},
            settings=settings,
        )
        tuner = tune.Tuner(
            tune.with_resources(trainable, _trial_resources(tune, by_stack, resources)),
            param_space={"stack": tune.grid_search(chunk)},
            tune_config=tune.TuneConfig(
                max_concurrent_trials=max_concurrent,
                trial_dirname_creator=_trial_dirname,
                reuse_actors=REUSE_ACTORS,
            ),
            run_config=tune.RunConfig(
                name=f"round-{round_}-batch-{batch:04d}",
                storage_path=str(root / "_tune" / settings["launch"]),
                failure_config=tune.FailureConfig(max_failures=max_failures),
                verbose=0,
                callbacks=[_tune_callback(tune, tracker, by_stack, summary, errored)],
            ),
        )
        with _quiet_loggers("ray.tune", "ray.train", "ray.air"):  # errors: progress + summary
            tuner.fit()  # outcomes come from the callback and the Parquet ledger
    failed = []
    for sid in errored:
        job = by_stack[sid]
        done = results.scan(root, [c.cell_id() for c in job]).finished
        left = [c for c in job if c.cell_id() not in done]
        if left:
            failed.append(left)
    return failed


def _init_ray(ray: Any, address: str | None) -> None:
    """Join ``address`` (default: ``RAY_ADDRESS`` if set, as in a Ray job) or start a private
    local Ray with every core; either way the workers can import uavsearch."""
    address = address or os.environ.get("RAY_ADDRESS") or None
    path = os.pathsep.join(p for p in (_PACKAGE_ROOT, os.environ.get("PYTHONPATH", "")) if p)
    env_vars = {"PYTHONPATH": path}
    from uavsearch.tuning import TUNED_DIR_ENV

    if os.environ.get(TUNED_DIR_ENV):  # a part names its recipe against the tuned file in use
        env_vars[TUNED_DIR_ENV] = os.environ[TUNED_DIR_ENV]
    runtime_env = {"env_vars": env_vars}
    options: dict[str, Any] = dict(
        runtime_env=runtime_env, log_to_driver=False, logging_level=logging.WARNING
    )
    # A Ctrl-C during the start-up waits until Ray is up (a second one goes through), then takes
    # the usual path (Tune stopped, ray.shutdown). Raised inside ray.init it could leave a
    # half-started Ray that crashed the driver on exit: 5 of 60 Ctrl-Cs 2.5-6 s into a smoke
    # sweep ended in exit 139 before, 0 of 48 after. ray.init first puts in its own SIGTERM
    # handler (sys.exit), so a SIGTERM in the start-up still ends the driver at once; when the
    # block ends, the console script's handler (SIGTERM as Ctrl-C) is back in place.
    if address is None:
        # address="local": a new private cluster, never one found via /tmp/ray (a `ray start`
        # head); Ray 2.59+ turns token auth on for it and says so at WARNING
        with _quiet_loggers(_AUTH_LOGGER, level=logging.ERROR), deferred_interrupts():
            ray.init(
                address="local", num_cpus=cost.available_cores(), include_dashboard=False, **options
            )
        return
    try:
        with deferred_interrupts():
            ray.init(address=address, **options)
    except ConnectionError as exc:
        raise UserInputError(
            "address",
            f"no Ray cluster reachable at {address!r} ({_last_line(str(exc))}); if the head uses "
            "token auth, set RAY_AUTH_MODE=token and the same RAY_AUTH_TOKEN as on the head",
        ) from None


def _tune_callback(
    tune: Any,
    tracker: _Progress,
    by_stack: dict[str, list[RunConfig]],
    summary: SweepSummary,
    errored: list[str],
) -> Any:
    """A Tune callback: progress lines, each seed's wall time as its part is written, and each
    stack's final error into ``summary`` (built here because Ray is imported lazily)."""

    class _SweepCallback(tune.Callback):
        def on_trial_start(self, iteration, trials, trial, **info):
            for cfg in by_stack[trial.config["stack"]]:
                tracker.started(cfg)

        def on_trial_result(self, iteration, trials, trial, result, **info):
            if result.get(DIVERGED_KEY):  # cells not written yet failed for good, no retry
                for cfg in by_stack[trial.config["stack"]]:
                    if cfg.cell_id() not in summary.cell_wall_s:
                        summary.failed[cfg.cell_id()] = str(result[DIVERGED_KEY])
                        tracker.failed(cfg, str(result[DIVERGED_KEY]))
                return
            cell_id = result.get("cell_done")
            if not cell_id:
                return
            for cfg in by_stack[trial.config["stack"]]:
                if cfg.cell_id() == cell_id:
                    wall = float(result.get("cell_wall_s", math.nan))
                    summary.cell_wall_s[cell_id] = wall
                    tracker.finished(cfg, wall)

        def on_trial_recover(self, iteration, trials, trial, **info):
            for cfg in by_stack[trial.config["stack"]]:
                if cfg.cell_id() not in summary.cell_wall_s:
                    tracker.retrying(cfg, _trial_error_text(trial))

        def on_trial_error(self, iteration, trials, trial, **info):
            job = by_stack[trial.config["stack"]]
            errored.append(trial.config["stack"])
            error = _trial_error_text(trial)
            for cfg in job:
                if cfg.cell_id() not in summary.cell_wall_s:
                    summary.failed[cfg.cell_id()] = error
                    if len(job) == 1:
                        tracker.failed(cfg, error)

    return _SweepCallback()


def _trial_error_text(trial: Any) -> str:
    """The trial's error tracebacks, one per failed attempt (Tune appends them to a text file
    in the trial's local folder before calling the callbacks)."""
    with contextlib.suppress(Exception):  # storage read problems must not stop the sweep
        path = trial.error_file
        text = Path(path).read_text() if path else trial.get_error()
        if text:
            return str(text)
    return str(getattr(trial, "error_msg", None) or "trial failed (no error text from Ray)")


def _trial_dirname(trial: Any) -> str:
    """Short trial folder names (the default embeds the whole config: 'File name too long')."""
    return str(trial.trial_id)


@contextlib.contextmanager
def _quiet_loggers(*names: str, level: int = logging.CRITICAL) -> Iterator[None]:
    """Raise these loggers' levels for the duration of the block."""
    loggers = [logging.getLogger(name) for name in names]
    saved = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(level)
    try:
        yield
    finally:
        for lg, old in zip(loggers, saved, strict=True):
            lg.setLevel(old)


# ----------------------------------------------------------------------------- progress


class _Progress:
    """Line log of cells done / running / failed with an ETA, on stderr."""

    def __init__(
        self, total: int, enabled: bool = True, labels: Mapping[str, str] | None = None
    ) -> None:
        self.total = total
        self.enabled = enabled
        self.labels = dict(labels or {})  # cell id -> what the caller calls it (a variant)
        self.done = 0
        self.failures = 0
        self.running: set[str] = set()
        self.t0 = time.perf_counter()

    def started(self, cfg: RunConfig) -> None:
        self.running.add(cfg.cell_id())
        self._line(f"start  {self._label(cfg)}")

    def retrying(self, cfg: RunConfig, error: str) -> None:
        self._line(f"retry  {self._label(cfg)}: {_last_line(error)}")

    def finished(self, cfg: RunConfig, wall_s: float) -> None:
        self.running.discard(cfg.cell_id())
        self.done += 1
        self._line(f"done   {self._label(cfg)} ({wall_s:.1f} s)")

    def failed(self, cfg: RunConfig, error: str) -> None:
        self.running.discard(cfg.cell_id())
        self.failures += 1
        self._line(f"FAILED {self._label(cfg)}: {_last_line(error)}")

    def _label(self, cfg: RunConfig) -> str:
        extra = self.labels.get(cfg.cell_id())
        return _label(cfg) if extra is None else f"{_label(cfg)} {extra}"

    def eta_s(self) -> float | None:
        """Remaining cells x mean wall time per completed cell so far (None before the first)."""
        completed = self.done + self.failures
        if completed == 0:
            return None
        return (self.total - completed) * (time.perf_counter() - self.t0) / completed

    def _line(self, text: str) -> None:
        if not self.enabled:
            return
        eta = self.eta_s()
        eta_text = "?" if eta is None else _duration(eta)
        status = (
            f"[{self.done}/{self.total} done, {len(self.running)} running, "
            f"{self.failures} failed, ETA {eta_text}]"
        )
        print(f"{status} {text}", file=sys.stderr, flush=True)


def _label(cfg: RunConfig) -> str:
    """``ma_sd3 seed=0 rho=0.6 K=4 PJ=0.15W beta=1 [cell_id]`` (the task for gym cells)."""
    text = f"{cfg.algorithm} seed={cfg.seed}"
    s = cfg.scenario
    if s is None:
        text += f" {cfg.task}"
    else:
        text += f" rho={s.detection_accuracy:g} K={s.pairs} PJ={s.jammer_power_w:g}W"
    if cfg.learner is not None and cfg.algorithm in SD3_FAMILY:
        text += f" beta={cfg.learner.softmax_beta:g}"
    return f"{text} [{cfg.cell_id()}]"


def _duration(seconds: float) -> str:
    seconds = int(round(seconds))
    hours, rest = divmod(seconds, 3600)
    minutes, secs = divmod(rest, 60)
    return f"{hours}h{minutes:02d}m" if hours else f"{minutes}m{secs:02d}s"


# ----------------------------------------------------------------------------- helpers


def resolve_device(device: str, backend: str = "ray", address: str | None = None) -> str:
    """The device a sweep trains on: ``"auto"`` is "cuda" where torch sees a GPU on this
    machine and "cpu" elsewhere, for the serial backend and for a private local Ray (whose
    workers see this machine's GPUs). A cluster's GPUs are not visible from here, so "auto"
    with a cluster (``address`` or ``RAY_ADDRESS``) is refused: name cpu or cuda there. Any
    other value comes back unchanged (:func:`check_options` validates it)."""
    if device != "auto":
        return device
    if backend == "ray" and (address is not None or os.environ.get("RAY_ADDRESS")):
        raise UserInputError(
            "device",
            "auto looks for a GPU on this machine only; with a Ray cluster name cpu or cuda",
        )
    return "cuda" if torch.cuda.is_available() else "cpu"


def check_options(
    backend: str,
    max_concurrent: int | None,
    cpus_per_trial: int,
    max_failures: int,
    address: str | None,
    *,
    device: str = "cpu",
    connect_timeout_s: float = CONNECT_TIMEOUT_S,
) -> None:
    """Raise UserInputError for a bad :func:`run_cells` option (run_cells calls it first; a
    dry run calls it too, so that a dry run that passes, runs)."""
    if backend not in BACKENDS:
        raise UserInputError("backend", f"must be one of {', '.join(BACKENDS)}, got {backend!r}")
    if device not in DEVICE_CHOICES:
        raise UserInputError(
            "device", f"must be one of {', '.join(DEVICE_CHOICES)}, got {device!r}"
        )
    device = resolve_device(device, backend, address)
    if device == "cuda" and backend == "serial" and not torch.cuda.is_available():
        raise UserInputError(
            "device", "cuda with --backend serial needs a GPU on this machine; it has none"
        )
    if not connect_timeout_s > 0:  # NaN too
        raise UserInputError("connect_timeout", f"must be > 0 seconds, got {connect_timeout_s}")
    if max_concurrent is not None and max_concurrent < 1:
        raise UserInputError("max_concurrent", f"must be >= 1, got {max_concurrent}")
    if cpus_per_trial < 1:
        raise UserInputError("cpus_per_trial", f"must be >= 1, got {cpus_per_trial}")
    if max_failures < 0:
        raise UserInputError("max_failures", f"must be >= 0, got {max_failures}")
    if address is not None and backend == "serial":
        raise UserInputError("address", "only the ray backend joins a cluster; drop --address")
    if max_concurrent is not None and max_concurrent > 1 and backend == "serial":
        raise UserInputError(
            "max_concurrent",
            f"the serial backend trains one stack at a time, got {max_concurrent}; use "
            "--backend ray to run several at once",
        )
    if backend == "serial" and cpus_per_trial > cost.available_cores():
        raise UserInputError(
            "cpus_per_trial",
            f"must be <= the {cost.available_cores()} CPUs of this machine (the serial backend "
            f"trains here, one stack at a time, with that many torch threads), got "
            f"{cpus_per_trial}",
        )
    if address is not None and not address.strip():
        raise UserInputError("address", "must be 'auto' or host:port of a Ray head node")
    if address is not None and address != "auto":
        _split_address(address)
    ray = sys.modules.get("ray")
    private = backend == "ray" and address is None and not os.environ.get("RAY_ADDRESS")
    if private and not (ray is not None and ray.is_initialized()):
        if device == "cuda" and not torch.cuda.is_available():  # said before Ray starts
            raise UserInputError(
                "device",
                "cuda needs a GPU; this machine has none (for a cluster with GPUs pass --address)",
            )
        cores = cost.available_cores()  # the private local Ray's CPUs (_init_ray)
        if cpus_per_trial > cores:
            raise UserInputError(
                "cpus_per_trial",
                f"must be <= the {cores} CPUs of the local Ray this sweep would start, got "
                f"{cpus_per_trial} (for a cluster pass --address)",
            )


def check_address(address: str, timeout_s: float = CONNECT_TIMEOUT_S) -> None:
    """Raise UserInputError unless ``address`` ("auto", ``host:port``, ``ray://host:port``)
    has something answering TCP within ``timeout_s`` (Ray itself would retry for minutes,
    printing warnings, or raise a traceback for a host it cannot resolve)."""
    if address == "auto":
        return  # Ray looks for a head started on this machine and says so quickly
    host, port = _split_address(address)
    fix = (
        f"start the head there with `ray start --head --port={port}`, or give the head's "
        "address (docs/cluster.md)"
    )
    try:
        socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except (socket.gaierror, UnicodeError) as exc:
        raise UserInputError(
            "address",
            f"cannot resolve host {host!r} of {address!r} ({getattr(exc, 'strerror', exc)}); "
            "give the head node's IP or host name and port, e.g. --address 10.0.0.5:6379",
        ) from None
    try:
        with socket.create_connection((host, port), timeout=timeout_s) as conn:
            speaks_grpc = _answers_http2(conn)
    except TimeoutError:
        raise UserInputError(
            "address", f"no answer from {address} within {timeout_s:g} s; {fix}"
        ) from None
    except OSError as exc:
        raise UserInputError(
            "address", f"no Ray head at {address} ({exc.strerror or exc}); {fix}"
        ) from None
    if not speaks_grpc:  # Ray would retry this for ever, printing warnings
        raise UserInputError(
            "address",
            f"something at {address} accepts connections but is not a Ray head (no gRPC "
            f"answer within {timeout_s:g} s); give the head's GCS port (`ray start --head "
            "--port`, 6379 by default) (docs/cluster.md)",
        )


#: HTTP/2 client connection preface plus an empty SETTINGS frame (RFC 9113 §3.4, §6.5).
_H2_PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + b"\x00\x00\x00\x04\x00\x00\x00\x00\x00"


def _answers_http2(conn: socket.socket) -> bool:
    """True when the peer answers the HTTP/2 preface with a SETTINGS frame, as Ray's GCS (a
    gRPC server) does; the socket's timeout bounds the wait."""
    try:
        conn.sendall(_H2_PREFACE)
        header = b""
        while len(header) < 9:
            chunk = conn.recv(9 - len(header))
            if not chunk:
                return False
            header += chunk
    except OSError:  # includes the timeout
        return False
    return header[3] == 0x04  # frame type SETTINGS


def _split_address(address: str) -> tuple[str, int]:
    """``host:port`` (optionally ``ray://`` and ``[v6]``) -> (host, port); else UserInputError."""
    text = address.strip().removeprefix("ray://")
    host, sep, port_text = text.rpartition(":")
    host = host.strip("[]")
    if not sep or not host or not port_text.isdigit() or not 0 < int(port_text) < 65536:
        raise UserInputError(
            "address",
            f"{address!r} is not 'auto' or host:port of a Ray head node (e.g. 10.0.0.5:6379)",
        )
    return host, int(port_text)


def _launch_name() -> str:
    """Unique per launch (reusing a Tune name overwrites its state files, ray #35812)."""
    stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%dT%H%M%S")
    return f"sweep-{stamp}-{uuid.uuid4().hex[:6]}"


@contextlib.contextmanager
def exclusive(root: Path) -> Iterator[None]:
    """One launch (a sweep, or ``uavsearch train``) at a time per results folder (two would
    train the same cells twice, on the same checkpoints): an advisory lock on
    ``<results>/.sweep.lock``, released by the OS when the driver dies. A folder this call
    created and left holding only the lock is removed, so an error (e.g. too many CPUs per
    trial for the cluster) leaves nothing behind."""
    created = not root.exists()
    root.mkdir(parents=True, exist_ok=True)
    lock_path = root / ".sweep.lock"
    with lock_path.open("a+") as handle:
        if fcntl is not None:
            try:
                fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                handle.seek(0)
                holder = handle.read().strip() or "unknown"
                raise UserInputError(
                    "results",
                    f"{root} is in use by another sweep or train run ({holder}); wait for it "
                    "to end or give another --results folder",
                ) from None
            except OSError:  # a file system without flock (some network mounts): no lock
                pass
        handle.seek(0)
        handle.truncate()
        handle.write(f"pid {os.getpid()} on {socket.gethostname()}")
        handle.flush()
        try:
            yield
        except BaseException:
            if created and [p.name for p in root.iterdir()] == [lock_path.name]:
                shutil.rmtree(root, ignore_errors=True)
            raise


def _remove_stale_checkpoints(root: Path, finished: set[str]) -> None:
    """A driver killed between write_cell and the checkpoint removal leaves one behind (and a
    finished cell's checkpoints of other devices are stale too)."""
    for cell_id in finished:
        for folder in _checkpoint_folders(root):
            shutil.rmtree(folder / cell_id, ignore_errors=True)


def _checkpoint_folders(root: Path) -> list[Path]:
    """``_checkpoints`` (the launch's) and ``_checkpoints_<device>`` (kept for another device)."""
    return [root / "_checkpoints", *(root / f"_checkpoints_{d}" for d in SWEEP_DEVICES)]


def _read_checkpoint_header(path: Path, cell_id: str) -> tuple[dict[str, Any] | None, str | None]:
    """(the checkpoint of ``cell_id`` at ``path`` or None without one, why it does not read
    back or None). Memory-mapped: the header is read, not the replay buffer (hundreds of MB at
    paper scale); a file mmap cannot open (not torch's zip format) is read in full."""
    try:
        return train.read_checkpoint(path, cell_id, mmap=True), None
    except UserInputError:
        try:
            return train.read_checkpoint(path, cell_id), None
        except UserInputError as exc:
            return None, exc.message.removesuffix(train.DAMAGED_ADVICE)


def _checkpoint_device(payload: dict[str, Any] | None) -> str | None:
    """The device type a learner checkpoint was written on; None without one."""
    learner = None if payload is None else payload.get("learner")
    return str(learner.get("device", "cpu")) if isinstance(learner, dict) else None


def _move_unreadable_checkpoint(root: Path, live: Path, cell_id: str, reason: str) -> Path:
    """A checkpoint that does not read back (truncated, another format) moves with its folder
    to ``_damaged/<utc stamp>-checkpoint/_checkpoints/<cell_id>/`` with a ``reason.txt``, as a
    damaged part does (never deleted); returns where."""
    stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%dT%H%M%SZ")
    target = root / results.DAMAGED_DIR / f"{stamp}-checkpoint" / "_checkpoints" / cell_id
    if target.exists():  # the same cell twice in one second: keep both
        target = target.with_name(f"{cell_id}-{uuid.uuid4().hex[:8]}")
    target.parent.mkdir(parents=True, exist_ok=True)
    os.replace(live, target)
    (target / "reason.txt").write_text(reason + "\n")
    return target


def _match_checkpoints_to_device(
    root: Path, pending: Sequence[RunConfig], device: str
) -> dict[str, str]:
    """Before a launch on ``device``: a checkpoint written on another device (its random
    streams differ, so it resumes only there) moves to ``_checkpoints_<that device>/<cell_id>/``
    and the cell starts afresh; one kept there by an earlier launch on ``device`` comes back and
    the cell resumes from it. Nothing is deleted. Returns cell id -> what happened."""
    moved: dict[str, str] = {}
    for cfg in pending:
        if cfg.is_baseline:
            continue
        cell_id = cfg.cell_id()
        live = root / "_checkpoints" / cell_id
        notes = []
        payload, unreadable = _read_checkpoint_header(live / train.CHECKPOINT_NAME, cell_id)
        if unreadable is not None:  # every retry would fail on it: the cell starts afresh
            aside = _move_unreadable_checkpoint(root, live, cell_id, unreadable)
            notes.append(f"its unreadable checkpoint moved to {aside.relative_to(root)}")
        saved = _checkpoint_device(payload)
        if saved is not None and saved != device:
            target = root / f"_checkpoints_{saved}" / cell_id
            shutil.rmtree(target, ignore_errors=True)  # an older one of that device
            target.parent.mkdir(parents=True, exist_ok=True)
            os.replace(live, target)
            notes.append(f"its {saved} checkpoint moved to {target.relative_to(root)}")
        kept = root / f"_checkpoints_{device}" / cell_id
        if not (live / train.CHECKPOINT_NAME).exists():
            kept_payload, _ = _read_checkpoint_header(kept / train.CHECKPOINT_NAME, cell_id)
            if _checkpoint_device(kept_payload) == device:
                shutil.rmtree(live, ignore_errors=True)
                live.parent.mkdir(parents=True, exist_ok=True)
                os.replace(kept, live)
                notes.append(f"resumes from its {device} checkpoint (kept by an earlier launch)")
            elif notes:
                notes.append(f"starts afresh on {device}")
        if notes:
            moved[cell_id] = "; ".join(notes)
    return moved


def _first_ten(by_cell: dict[str, str], more: str = "") -> list[str]:
    """Indented ``cell id: text`` lines, the first ten by cell id, then ``... N more``."""
    lines = [f"    {cell_id}: {text}" for cell_id, text in sorted(by_cell.items())[:10]]
    if len(by_cell) > 10:
        lines.append(f"    ... {len(by_cell) - 10} more{more}")
    return lines


def _last_line(text: str) -> str:
    lines = [line.strip() for line in str(text).strip().splitlines() if line.strip()]
    return lines[-1] if lines else ""
