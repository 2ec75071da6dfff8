"""Shared CLI plumbing: one-line errors naming the option as typed, exit 2 / 130, path checks."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path

import typer

from uavsearch.errors import UserInputError

#: Exit status of bad input.
EXIT_BAD_INPUT = 2
#: Exit status after Ctrl-C (128 + SIGINT), the shell convention.
EXIT_INTERRUPTED = 130

#: ``--device`` of the commands that run sweeps (sweep.resolve_device says what auto picks).
DEVICE_HELP = (
    "cpu, cuda (each trial, a stack of seeds, gets one GPU) or auto (cuda if this machine "
    "has a GPU, else cpu; not with a cluster)."
)
#: the width of a table printed into a pipe or a log (a terminal's own width otherwise)
PIPE_WIDTH = 200


def table_console():  # -> rich.console.Console (imported here so --help stays fast)
    """A rich console on stdout whose tables are not cut to 80 columns in a pipe or a log (rich
    falls back to 80 there, which truncated the scenario columns); ``COLUMNS`` still wins."""
    import os
    import sys

    from rich.console import Console

    piped = not sys.stdout.isatty() and not os.environ.get("COLUMNS")
    return Console(width=PIPE_WIDTH) if piped else Console()


#: Library field names whose command-line option is spelled differently.
FIELD_ALIASES = {
    "algorithm": "algo",
    "softmax_beta": "beta",
    "checkpoint_dir": "checkpoint",
    "results_dir": "results",
    "dataset": "results",
    "out_dir": "out",
    "spec_file": "spec",
    "sweeps_dir": "sweeps",
}
#: Prefixes the library puts before a field of a nested config (``learner:softmax_beta``).
_NESTED_PREFIXES = ("learner:", "scenario:", "learner.", "scenario.")


def _command_options() -> dict[str, str]:
    """Field-like key -> the option as the user types it, for the command being run."""
    try:  # typer >= 0.26 vendors click; its context stack is not re-exported
        from typer._click.globals import get_current_context
    except ImportError:  # pragma: no cover - an older typer on top of click
        from click import get_current_context  # type: ignore[no-redef]
    ctx = get_current_context(silent=True)
    if ctx is None:
        return {}
    options: dict[str, str] = {}
    for param in ctx.command.params:
        longs = [o for o in getattr(param, "opts", []) if o.startswith("--")]
        if not longs or getattr(param, "param_type_name", "") != "option":
            continue
        for opt in longs:
            options.setdefault(opt[2:].replace("-", "_"), opt)
        if param.name:
            options.setdefault(param.name, longs[0])
    return options


def option_name(field: str, options: dict[str, str] | None = None) -> str:
    """The option (``--beta``) a library field (``learner:softmax_beta``) came from, else field.

    Fields that are not options of the running command (a spec file's ``path:key``, ``figure``)
    are returned unchanged.
    """
    options = _command_options() if options is None else options
    key = field
    for prefix in _NESTED_PREFIXES:
        if key.startswith(prefix):
            key = key[len(prefix) :]
            break
    key = key.lstrip("-").replace("-", "_")
    for candidate in (key, FIELD_ALIASES.get(key, "")):
        if candidate and candidate in options:
            return options[candidate]
    return field


@contextlib.contextmanager
def user_errors(interrupt_hint: str | None = None) -> Iterator[None]:
    """Wrap a command body: bad input -> ``error: <option>: <message>``, exit 2; Ctrl-C -> 130.

    The option is named as the user typed it (``--beta``, not ``learner:softmax_beta``).
    ``interrupt_hint``: what to tell the user after Ctrl-C (default: nothing was written).
    """
    try:
        yield
    except UserInputError as exc:
        typer.echo(f"error: {option_name(exc.field)}: {exc.message}", err=True)
        raise typer.Exit(code=EXIT_BAD_INPUT) from None
    except KeyboardInterrupt:
        typer.echo(f"interrupted; {interrupt_hint or 'nothing was written'}", err=True)
        raise typer.Exit(code=EXIT_INTERRUPTED) from None


def check_results_dir(path: Path, field: str) -> None:
    """:func:`uavsearch.results.check_results_dir` (a results dataset's folder), imported here
    so ``--help`` stays fast."""
    from uavsearch.results import check_results_dir as library_check

    library_check(path, field)


def check_writable(path: Path, field: str) -> None:
    """Refuse, before any work, a folder that cannot be created or written (creates nothing).

    :func:`uavsearch.results.check_writable`, imported here so ``--help`` stays fast.
    """
    from uavsearch.results import check_writable as library_check

    library_check(path, field)
