"""Give freed heap memory back to the operating system (glibc ``malloc_trim``).

A server whose sessions come and go frees most of what each session allocated (its
learner's buffers, the physics engine's memory, websocket compressors), but glibc keeps
freed chunks in its heap for reuse and returns pages to the kernel only from the top of the
heap. Between long-lived allocations the holes stay resident, so the resident size creeps
up for as long as sessions churn (``bench.soak``: ≈ 4 MB/min with 8 bots, with live
allocations flat). ``malloc_trim(0)`` releases every whole free page inside the heap
(``madvise(MADV_DONTNEED)``), not only the top. It is a C call that ctypes makes without
the GIL; it holds the allocator's lock while it walks the free lists (a few ms here), so
the app runs it periodically in a worker thread (``malloc_trim_seconds``), not per tick.

On a C library without ``malloc_trim`` (musl, macOS) :func:`malloc_trim` does nothing.
"""

from __future__ import annotations

import asyncio
import ctypes
import ctypes.util
import logging
from functools import lru_cache
from typing import Any

log = logging.getLogger(__name__)


@lru_cache(maxsize=1)
def _libc_trim() -> Any | None:
    name = ctypes.util.find_library("c")
    if name is None:
        return None
    try:
        fn = ctypes.CDLL(name).malloc_trim
    except (OSError, AttributeError):
        return None
    fn.argtypes = [ctypes.c_size_t]
    fn.restype = ctypes.c_int
    return fn


def available() -> bool:
    """Whether the C library has ``malloc_trim`` (glibc)."""
    return _libc_trim() is not None


def malloc_trim() -> bool:
    """Release the free pages of every malloc arena; True if any memory went back to the
    kernel, False if none did or the C library has no ``malloc_trim``."""
    fn = _libc_trim()
    return bool(fn(0)) if fn is not None else False


class HeapTrimmer:
    """Calls :func:`malloc_trim` every ``interval_s`` seconds in a worker thread.

    ``trims`` counts the calls, ``released`` those that gave memory back.
    """

    def __init__(self, interval_s: float) -> None:
        if not interval_s > 0:
            raise ValueError(f"interval_s must be > 0, got {interval_s!r}")
        self.interval_s = interval_s
        self.trims = 0
        self.released = 0

    async def run(self) -> None:
        """Trim until cancelled."""
        if not available():
            log.info("malloc_trim is not available in this C library; heap trimming is off")
            return
        while True:
            await asyncio.sleep(self.interval_s)
            if await asyncio.to_thread(malloc_trim):
                self.released += 1
            self.trims += 1
