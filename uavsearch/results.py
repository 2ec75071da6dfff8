"""Parquet results store: the only module that writes Parquet (ARCHITECTURE.md "results").

A results folder is a Hive-partitioned dataset, one part per finished sweep cell::

    <dataset>/algorithm=<a>/part-<cell_id>.parquet    episode rows (EPISODE_SCHEMA, minus
                                                       the partition column ``algorithm``)
    <dataset>/_trajectories/part-<cell_id>.parquet    final-eval trajectory (TRAJECTORY_SCHEMA)
    <dataset>/_maps/part-<cell_id>.parquet            final-eval uncertainty map (MAP_SCHEMA)
    <dataset>/_diagnostics/part-<cell_id>.parquet     learning diagnostics per evaluation
                                                       (DIAGNOSTIC_SCHEMA)
    <dataset>/_failed/<cell_id>.json                  a failed cell (error text + config)
    <dataset>/_damaged/<utc stamp>/...                parts that did not read back complete,
                                                       moved aside by a sweep (never deleted)

Every part is written to a temp file whose name starts with ``.`` in the same folder, fsynced
and renamed with ``os.replace``, so a reader never sees half a file and the episode part's
presence means the cell is finished -- if it reads back complete and matches its cell
(:func:`check_cell`): schema version, kind, cell id, algorithm, columns, every row readable, the
row counts recorded at write time and, for uavsearch runs, the row count the RunConfig implies.
Parts are written with the mode the umask gives (not mkstemp's 0600). Readers (``pandas.read_parquet``, ``pyarrow.dataset``)
skip names starting with ``.`` or ``_``.

``pandas.read_parquet(dataset)`` loads every episode as one tidy table; the partition column
``algorithm`` then comes back *categorical* and last. :func:`load` validates every part and
returns ``algorithm`` as a plain string column in schema order.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import functools
import json
import math
import os
import re
import tempfile
import warnings
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from uavsearch import provenance
from uavsearch.atomic import atomic_file as _atomic_file
from uavsearch.errors import ResultsError, UserInputError
from uavsearch.schedule import episodes_to_floor, evaluation_count
from uavsearch.tuning import infer_recipe

if TYPE_CHECKING:
    from uavsearch.train import RunConfig, RunResult

SCHEMA_VERSION = 1

#: Key of the uavsearch entry in each part's Parquet key-value metadata (a JSON document).
METADATA_KEY = b"uavsearch"

PARTITION_COLUMN = "algorithm"

#: One row per episode (ARCHITECTURE.md "Episode row schema").
EPISODE_SCHEMA = pa.schema(
    [
        ("schema_version", pa.int32()),
        ("cell_id", pa.string()),
        ("algorithm", pa.string()),
        ("task", pa.string()),
        ("seed", pa.int64()),
        ("detection_accuracy", pa.float64()),
        ("pairs", pa.int64()),
        ("jammer_power_w", pa.float64()),
        ("preset", pa.string()),
        ("scale", pa.string()),
        ("softmax_beta", pa.float64()),
        ("episode", pa.int64()),
        ("phase", pa.string()),
        ("eval_seed", pa.int64()),
        ("train_episodes_done", pa.int64()),
        ("avg_uncertainty", pa.float64()),
        ("episode_return", pa.float64()),
        ("slots", pa.int64()),
        ("mean_slot_duration_s", pa.float64()),
        ("uav_energy_j", pa.float64()),
        ("battery_depletions", pa.int64()),
        ("mean_offload_uav", pa.float64()),
        ("mean_offload_gv", pa.float64()),
        ("env_steps", pa.int64()),
        ("wall_s", pa.float64()),
        ("config_hash", pa.string()),
    ]
)

#: What is stored in an episode part file: the schema without the Hive partition column.
EPISODE_FILE_SCHEMA = pa.schema([f for f in EPISODE_SCHEMA if f.name != PARTITION_COLUMN])

#: One row per (slot, entity) of the final evaluation's first episode.
#: entity is "pair" (entity_index = pair k) or "jammer" (entity_index 0, z_m = 0).
TRAJECTORY_SCHEMA = pa.schema(
    [
        ("cell_id", pa.string()),
        ("algorithm", pa.string()),
        ("seed", pa.int64()),
        ("eval_seed", pa.int64()),
        ("slot", pa.int64()),
        ("entity", pa.string()),
        ("entity_index", pa.int64()),
        ("x_m", pa.float64()),
        ("y_m", pa.float64()),
        ("z_m", pa.float64()),
    ]
)

#: One row per grid cell: the final uncertainty of that same episode. ix, iy: 0-based cell
#: indices along x and y (cell centre at ((ix + 0.5) L_c, (iy + 0.5) L_c)).
MAP_SCHEMA = pa.schema(
    [
        ("cell_id", pa.string()),
        ("algorithm", pa.string()),
        ("seed", pa.int64()),
        ("eval_seed", pa.int64()),
        ("ix", pa.int64()),
        ("iy", pa.int64()),
        ("uncertainty", pa.float64()),
    ]
)

#: Direction names of the codec's 8 headings (env/codec.py DIRECTION_NAMES), column suffixes.
_DIRECTIONS = ("N", "NE", "E", "SE", "S", "SW", "W", "NW")

#: One row per evaluation of a learner run: what the learner did and how its critic fits
#: (issue 8). Column meanings: ``uavsearch.train.DIAGNOSTIC_COLUMNS``; saturated_share_d<i>:
#: share of proxy action dimension i at +-1; direction_share_<dir>: share of moves per heading.
DIAGNOSTIC_SCHEMA = pa.schema(
    [
        ("cell_id", pa.string()),
        ("algorithm", pa.string()),
        ("seed", pa.int64()),
        ("evaluation", pa.int64()),
        ("train_episodes_done", pa.int64()),
        ("env_steps", pa.int64()),
        *[(f"saturated_share_d{i}", pa.float64()) for i in range(7)],
        *[(f"direction_share_{d}", pa.float64()) for d in _DIRECTIONS],
        ("reversal_share", pa.float64()),
        ("cells_per_pair", pa.float64()),
        ("cells_per_slot", pa.float64()),
        ("slots", pa.float64()),
        ("discard_rate", pa.float64()),
        ("mean_offload_uav", pa.float64()),
        ("mean_offload_gv", pa.float64()),
        ("critic_loss", pa.float64()),
        ("actor_loss", pa.float64()),
        ("q_t0", pa.float64()),
        ("mc_return_t0", pa.float64()),
        ("q_return_corr", pa.float64()),
    ]
)

#: Side parts written before the episode part, in this order (folder ``_<kind>``).
SIDE_KINDS = ("trajectories", "maps", "diagnostics")
#: Where a sweep moves parts that do not read back complete (``_damaged/<utc stamp>/...``).
DAMAGED_DIR = "_damaged"

_PART_RE = re.compile(r"^part-([0-9a-f]{16})\.parquet$")
_KIND_SCHEMA = {
    "episodes": EPISODE_FILE_SCHEMA,
    "trajectories": TRAJECTORY_SCHEMA,
    "maps": MAP_SCHEMA,
    "diagnostics": DIAGNOSTIC_SCHEMA,
}
_SUMMARY_COLUMNS = [
    "cell_id",
    "task",
    "seed",
    "scale",
    "preset",
    "pairs",
    "detection_accuracy",
    "jammer_power_w",
    "softmax_beta",
    "config_hash",
    "phase",
]


# ----------------------------------------------------------------------------- writing


def write_cell(
    dataset_dir: str | os.PathLike[str],
    result: RunResult,
    cell_meta: Mapping[str, Any] | None = None,
) -> Path:
    """Write one finished cell; returns the episode part's path.

    Trajectory, map and diagnostics parts are written first, the episode part last (its
    presence marks the cell finished), each atomically. Writing a cell again replaces its
    parts, and a recorded failure of that cell is cleared. ``cell_meta`` (JSON-able, e.g. a
    sweep id) is stored in the key-value metadata next to the RunConfig JSON, schema version,
    package versions, git revision and the row count of every part (checked on read back).
    """
    config = result.config
    cell_id = config.cell_id()
    algorithm = config.algorithm
    _check_name(algorithm, "algorithm")
    episodes = _table(result.episodes, EPISODE_SCHEMA, "episodes")
    if len(episodes) == 0:
        raise ValueError(f"cell {cell_id}: a result without episode rows cannot be written")
    _check_constant(episodes, "cell_id", cell_id)
    _check_constant(episodes, "algorithm", algorithm)
    _check_constant(episodes, "schema_version", SCHEMA_VERSION)
    episodes = episodes.drop_columns([PARTITION_COLUMN])
    sides = {
        "trajectories": _table(result.trajectories, TRAJECTORY_SCHEMA, "trajectories"),
        "maps": _table(result.maps, MAP_SCHEMA, "maps"),
        "diagnostics": _table(
            getattr(result, "diagnostics", None) or [], DIAGNOSTIC_SCHEMA, "diagnostics"
        ),
    }
    for table in sides.values():
        if len(table):
            _check_constant(table, "cell_id", cell_id)

    root = Path(dataset_dir)
    meta = _metadata(config, cell_meta)
    trained_by = getattr(result, "trained_by", None)
    if trained_by:  # the code that trained it (several if it resumed other code's checkpoint)
        meta["trained_by"] = list(trained_by)
    meta["rows"] = {"episodes": len(episodes), **{k: len(t) for k, t in sides.items()}}
    json.dumps(meta)  # cell_meta must be JSON-able: fail before anything is written
    name = f"part-{cell_id}.parquet"
    for kind in SIDE_KINDS:
        table, target = sides[kind], root / f"_{kind}" / name
        if len(table):
            _atomic_write_table(table, target, {**meta, "kind": kind})
        else:  # a rewrite without them (gym tasks) must not leave a stale part behind
            with contextlib.suppress(FileNotFoundError):
                target.unlink()
    target = root / f"{PARTITION_COLUMN}={algorithm}" / name
    _atomic_write_table(episodes, target, {**meta, "kind": "episodes"})
    clear_failure(root, cell_id)
    return target


def record_failure(
    dataset_dir: str | os.PathLike[str], cell_id: str, config_json: str, error_text: str
) -> Path:
    """Record a failed cell as ``_failed/<cell_id>.json`` (atomic); returns its path."""
    _check_cell_id(cell_id)
    record = {
        "cell_id": cell_id,
        "config": json.loads(config_json) if config_json else None,
        "error": error_text,
        "failed_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
    }
    target = Path(dataset_dir) / "_failed" / f"{cell_id}.json"
    data = json.dumps(record, indent=2, sort_keys=True).encode()
    with _atomic_file(target) as handle:
        handle.write(data)
    return target


def clear_failure(dataset_dir: str | os.PathLike[str], cell_id: str) -> bool:
    """Remove a cell's failure record; True when there was one."""
    _check_cell_id(cell_id)
    try:
        (Path(dataset_dir) / "_failed" / f"{cell_id}.json").unlink()
    except FileNotFoundError:
        return False
    return True


