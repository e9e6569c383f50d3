"""Headless bots in worker processes: :class:`BotPool`.

A ramp of 50 sessions puts 1 500 frames a second through the bots. In the bench's own
process they share one event loop and one GIL with the bench's probes (status requests
in threads, ``/proc`` reads of the server's process tree), so a frame that arrives while
the bench reads the server's memory waits for it, and the server's round trip — which ends
when the answering action arrives — counts the bench's own pause. The pool runs the bots
(:func:`backend.bots.run_bots`, unchanged) in ``processes`` spawned workers, each an event
loop of its own for its share of the bots, which stay up across the ramp's steps; the bench
keeps only the probing. Each worker reports every bot's session id and token as soon as it
has them (the bench reads the sessions' status meanwhile) and the bots' results at the end.
"""

from __future__ import annotations

import asyncio
import contextlib
import multiprocessing as mp
import os
from multiprocessing.connection import Connection
from typing import Any

from backend.bots import BotConfig, BotResult, Summary, run_bots, summarize
from bench.process_tree import cpu_seconds

REPORT_EVERY_S = 0.1


def _serve(conn: Connection) -> None:  # pragma: no cover - runs in a worker process
    """A worker: run each job it is sent until it is sent None."""
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    while True:
        job = conn.recv()
        if job is None:
            return
        cfg, first, count = job
        asyncio.run(_job(conn, cfg, first, count))


async def _job(conn: Connection, cfg: BotConfig, first: int, count: int) -> None:
    results: list[BotResult] = []
    task = asyncio.create_task(run_bots(cfg, count, results=results, first_index=first))
    told: set[int] = set()

    def tell() -> None:
        for i, r in enumerate(results):
            if i not in told and r.session_id is not None and r.token is not None:
                conn.send(("joined", first + i, r.session_id, r.token))
                told.add(i)

    while not task.done():
        await asyncio.sleep(REPORT_EVERY_S)
        tell()
    try:
        task.result()
    except Exception as exc:  # counted as the bots' errors, as run_bots counts its own
        for r in results:
            r.errors[f"worker: {type(exc).__name__}"] += 1
    tell()
    conn.send(("done", first, results))


class BotPool:
    """``processes`` bot workers (spawned, so nothing of the bench's threads is copied);
    :meth:`run` splits one run's bots between them; :meth:`close` stops them."""

    def __init__(self, processes: int = 2) -> None:
        if not 1 <= processes <= 16:
            raise ValueError("processes must be within [1, 16]")
        ctx = mp.get_context("spawn")
        self._conns: list[Connection] = []
        self._procs: list[Any] = []
        for i in range(processes):
            parent, child = ctx.Pipe()
            p = ctx.Process(target=_serve, args=(child,), name=f"rgame-bots-{i}", daemon=True)
            p.start()
            child.close()
            self._conns.append(parent)
            self._procs.append(p)

    @property
    def pids(self) -> list[int]:
        return [p.pid for p in self._procs if p.pid is not None]

    def cpu_seconds(self) -> float:
        """CPU seconds the workers have used so far."""
        return cpu_seconds(self.pids) or 0.0

    async def run(self, cfg: BotConfig, n: int, results: list[BotResult]) -> Summary:
        """Like :func:`backend.bots.run_bots` (``results`` filled at once, each bot's
        ``session_id`` and ``token`` set as soon as its worker reports them), the bots
        split evenly over the workers."""
        if n < 1:
            raise ValueError("need at least one session")
        results[:] = [BotResult() for _ in range(n)]
        k = min(n, len(self._conns))
        shares = [n // k + (i < n % k) for i in range(k)]
        first = 0
        for conn, count in zip(self._conns, shares, strict=False):
            conn.send((cfg, first, count))
            first += count
        busy = set(range(k))
        while busy:
            await asyncio.sleep(REPORT_EVERY_S / 2)
            for w in list(busy):
                conn = self._conns[w]
                while conn.poll():
                    msg = conn.recv()
                    if msg[0] == "joined":
                        _, i, sid, token = msg
                        results[i].session_id, results[i].token = sid, token
                    else:
                        _, lo, done = msg
                        for j, r in enumerate(done):
                            results[lo + j].__dict__.update(r.__dict__)
                        busy.discard(w)
                if not self._procs[w].is_alive() and w in busy:
                    raise RuntimeError(f"bot worker {w} died (exit {self._procs[w].exitcode})")
        return summarize(results)

    def close(self) -> None:
        for conn in self._conns:
            with contextlib.suppress(OSError):
                conn.send(None)
        for p in self._procs:
            p.join(timeout=10)
            if p.is_alive():
                p.kill()

    def __enter__(self) -> BotPool:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
