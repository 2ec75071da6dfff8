"""Sweep orchestration: cells -> Ray Tune trials (or a plain loop) -> Parquet parts.

The only module that imports Ray, and only when the ray backend runs (``import ray`` is slow
and the serial backend does not need it). The Parquet dataset is the ledger: a cell is done when
``results.finished_cells`` lists it, so a re-launch after Ctrl-C, a SIGKILLed driver or a crashed
machine runs only what is missing. Tune's own state under ``<results>/_tune/<launch>/`` is for
scheduling only and is never restored. A partly-done cell resumes from its checkpoint in
``<results>/_checkpoints/<cell_id>/`` (``train.run`` resumes from a checkpoint dir that holds one).

One trial = one cell: the trainable sets torch's thread count to the trial's CPUs, calls
``train.run`` with that checkpoint dir and a progress callback that calls ``tune.report`` with a
few scalars every ``REPORT_EVERY`` episodes, writes the cell with ``results.write_cell`` and
removes the checkpoint dir. A trial that raises is retried ``max_failures`` times (resuming from
its checkpoint), then recorded with ``results.record_failure``; the sweep goes on.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import logging
import os
import shutil
import socket
import sys
import time
import traceback
import uuid
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from uavsearch import results, train

try:
    import fcntl
except ImportError:  # not POSIX: sweeps of one results folder are not locked
    fcntl = None  # type: ignore[assignment]
from uavsearch.errors import UserInputError
from uavsearch.spec import SweepSpec
from uavsearch.train import SD3_FAMILY, RunConfig

BACKENDS = ("ray", "serial")
#: Training episodes between two ``tune.report`` calls (few scalars, not every episode: Tune's
#: event loop backlogs on frequent reports, framework_anchors §b pitfall 5).
REPORT_EVERY = 5
#: Environment for a quiet Tune: no CSV/JSON/TensorBoard logger per trial (we write Parquet).
_TUNE_ENV = {
    "TUNE_DISABLE_AUTO_CALLBACK_LOGGERS": "1",
    "RAY_AIR_NEW_OUTPUT": "0",
    "RAY_CHDIR_TO_TRIAL_DIR": "0",
    "TUNE_WARN_EXCESSIVE_EXPERIMENT_CHECKPOINT_SYNC_THRESHOLD_S": "1000",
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

    @property
    def ok(self) -> bool:
        """Every requested cell has its Parquet part."""
        return not self.failed and not self.incomplete

    def format(self) -> str:
        """A few lines for the terminal."""
        lines = [
            f"sweep {self.launch or '(nothing to run)'} [{self.backend}] -> {self.results_dir}",
            f"cells: {self.requested} requested, {self.skipped} already finished, "
            f"{len(self.finished)} finished now, {len(self.failed)} failed, "
            f"{len(self.incomplete)} unfinished; {self.wall_s:.1f} s",
        ]
        for cell_id, error in sorted(self.failed.items()):
            lines.append(f"  failed {cell_id}: {_last_line(error)}")
        if self.failed:
            lines.append(f"  (full errors in {self.results_dir / '_failed'}/<cell_id>.json)")
        if self.incomplete:
            lines.append("  re-run the same command to resume the unfinished cells")
        return "\n".join(lines)


def run_sweep(
    spec: SweepSpec, scale: str, results_dir: str | os.PathLike[str], **options: Any
) -> SweepSummary:
    """Run every cell of ``spec`` at ``scale`` (see :func:`run_cells` for the options)."""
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
) -> SweepSummary:
    """Run the cells not yet in ``results_dir``; returns what happened.

    ``backend="ray"`` runs one Tune trial per cell: on the cluster at ``address`` if given
    (``"auto"`` or ``host:port``; else ``RAY_ADDRESS`` if set), else on an embedded local Ray
    with every core (a Ray already initialised in this process is reused and left running). ``backend="serial"`` runs the same
    cells in this process, one after another. Options are checked before anything is written.
    """
    check_options(backend, max_concurrent, cpus_per_trial, max_failures, address)
    t0 = time.perf_counter()
    root = Path(results_dir).expanduser().resolve()
    if root.exists() and not root.is_dir():
        raise UserInputError("results", f"{root} is a file; give a folder for the results")
    unique: dict[str, RunConfig] = {}
    for cfg in cells:
        unique.setdefault(cfg.cell_id(), cfg)
    done_before = results.finished_cells(root) if root.is_dir() else set()
    pending = [cfg for cid, cfg in unique.items() if cid not in done_before]
    _remove_stale_checkpoints(root, unique.keys() & done_before)
    summary = SweepSummary(
        results_dir=root, backend=backend, requested=len(unique), skipped=len(unique) - len(pending)
    )
    if pending:
        with _exclusive(root):
            done_now = results.finished_cells(root)  # another launch may have just finished some
            pending = [cfg for cfg in pending if cfg.cell_id() not in done_now]
            summary.skipped = len(unique) - len(pending)
            if pending:
                summary.launch = _launch_name()
                tracker = _Progress(len(pending), enabled=progress)
                if backend == "serial":
                    _run_serial(pending, root, tracker, summary, cpus_per_trial, max_failures)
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
                    )
        with contextlib.suppress(OSError):  # only if empty: partly-done cells keep theirs
            (root / "_checkpoints").rmdir()
    summary.wall_s = time.perf_counter() - t0
    return summary


# ----------------------------------------------------------------------------- one cell


def run_one_cell(
    cell_json: str,
    results_dir: str,
    cpus: int,
    report: Callable[[dict[str, Any]], None] | None = None,
    cell_meta: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Run and write one cell (the body of a trial, both backends); returns a few scalars.

    ``results_dir`` must be absolute (a Tune trial may run in another working directory).
    """
    threads = _limit_torch_threads(cpus)
    cfg = RunConfig.model_validate_json(cell_json)
    cell_id = cfg.cell_id()
    root = Path(results_dir)
    checkpoint_dir = root / "_checkpoints" / cell_id
    t0 = time.perf_counter()
    callback = _progress_callback(report) if report is not None else None
    result = train.run(cfg, checkpoint_dir=checkpoint_dir, progress=callback)
    meta = {**(cell_meta or {}), "torch_threads": threads, "resumed_from": result.resumed_from}
    results.write_cell(root, result, meta)
    shutil.rmtree(checkpoint_dir, ignore_errors=True)
    return {
        "cell_id": cell_id,
        "rows": len(result.episodes),
        "cell_wall_s": time.perf_counter() - t0,
        "torch_threads": threads,
    }


