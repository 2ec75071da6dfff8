"""Errors that reach the user as one line, naming the field and the allowed values.

Every layer raises :class:`UserInputError` (or a subclass) for bad input; the CLI turns it into
``error: <field>: <message>`` on stderr and exit status 2, after nothing has been written.
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable, Mapping
from typing import Any

#: how every refusal to replace an output ends (figures, claims, reproduce, ablation)
OVERWRITE_HINT = "pass --overwrite to replace it, or choose another --out"


class UserInputError(ValueError):
    """Bad user input: a config value out of range, an unknown name, a malformed file."""

    def __init__(self, field: str, message: str) -> None:
        self.field = field
        self.message = message
        super().__init__(f"{field}: {message}")

    def __reduce__(self) -> tuple[type, tuple[str, str]]:
        # pickled by its fields: raised in a Ray worker, it must reach the driver intact
        return self.__class__, (self.field, self.message)


class DivergenceError(RuntimeError):
    """A run produced NaN or inf: a loss, Q value or target of an update, or a policy's action.

    From ``train.run_stack`` it names every seed that diverged (``.seeds``) and holds the
    results of those that finished (``.results``); from a learner's update, ``.seed_index``,
    ``.diverged`` and ``.stats`` (see ``docs/ARCHITECTURE.md``)."""


class ResultsError(UserInputError):
    """A results folder that is missing, empty, corrupt or from another spec."""


def did_you_mean(name: str, allowed: Iterable[str]) -> str:
    """``"did you mean 'pairs'? "`` for the closest allowed name, or ``""``."""
    close = difflib.get_close_matches(name, list(allowed), n=1)
    return f"did you mean {close[0]!r}? " if close else ""


def value_error_field(error: Mapping[str, Any]) -> tuple[str, str] | None:
    """(field, message) of a pydantic ``value_error`` raised as ``"field: message"`` (our range
    and cross-field checks), else None. ``error``: one entry of ``ValidationError.errors()``."""
    if error.get("type") != "value_error":
        return None
    text = str(error.get("ctx", {}).get("error", error.get("msg", "")))
    field, _, message = text.partition(": ")
    return (field, message) if message else None


def from_pydantic(
    exc: Exception, source: str = "", allowed: Iterable[str] | None = None
) -> UserInputError:
    """Turn a pydantic ``ValidationError`` into a one-line :class:`UserInputError`;
    ``allowed``: the model's field names, listed for an unknown one."""
    errors = getattr(exc, "errors", None)
    if errors is None:
        return UserInputError(source or "config", str(exc))
    first = errors()[0]
    loc = ".".join(str(p) for p in first.get("loc", ())) or "config"
    field = f"{source}:{loc}" if source else loc
    msg = first.get("msg", str(exc))
    if first.get("type") == "extra_forbidden":
        if allowed is None:
            return UserInputError(field, "unknown field")
        names = list(allowed)
        hint = did_you_mean(str(first.get("loc", ("",))[-1]), names)
        return UserInputError(field, f"unknown field; {hint}allowed: {', '.join(names)}")
    value = first.get("input")
    named = None if first.get("loc") else value_error_field(first)
    if named is not None and named[0].isidentifier():  # a model check across fields names one
        return UserInputError(f"{source}:{named[0]}" if source else named[0], named[1])
    if msg.startswith("Input should be "):  # the house style: "must be ..., got <value>"
        msg = "must be " + msg[len("Input should be ") :]
    if isinstance(value, int | float | str) and len(str(value)) <= 40 and ", got " not in msg:
        msg += f", got {value!r}" if isinstance(value, str) else f", got {value}"
    return UserInputError(field, msg)
