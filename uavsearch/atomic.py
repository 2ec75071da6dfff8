"""Atomic file writes: a ``.``-prefixed temp file next to the target, fsync, then rename.

Readers (pyarrow datasets, ``torch.load``, ``finished_cells``) never see half a file, and names
starting with ``.`` are skipped by dataset readers. Used for Parquet parts (results) and run
checkpoints (train); :func:`write_files` writes a figure's, the claims' or the ablation table's
files as one set.
"""

from __future__ import annotations

import contextlib
import os
import signal
import tempfile
import threading
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any


@contextlib.contextmanager
def deferred_interrupts() -> Iterator[None]:
    """Hold a Ctrl-C (SIGINT) that arrives inside the block and deliver it after the block.

    Raised inside ``torch.save``'s Python write callback, a KeyboardInterrupt is replaced by the
    zip writer's cleanup error (``RuntimeError: ... unexpected pos``), so a Ctrl-C landing in a
    checkpoint write used to look like a failed cell (retried, and the sweep did not stop).
    Writes are short, so the signal waits at most one write. Only the first signal is held: a
    second one goes through at once (a block that hangs can still be stopped). A SIGTERM that
    the process handles in Python (the console script's,
    :func:`uavsearch.runtime.terminate_as_interrupt`) is held the same way, while the block
    leaves the handler in place. Outside the main thread, or for a signal ignored or left to
    the OS, a no-op.
    """
    if threading.current_thread() is not threading.main_thread():
        yield  # signal handlers belong to the main thread
        return
    previous: dict[int, Any] = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    held = [s for s, handler in previous.items() if callable(handler)]  # not SIG_IGN / SIG_DFL
    received: list[tuple[int, Any]] = []

    def hold(signum: int, frame: Any) -> None:
        received.append((signum, frame))
        for s in held:  # the next one is not held
            signal.signal(s, previous[s])

    for s in held:
        signal.signal(s, hold)
    try:
        yield
    except BaseException as exc:
        if received:
            try:
                _deliver(previous, *received[0])
            except BaseException as stop:
                raise stop from exc
        raise
    finally:
        for s in held:
            signal.signal(s, previous[s])
    if received:
        _deliver(previous, *received[0])  # the default handler raises KeyboardInterrupt


def _deliver(handlers: dict[int, Any], signum: int, frame: Any) -> None:
    """Run the handler that a held signal would have reached."""
    handlers[signum](signum, frame)


@contextlib.contextmanager
def atomic_file(target: Path) -> Iterator[Any]:
    """Open a ``.``-prefixed temp file next to ``target``; fsync + os.replace on success.
    A Ctrl-C during the write is delivered once the file is in place (``deferred_interrupts``)."""
    with deferred_interrupts(), _atomic_file(target) as handle:
        yield handle


@contextlib.contextmanager
def _temp_beside(target: Path) -> Iterator[tuple[Any, Path]]:
    """A ``.``-prefixed temp file next to ``target`` opened for writing, and its path; flushed,
    given ``open()``'s mode and fsynced when the block ends."""
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    with os.fdopen(fd, "wb") as handle:
        yield handle, Path(tmp_name)
        handle.flush()
        os.chmod(handle.fileno(), file_mode())  # mkstemp's 0600 would hide it from others
        os.fsync(handle.fileno())


@contextlib.contextmanager
def _atomic_file(target: Path) -> Iterator[Any]:
    tmp: Path | None = None
    try:
        with _temp_beside(target) as (handle, tmp):
            yield handle
        os.replace(tmp, target)
    except BaseException:
        if tmp is not None:
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
        raise
    fsync_dir(target.parent)


def write_files(contents: Mapping[Path, bytes]) -> None:
    """Write every ``path: bytes`` of ``contents`` or none of them (as far as a file system
    allows: every file goes to a temp file first, then all are renamed in order, the last one
    last, with a Ctrl-C held until they are in place). A target that is a folder is refused
    before anything is written (``UserInputError`` of field ``out``)."""
    from uavsearch.errors import UserInputError

    for target in contents:
        if target.is_dir():
            raise UserInputError("out", f"{target} is a folder; it would be replaced by a file")
    temps: list[tuple[Path, Path]] = []
    try:
        for target, blob in contents.items():
            with _temp_beside(target) as (handle, tmp):
                temps.append((tmp, target))
                handle.write(blob)
        with deferred_interrupts():
            while temps:
                tmp, target = temps[0]
                os.replace(tmp, target)
                temps.pop(0)
    finally:
        for tmp, _ in temps:
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
    for folder in dict.fromkeys(target.parent for target in contents):
        fsync_dir(folder)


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