def _limit_torch_threads(cpus: int) -> int:
    """torch intra-op threads = the trial's CPUs, inter-op 1 (framework_anchors §b pitfall 4)."""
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


def _tune_trainable(config: dict[str, Any]) -> None:
    """The Tune function trainable: one cell (config: cell JSON, absolute results dir, cpus)."""
    from ray import tune

    out = run_one_cell(
        config["cell"],
        config["results_dir"],
        int(config["cpus"]),
        report=tune.report,
        cell_meta={"launch": config["launch"]},
    )
    tune.report(out)


# ----------------------------------------------------------------------------- backends


def _run_serial(
    pending: list[RunConfig],
    root: Path,
    tracker: _Progress,
    summary: SweepSummary,
    cpus: int,
    max_failures: int,
) -> None:
    """The same cells in this process: retries resume from the cell's checkpoint."""
    saved_threads = torch.get_num_threads()
    try:
        for cfg in pending:
            cell_id, cell_json = cfg.cell_id(), cfg.model_dump_json()
            tracker.started(cfg)
            for attempt in range(max_failures + 1):
                try:
                    out = run_one_cell(
                        cell_json, str(root), cpus, cell_meta={"launch": summary.launch}
                    )
                except Exception:  # noqa: BLE001 - any trial error is recorded, the sweep goes on
                    error = traceback.format_exc()
                    if attempt < max_failures:
                        tracker.retrying(cfg, error)
                        continue
                    results.record_failure(root, cell_id, cell_json, error)
                    summary.failed[cell_id] = error
                    tracker.failed(cfg, error)
                else:
                    summary.finished.append(cell_id)
                    summary.cell_wall_s[cell_id] = out["cell_wall_s"]
                    tracker.finished(cfg, out["cell_wall_s"])
                break
    finally:
        torch.set_num_threads(saved_threads)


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
) -> None:
    for key, value in _TUNE_ENV.items():
        os.environ.setdefault(key, value)
    import ray
    from ray import tune

    started_here = not ray.is_initialized()
    if started_here:
        _init_ray(ray, address)
    try:
        cluster_cpus = int(ray.cluster_resources().get("CPU", 0))
        if cpus > cluster_cpus:
            raise UserInputError(
                "cpus_per_trial",
                f"must be <= the {cluster_cpus} CPUs of the Ray cluster, got {cpus}",
            )
        by_json = {cfg.model_dump_json(): cfg for cfg in pending}
        tuner = tune.Tuner(
            tune.with_resources(_tune_trainable, {"cpu": cpus}),
            param_space={
                "cell": tune.grid_search(list(by_json)),
                "results_dir": str(root),
                "cpus": cpus,
                "launch": summary.launch,
            },
            tune_config=tune.TuneConfig(
                max_concurrent_trials=max_concurrent,
                trial_dirname_creator=_trial_dirname,
                reuse_actors=REUSE_ACTORS,
            ),
            run_config=tune.RunConfig(
                name=summary.launch,
                storage_path=str(root / "_tune"),
                failure_config=tune.FailureConfig(max_failures=max_failures),
                verbose=0,
                callbacks=[_tune_callback(tune, tracker, by_json, summary)],
            ),
        )
        with _quiet_loggers("ray.tune", "ray.train", "ray.air"):  # errors: progress + summary
            tuner.fit()  # outcomes come from the callback and the Parquet ledger
    finally:
        if started_here:
            ray.shutdown()
    finished_now = results.finished_cells(root)
    for cfg in pending:
        cell_id = cfg.cell_id()
        if cell_id in finished_now:
            summary.finished.append(cell_id)
            summary.failed.pop(cell_id, None)
        elif cell_id in summary.failed:
            results.record_failure(root, cell_id, cfg.model_dump_json(), summary.failed[cell_id])
        else:
            summary.incomplete.append(cell_id)


