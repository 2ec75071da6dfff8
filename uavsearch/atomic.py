"""Atomic file writes: a ``.``-prefixed temp file next to the target, fsync, then rename.

Readers (pyarrow datasets, ``torch.load``, ``finished_cells``) never see half a file, and names
starting with ``.`` are skipped by dataset readers. Used for Parquet parts (results) and run
checkpoints (train).
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any


@contextlib.contextmanager
def atomic_file(target: Path) -> Iterator[Any]:
    """Open a ``.``-prefixed temp file next to ``target``; fsync + os.replace on success."""
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    tmp = Path(tmp_name)
    try:
        with os.fdopen(fd, "wb") as handle:
            yield handle
            handle.flush()
            os.chmod(handle.fileno(), file_mode())  # mkstemp's 0600 would hide it from others
            os.fsync(handle.fileno())
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise
    fsync_dir(target.parent)


def file_mode() -> int:
    """The mode ``open()`` would give a new file: 0o666 less the umask."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:  # e.g. Windows: directories cannot be opened
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
