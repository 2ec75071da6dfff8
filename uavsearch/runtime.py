"""Process settings: keep freed heap memory instead of returning it to the OS.

A learner update allocates and frees many tensors of a few hundred kB to a few MB. glibc serves
such blocks with ``mmap`` (its threshold adapts upward only to the largest block freed so far)
and trims the top of the heap when more than 128 kB is free, so the same memory is handed back
to the kernel and faulted in again on every update: about 5 000 minor page faults per stacked
update of 10 MA-SD3 seeds at quick sizes. Raising the mmap threshold to its maximum (32 MiB) and
the trim threshold to 1 GiB keeps those blocks in the heap for reuse: 45-140 faults, and about
17 % less CPU time per such update (three A/B pairs). Arithmetic is unaffected (torch aligns
every CPU tensor to 64 bytes either way), so rows are bit-identical; the cost is that a process
keeps its peak heap until it exits.

Set ``UAVSEARCH_KEEP_FREED_MEMORY=0`` to leave the allocator's defaults alone. Non-glibc
platforms (no ``mallopt``) are left alone too.

Also here: SIGTERM handled as Ctrl-C (:func:`terminate_as_interrupt`).
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import functools
import os
import signal
from collections.abc import Iterator

_M_TRIM_THRESHOLD = -1  # glibc malloc.h
_M_MMAP_THRESHOLD = -3
MMAP_THRESHOLD_BYTES = 32 * 1024 * 1024  # glibc's largest allowed value on 64-bit
TRIM_THRESHOLD_BYTES = 1024 * 1024 * 1024


@functools.cache
def keep_freed_memory() -> bool:
    """Apply the allocator settings above once per process; True if they were applied."""
    if os.environ.get("UAVSEARCH_KEEP_FREED_MEMORY", "1").strip().lower() in ("0", "false", "no"):
        return False
    name = ctypes.util.find_library("c")
    if name is None:
        return False
    try:
        mallopt = ctypes.CDLL(name).mallopt
    except (OSError, AttributeError):  # not glibc
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    ok = mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES) == 1
    return mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES) == 1 and ok


class Terminated(KeyboardInterrupt):
    """SIGTERM (a scheduler's or ``timeout``'s stop), raised where Ctrl-C would be."""


def _raise_terminated(signum: int, frame: object) -> None:
    raise Terminated


@contextlib.contextmanager
def terminate_as_interrupt() -> Iterator[None]:
    """Inside the block SIGTERM raises :class:`Terminated` (a KeyboardInterrupt) in the main
    thread, so a run stopped by a scheduler takes the Ctrl-C path: Ray shut down, its workers
    stopped, finished work kept, nothing partial written. The console script runs every
    command in it; the previous handler is back afterwards. Off the main thread a no-op."""
    try:
        previous = signal.signal(signal.SIGTERM, _raise_terminated)
    except ValueError:  # not the main thread
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)