def _init_ray(ray: Any, address: str | None) -> None:
    """Join ``address`` (default: ``RAY_ADDRESS`` if set, as in a Ray job) or start a private
    local Ray with every core; either way the workers can import uavsearch."""
    address = address or os.environ.get("RAY_ADDRESS") or None
    path = os.pathsep.join(p for p in (_PACKAGE_ROOT, os.environ.get("PYTHONPATH", "")) if p)
    runtime_env = {"env_vars": {"PYTHONPATH": path}}
    options: dict[str, Any] = dict(
        runtime_env=runtime_env, log_to_driver=False, logging_level=logging.WARNING
    )
    if address is None:
        # address="local": a new private cluster, never one found via /tmp/ray (a `ray start`
        # head); Ray 2.59+ turns token auth on for it and says so at WARNING
        with _quiet_loggers(_AUTH_LOGGER, level=logging.ERROR):
            ray.init(
                address="local", num_cpus=_available_cores(), include_dashboard=False, **options
            )
        return
    try:
        ray.init(address=address, **options)
    except ConnectionError as exc:
        raise UserInputError(
            "address",
            f"no Ray cluster reachable at {address!r} ({_last_line(str(exc))}); if the head uses "
            "token auth, set RAY_AUTH_MODE=token and the same RAY_AUTH_TOKEN as on the head",
        ) from None


