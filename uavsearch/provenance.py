"""Provenance recorded with every result and figure: package versions and the git revision."""

from __future__ import annotations

import functools
import os
import subprocess
from collections.abc import Callable, Iterable, Mapping
from importlib import metadata
from pathlib import Path
from typing import Any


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


#: Top-level folders of the checkout that hold outputs only (never code or inputs).
OUTPUT_FOLDERS = ("figures", "results")


def git_revision(
    ignore: Iterable[str | os.PathLike[str]] = (), checkout: str | os.PathLike[str] | None = None
) -> tuple[str | None, bool | None]:
    """(``git rev-parse HEAD``, whether tracked files differ from it or untracked ``.py``
    files exist) of this checkout.

    Changed files inside the ``ignore`` folders, and inside the checkout's output folders
    ``figures/`` and ``results/`` (:data:`OUTPUT_FOLDERS`), do not count as dirty: a command's
    output (figures re-rendered, ``results/quick`` topped up, also by an earlier command) is not
    a change of the code that computed it. ``checkout``: a folder inside the git work tree
    (default: this package's).
    ``(None, None)`` outside a git checkout or without git.
    """
    here = Path(checkout) if checkout is not None else Path(__file__).resolve().parent
    try:
        rev = _git(here, "rev-parse", "HEAD")
        if rev.returncode != 0:
            return None, None
        top = _git(here, "rev-parse", "--show-toplevel")
        status = _git(here, "status", "--porcelain=v1", "-z", "--untracked-files=all")
    except (OSError, subprocess.SubprocessError):
        return None, None
    if status.returncode != 0 or top.returncode != 0:
        return rev.stdout.strip(), None
    root = Path(top.stdout.strip()).resolve()
    skip = [Path(p).resolve() for p in ignore] + [root / name for name in OUTPUT_FOLDERS]
    # untracked files count where they are code (a new module the package may import), not
    # a user's notes or data beside the checkout (git-ignored files never count)
    changed = _porcelain_paths(status.stdout, untracked=lambda path: path.endswith(".py"))
    dirty = any(not _inside(root / path, skip) for path in changed)
    return rev.stdout.strip(), dirty


@functools.cache
def git_revision_cached() -> tuple[str | None, bool | None]:
    """:func:`git_revision` of this package's checkout, once per process: the code a process
    runs is the code it imported (checkpoints stamp it at every save)."""
    return _git_revision_now()


_git_revision_now = git_revision  # (a test that fakes git_revision leaves this one alone)


def _git(cwd: Path, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True, timeout=10)


def _porcelain_paths(text: str, untracked: Callable[[str], bool] = lambda path: True) -> list[str]:
    """Paths of ``git status --porcelain=v1 -z`` (both sides of a rename); untracked ones
    (``??``) only where ``untracked(path)``."""
    entries = text.split("\0")
    paths: list[str] = []
    i = 0
    while i < len(entries):
        entry = entries[i]
        i += 1
        if len(entry) < 4:
            continue
        code, path = entry[:2], entry[3:]
        if code == "??" and not untracked(path):
            continue
        paths.append(path)
        if "R" in code or "C" in code:  # the next entry is the original path
            if i < len(entries) and entries[i]:
                paths.append(entries[i])
            i += 1
    return paths


def _inside(path: Path, folders: list[Path]) -> bool:
    resolved = path.resolve()
    return any(resolved == f or f in resolved.parents for f in folders)


# ----------------------------------------------------------------------------- folders


def checkout_root(path: str | os.PathLike[str]) -> Path | None:
    """The root of the git checkout (a ``.git`` folder or worktree file) holding ``path``."""
    p = Path(path).resolve()
    return next((root for root in (p, *p.parents) if (root / ".git").exists()), None)


def checkout_path(path: str | os.PathLike[str]) -> str | None:
    """``path`` relative to the root of the git checkout that holds it (POSIX), else None.

    Recorded beside ``results_dir`` so that outputs committed from one checkout (e.g. run from
    a worktree with an absolute ``--results``) still match the same folder of a fresh clone."""
    root = checkout_root(path)
    return None if root is None else Path(path).resolve().relative_to(root).as_posix()


def folder_record(path: str | os.PathLike[str]) -> dict[str, str | None]:
    """What an output records of the results folder it was made from: ``results_dir`` as given,
    ``results_dir_resolved`` (absolute: a relative path names another folder from another
    working directory) and ``results_dir_in_checkout`` (:func:`checkout_path`)."""
    return {
        "results_dir": str(path),
        "results_dir_resolved": str(Path(path).resolve()),
        "results_dir_in_checkout": checkout_path(path),
    }


def same_folder(
    record: Mapping[str, Any],
    current: str | os.PathLike[str],
    out_dir: str | os.PathLike[str] | None = None,
) -> bool:
    """Whether an output's ``record`` (its :func:`folder_record` keys) names the results folder
    ``current``: the same path, or (``results_dir_in_checkout``) the same folder of the checkout
    that holds the outputs (``out_dir``): committed outputs and their committed results travel
    together into a clone; another checkout's folder of that name is not the same.

    The path compared is ``results_dir_resolved`` where the record has it; older records hold
    only ``results_dir`` as given, read from the current working directory."""
    recorded = record.get("results_dir_resolved") or record.get("results_dir")
    recorded_in_checkout = record.get("results_dir_in_checkout")
    if recorded_in_checkout is not None and out_dir is not None:
        root = checkout_root(current)
        if (
            root is not None
            and root == checkout_root(out_dir)
            and recorded_in_checkout == Path(current).resolve().relative_to(root).as_posix()
        ):
            return True
    if recorded is None:
        return False
    a, b = Path(recorded), Path(current)
    if a.resolve() == b.resolve():
        return True
    try:
        return a.exists() and b.exists() and a.samefile(b)
    except OSError:
        return False