def failed_cells(dataset_dir: str | os.PathLike[str]) -> dict[str, dict[str, Any]]:
    """Failure records by cell id (unreadable records give ``{"error": <why>}``)."""
    folder = Path(dataset_dir) / "_failed"
    out: dict[str, dict[str, Any]] = {}
    if not folder.is_dir():
        return out
    for path in sorted(folder.glob("*.json")):
        if path.name.startswith("."):
            continue
        try:
            out[path.stem] = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            out[path.stem] = {"cell_id": path.stem, "error": f"unreadable failure record: {exc}"}
    return out


def finished_cells(dataset_dir: str | os.PathLike[str]) -> set[str]:
    """Cell ids whose parts read back complete and match their cell (:func:`check_cell`)."""
    return scan(dataset_dir).finished


@dataclass
class Scan:
    """What :func:`scan` found: finished cells, and the damaged ones with the reason."""

    finished: set[str] = field(default_factory=set)
    damaged: dict[str, str] = field(default_factory=dict)


def scan(dataset_dir: str | os.PathLike[str], cell_ids: Iterable[str] | None = None) -> Scan:
    """Check the episode part of every cell (or of ``cell_ids`` only) with :func:`check_cell`.

    A cell with no episode part is neither finished nor damaged (it has not run yet).
    """
    root = Path(dataset_dir)
    wanted = None if cell_ids is None else set(cell_ids)
    out = Scan()
    for cell_id, part in _episode_parts(root):
        if wanted is not None and cell_id not in wanted:
            continue
        reason = check_cell(root, cell_id, part)
        if reason is None:
            out.finished.add(cell_id)
        else:
            out.damaged[cell_id] = reason
    return out


