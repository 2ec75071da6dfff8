"""``uavsearch figure <name>``, ``uavsearch claims`` and ``uavsearch reproduce``.

Parsing and delegation only: figures are :func:`uavsearch.figures.render`, the claims table is
:mod:`uavsearch.claims`, the sweep is :func:`uavsearch.sweep.run_cells` (imported inside the
command so ``uavsearch --help`` does not import torch or Ray).
"""

from __future__ import annotations

import json
import os
import platform
import shlex
import time
from pathlib import Path
from typing import Any

import typer

from uavsearch.cli._common import DEVICE_HELP, table_console, user_errors
from uavsearch.cli.sweep_cmds import DRY_RUN_NODES
from uavsearch.errors import ResultsError, UserInputError

#: Exit status when something ran but cells failed, were missing, or a figure could not render.
EXIT_INCOMPLETE = 1
#: = uavsearch.figures.FIGURES (not imported here: matplotlib would slow down --help)
FIGURE_NAMES = ("convergence", "accuracy", "pairs", "jammer", "beta", "trajectory")
REPRODUCE_TARGETS = ("all", "convergence", "accuracy", "pairs", "jammer", "beta")
#: target -> (specs whose cells it needs, figures it renders, whether it writes the claims)
_PLAN: dict[str, tuple[tuple[str, ...], tuple[str, ...], bool]] = {
    "all": (
        ("convergence", "accuracy", "pairs", "jammer", "beta"),
        ("convergence", "trajectory", "accuracy", "pairs", "jammer", "beta"),
        True,
    ),
    "convergence": (("convergence",), ("convergence", "trajectory"), False),
    "accuracy": (("accuracy",), ("accuracy",), True),
    "pairs": (("pairs",), ("pairs",), False),
    "jammer": (("jammer",), ("jammer",), False),
    "beta": (("beta",), ("beta",), False),
}


def _command(*words: Any, **options: Any) -> str:
    """The equivalent command line, recorded in manifests (deterministic, unlike sys.argv)."""
    parts = ["uavsearch", *map(str, words)]
    for key, value in options.items():
        if value is None or value is False:
            continue
        flag = "--" + key.replace("_", "-")
        parts += [flag] if value is True else [flag, str(value)]
    return shlex.join(parts)


def _figure_command(name: str):
    def command(
        results_dir: Path = typer.Option(..., "--results", help="Results dataset folder."),
        out_dir: Path = typer.Option(Path("figures"), "--out", help="Output folder."),
        spec: Path | None = typer.Option(
            None, "--spec", help="Sweep spec (default sweeps/<spec of this figure>.toml)."
        ),
        scale: str = typer.Option("quick", "--scale", help="smoke, quick or paper."),
        allow_missing: bool = typer.Option(
            False, "--allow-missing", help="Render even if some of the spec's cells are missing."
        ),
        # options of one figure only are hidden from the others' --help (still refused there)
        seed: int | None = typer.Option(
            None,
            "--seed",
            help="trajectory only: which seed's episode (default: lowest).",
            hidden=name != "trajectory",
        ),
        x_axis: str = typer.Option(
            "episodes",
            "--x-axis",
            help="convergence only: episodes (training episodes, the paper's) or env-steps "
            "(training env steps: for runs under a floor of env steps).",
            hidden=name != "convergence",
        ),
        overwrite: bool = typer.Option(
            False,
            "--overwrite",
            help="Replace this figure in --out even if it was made from another results "
            "folder or scale (otherwise refused).",
        ),
    ) -> None:
        with user_errors():
            from uavsearch import figures

            if seed is not None and name != "trajectory":
                raise UserInputError("seed", "only the trajectory figure takes --seed")
            spec_path = spec if spec is not None else figures.default_spec_path(name)
            cmd = _command(
                "figure",
                name,
                results=results_dir,
                out=out_dir,
                spec=spec_path,
                scale=scale,
                allow_missing=allow_missing,
                seed=seed,
                x_axis=None if x_axis == "episodes" else x_axis,
            )
            rendered = figures.render(
                name,
                results_dir,
                out_dir,
                spec_path,
                scale,
                cmd,
                allow_missing,
                seed,
                overwrite=overwrite,
                x_axis=x_axis,
            )
        typer.echo(f"wrote {rendered.png}, {rendered.pdf}, {rendered.manifest}")

    command.__doc__ = {
        "convergence": "Paper Fig 2: eval average uncertainty vs training episodes, 95% CI (seeds).",
        "accuracy": "Paper Fig 3: final avg uncertainty vs detection accuracy, baselines, bound.",
        "pairs": "Paper Fig 4: final average uncertainty vs number of pairs, baselines, bound.",
        "jammer": "New: final average uncertainty vs jammer power, baselines, bound.",
        "beta": "New: MA-SD3 final average uncertainty vs its softmax beta (choice of beta).",
        "trajectory": "New: 3D paths of pairs and jammer over the final map, MA-SD3 vs greedy.",
    }[name]
    return command


