"""uavsearch.runtime: freed tensor memory stays in the process instead of being faulted in again
on every update (the effect and its timing: BENCHMARKS.md, benchmarks/bench_update.py)."""

from __future__ import annotations

import os
import platform
import subprocess
import sys

import pytest

from uavsearch import runtime

CHILD = """
import ctypes, resource
import torch
from uavsearch.runtime import keep_freed_memory
applied = keep_freed_memory()
names = ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks",
         "fordblks", "keepcost")
class MallInfo2(ctypes.Structure):
    _fields_ = [(n, ctypes.c_size_t) for n in names]
libc = ctypes.CDLL("libc.so.6")
libc.mallinfo2.restype = MallInfo2
before = libc.mallinfo2().hblkhd
x = torch.empty(4 << 20)
x.fill_(1.0)  # 16 MiB, touched
mapped = libc.mallinfo2().hblkhd - before
del x
f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
y = torch.empty(4 << 20)
y.fill_(1.0)
print(applied, mapped, resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0)
"""

glibc = pytest.mark.skipif(
    platform.system() != "Linux" or platform.libc_ver()[0] != "glibc", reason="glibc mallopt"
)


def _allocate_twice(setting: str) -> tuple[bool, int, int]:
    """In a fresh process: (setting applied, bytes mmapped for a live 16 MiB tensor, page faults
    of a second 16 MiB tensor after the first was freed: reported, not asserted)."""
    env = {**os.environ, "UAVSEARCH_KEEP_FREED_MEMORY": setting}
    out = subprocess.run(
        [sys.executable, "-c", CHILD], env=env, capture_output=True, text=True, check=True
    ).stdout.split()
    return out[0] == "True", int(out[1]), int(out[2])


@glibc
def test_large_tensors_come_from_the_heap_not_their_own_mmap():
    """The mechanism, deterministically: with the setting a 16 MiB tensor comes from the heap
    (mmap threshold 32 MiB), so its memory stays in the process when freed; with glibc's
    defaults it is its own mmap, returned on free. The speed effect is a benchmark (stacked
    updates of 10 quick MA-SD3 seeds faulted ~4 800 pages in per update with the defaults, 45-140
    with the setting; BENCHMARKS.md), not asserted here: page-fault counts on this host vary
    (a CI run under load found 0 faults per update with both settings, and re-touching the
    freed 16 MiB faulted 0 or 4 096 pages with the setting from run to run)."""
    applied, mapped, _ = _allocate_twice("1")
    assert applied and mapped == 0, mapped
    default_applied, default_mapped, _ = _allocate_twice("0")
    assert not default_applied and default_mapped >= 16 << 20, default_mapped


def test_opt_out_leaves_the_allocator_alone(monkeypatch):
    monkeypatch.setenv("UAVSEARCH_KEEP_FREED_MEMORY", "0")
    runtime.keep_freed_memory.cache_clear()
    try:
        assert runtime.keep_freed_memory() is False
    finally:
        runtime.keep_freed_memory.cache_clear()