def check_cell(dataset_dir: str | os.PathLike[str], cell_id: str, part: Path) -> str | None:
    """Why the cell whose episode part is ``part`` is not finished, or None when it is.

    Finished means: the episode part reads back in full with this version's schema, its
    metadata names this cell, kind and algorithm, its rows carry this cell id, its row counts
    equal the ones recorded at write time, a uavsearch run has the rows its RunConfig implies
    (:func:`expected_episode_rows`: ``budget`` train rows for a learner, or as many as its
    ``min_env_steps`` floor took, ``eval_episodes`` per evaluation), and every side part
    the metadata lists (or that exists) reads back complete too.
    """
    root = Path(dataset_dir)
    try:
        table, meta = _read_part_and_metadata(part, "episodes", cell_id)
        rows = meta.get("rows") or {}
        if "episodes" in rows and rows["episodes"] != len(table):
            return f"{part}: {len(table)} episode rows, {rows['episodes']} were written"
        if set(table.column("cell_id").to_pylist()) != {cell_id}:
            return f"{part}: rows of another cell"
        phases = table.column("phase").to_pylist()
        columns = (table.column(c).to_pylist() for c in ("episode", "env_steps"))
        train = [(e, s) for p, e, s in zip(phases, *columns, strict=True) if p == "train"]
        if any(e is None or s is None for e, s in train):
            return f"{part}: train rows without an episode number or env steps"
        train.sort()
        config = meta.get("config") or {}
        consecutive = [e for e, _ in train] == list(range(len(train)))  # none missing or twice
        if config.get("task", "uavsearch") == "uavsearch" and not consecutive:
            return f"{part}: its train rows are not episodes 0..{len(train) - 1}, once each"
        expected = expected_episode_rows(config, [s for _, s in train])
        if expected is not None:
            got = (phases.count("train"), phases.count("eval"))
            if got != expected:
                return (
                    f"{part}: {got[0]} train and {got[1]} eval rows, its RunConfig implies "
                    f"{expected[0]} and {expected[1]}"
                )
        for kind in SIDE_KINDS:
            side = root / f"_{kind}" / part.name
            want = rows.get(kind)
            if not side.exists():
                if want:
                    return f"{side}: missing ({want} {kind} rows were written)"
                continue
            side_table = _read_part(side, kind, cell_id)
            if want is not None and len(side_table) != want:
                return f"{side}: {len(side_table)} rows, {want} were written"
    except ResultsError as exc:
        return str(exc)
    return None


def expected_episode_rows(
    config: Mapping[str, Any] | Any, train_env_steps: Sequence[int] | None = None
) -> tuple[int, int] | None:
    """(train rows, eval rows) a uavsearch RunConfig (or its JSON dict) implies, None if not
    knowable.

    The schedule of ``train.run``: one evaluation before training, one every ``eval_every``
    training episodes and one at the end (the last episode not a multiple of ``eval_every``),
    each of ``eval_episodes`` episodes; a learner adds one train row per training episode, a
    baseline none. The run ends after ``budget`` episodes or, with ``min_env_steps``, at the
    first episode from there whose cumulative env steps reach the floor: that needs
    ``train_env_steps`` (the train rows' ``env_steps`` in episode order; a floor the rows never
    reach implies one episode more than they hold). Gymnasium tasks count env steps, so their
    episode count is not knowable.
    """
    if not isinstance(config, Mapping) and hasattr(config, "model_dump"):  # a RunConfig
        config = config.model_dump(mode="json")
    try:
        if config.get("task", "uavsearch") != "uavsearch":
            return None
        budget, every = int(config["budget"]), int(config["eval_every"])
        per_eval = int(config["eval_episodes"])
        learner = config.get("learner")
        floor = config.get("min_env_steps")
        floor = None if floor is None or learner is None else int(floor)
    except (KeyError, TypeError, ValueError):
        return None
    if budget < 1 or every < 1:
        return None
    episodes = budget
    if floor is not None:
        if train_env_steps is None:
            return None
        steps = list(train_env_steps)
        reached = episodes_to_floor(budget, floor, steps)
        episodes = max(budget, len(steps) + 1) if reached is None else reached
    evaluations = evaluation_count(episodes, every)
    return (episodes if learner is not None else 0, evaluations * per_eval)