SWEEPS_HELP = (
    "Folder of the spec files (default: sweeps/ in the working directory if there, else the "
    "checkout's sweeps/, so any working directory works)."
)


def spec_path(name: str, sweeps_dir: Path | None) -> Path:
    """``<sweeps_dir>/<name>.toml``; without ``sweeps_dir`` the figure's default spec.

    The default is found in the working directory's ``sweeps/``, else next to the package (the
    checkout), so ``claims`` and ``reproduce`` run from any working directory.
    """
    if sweeps_dir is not None:
        return sweeps_dir / f"{name}.toml"
    from uavsearch import figures

    return figures.default_spec_path(name)


def diagnostics_cmd(
    results_dir: Path = typer.Option(..., "--results", help="Results dataset folder."),
    out_dir: Path = typer.Option(Path("figures"), "--out", help="Output folder."),
    spec: Path | None = typer.Option(None, "--spec", help="Draw the cells of this sweep spec."),
    scale: str | None = typer.Option(
        None, "--scale", help="Scale of --spec's cells (default quick; with --cell, theirs)."
    ),
    cell: list[str] = typer.Option([], "--cell", metavar="CELL_ID", help="A cell id (repeatable)."),
    algo: str | None = typer.Option(
        None, "--algo", help="Only this learner (needed when the selection holds several)."
    ),
    overwrite: bool = typer.Option(
        False, "--overwrite", help="Replace diagnostics made from another folder or scale."
    ),
) -> None:
    """Learning diagnostics of a sweep's (or some cells') learners over training.

    Saturation per action dim, move directions and reversals, cells per pair vs slots,
    Q(t=0) vs Monte-Carlo return, discards and offloading.
    """
    with user_errors():
        from uavsearch import figures

        cmd = _command(
            "figure", "diagnostics", results=results_dir, out=out_dir, spec=spec, scale=scale
        )
        cmd += "".join(f" --cell {c}" for c in cell) + (f" --algo {algo}" if algo else "")
        rendered = figures.render_diagnostics(
            results_dir, out_dir, spec, scale, cell, algo, cmd, overwrite=overwrite
        )
    typer.echo(f"wrote {rendered.png}, {rendered.pdf}, {rendered.manifest}")


def _spec_paths(sweeps_dir: Path | None) -> dict[str, Path]:
    from uavsearch.claims import CLAIM_SWEEPS

    if sweeps_dir is not None and not sweeps_dir.is_dir():  # (a missing spec in it is fine)
        raise UserInputError("sweeps", f"{sweeps_dir} is not a folder; pass a folder of specs")
    return {name: spec_path(name, sweeps_dir) for name in CLAIM_SWEEPS}


