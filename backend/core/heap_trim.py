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

Trimming returns only what has been freed, and much of an ended session is freed by the
cyclic garbage collector alone (a pymunk space with a collision handler is a reference
cycle; so are a session's coroutines and callbacks), whose full collections CPython runs
only now and then. So each round first runs a full collection on the event loop — with
the start-up objects frozen (``gc_freeze``) it walks only what sessions made, well under a
millisecond with 8 sessions (``bench.gc_pause``) — then trims.

On a C library without ``malloc_trim`` (musl, macOS) :func:`malloc_trim` does nothing.
"""

from __future__ import annotations

import asyncio
import ctypes
import ctypes.util
import gc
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
    """Every ``interval_s`` seconds: a full garbage collection (if ``collect``: only
    worth it, and only cheap, with the start-up objects frozen), then :func:`malloc_trim`
    in a worker thread.

    ``trims`` counts the rounds, ``released`` those that gave memory back, ``collected``
    the objects the collections freed; ``running`` is true while :meth:`run` runs.
    """

    def __init__(self, interval_s: float, *, collect: bool = True) -> None:
        if not interval_s > 0:
            raise ValueError(f"interval_s must be > 0, got {interval_s!r}")
        self.interval_s = interval_s
        self.collect = collect
        self.trims = 0
        self.released = 0
        self.collected = 0
        self.running = False
        self._stopped = False  # run() has ended (cancelled)
        self._waiters: list[tuple[int, asyncio.Future[None]]] = []

    async def run(self) -> None:
        """Trim until cancelled."""
        if not available():
            log.info("malloc_trim is not available in this C library; heap trimming is off")
            self._stopped = True
            return
        self.running = True
        try:
            while True:
                await asyncio.sleep(self.interval_s)
                if self.collect:
                    # On the loop's thread: finalizers (asyncio's, SQLAlchemy's) expect it.
                    self.collected += gc.collect()
                if await asyncio.to_thread(malloc_trim):
                    self.released += 1
                self.trims += 1
                self._wake()
        finally:
            self.running = False
            self._stopped = True
            self._wake(everyone=True)

    async def wait_trims(self, n: int) -> None:
        """Return once ``n`` rounds have run (``trims >= n``) or :meth:`run` has stopped."""
        if self.trims >= n or self._stopped:
            return
        fut: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        self._waiters.append((n, fut))
        await fut

    def _wake(self, everyone: bool = False) -> None:
        keep = []
        for n, fut in self._waiters:
            if everyone or self.trims >= n:
                if not fut.done():
                    fut.set_result(None)
            else:
                keep.append((n, fut))
        self._waiters = keep