def move_damaged(dataset_dir: str | os.PathLike[str], damaged: Mapping[str, str]) -> Path | None:
    """Move every part of each damaged cell to ``_damaged/<utc stamp>/`` (same relative paths,
    never deleted) with a ``reasons.json``; returns that folder (None if nothing to move)."""
    root = Path(dataset_dir)
    if not damaged:
        return None
    stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%dT%H%M%SZ")
    target = root / DAMAGED_DIR / stamp
    suffix = 1
    while target.exists():
        suffix += 1
        target = root / DAMAGED_DIR / f"{stamp}-{suffix}"
    moved: dict[str, dict[str, Any]] = {}
    for cell_id, reason in sorted(damaged.items()):
        _check_cell_id(cell_id)
        name = f"part-{cell_id}.parquet"
        paths = [p for _, p in _episode_parts(root) if p.name == name]
        paths += [root / f"_{kind}" / name for kind in SIDE_KINDS]
        files = []
        for path in paths:
            if not path.exists():
                continue
            rel = path.relative_to(root)
            (target / rel).parent.mkdir(parents=True, exist_ok=True)
            os.replace(path, target / rel)
            files.append(str(rel))
        moved[cell_id] = {"reason": reason, "files": files}
    with _atomic_file(target / "reasons.json") as handle:
        handle.write(json.dumps(moved, indent=2, sort_keys=True).encode())
    return target


def check_results_dir(path: str | os.PathLike[str], field: str = "results") -> Path:
    """Raise :class:`UserInputError` unless ``path`` can hold a results dataset that
    ``pd.read_parquet`` reads back: not a ``key=value`` folder (a partition of another dataset:
    its rows would be read with that key's value), and an existing folder holds only the
    layout (``algorithm=<name>/``, ``_*`` and hidden entries). Then :func:`check_writable`."""
    target = Path(path).expanduser()
    if "=" in target.resolve().name:
        raise UserInputError(
            field,
            f"{target} is named like a partition folder ({target.resolve().name}): inside "
            "another dataset its rows would read back with that value; give the dataset's own "
            "folder",
        )
    if target.is_dir():
        other = sorted(
            p.name
            for p in target.iterdir()
            if not p.name.startswith(("_", "."))
            and not (p.is_dir() and p.name.startswith(f"{PARTITION_COLUMN}="))
        )
        if other:
            shown = ", ".join(other[:3]) + (f" and {len(other) - 3} more" if len(other) > 3 else "")
            raise UserInputError(
                field,
                f"{target} holds other files ({shown}), which pd.read_parquet would try to read "
                "as parts; give an empty folder or a results folder",
            )
    return check_writable(target, field)


def check_writable(path: str | os.PathLike[str], field: str) -> Path:
    """Raise :class:`UserInputError` (field ``field``) unless a folder can be written at
    ``path``: it is a folder, or can be made in its nearest existing parent. Probes with a
    temp file removed at once (``os.access`` says yes to root on read-only mounts). Call it
    before any work; returns the path."""
    target = Path(path).expanduser()
    if target.exists() and not target.is_dir():
        raise UserInputError(field, f"{target} is a file; give a folder")
    existing = target
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise UserInputError(field, f"{target} cannot be made: {existing} is a file")
    try:
        fd, probe = tempfile.mkstemp(prefix=".uavsearch-write-check-", dir=existing)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        where = "" if existing == target else f" (its parent {existing} is not writable)"
        raise UserInputError(
            field,
            f"{target} cannot be written{where}: {exc.strerror or exc}; give a folder you "
            "can write to",
        ) from None
    return target


# ----------------------------------------------------------------------------- reading


def load(
    path: str | os.PathLike[str],
    strict: bool = True,
    include: Iterable[str] | None = None,
) -> pd.DataFrame:
    """Load and validate every episode part of a results folder into one table.

    Columns are ``EPISODE_SCHEMA`` in order (``algorithm`` a plain string). ``include``: only
    these cell ids (one id may be given as a string). A path that is not a folder, holds no
    parts, or holds a corrupt, foreign or other-schema-version part raises
    :class:`ResultsError` naming the file; with
    ``strict=False`` bad parts are skipped with a warning (an empty selection still raises).
    """
    root = _dataset_root(path)
    parts = _episode_parts(root)
    if not parts:
        raise ResultsError(
            str(root), "no episode parts (algorithm=<name>/part-<cell_id>.parquet) found"
        )
    wanted = None if include is None else {include} if isinstance(include, str) else set(include)
    frames = []
    for cell_id, part in parts:
        if wanted is not None and cell_id not in wanted:
            continue
        try:
            table = _read_part(part, "episodes", cell_id)
        except ResultsError as exc:
            if strict:
                raise
            warnings.warn(f"skipping {exc}", stacklevel=2)
            continue
        algorithm = part.parent.name.split("=", 1)[1]
        table = table.append_column(
            PARTITION_COLUMN, pa.array([algorithm] * len(table), pa.string())
        )
        frames.append(table.select(EPISODE_SCHEMA.names))
    if not frames:
        what = "no readable episode parts" if wanted is None else "none of the included cells"
        raise ResultsError(str(root), f"{what} found")
    return pa.concat_tables(frames).to_pandas()