def claims(
    results_dir: Path = typer.Option(..., "--results", help="Results dataset folder."),
    out_dir: Path = typer.Option(Path("figures"), "--out", help="Output folder for claims.md."),
    scale: str = typer.Option("quick", "--scale", help="smoke, quick or paper."),
    sweeps_dir: Path | None = typer.Option(None, "--sweeps", help=SWEEPS_HELP),
    overwrite: bool = typer.Option(
        False,
        "--overwrite",
        help="Replace claims.md/json in --out even if made from another results folder or scale.",
    ),
) -> None:
    """MA-SD3's reduction of final average uncertainty vs each baseline, against the paper."""
    with user_errors():
        from uavsearch import claims as claims_module
        from uavsearch import figures, results

        results.check_writable(out_dir, "out")
        spec_files = _spec_paths(sweeps_dir)
        figures.check_overwrite(
            out_dir, ["claims"], results_dir, scale, overwrite, specs={"claims": spec_files}
        )
        report = claims_module.build_claims(results_dir, scale, spec_files)
        md, js = claims_module.write_claims(report, out_dir, overwrite=overwrite)
    table_console().print(claims_module.rich_table(report))
    typer.echo(f"wrote {md}, {js}")
    gaps = {sweep: n for sweep, n in report.missing_cells.items() if n}
    if gaps:  # the claims use the cells there are (a figure refuses without --allow-missing)
        counts = ", ".join(f"{sweep} {n}" for sweep, n in gaps.items())
        typer.echo(
            f"warning: the claims leave out {sum(gaps.values())} missing or damaged cells "
            f"({counts}); `uavsearch results --results {results_dir} --spec <the sweep's spec> "
            f"--scale {scale}` names them",
            err=True,
        )


def reproduce_cells(
    target: str, scale: str, sweeps_dir: Path | None
) -> tuple[dict[str, Any], dict[str, Path]]:
    """The union of the target's spec cells (cell id -> RunConfig, each shared cell once) and
    the spec file of each of its sweeps."""
    from uavsearch.spec import load_spec

    if target not in REPRODUCE_TARGETS:
        raise UserInputError(
            "target", f"unknown {target!r}; choose one of {', '.join(REPRODUCE_TARGETS)}"
        )
    cells: dict[str, Any] = {}
    spec_files = {}
    for name in _PLAN[target][0]:
        path = spec_path(name, sweeps_dir)
        if not path.is_file():
            raise UserInputError("sweeps", f"{path} not found; pass --sweeps <folder of specs>")
        for cfg in load_spec(path).cells(scale):
            cells.setdefault(cfg.cell_id(), cfg)
        spec_files[name] = path
    return cells, spec_files