def _tune_callback(
    tune: Any, tracker: _Progress, by_json: dict[str, RunConfig], summary: SweepSummary
) -> Any:
    """A Tune callback: progress lines, and each trial's final error or wall time into
    ``summary`` (built here because Ray is imported lazily)."""

    class _SweepCallback(tune.Callback):
        def on_trial_start(self, iteration, trials, trial, **info):
            tracker.started(by_json[trial.config["cell"]])

        def on_trial_recover(self, iteration, trials, trial, **info):
            tracker.retrying(by_json[trial.config["cell"]], _trial_error_text(trial))

        def on_trial_complete(self, iteration, trials, trial, **info):
            cfg = by_json[trial.config["cell"]]
            wall = float((trial.last_result or {}).get("cell_wall_s", float("nan")))
            summary.cell_wall_s[cfg.cell_id()] = wall
            tracker.finished(cfg, wall)

        def on_trial_error(self, iteration, trials, trial, **info):
            cfg = by_json[trial.config["cell"]]
            error = _trial_error_text(trial)
            summary.failed[cfg.cell_id()] = error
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

    def __init__(self, total: int, enabled: bool = True) -> None:
        self.total = total
        self.enabled = enabled
        self.done = 0
        self.failures = 0
        self.running: set[str] = set()
        self.t0 = time.perf_counter()

    def started(self, cfg: RunConfig) -> None:
        self.running.add(cfg.cell_id())
        self._line(f"start  {_label(cfg)}")

    def retrying(self, cfg: RunConfig, error: str) -> None:
        self._line(f"retry  {_label(cfg)}: {_last_line(error)}")

    def finished(self, cfg: RunConfig, wall_s: float) -> None:
        self.running.discard(cfg.cell_id())
        self.done += 1
        self._line(f"done   {_label(cfg)} ({wall_s:.1f} s)")

    def failed(self, cfg: RunConfig, error: str) -> None:
        self.running.discard(cfg.cell_id())
        self.failures += 1
        self._line(f"FAILED {_label(cfg)}: {_last_line(error)}")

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


def check_options(
    backend: str,
    max_concurrent: int | None,
    cpus_per_trial: int,
    max_failures: int,
    address: str | None,
) -> None:
    """Raise UserInputError for a bad :func:`run_cells` option (run_cells calls it first)."""
    if backend not in BACKENDS:
        raise UserInputError("backend", f"must be one of {', '.join(BACKENDS)}, got {backend!r}")
    if max_concurrent is not None and max_concurrent < 1:
        raise UserInputError("max_concurrent", f"must be >= 1, got {max_concurrent}")
    if cpus_per_trial < 1:
        raise UserInputError("cpus_per_trial", f"must be >= 1, got {cpus_per_trial}")
    if max_failures < 0:
        raise UserInputError("max_failures", f"must be >= 0, got {max_failures}")
    if address is not None and backend == "serial":
        raise UserInputError("address", "only the ray backend joins a cluster; drop --address")
    if address is not None and not address.strip():
        raise UserInputError("address", "must be 'auto' or host:port of a Ray head node")


def _available_cores() -> int:
    with contextlib.suppress(AttributeError):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def _launch_name() -> str:
    """Unique per launch (reusing a Tune name overwrites its state files, ray #35812)."""
    stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%dT%H%M%S")
    return f"sweep-{stamp}-{uuid.uuid4().hex[:6]}"


@contextlib.contextmanager
def _exclusive(root: Path) -> Iterator[None]:
    """One launch at a time per results folder (two would train the same cells twice, on the
    same checkpoints): an advisory lock on ``<results>/.sweep.lock``, released by the OS when
    the driver dies. A folder this call created and left holding only the lock is removed, so
    an error (e.g. too many CPUs per trial for the cluster) leaves nothing behind."""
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
                    f"{root} is in use by another sweep ({holder}); wait for it to end or give "
                    "another --results folder",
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
    """A driver killed between write_cell and the checkpoint removal leaves one behind."""
    for cell_id in finished:
        shutil.rmtree(root / "_checkpoints" / cell_id, ignore_errors=True)


def _last_line(text: str) -> str:
    lines = [line.strip() for line in str(text).strip().splitlines() if line.strip()]
    return lines[-1] if lines else ""