def load_trajectories(path: str | os.PathLike[str], strict: bool = True) -> pd.DataFrame:
    """All trajectory rows (TRAJECTORY_SCHEMA) of a results folder; empty table if none."""
    return _load_side(path, "trajectories", TRAJECTORY_SCHEMA, strict)


def load_maps(path: str | os.PathLike[str], strict: bool = True) -> pd.DataFrame:
    """All final uncertainty-map rows (MAP_SCHEMA) of a results folder; empty table if none."""
    return _load_side(path, "maps", MAP_SCHEMA, strict)


def load_diagnostics(path: str | os.PathLike[str], strict: bool = True) -> pd.DataFrame:
    """All learning-diagnostics rows (DIAGNOSTIC_SCHEMA) of a results folder; empty if none."""
    return _load_side(path, "diagnostics", DIAGNOSTIC_SCHEMA, strict)


def read_metadata(part: str | os.PathLike[str]) -> dict[str, Any]:
    """The uavsearch key-value metadata of one part (schema version, config, versions)."""
    path = Path(part)
    with _open_part(path) as handle:
        return _part_metadata(path, handle)


def cells(dataset_dir: str | os.PathLike[str], strict: bool = True) -> pd.DataFrame:
    """One row per episode part (a finished cell): what its rows do not say, to join on
    ``cell_id``. Read from the parts' metadata only (fast; :func:`load` checks the rows).

    Columns: ``cell_id``, ``algorithm``, ``seed``, ``task``, ``scale``, ``recipe`` (as the
    ``results`` summary names it: ``paper``, ``v3``, ``v3 tuned``, ``v3 +1`` ...; ``-`` for a
    baseline; named when the cell was written, against the tuned file then in use), the run's
    settings (``budget``, ``eval_every``, ...), then every scenario and learner setting as
    ``scenario.<field>`` / ``learner.<field>`` (lists and tuples as JSON text),
    ``code_revision`` and ``code_dirty`` (the commit that trained it). E.g. the MA-SD3
    cells of one recipe: ``df.merge(results.cells(root), on=["cell_id", "algorithm", "seed"])``
    then ``.query("recipe == 'v3 tuned'")`` (a learner whose tuned choice is the recipe's own
    point keeps the recipe's name: its tuned cells are the recipe's cells; one spec's cells are
    :func:`uavsearch.figures.final_evaluation`). Unreadable parts raise (``strict``) or are
    skipped with a warning.
    """
    root = _dataset_root(dataset_dir)
    rows = []
    for cell_id, part in _episode_parts(root):
        try:
            meta = read_metadata(part)
        except ResultsError as exc:
            if strict:
                raise
            warnings.warn(f"skipped {part}: {exc.message}", stacklevel=2)
            continue
        config = meta.get("config") or {}
        algorithm = str(meta.get("algorithm", part.parent.name.split("=", 1)[-1]))
        row: dict[str, Any] = {
            "cell_id": cell_id,
            "algorithm": algorithm,
            "seed": int(config.get("seed", -1)),
            "task": config.get("task", "uavsearch"),
            "scale": config.get("scale", ""),
            "recipe": _recipe_label(meta, algorithm),
        }
        nested = {"scenario": config.get("scenario") or {}, "learner": config.get("learner") or {}}
        for key, value in config.items():
            if key not in row and key not in nested:
                row[key] = _cell_value(value)
        for section, values in nested.items():
            for key, value in values.items():
                row[f"{section}.{key}"] = _cell_value(value)
        git = meta.get("git") or {}
        row["code_revision"] = git.get("revision")
        row["code_dirty"] = git.get("dirty")
        row["trained_by"] = _cell_value(meta.get("trained_by") or [])
        rows.append(row)
    frame = pd.DataFrame(rows)
    if frame.empty:
        return pd.DataFrame(columns=["cell_id", "algorithm", "seed", "task", "scale", "recipe"])
    return frame.sort_values(["algorithm", "seed", "cell_id"]).reset_index(drop=True)


def _recipe_label(meta: Mapping[str, Any], algorithm: str) -> str:
    """The recipe a part was trained with, as named when it was written (its ``recipe``
    metadata); parts written before that was recorded are named from their learner config
    against the current tuned file (:func:`uavsearch.tuning.infer_recipe`)."""
    if isinstance(meta.get("recipe"), str):
        return str(meta["recipe"])
    config = meta.get("config") or {}
    return infer_recipe(algorithm, str(config.get("scale", "")), config.get("learner"))


def _cell_value(value: Any) -> Any:
    """A config value as a column cell: lists, tuples and dicts as JSON text."""
    return json.dumps(value) if isinstance(value, list | tuple | dict) else value


# ----------------------------------------------------------------------------- summary