def run_reproduce(
    target: str,
    scale: str,
    results_dir: Path,
    out_dir: Path,
    max_concurrent: int | None,
    backend: str,
    sweeps_dir: Path | None,
    progress: bool = True,
    overwrite: bool = False,
    device: str = "cpu",
    address: str | None = None,
) -> dict[str, Any]:
    """Run the union of the target's spec cells once, then every figure and the claims table.

    ``device`` and ``address`` are :func:`uavsearch.sweep.run_cells`'s (where the stacks train;
    the Ray cluster to join).

    Before any work: the specs are read, the output folders checked writable, and outputs in
    ``out_dir`` made from another dataset or scale refused (unless ``overwrite``). The code
    revision is taken once, at the start, ignoring changes inside ``out_dir`` and
    ``results_dir`` (this call's own outputs), and recorded in every manifest.

    Returns the timing/outcome record of this call. ``out_dir/reproduce_timing.json`` keeps
    the record of the run that computed cells at its top level; a call that computed nothing
    (a re-render) is appended to its ``rerenders`` list instead of replacing it
    (:func:`merge_timing`).
    """
    from uavsearch import claims as claims_module
    from uavsearch import figures, provenance, results

    t_start = time.perf_counter()
    cells, spec_files = reproduce_cells(target, scale, sweeps_dir)
    _, figure_names, with_claims = _PLAN[target]
    results.check_writable(results_dir, "results")
    results.check_writable(out_dir, "out")
    _check_outputs(target, scale, results_dir, out_dir, spec_files, overwrite)
    revision = figures.code_revision([out_dir, results_dir])  # before this call writes anything
    from uavsearch.sweep import run_cells

    t0 = time.perf_counter()
    try:
        summary = run_cells(
            list(cells.values()),
            results_dir,
            max_concurrent=max_concurrent,
            backend=backend,
            progress=progress,
            device=device,
            address=address,
        )
    except KeyboardInterrupt as stop:  # sweep.SweepInterrupted carries what was finished
        done = getattr(stop, "summary", None)
        if done is not None:
            typer.echo(done.format(), err=True)
        raise
    if getattr(summary, "interrupted", False):  # Ray Tune stopped on Ctrl-C and returned
        raise KeyboardInterrupt
    record: dict[str, Any] = {
        "target": target,
        "scale": scale,
        "backend": backend,
        "device": summary.device,
        **provenance.folder_record(results_dir),
        "cells": len(cells),
        "cells_skipped": summary.skipped,
        "cells_finished_now": len(summary.finished),
        "cells_failed": sorted(summary.failed),
        "cells_incomplete": sorted(summary.incomplete),
        "code_revision": revision,
        "machine": {
            "cpus": os.cpu_count(),
            "platform": platform.platform(),
            "python": platform.python_version(),
        },
        "stages_s": {"sweep": round(time.perf_counter() - t0, 3)},
        "figures": {},
        "errors": {},
    }
    for name in figure_names:
        t0 = time.perf_counter()
        spec_file = spec_files["convergence" if name == "trajectory" else name]
        cmd = _command(
            "figure",
            name,
            results=results_dir,
            out=out_dir,
            spec=spec_file,
            scale=scale,
            allow_missing=True,
        )
        try:
            rendered = figures.render(
                name,
                results_dir,
                out_dir,
                spec_file,
                scale,
                cmd,
                True,
                overwrite=overwrite,
                revision=revision,
            )
            record["figures"][name] = str(rendered.png)
        except ResultsError as exc:  # e.g. every cell of this figure failed: go on, report
            record["errors"][name] = str(exc)
        record["stages_s"][f"figure:{name}"] = round(time.perf_counter() - t0, 3)
    if with_claims:
        t0 = time.perf_counter()
        try:
            report = claims_module.build_claims(results_dir, scale, _spec_paths(sweeps_dir))
            md, _ = claims_module.write_claims(
                report, out_dir, overwrite=overwrite, revision=revision
            )
            record["claims"] = str(md)
            record["claims_table"] = report
        except ResultsError as exc:
            record["errors"]["claims"] = str(exc)
        record["stages_s"]["claims"] = round(time.perf_counter() - t0, 3)
    record["stages_s"]["total"] = round(time.perf_counter() - t_start, 3)
    record["ok"] = summary.ok and not record["errors"]
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    payload = {k: v for k, v in record.items() if k != "claims_table"}
    timing = out / "reproduce_timing.json"
    previous = None
    if timing.is_file():
        try:
            previous = json.loads(timing.read_text())
        except ValueError:
            previous = None
    merged = merge_timing(previous, payload)
    timing.write_text(json.dumps(merged, indent=2, sort_keys=True) + "\n")
    return record


#: re-render records kept in ``reproduce_timing.json`` (the computing runs are all kept)
RERENDERS_KEPT = 5


def merge_timing(previous: dict[str, Any] | None, current: dict[str, Any]) -> dict[str, Any]:
    """The ``reproduce_timing.json`` after ``current``: the computing run's record is kept.

    A call that computed no cell (every cell already finished: a re-render) is appended to
    the ``rerenders`` list of the record that computed them, which keeps the last
    :data:`RERENDERS_KEPT` (a committed folder re-rendered on every fresh clone would grow
    without end). A call that computed cells becomes the top-level record; the previous
    computing record moves into ``earlier_runs``.
    """
    if previous is None or not isinstance(previous, dict) or "cells_finished_now" not in previous:
        return {**current, "rerenders": [], "earlier_runs": []}
    if current.get("cells_finished_now", 0) == 0:
        rerenders = [*previous.get("rerenders", []), current][-RERENDERS_KEPT:]
        return {**previous, "rerenders": rerenders}
    earlier = [*previous.get("earlier_runs", [])]
    earlier.append({k: v for k, v in previous.items() if k not in ("earlier_runs",)})
    return {**current, "rerenders": [], "earlier_runs": earlier}


