"""``uavsearch sweep SPEC --scale quick``: run a sweep spec's cells through Ray Tune (or serially).

Parsing only: the spec is :func:`uavsearch.spec.load_spec`, the run is
:func:`uavsearch.sweep.run_cells`, the dry run :func:`uavsearch.sweep.plan`. They are imported
inside the command, so ``uavsearch --help`` does not pay for importing torch and Ray.
"""

from __future__ import annotations

from pathlib import Path

import typer

from uavsearch.cli._common import DEVICE_HELP, EXIT_INTERRUPTED, user_errors

#: Exit status when the sweep ran but some cells failed or were left unfinished.
EXIT_INCOMPLETE = 1


def sweep(
    spec_file: Path = typer.Argument(..., help="Sweep spec, e.g. sweeps/accuracy.toml."),
    scale: str = typer.Option("quick", "--scale", help="smoke, quick or paper."),
    results_dir: Path | None = typer.Option(
        None,
        "--results",
        help="Results dataset folder (default results/<scale>/, shared by every spec of a "
        "scale so shared cells are computed once; beside the sweeps/ folder that holds the "
        "spec, else in the working directory). On a cluster: shared storage.",
    ),
    address: str | None = typer.Option(
        None,
        "--address",
        help="Join a Ray cluster ('auto' or head host:port; default RAY_ADDRESS if set, "
        "else a private local Ray). See docs/cluster.md for token auth.",
    ),
    connect_timeout: float = typer.Option(
        5.0, "--connect-timeout", help="Seconds to wait for the --address head to answer."
    ),
    max_concurrent: int | None = typer.Option(
        None, "--max-concurrent", help="At most this many trials at once (default: as CPUs allow)."
    ),
    cpus_per_trial: int = typer.Option(
        1, "--cpus-per-trial", help="CPUs (and torch threads) per trial."
    ),
    max_failures: int = typer.Option(
        1,
        "--max-failures",
        help="Retries of a failing cell (from its checkpoint) before it is recorded.",
    ),
    max_cells: int = typer.Option(
        10_000,
        "--max-cells",
        help="Refuse a spec with more cells than this (counted before any is built).",
    ),
    backend: str = typer.Option("ray", "--backend", help="ray or serial (in-process, no Ray)."),
    device: str = typer.Option("cpu", "--device", help=DEVICE_HELP),
    dry_run: bool = typer.Option(
        False,
        "--dry-run",
        help="Print the cells, the stacks and the estimated wall time; run and write nothing.",
    ),
    nodes: int | None = typer.Option(
        None, "--nodes", help="Cluster size for the dry run's N-node estimate (default 4)."
    ),
    quiet: bool = typer.Option(False, "--quiet", help="No per-cell progress lines."),
) -> None:
    """Run every cell of SPEC_FILE at --scale that the results folder does not hold yet.

    Re-running the same command resumes: finished cells are skipped, partly-done ones resume,
    damaged parts are moved to <results>/_damaged/ and recomputed. Added seeds or grid values
    run only the new cells. Ctrl-C stops at once (exit 130). Cluster use: docs/cluster.md.
    """
    with user_errors(interrupt_hint="re-run the same command to resume"):
        from uavsearch import sweep as sweep_module
        from uavsearch.spec import load_spec

        sweep_module.check_options(
            backend,
            max_concurrent,
            cpus_per_trial,
            max_failures,
            address,
            device=device,
            connect_timeout_s=connect_timeout,
        )
        device = sweep_module.resolve_device(device, backend, address)
        if max_cells < 1:
            raise _bad("max_cells", f"must be >= 1, got {max_cells}")
        if nodes is not None and not dry_run:  # it would be silently ignored
            raise _bad("nodes", "applies to --dry-run only (the estimate's cluster size)")
        nodes = DRY_RUN_NODES if nodes is None else nodes
        if nodes < 1:
            raise _bad("nodes", f"must be >= 1, got {nodes}")
        spec = load_spec(spec_file)
        # beside the spec's sweeps/ folder: a checkout's spec run from another folder finds
        # that checkout's committed results (they were retrained in ./results)
        root = _project_root(spec_file)
        target = results_dir if results_dir is not None else root / "results" / scale
        # the run's cells and their errors before any output; a dry run may show a grid above
        # --max-cells, which it only counts
        count = spec.cell_count(scale)
        cells = None if dry_run and count > max_cells else spec.cells(scale, max_cells=max_cells)
        from uavsearch import results as results_module
        from uavsearch.errors import UserInputError

        try:
            results_module.check_results_dir(target, "results")
        except UserInputError as exc:
            if not (dry_run and Path(target).is_dir()):
                raise
            # a dry run only reads (a committed or shared read-only folder): say it, go on
            typer.echo(f"warning: the run would be refused: {exc}", err=True)
        typer.echo(
            f"{spec.name} ({spec_file}, spec {spec.spec_hash()}) at scale {scale}: "
            f"{count:,} cells -> {target}",
            err=True,
        )
        if dry_run:  # the real run's checks came first: a dry run that passes, runs
            split = backend == "ray" and device == "cpu"  # as run_cells forms its trials
            text = sweep_module.dry_run_text(
                spec,
                scale,
                target,
                max_cells,
                nodes,
                split,
                cpus_per_trial=cpus_per_trial,
                max_concurrent=max_concurrent,
                serial=backend == "serial",
            )
            typer.echo(text)
            return
        assert cells is not None  # not a dry run: spec.cells refused a grid above --max-cells
        try:
            summary = sweep_module.run_cells(
                cells,
                target,
                address=address,
                max_concurrent=max_concurrent,
                cpus_per_trial=cpus_per_trial,
                max_failures=max_failures,
                backend=backend,
                progress=not quiet,
                connect_timeout_s=connect_timeout,
                device=device,
            )
        except sweep_module.SweepInterrupted as stop:
            typer.echo(stop.summary.format(), err=True)
            raise typer.Exit(code=EXIT_INTERRUPTED) from None
    typer.echo(summary.format())
    if not summary.ok:
        raise typer.Exit(code=EXIT_INCOMPLETE)


#: the dry run's N-node estimate without --nodes
DRY_RUN_NODES = 4


def _project_root(spec_file: Path) -> Path:
    """The folder holding the ``sweeps/`` folder the spec lies in (``sweeps/x.toml``,
    ``sweeps/recipe_v3_tuned/x.toml``), else the working directory."""
    for folder in Path(spec_file).resolve().parents:
        if folder.name == "sweeps":
            return folder.parent
    return Path(".")


def _bad(field: str, message: str) -> Exception:
    from uavsearch.errors import UserInputError

    return UserInputError(field, message)


def register(app: typer.Typer) -> None:
    """Add the ``sweep`` command to the uavsearch app."""
    app.command("sweep")(sweep)
