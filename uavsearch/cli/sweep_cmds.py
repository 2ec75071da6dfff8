"""``uavsearch sweep SPEC --scale quick``: run a sweep spec's cells through Ray Tune (or serially).

Parsing only: the spec is :func:`uavsearch.spec.load_spec`, the run is
:func:`uavsearch.sweep.run_cells`. Both are imported inside the command, so ``uavsearch --help``
does not pay for importing torch and Ray.
"""

from __future__ import annotations

from pathlib import Path

import typer

from uavsearch.cli._common import user_errors

#: Exit status when the sweep ran but some cells failed or were left unfinished.
EXIT_INCOMPLETE = 1
EXIT_INTERRUPTED = 130


def sweep(
    spec_file: Path = typer.Argument(..., help="Sweep spec, e.g. sweeps/accuracy.toml."),
    scale: str = typer.Option("quick", "--scale", help="smoke, quick or paper."),
    results_dir: Path | None = typer.Option(
        None,
        "--results",
        help="Results dataset folder (default results/<scale>/, shared by every spec of a "
        "scale so shared cells are computed once). On a cluster: shared storage.",
    ),
    address: str | None = typer.Option(
        None,
        "--address",
        help="Join a Ray cluster ('auto' or head host:port; default RAY_ADDRESS if set, "
        "else a private local Ray). See docs/cluster.md for token auth.",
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
    backend: str = typer.Option("ray", "--backend", help="ray or serial (in-process, no Ray)."),
    quiet: bool = typer.Option(False, "--quiet", help="No per-cell progress lines."),
) -> None:
    """Run every cell of SPEC_FILE at --scale that the results folder does not hold yet.

    Re-running the same command resumes: finished cells are skipped, partly-done ones resume.
    Added seeds or grid values run only the new cells. Cluster use: docs/cluster.md.
    """
    with user_errors():
        from uavsearch.spec import load_spec
        from uavsearch.sweep import check_options, run_cells

        check_options(backend, max_concurrent, cpus_per_trial, max_failures, address)
        spec = load_spec(spec_file)
        cells = spec.cells(scale)
        target = results_dir if results_dir is not None else Path("results") / scale
        typer.echo(
            f"{spec.name} ({spec_file}, spec {spec.spec_hash()}) at scale {scale}: "
            f"{len(cells)} cells -> {target}",
            err=True,
        )
        try:
            summary = run_cells(
                cells,
                target,
                address=address,
                max_concurrent=max_concurrent,
                cpus_per_trial=cpus_per_trial,
                max_failures=max_failures,
                backend=backend,
                progress=not quiet,
            )
        except KeyboardInterrupt:  # serial backend (Ray Tune handles Ctrl-C itself)
            typer.echo("interrupted: re-run the same command to resume", err=True)
            raise typer.Exit(code=EXIT_INTERRUPTED) from None
    typer.echo(summary.format())
    if not summary.ok:
        raise typer.Exit(code=EXIT_INCOMPLETE)


def register(app: typer.Typer) -> None:
    """Add the ``sweep`` command to the uavsearch app."""
    app.command("sweep")(sweep)
