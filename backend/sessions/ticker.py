"""The clock a live session ticks by, injected so tests run faster than real time.

A :class:`Ticker` tells the time (``now``, seconds on a monotonic clock) and sleeps until a
time (``sleep_until``). :class:`MonotonicTicker` is the real one: :func:`time.monotonic`,
not the event loop's clock, because uvloop's is cached per loop iteration with millisecond
resolution, which would hide (and quantise) the lateness a session measures.
:class:`ManualTicker` is a clock that moves only when told: a test calls
:meth:`ManualTicker.step` (jump to the earliest sleeper's deadline and wake it) or
:meth:`ManualTicker.advance`, so every tick starts exactly on time and nothing sleeps.
"""

from __future__ import annotations

import asyncio
import heapq
import itertools
import time
from typing import Protocol


class Ticker(Protocol):
    """A monotonic clock a session can sleep on."""

    def now(self) -> float:
        """Seconds on a monotonic clock."""

    async def sleep_until(self, t: float) -> None:
        """Return once :meth:`now` ≥ ``t`` (at once, after one yield, if it already is)."""


class MonotonicTicker:
    """Real time: :func:`time.monotonic` and :func:`asyncio.sleep`."""

    def now(self) -> float:
        return time.monotonic()

    async def sleep_until(self, t: float) -> None:
        await asyncio.sleep(max(0.0, t - time.monotonic()))


class ManualTicker:
    """A clock that moves only when a test moves it (see module docstring).

    Use it from one event loop (its sleepers are futures of that loop).

    Examples
    --------
    >>> async def demo():
    ...     clock = ManualTicker()
    ...     task = asyncio.ensure_future(clock.sleep_until(5.0))
    ...     await clock.step()  # the clock jumps to 5.0 and wakes the sleeper
    ...     await task
    ...     return clock.now()
    >>> asyncio.run(demo())
    5.0
    """

    def __init__(self, start: float = 0.0) -> None:
        self._now = float(start)
        self._sleepers: list[tuple[float, int, asyncio.Future[None]]] = []
        self._order = itertools.count()  # ties wake in the order they went to sleep
        self._someone_sleeps: asyncio.Event | None = None

    def now(self) -> float:
        return self._now

    async def sleep_until(self, t: float) -> None:
        if t <= self._now:
            await asyncio.sleep(0)
            return
        fut: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        heapq.heappush(self._sleepers, (t, next(self._order), fut))
        if self._someone_sleeps is not None:
            self._someone_sleeps.set()
        await fut  # a cancelled sleeper stays in the heap until its time; waking skips it

    @property
    def sleepers(self) -> int:
        """How many sleepers wait (cancelled ones included until their time comes)."""
        return len(self._sleepers)

    def advance(self, seconds: float) -> None:
        """Move the clock forward and wake every sleeper whose time has come."""
        if seconds < 0:
            raise ValueError("a monotonic clock does not go back")
        self._now += seconds
        self._wake()

    async def step(self) -> float:
        """Wait until something sleeps on this clock, move the clock to the earliest
        deadline (if it is ahead) and wake the sleepers due then; returns the new time."""
        while not self._sleepers:
            if self._someone_sleeps is None:
                self._someone_sleeps = asyncio.Event()
            self._someone_sleeps.clear()
            await self._someone_sleeps.wait()
        self._now = max(self._now, self._sleepers[0][0])
        self._wake()
        return self._now

    def _wake(self) -> None:
        while self._sleepers and self._sleepers[0][0] <= self._now:
            _, _, fut = heapq.heappop(self._sleepers)
            if not fut.done():
                fut.set_result(None)
