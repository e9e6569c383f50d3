"""Waiting in tests without sleeping for a guessed time.

A test waits for what it needs to have happened, and every wait is bounded (a timeout that
fails the test, never one that lets it pass):

- a session's ticks: :func:`ticks` and :func:`tick_until` are woken by the tick itself
  (:meth:`~backend.sessions.live.LiveSession.wait_ticks`), :func:`client_ticks` and
  :func:`client_tick_until` do the same from a TestClient's thread; :func:`drive` runs a
  :class:`~backend.sessions.ticker.ManualTicker` as fast as the sessions on it tick;
- a process's exit: :func:`process_exit` (a pidfd, readable once the process has ended);
- anything else that nobody announces (a writer's state seen from the test, a state only
  another process can tell over REST): :func:`until` / :func:`until_sync` poll it, the one
  place tests poll.
"""

from __future__ import annotations

import asyncio
import inspect
import os
import time
from collections.abc import Callable
from typing import Any

from backend.sessions.live import LiveSession
from backend.sessions.ticker import ManualTicker
from backend.storage.models import SessionState

POLL_S = 0.02  # how often :func:`until` looks again


async def ticks(live: LiveSession, n: int, timeout: float = 30.0) -> None:
    """Until ``live`` has run ``n`` ticks; fails if it ends first or ``timeout`` passes."""
    await asyncio.wait_for(live.wait_ticks(n), timeout)
    assert live.ticks >= n, f"session {live.public_id} ended at {live.ticks} ticks, before {n}"


async def tick_until(live: LiveSession, cond: Callable[[], Any], timeout: float = 30.0) -> None:
    """Until ``cond()`` holds, looked at after every tick of ``live`` (which must keep
    ticking: fails if it ends first or ``timeout`` passes)."""

    async def run() -> None:
        while not cond():
            assert live.state is not SessionState.ENDED, f"session {live.public_id} ended"
            await live.wait_ticks(live.ticks + 1)

    await asyncio.wait_for(run(), timeout)


def app_session(client: Any, session_id: str) -> LiveSession:
    """The live session ``session_id`` of a started TestClient's app."""
    live = client.app.state.registry.get(session_id)
    assert live is not None, f"no live session {session_id}"
    return live


def client_ticks(client: Any, session_id: str, more: int, timeout: float = 30.0) -> int:
    """From a started TestClient's thread: until the app's session ``session_id`` has run
    ``more`` ticks more than it had; returns its tick count then."""
    live = app_session(client, session_id)

    async def wait() -> int:
        await ticks(live, live.ticks + more, timeout)
        return live.ticks

    return client.portal.call(wait)


def client_tick_until(
    client: Any, session_id: str, cond: Callable[[LiveSession], Any], timeout: float = 30.0
) -> None:
    """From a started TestClient's thread: :func:`tick_until` ``cond(live)`` holds."""
    live = app_session(client, session_id)

    async def wait() -> None:
        await tick_until(live, lambda: cond(live), timeout)

    client.portal.call(wait)


async def drive(clock: ManualTicker) -> None:
    """Run ``clock`` free: each time something sleeps on it, jump to the earliest deadline
    and wake it (cancel the task to stop). Sessions on it tick as fast as they can."""
    while True:
        await clock.step()


async def until(cond: Callable[[], Any], timeout: float = 20.0, what: str = "") -> None:
    """Poll ``cond()`` (a value, or an awaitable of one: a REST call) every
    :data:`POLL_S` until it holds; fails after ``timeout``."""
    end = time.monotonic() + timeout
    while True:
        ok = cond()
        if inspect.isawaitable(ok):
            ok = await ok
        if ok:
            return
        assert time.monotonic() < end, f"not reached within {timeout} s: {what or cond}"
        await asyncio.sleep(POLL_S)


def until_sync(cond: Callable[[], Any], timeout: float = 20.0, what: str = "") -> None:
    """:func:`until` for a test's own thread (a TestClient test)."""
    end = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < end, f"not reached within {timeout} s: {what or cond}"
        time.sleep(POLL_S)


async def process_exit(pid: int, timeout: float) -> bool:
    """Whether process ``pid`` ends within ``timeout`` seconds (it need not be our child:
    a pidfd turns readable when the process terminates, zombie or reaped)."""
    try:
        fd = os.pidfd_open(pid)
    except ProcessLookupError:
        return True
    loop = asyncio.get_running_loop()
    ended = loop.create_future()
    loop.add_reader(fd, lambda: ended.done() or ended.set_result(None))
    try:
        await asyncio.wait_for(ended, timeout)
        return True
    except TimeoutError:
        return False
    finally:
        loop.remove_reader(fd)
        os.close(fd)