def summary(
    dataset_dir: str | os.PathLike[str], expected: Sequence[RunConfig] | None = None
) -> dict[str, Any]:
    """Counts of a results folder: cells, seeds per group, episodes, failures, missing cells.

    Groups are (algorithm, task, scale, scenario+learner config), i.e. cells that differ only
    by seed. ``expected`` (e.g. a spec's cells) adds the list of expected cells not finished.
    Unreadable parts are listed under ``bad_parts`` instead of raising.
    """
    root = _dataset_root(dataset_dir)
    rows = []
    bad_parts: list[str] = []
    for cell_id, part in _episode_parts(root):
        problem = check_cell(root, cell_id, part)
        if problem is not None:
            bad_parts.append(problem)
            continue
        table, meta = _read_part_and_metadata(part, "episodes", cell_id, _SUMMARY_COLUMNS)
        frame = table.to_pandas()
        first = frame.iloc[0]
        phases = frame["phase"].value_counts()
        rows.append(
            {
                "cell_id": cell_id,
                "algorithm": part.parent.name.split("=", 1)[1],
                **{c: first[c] for c in _SUMMARY_COLUMNS if c not in ("cell_id", "phase")},
                "train_episodes": int(phases.get("train", 0)),
                "eval_episodes": int(phases.get("eval", 0)),
                "recipe": _recipe_label(meta, part.parent.name.split("=", 1)[1]),
                "run": {k: (meta.get("config") or {}).get(k) for k in _RUN_SETTINGS},
            }
        )
    groups: dict[tuple, dict[str, Any]] = {}
    for row in rows:
        # config_hash covers the scenario and learner; the run settings tell a cell of
        # another budget or schedule apart (its seed is another run, not one more seed)
        run = tuple(row["run"].values())
        key = (row["algorithm"], row["task"], row["scale"], row["config_hash"], run)
        group = groups.setdefault(
            key,
            {
                "algorithm": row["algorithm"],
                "task": row["task"],
                "scale": row["scale"],
                "preset": row["preset"],
                "pairs": int(row["pairs"]),
                "detection_accuracy": float(row["detection_accuracy"]),
                "jammer_power_w": float(row["jammer_power_w"]),
                "softmax_beta": float(row["softmax_beta"]),
                "config_hash": row["config_hash"],
                "recipe": row["recipe"],
                "run": row["run"],
                "seeds": [],
                "train_episodes": 0,
                "eval_episodes": 0,
            },
        )
        group["seeds"].append(int(row["seed"]))
        group["train_episodes"] += row["train_episodes"]
        group["eval_episodes"] += row["eval_episodes"]
    group_list = sorted(groups.values(), key=_group_sort_key)
    for group in group_list:
        group["seeds"] = sorted(group["seeds"])
    finished = {row["cell_id"] for row in rows}
    failed = failed_cells(root)
    out: dict[str, Any] = {
        "dataset": str(root),
        "schema_version": SCHEMA_VERSION,
        "cells": len(rows),
        "episodes": {
            "train": sum(r["train_episodes"] for r in rows),
            "eval": sum(r["eval_episodes"] for r in rows),
        },
        "groups": group_list,
        "failed": {cid: rec.get("error", "") for cid, rec in failed.items()},
        "bad_parts": bad_parts,
        "expected": None,
        "missing": None,
    }
    if expected is not None:
        expected_ids = {cfg.cell_id(): cfg for cfg in expected}
        out["expected"] = len(expected_ids)
        out["missing"] = [
            _cell_label(cid, cfg)
            for cid, cfg in sorted(expected_ids.items(), key=lambda kv: kv[0])
            if cid not in finished
        ]
    return out


#: RunConfig fields outside the scenario and learner that make a cell another run
_RUN_SETTINGS = ("budget", "min_env_steps", "eval_every", "eval_episodes")


def _run_text(group: Mapping[str, Any]) -> str:
    """A group's run settings: ``budget 240, eval 5 every 20``, with ``>= N steps`` if a floor."""
    run = group.get("run") or {}
    floor = f" >= {run['min_env_steps']} steps" if run.get("min_env_steps") else ""
    return (
        f"budget {run.get('budget')}{floor}, eval {run.get('eval_episodes')} every "
        f"{run.get('eval_every')}"
    )


def summary_table(info: Mapping[str, Any]):  # -> rich.table.Table
    """A rich table of the per-group counts of :func:`summary`."""
    from rich.table import Table

    table = Table(title=f"results: {info['dataset']}")
    groups = info["groups"]
    # the task only where not every group is on uavsearch; the config hash only where two
    # groups would otherwise read the same
    tasks = any(g["task"] != "uavsearch" for g in groups)
    shown = [(g["algorithm"], g["task"], _scenario_text(g), g["scale"], g["softmax_beta"],
              g.get("recipe", "")) for g in groups]  # fmt: skip
    hashes: dict[str, set[str]] = {}
    for row, g in zip(shown, groups, strict=True):
        hashes.setdefault(str(row), set()).add(g["config_hash"])
    configs = any(len(h) > 1 for h in hashes.values())  # rows that only the hash tells apart
    with_config = [(*row, g["config_hash"]) for row, g in zip(shown, groups, strict=True)]
    runs = len(set(map(str, with_config))) < len(shown)  # only the run settings tell them apart
    names = ["algorithm", *(["task"] if tasks else []), "scenario", "scale", "recipe", "beta",
             *(["config"] if configs else []), *(["run"] if runs else []), "seeds", "train ep",
             "eval ep"]  # fmt: skip
    for name in names:
        table.add_column(name, justify="right" if name.endswith(("ep", "seeds")) else "left")
    for group in groups:
        table.add_row(
            group["algorithm"],
            *([group["task"]] if tasks else []),
            _scenario_text(group),
            group["scale"],
            group.get("recipe", ""),
            _num(group["softmax_beta"]),
            *([group["config_hash"][:8]] if configs else []),
            *([_run_text(group)] if runs else []),
            f"{len(group['seeds'])} ({_ranges(group['seeds'])})",
            str(group["train_episodes"]),
            str(group["eval_episodes"]),
        )
    return table


