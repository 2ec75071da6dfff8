"""Shared CLI plumbing: one-line errors and exit status 2 for bad input."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import typer

from uavsearch.errors import UserInputError


@contextlib.contextmanager
def user_errors() -> Iterator[None]:
    """Wrap a command body: a :class:`UserInputError` becomes ``error: ...`` and exit 2."""
    try:
        yield
    except UserInputError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(code=2) from None
