"""Provenance recorded with every result and figure: package versions and the git revision."""

from __future__ import annotations

import subprocess
from collections.abc import Iterable
from importlib import metadata
from pathlib import Path


def package_versions(names: Iterable[str]) -> dict[str, str]:
    """Installed version of each package (``uavsearch`` run from a checkout: its ``__version__``)."""
    import uavsearch

    out = {}
    for name in names:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = uavsearch.__version__ if name == "uavsearch" else "not installed"
    return out


def git_revision() -> tuple[str | None, bool | None]:
    """(``git rev-parse HEAD``, whether tracked files differ from it) of this checkout.

    ``(None, None)`` outside a git checkout or without git.
    """
    here = Path(__file__).resolve().parent
    try:
        rev = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=10
        )
        if rev.returncode != 0:
            return None, None
        status = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=here,
            capture_output=True,
            text=True,
            timeout=10,
        )
    except (OSError, subprocess.SubprocessError):
        return None, None
    dirty = bool(status.stdout.strip()) if status.returncode == 0 else None
    return rev.stdout.strip(), dirty
