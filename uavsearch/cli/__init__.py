"""The ``uavsearch`` command line. Parsing only: every command delegates to a library function.

Commands are registered from one module per concern (``env_cmds``, ``train_cmds``,
``sweep_cmds``, ``figure_cmds``); each exposes ``register(app)``.
"""

from __future__ import annotations

import importlib
import sys

import typer

from uavsearch.errors import UserInputError

app = typer.Typer(
    name="uavsearch",
    help="Simulate, train, sweep and reproduce the MA-SD3 target-search paper's figures.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

_COMMAND_MODULES = ("env_cmds", "train_cmds", "sweep_cmds", "figure_cmds")

for _name in _COMMAND_MODULES:
    try:
        _module = importlib.import_module(f"uavsearch.cli.{_name}")
    except ModuleNotFoundError as exc:  # a command group not written yet
        if exc.name != f"uavsearch.cli.{_name}":
            raise
        continue
    _module.register(app)


def main() -> None:
    """Console-script entry point: one-line errors for bad input, exit status 2."""
    try:
        app()
    except UserInputError as exc:
        typer.echo(f"error: {exc}", err=True)
        sys.exit(2)
