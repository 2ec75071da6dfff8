"""The ``uavsearch`` command line. Parsing only: every command delegates to a library function.

Commands are registered from one module per concern (``env_cmds``, ``train_cmds``,
``sweep_cmds``, ``figure_cmds``); each exposes ``register(app)``.
"""

from __future__ import annotations

import importlib
import sys

import typer

from uavsearch.errors import UserInputError

# typer >= 0.26 vendors click; its UsageError is the base of every parse error
UsageError: type[Exception] = typer.BadParameter.__mro__[1]

app = typer.Typer(
    name="uavsearch",
    help="Simulate, train, sweep and reproduce the MA-SD3 target-search paper's figures.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    # plain help: rich markup would eat units such as "[s]" and print "<bool>" after flags
    rich_markup_mode=None,
)


def _print_version(value: bool) -> None:
    if not value:
        return
    from importlib.metadata import PackageNotFoundError, version

    try:
        mine = version("uavsearch")
    except PackageNotFoundError:  # run from a source tree that is not installed
        mine = "unknown"
    typer.echo(f"uavsearch {mine} (Python {sys.version.split()[0]})")
    raise typer.Exit()


@app.callback()
def _root(
    show_version: bool = typer.Option(
        False,
        "--version",
        callback=_print_version,
        is_eager=True,
        help="Print the version and exit.",
    ),
) -> None:
    """Simulate, train, sweep and reproduce the MA-SD3 target-search paper's figures."""


_COMMAND_MODULES = ("env_cmds", "train_cmds", "sweep_cmds", "figure_cmds", "research_cmds")

for _name in _COMMAND_MODULES:
    try:
        _module = importlib.import_module(f"uavsearch.cli.{_name}")
    except ModuleNotFoundError as exc:  # a command group not written yet
        if exc.name != f"uavsearch.cli.{_name}":
            raise
        continue
    _module.register(app)


def main() -> None:
    """Console-script entry point: every bad input ends in one ``error: ...`` line and exit 2;
    SIGTERM stops a command as Ctrl-C does."""
    from uavsearch.runtime import terminate_as_interrupt

    with terminate_as_interrupt():
        code = _main()
    sys.exit(code)


#: the options that take a file or folder: an empty value would mean the working directory
PATH_OPTIONS = ("--results", "--out", "--checkpoint", "--spec", "--sweeps")


def check_empty_paths(args: list[str]) -> None:
    """Refuse ``--results ''`` (or ``--results=``) before any work: click reads an empty path
    as the working directory, and a run would write its dataset there."""
    if "--help" in args:
        return  # the help, whatever else is on the line
    for i, arg in enumerate(args):
        name, eq, value = arg.partition("=")
        if name not in PATH_OPTIONS:
            continue
        if (eq and not value.strip()) or (not eq and i + 1 < len(args) and not args[i + 1].strip()):
            raise UserInputError(name, "empty path; give a file or folder name")


def _main() -> int:
    try:
        check_empty_paths(sys.argv[1:])
        code = app(prog_name="uavsearch", standalone_mode=False)
    except UsageError as exc:  # typer/click parse errors: unknown option, bad type, ...
        ctx = getattr(exc, "ctx", None)
        message = exc.format_message()  # type: ignore[attr-defined]
        # no arguments at all (``uavsearch``, ``uavsearch figure``): the help, not an "error:"
        # line; exit 2 as click does (a script that forgot its command still fails)
        bare = type(exc).__name__ == "NoArgsIsHelpError" or not message
        if bare and ctx is not None:
            typer.echo(ctx.get_help())
        else:
            hint = f" (see: {ctx.command_path} --help)" if ctx is not None else ""
            typer.echo(f"error: {message}{hint}", err=True)
        return 2
    except typer.Abort:
        typer.echo("aborted", err=True)
        return 130
    except UserInputError as exc:
        typer.echo(f"error: {exc}", err=True)
        return 2
    return code if isinstance(code, int) else 0