def reproduce(
    target: str = typer.Argument(
        "all", help="all, convergence, accuracy, pairs, jammer or beta (all = every one)."
    ),
    scale: str = typer.Option("quick", "--scale", help="smoke, quick or paper."),
    results_dir: Path | None = typer.Option(
        None,
        "--results",
        help="Results dataset folder (default results/<scale>/ beside the specs' sweeps/: in "
        "the working directory if it has sweeps/, else in the checkout).",
    ),
    out_dir: Path | None = typer.Option(
        None, "--out", help="Output folder (default figures/ beside the default --results)."
    ),
    max_concurrent: int | None = typer.Option(
        None, "--max-concurrent", help="At most this many cells at once (default: as CPUs allow)."
    ),
    backend: str = typer.Option("ray", "--backend", help="ray or serial (in-process, no Ray)."),
    address: str | None = typer.Option(
        None,
        "--address",
        help="Join a Ray cluster ('auto' or head host:port; default RAY_ADDRESS if set, "
        "else a private local Ray). See docs/cluster.md.",
    ),
    device: str = typer.Option("cpu", "--device", help=DEVICE_HELP),
    sweeps_dir: Path | None = typer.Option(None, "--sweeps", help=SWEEPS_HELP),
    quiet: bool = typer.Option(False, "--quiet", help="No per-cell progress lines."),
    overwrite: bool = typer.Option(
        False,
        "--overwrite",
        help="Replace figures/claims in --out even if made from another results folder or "
        "scale (otherwise refused before any work).",
    ),
    dry_run: bool = typer.Option(
        False,
        "--dry-run",
        help="Print the cells of all the target's sweeps (shared cells once), the stacks and "
        "the estimated wall time; run and write nothing.",
    ),
    nodes: int | None = typer.Option(
        None, "--nodes", help="Cluster size for the dry run's N-node estimate (default 4)."
    ),
) -> None:
    """Run the sweeps of TARGET once (resumable, shared cells once), then its figures; the
    claims too for all and accuracy (the paper states its reductions over the accuracy sweep).

    Prints a per-stage wall-time breakdown and writes it to <out>/reproduce_timing.json. Exit
    status 1 when cells failed or a figure could not be rendered (the rest is still written).
    """
    with user_errors("re-run the same command to resume"):
        from uavsearch import figures, sweep

        sweep.check_options(backend, max_concurrent, 1, 1, address, device=device)
        root = figures.default_project_root()
        target_dir = results_dir if results_dir is not None else root / "results" / scale
        out_dir = out_dir if out_dir is not None else root / "figures"
        if nodes is not None and not dry_run:  # it would be silently ignored
            raise UserInputError("nodes", "applies to --dry-run only (the estimate's cluster size)")
        if dry_run:  # the real run's checks first: a dry run that passes, runs
            from uavsearch import results

            results.check_results_dir(target_dir, "results")
            results.check_writable(out_dir, "out")
            split = backend == "ray" and sweep.resolve_device(device, backend, address) == "cpu"
            _reproduce_dry_run(
                target,
                scale,
                target_dir,
                sweeps_dir,
                DRY_RUN_NODES if nodes is None else nodes,
                split,
                out_dir,
                overwrite,
                max_concurrent=max_concurrent,
                serial=backend == "serial",
            )
            return
        record = run_reproduce(
            target,
            scale,
            target_dir,
            out_dir,
            max_concurrent,
            backend,
            sweeps_dir,
            not quiet,
            overwrite,
            device,
            address,
        )
    from rich.table import Table

    console = table_console()
    if "claims_table" in record:
        from uavsearch import claims as claims_module

        console.print(claims_module.rich_table(record["claims_table"]))
    table = Table(title=f"reproduce {target} at scale {scale}: wall time per stage")
    table.add_column("stage")
    table.add_column("seconds", justify="right")
    for stage, seconds in record["stages_s"].items():
        table.add_row(stage, f"{seconds:.1f}")
    console.print(table)
    typer.echo(
        f"cells: {record['cells']} ({record['cells_skipped']} already done, "
        f"{record['cells_finished_now']} run now, {len(record['cells_failed'])} failed, "
        f"{len(record['cells_incomplete'])} unfinished)"
    )
    for name, error in record["errors"].items():
        typer.echo(f"not rendered: {name}: {error}", err=True)
    typer.echo(f"wrote {Path(out_dir) / 'reproduce_timing.json'}")
    if not record["ok"]:
        raise typer.Exit(code=EXIT_INCOMPLETE)