def format_summary(info: Mapping[str, Any], groups: bool = True) -> str:
    """Plain-text rendering of :func:`summary`; ``groups=False`` leaves out the per-group lines
    (the CLI prints them as :func:`summary_table`)."""
    lines = [
        f"dataset: {info['dataset']}",
        f"cells: {info['cells']}   episodes: {info['episodes']['train']} train, "
        f"{info['episodes']['eval']} eval",
    ]
    for group in info["groups"] if groups else ():
        lines.append(
            f"  {group['algorithm']:<10} {group['task']:<16} {_scenario_text(group):<28} "
            f"{group['scale']:<6} {group.get('recipe', ''):<10} {group['config_hash'][:8]} "
            f"{_run_text(group)}  seeds {len(group['seeds'])} ({_ranges(group['seeds'])})"
        )
    lines.append(f"failed: {len(info['failed'])}")
    for cid, err in sorted(info["failed"].items()):
        last = err.strip().splitlines()[-1] if err.strip() else ""
        lines.append(f"  {cid}: {last}")
    if info["bad_parts"]:
        lines.append(f"unreadable parts: {len(info['bad_parts'])}")
        lines.extend(f"  {msg}" for msg in info["bad_parts"])
    if info["expected"] is not None:
        lines.append(f"expected: {info['expected']}   missing: {len(info['missing'])}")
        if info["expected"] and len(info["missing"]) == info["expected"] and info["cells"]:
            lines.append(
                "  (none of the spec's cells are in this folder, which holds other cells: "
                "another spec or --scale?)"
            )
        lines.extend(
            f"  {m['cell_id']}  {m['algorithm']:<10} {_scenario_text(m):<28} seed {m['seed']}"
            for m in info["missing"][:20]
        )
        if len(info["missing"]) > 20:
            lines.append(f"  ... {len(info['missing']) - 20} more")
    return "\n".join(lines)


# ----------------------------------------------------------------------------- internals


def _table(rows: Sequence[Mapping[str, Any]], schema: pa.Schema, what: str) -> pa.Table:
    names = set(schema.names)
    for i, row in enumerate(rows):
        keys = set(row)
        if keys != names:
            missing, extra = sorted(names - keys), sorted(keys - names)
            raise ValueError(f"{what} row {i}: missing columns {missing}, unknown {extra}")
    return pa.Table.from_pylist(list(rows), schema=schema)


def _check_constant(table: pa.Table, column: str, value: Any) -> None:
    values = set(table.column(column).to_pylist())
    if values != {value}:
        raise ValueError(
            f"episode rows: column {column} is {sorted(map(str, values))}, not {value}"
        )


def _check_name(value: str, what: str) -> None:
    if not re.fullmatch(r"[A-Za-z0-9_.:-]+", value):
        raise ValueError(f"{what} {value!r} is not usable as a partition value")


def _check_cell_id(cell_id: str) -> None:
    if not re.fullmatch(r"[0-9a-f]{16}", cell_id):
        raise ValueError(f"cell id {cell_id!r} is not 16 lowercase hex digits")


def _metadata(config: RunConfig, cell_meta: Mapping[str, Any] | None) -> dict[str, Any]:
    stored = json.loads(config.model_dump_json())
    return {
        "schema_version": SCHEMA_VERSION,
        "cell_id": config.cell_id(),
        "algorithm": config.algorithm,
        "config": stored,
        # named now, against the tuned file in use when it was trained: a later tune that
        # changes the file must not relabel this cell (parts without it are named on read)
        "recipe": infer_recipe(
            config.algorithm, str(stored.get("scale", "")), stored.get("learner")
        ),
        "cell_meta": dict(cell_meta or {}),
        "versions": _package_versions(),
        "git": _git_revision(),
        "written_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
    }


def _atomic_write_table(table: pa.Table, target: Path, meta: Mapping[str, Any]) -> None:
    table = table.replace_schema_metadata({METADATA_KEY: json.dumps(meta, sort_keys=True)})
    with _atomic_file(target) as handle:
        pq.write_table(table, handle, compression="zstd")


def _dataset_root(path: str | os.PathLike[str]) -> Path:
    root = Path(path)
    if not root.exists():
        raise ResultsError(str(root), "no such results folder")
    if not root.is_dir():
        raise ResultsError(str(root), "not a folder (give the results folder, not a file)")
    return root


def _episode_parts(root: Path) -> list[tuple[str, Path]]:
    """(cell_id, path) of every episode part, sorted by path."""
    out: list[tuple[str, Path]] = []
    if not root.is_dir():
        return out
    for folder in sorted(root.glob(f"{PARTITION_COLUMN}=*")):
        if not folder.is_dir():
            continue
        for part in sorted(folder.iterdir()):
            match = _PART_RE.match(part.name)
            if match and part.is_file():
                out.append((match.group(1), part))
    return out


@contextlib.contextmanager
def _open_part(path: Path) -> Iterator[pq.ParquetFile]:
    """An open Parquet file, or ResultsError naming it (an empty or truncated file has no
    footer)."""
    with contextlib.suppress(OSError):
        if path.stat().st_size == 0:
            raise ResultsError(str(path), "empty file (0 bytes)")
    try:
        handle = pq.ParquetFile(path)
    except (OSError, pa.ArrowException) as exc:
        raise ResultsError(str(path), f"not a readable Parquet file ({exc})") from None
    with handle:
        yield handle


