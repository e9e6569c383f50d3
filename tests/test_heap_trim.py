"""Heap trimming (backend/core/heap_trim.py): freed heap pages go back to the kernel."""

from __future__ import annotations

import asyncio
import contextlib
import gc
import weakref

import pytest
from service_client import open_client, sqlite_url  # noqa: F401

from backend.core import heap_trim


def _rss_kb() -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    raise AssertionError("no VmRSS")


def test_malloc_trim_returns_freed_holes_to_the_kernel() -> None:
    assert heap_trim.available()  # Debian's glibc
    heap_trim.malloc_trim()
    # 60 MB of 4 kB blocks (malloc'd by glibc, not pymalloc), every 100th kept: the heap
    # cannot shrink from its top, so without a trim the freed 99 % stays resident.
    blocks = [bytes(4000) + bytes([i % 256]) for i in range(15_000)]
    kept = blocks[::100]
    del blocks
    before = _rss_kb()
    assert heap_trim.malloc_trim() is True
    after = _rss_kb()
    assert before - after > 30_000, (before, after)
    assert len(kept) == 150


def test_app_trims_periodically_and_stops_at_shutdown(sqlite_url: str) -> None:  # noqa: F811
    c = open_client(sqlite_url, malloc_trim_seconds=0.05, gc_freeze=True)  # as served
    try:
        trimmer = c.app.state.heap_trimmer
        c.portal.call(lambda: asyncio.wait_for(trimmer.wait_trims(2), 10))
        assert trimmer.trims >= 2 and trimmer.running
    finally:
        c.__exit__(None, None, None)
    assert not trimmer.running  # the task was cancelled with the lifespan: no more rounds
    off = open_client(sqlite_url, malloc_trim_seconds=0)
    try:
        assert off.app.state.heap_trimmer is None
    finally:
        off.__exit__(None, None, None)


def test_interval_must_be_positive() -> None:
    with pytest.raises(ValueError, match="interval_s"):
        heap_trim.HeapTrimmer(0)


def test_each_round_collects_cyclic_garbage_before_trimming() -> None:
    class Node:
        def __init__(self) -> None:
            self.me = self

    async def rounds(collect: bool) -> bool:
        gc.disable()  # only the trimmer may collect here
        try:
            node = Node()
            ref = weakref.ref(node)
            del node
            trimmer = heap_trim.HeapTrimmer(0.01, collect=collect)
            task = asyncio.create_task(trimmer.run())
            await asyncio.wait_for(trimmer.wait_trims(2), 10)
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
            return ref() is None
        finally:
            gc.enable()

    assert asyncio.run(rounds(collect=True)) is True
    assert asyncio.run(rounds(collect=False)) is False
    gc.collect()