def _check_outputs(
    target: str,
    scale: str,
    results_dir: Path,
    out_dir: Path,
    spec_files: dict[str, Path],
    overwrite: bool,
) -> None:
    """Refuse outputs in ``out_dir`` made from another dataset, scale or spec (before any
    work; a dry run prints the estimate, then warns that the run would be refused)."""
    from uavsearch import figures

    _, figure_names, with_claims = _PLAN[target]
    outputs = [*figure_names, *(["claims"] if with_claims else []), "reproduce_timing"]
    planned: dict[str, dict[str, str | Path]] = {
        name: {"": spec_files["convergence" if name == "trajectory" else name]}
        for name in figure_names
    }
    if with_claims:
        planned["claims"] = dict(spec_files)
    figures.check_overwrite(out_dir, outputs, results_dir, scale, overwrite, specs=planned)


def _reproduce_dry_run(
    target: str,
    scale: str,
    results_dir: Path,
    sweeps_dir: Path | None,
    nodes: int,
    split: bool,
    out_dir: Path,
    overwrite: bool,
    *,
    max_concurrent: int | None = None,
    serial: bool = False,
) -> None:
    from uavsearch import cost
    from uavsearch.sweep import cells_dry_run_lines

    if nodes < 1:
        raise UserInputError("nodes", f"must be >= 1, got {nodes}")
    cells, spec_files = reproduce_cells(target, scale, sweeps_dir)
    refusal = None  # the run would refuse --out: said after the estimate, which is still asked
    try:
        _check_outputs(target, scale, results_dir, out_dir, spec_files, overwrite)
    except UserInputError as exc:
        refusal = exc
    specs = ", ".join(str(path) for path in spec_files.values())
    typer.echo(f"reproduce {target} at scale {scale}: the sweeps {specs}")
    cores = cost.available_cores()
    lines = cells_dry_run_lines(
        list(cells.values()),
        results_dir,
        cores,
        nodes,
        split=split,
        max_concurrent=max_concurrent,
        serial=serial,
    )
    typer.echo("\n".join(lines))
    typer.echo(
        "(rendering the figures and claims once the cells are trained is not counted: seconds)"
    )
    if refusal is not None:
        typer.echo(
            f"warning: the run itself would be refused: --{refusal.field}: {refusal.message}",
            err=True,
        )


def register(app: typer.Typer) -> None:
    """Add ``figure <name>``, ``claims`` and ``reproduce`` to the uavsearch app."""
    figure_app = typer.Typer(
        help="Render one figure (PNG + PDF + JSON manifest) from a results folder.",
        no_args_is_help=True,
        rich_markup_mode=None,
    )
    for name in FIGURE_NAMES:
        figure_app.command(name)(_figure_command(name))
    figure_app.command("diagnostics")(diagnostics_cmd)
    app.add_typer(figure_app, name="figure")
    app.command("claims")(claims)
    app.command("reproduce")(reproduce)