def _part_metadata(path: Path, handle: pq.ParquetFile) -> dict[str, Any]:
    raw = handle.schema_arrow.metadata or {}
    if METADATA_KEY not in raw:
        raise ResultsError(str(path), "not a uavsearch results part (no uavsearch metadata)")
    try:
        meta = json.loads(raw[METADATA_KEY])
    except ValueError:
        raise ResultsError(str(path), "corrupt uavsearch metadata (not JSON)") from None
    if not isinstance(meta, dict):
        raise ResultsError(str(path), "corrupt uavsearch metadata (not a JSON object)")
    return meta


def _read_part(part: Path, kind: str, cell_id: str, columns: list[str] | None = None) -> pa.Table:
    """Read one part and check it is ours: readable, metadata, schema version, schema, cell."""
    return _read_part_and_metadata(part, kind, cell_id, columns)[0]


def _read_part_and_metadata(
    part: Path, kind: str, cell_id: str, columns: list[str] | None = None
) -> tuple[pa.Table, dict[str, Any]]:
    with _open_part(part) as handle:
        meta = _part_metadata(part, handle)
        version = meta.get("schema_version")
        if version != SCHEMA_VERSION:
            raise ResultsError(
                str(part),
                f"schema version {version}, this uavsearch reads version {SCHEMA_VERSION}",
            )
        if meta.get("kind") != kind or meta.get("cell_id") != cell_id:
            raise ResultsError(
                str(part),
                f"holds {meta.get('kind')} of cell {meta.get('cell_id')}, "
                f"expected {kind} of cell {cell_id}",
            )
        if kind == "episodes":
            algorithm = part.parent.name.split("=", 1)[1]
            if meta.get("algorithm") != algorithm:
                raise ResultsError(
                    str(part),
                    f"holds algorithm {meta.get('algorithm')} but lies under {algorithm}",
                )
        try:  # every page decoded: a file damaged inside fails here
            table = handle.read(columns=columns, use_threads=False)
        except (OSError, pa.ArrowException) as exc:
            raise ResultsError(str(part), f"not a readable Parquet file ({exc})") from None
    expected = _KIND_SCHEMA[kind]
    if columns is not None:
        expected = pa.schema([expected.field(c) for c in columns])
    if not table.schema.remove_metadata().equals(expected):
        raise ResultsError(str(part), f"columns differ from the schema version {SCHEMA_VERSION}")
    if kind == "episodes" and len(table) == 0:
        raise ResultsError(str(part), "holds no episode rows")
    return table.replace_schema_metadata(None), meta


def _load_side(path: str | os.PathLike[str], kind: str, schema: pa.Schema, strict: bool):
    root = _dataset_root(path)
    folder = root / f"_{kind}"
    tables = []
    if folder.is_dir():
        for part in sorted(folder.iterdir()):
            match = _PART_RE.match(part.name)
            if not match:
                continue
            try:
                tables.append(_read_part(part, kind, match.group(1)))
            except ResultsError as exc:
                if strict:
                    raise
                warnings.warn(f"skipping {exc}", stacklevel=3)
    if not tables:
        return schema.empty_table().to_pandas()
    return pa.concat_tables(tables).to_pandas()


@functools.cache
def _package_versions() -> dict[str, str]:
    names = ("uavsearch", "numpy", "torch", "pandas", "pyarrow", "gymnasium", "pydantic")
    return provenance.package_versions(names)


@functools.cache
def _git_revision() -> dict[str, Any]:
    """The checkout's git revision and dirty flag, or "unknown" outside a git checkout."""
    revision, dirty = provenance.git_revision()
    return {"revision": revision or "unknown", "dirty": dirty}


def _cell_label(cell_id: str, cfg: RunConfig) -> dict[str, Any]:
    """What identifies an expected cell in the missing list."""
    scenario = getattr(cfg, "scenario", None)
    return {
        "cell_id": cell_id,
        "algorithm": cfg.algorithm,
        "seed": cfg.seed,
        "task": getattr(cfg, "task", "uavsearch"),
        "preset": "",
        "pairs": -1 if scenario is None else int(scenario.pairs),
        "detection_accuracy": math.nan if scenario is None else scenario.detection_accuracy,
        "jammer_power_w": math.nan if scenario is None else scenario.jammer_power_w,
    }


def _group_sort_key(group: Mapping[str, Any]) -> tuple:
    return (
        group["algorithm"],
        group["task"],
        group["scale"],
        group["preset"],
        group["pairs"],
        _nan_last(group["detection_accuracy"]),
        _nan_last(group["jammer_power_w"]),
        _nan_last(group["softmax_beta"]),
        group["config_hash"],
        json.dumps(group.get("run"), sort_keys=True),
    )


def _nan_last(x: float) -> tuple[bool, float]:
    return (math.isnan(x), 0.0 if math.isnan(x) else x)


def _scenario_text(group: Mapping[str, Any]) -> str:
    if group["pairs"] < 0:
        return "-"
    text = (
        f"K={group['pairs']} rho={_num(group['detection_accuracy'])} "
        f"Pj={_num(group['jammer_power_w'])}W"
    )
    return f"{group['preset']} {text}" if group["preset"] else text


def _num(x: float) -> str:
    return "-" if math.isnan(x) else f"{x:g}"


def _ranges(values: Sequence[int]) -> str:
    """[0, 1, 2, 5] -> "0-2,5"."""
    if not values:
        return ""
    spans, start, prev = [], values[0], values[0]
    for v in values[1:]:
        if v == prev + 1:
            prev = v
            continue
        spans.append(f"{start}-{prev}" if prev > start else f"{start}")
        start = prev = v
    spans.append(f"{start}-{prev}" if prev > start else f"{start}")
    return ",".join(spans)
