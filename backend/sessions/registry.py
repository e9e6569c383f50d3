"""The registry of live sessions, created in the app's lifespan.

It owns the thread pools (learner/platform work of every session; one database thread for
the sample writer's flushes and the sessions' own rows, so writes stay in order), the
periodic flush of the shared :class:`~backend.storage.writer.SampleWriter`, the idle end
and shutdown.

Drain (:meth:`SessionRegistry.drain`, run at SIGTERM/SIGINT by the app before uvicorn
closes the connections, and by :meth:`SessionRegistry.shutdown` if it has not run): from
its first instant new sessions are refused (``create`` raises, the websocket refuses joins
with ``server_shutting_down``); every live session is ended at once, concurrently — its
tick task stopped, its learner saved as a policy (a ROGER worker process is asked for its
snapshot before it is stopped), its episode closed, its clients sent a fatal
``server_shutting_down`` error naming the policy — and then the writer is flushed. Ending
the sessions is bounded by ``drain_seconds`` (snapshots not taken by then are given up,
sessions not ended by then are reported in :attr:`drain_report`); the final flush is not:
:meth:`shutdown` closes the writer, retrying, so every acknowledged tick is written.

Admission control (:meth:`SessionRegistry.create`, ``docs/service.md``): before anything
is built, a new session must fit two limits, or :class:`SessionLimitError` /
:class:`ServerFullError` is raised (the API answers 429 / 503 with ``Retry-After``): the
account's live sessions (by account class: guest, registered, admin; None = no limit; with
replicas sharing the database, its live sessions on the others count too), and
the process's capacity, where a live session of learner kind ``k`` takes
``1/capacity[k]`` of the machine and the sum must stay ≤ 1. A session being built holds
its place from the first instant (before the first ``await``), so concurrent requests
cannot both slip into the last place; a refused request leaves no row and no process.

Sessions live in memory only (a learner is not persisted between ticks), so at start-up
rows left ``created``/``running``/``paused`` by a previous process are marked ``ended``.

Storage faults. A failed sample flush is retried with back-off (the writer keeps its rows);
a failed row write of a session (its state, an episode's end) is kept, keyed by what it
updates so a newer write of the same row replaces an older one, and retried in order by the
flush loop (:meth:`SessionRegistry.write_row`). While the writer is :attr:`~backend.storage.
writer.SampleWriter.held` the sessions hold themselves; :meth:`SessionRegistry.storage_status`
is what ``/api/health`` reports.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import json
import logging
import math
import os
import sys
import time
from collections import Counter
from collections.abc import Awaitable, Callable, Collection, Mapping
from concurrent.futures import ThreadPoolExecutor
from datetime import UTC, datetime
from fractions import Fraction
from typing import Any, ClassVar

from sqlalchemy import Engine, func, select, update
from sqlalchemy.exc import SQLAlchemyError
from sqlalchemy.orm import Session, sessionmaker

from backend.core.config import Settings
from backend.protocol import ErrorCode
from backend.sessions.consolidation import ConsolidationSlots
from backend.sessions.factory import SessionSpec, build_loop
from backend.sessions.live import LiveSession
from backend.sessions.publisher import SnapshotPublisher
from backend.sessions.ticker import MonotonicTicker, Ticker
from backend.storage.end_requests import take_end_requests
from backend.storage.models import PlaySession, Role, SessionState, User, new_public_id
from backend.storage.writer import SampleWriter, is_transient

log = logging.getLogger(__name__)

PHASE_SLOTS = 32  # tick-period slots (≈ 1 ms each at 30 Hz) the sessions are spread over

# The registry's defaults are the service settings' (one source: backend/core/config.py).
_DEFAULTS = Settings.model_fields


class AdmissionError(Exception):
    """A new session refused by admission control; nothing of it was made.

    Attributes
    ----------
    code
        ``session_limit`` or ``server_full`` (machine-readable, in the API's answer).
    detail
        One sentence a page can show as it is.
    retry_after
        Seconds after which trying again may succeed (at least 1).
    """

    code: ClassVar[str]

    def __init__(self, detail: str, retry_after: int) -> None:
        super().__init__(detail)
        self.detail = detail
        self.retry_after = max(1, int(retry_after))


class SessionLimitError(AdmissionError):
    """The account already holds as many live sessions as it may."""

    code = "session_limit"


class ServerFullError(AdmissionError):
    """This process holds as many live sessions as it can run at the tick rate."""

    code = "server_full"


class NoLiveSessionsError(AdmissionError):
    """This process does not host live sessions (an API-only process, ``RGAME_ROLE=api``)."""

    code = "no_live_sessions"


def account_class(user: User) -> str:
    """``admin``, ``registered`` or ``guest``: the key of the per-account session limits."""
    return "admin" if user.role is Role.ADMIN else user.kind.value


def _bit_reversed(n_bits: int) -> list[int]:
    # 0, 8, 4, 12, 2, 10, ...: each new slot lands in the middle of the largest gap.
    return [int(f"{i:0{n_bits}b}"[::-1], 2) for i in range(1 << n_bits)]


_SLOT_ORDER = _bit_reversed(PHASE_SLOTS.bit_length() - 1)


class SessionRegistry:
    """Live sessions by public id.

    Parameters
    ----------
    engine
        Database (migrated to head).
    writer
        The shared sample writer; the registry flushes and finally closes it.
    tick_hz, grace_seconds, hold_max_age
        Passed to every session.
    workers
        Threads for learner and platform work (default: cores + 2, at least 4).
    flush_poll
        How often the writer is asked whether a flush is due (seconds).
    process_kinds
        Learner kinds that run in a worker process of their own
        (:class:`~backend.sessions.learner_process.ProcessLearner`), so heavy learners use
        other cores instead of sharing the GIL.
    consolidation
        When such a learner consolidates in the background, and how many at once over the
        server (:class:`~backend.sessions.consolidation.ConsolidationSlots`); None: never.
    idle_end_seconds
        A session with no client for this long is ended and dropped from memory (its rows
        stay; its learner, if it learned anything, is saved as a policy; a worker process
        exits): paused (by the grace period or over REST) for this long, never joined for
        this long since it was created, or running (resumed over REST) without a client
        for this long since a check first saw it so.
    idle_check_seconds
        How often that is checked (default: a quarter of ``idle_end_seconds``, between 1 s
        and 5 s).
    switch_interval
        The interpreter's GIL switch interval set by :meth:`start` (None: leave it). The
        default 5 ms lets a database flush or a learner thread hold the GIL for up to 5 ms
        while a session's tick is due on the event loop; 1 ms bounds that wait.
    drain_seconds
        Bound on ending the sessions (and saving their learners) in :meth:`drain`.
    replica_id
        This process among replicas sharing the database (``""``: the only one): new
        session ids start with ``<replica_id>-`` and :meth:`start` ends only the stale rows
        of this replica, not the live sessions of the others.
    sessions_per_account
        Live sessions an account may hold, by :func:`account_class` (a class not listed, or
        None: no limit), counting its live sessions on the other replicas from the database.
    capacity
        Live sessions of each learner kind this process holds at the tick rate (a kind not
        listed is not counted); mixes share it (module docstring).
    retry_after_seconds
        ``Retry-After`` of a :class:`ServerFullError` (a :class:`SessionLimitError` says
        when the account's first session could end idle: :meth:`_soonest_idle_end`).
    hosts_sessions
        False on an API-only process: every :meth:`create` is refused
        (:class:`NoLiveSessionsError`) before anything is built.
    publish_snapshots
        Write the live sessions' figures to the database once a second
        (:class:`~backend.sessions.publisher.SnapshotPublisher`), for another process that
        serves the dashboard; needs ``replica_id``.
    """

    def __init__(
        self,
        engine: Engine,
        writer: SampleWriter,
        *,
        tick_hz: int = _DEFAULTS["tick_hz"].default,
        grace_seconds: float = _DEFAULTS["reconnect_grace_seconds"].default,
        workers: int | None = None,
        flush_poll: float = 0.1,
        idle_end_seconds: float = _DEFAULTS["idle_end_seconds"].default,
        process_kinds: Collection[str] = (),
        consolidation: ConsolidationSlots | None = None,
        switch_interval: float | None = 0.001,
        drain_seconds: float = _DEFAULTS["shutdown_drain_seconds"].default,
        idle_check_seconds: float | None = None,
        replica_id: str = "",
        sessions_per_account: Mapping[str, int | None] | None = None,
        capacity: Mapping[str, int] | None = None,
        retry_after_seconds: int = _DEFAULTS["admission_retry_seconds"].default,
        hosts_sessions: bool = True,
        publish_snapshots: bool = False,
    ) -> None:
        self.engine = engine
        self.writer = writer
        self.db = sessionmaker(engine, expire_on_commit=False)
        self.tick_hz = tick_hz
        self.grace_seconds = grace_seconds
        self.flush_poll = flush_poll
        self.idle_end_seconds = idle_end_seconds
        self.process_kinds = frozenset(process_kinds)
        self.consolidation = consolidation
        self.switch_interval = switch_interval
        self.drain_seconds = drain_seconds
        if idle_check_seconds is None:
            idle_check_seconds = min(5.0, max(1.0, idle_end_seconds / 4))
        self._idle_every = max(1, round(idle_check_seconds / flush_poll))
        self.replica_id = replica_id
        self.ticker: Ticker = MonotonicTicker()  # the sessions' clock (tests set a manual one)
        n = workers or max(4, (os.cpu_count() or 2) + 2)
        self._pool = ThreadPoolExecutor(max_workers=n, thread_name_prefix="rgame-learner")
        self._db_thread = ThreadPoolExecutor(max_workers=1, thread_name_prefix="rgame-db")
        self._sessions: dict[str, LiveSession] = {}
        self._slots: dict[str, int] = {}  # phase slot of each live session
        self._flusher: asyncio.Task[None] | None = None
        self.flush_errors = 0
        self._closing = False
        # Row writes the database refused, oldest first, by what they update.
        self._row_writes: dict[tuple[str, int], Callable[[], None]] = {}
        self._row_retry_at = 0.0
        self._row_failures = 0
        self.row_write_errors = 0
        self._drain: asyncio.Future[dict[str, Any]] | None = None
        self.drain_report: dict[str, Any] | None = None
        self.sessions_per_account = dict(sessions_per_account or {})
        self.capacity = dict(capacity or {})
        self.retry_after_seconds = retry_after_seconds
        self.hosts_sessions = hosts_sessions
        self._admitting: list[tuple[int | None, str]] = []  # (user id, kind) being built
        self._clientless: dict[str, float] = {}  # running sessions seen with no client: since
        if publish_snapshots and not replica_id:
            raise ValueError("publishing live snapshots needs a replica id")
        self.publisher = SnapshotPublisher(engine, replica_id) if publish_snapshots else None
        # Who ends a session another process asked to end (backend/storage/end_requests.py):
        # the app sets a handler that also records a study trial's outcome; by default
        # the session just ends. Only where other processes exist (publishing snapshots).
        self.on_end_request: Callable[[str, str], Awaitable[None]] | None = None

    # -- running work off the event loop -------------------------------------------------
    async def run_learner(self, fn: Callable[..., Any], *args: Any) -> Any:
        return await asyncio.get_running_loop().run_in_executor(
            self._pool, functools.partial(fn, *args)
        )

    async def run_db(self, fn: Callable[..., Any], *args: Any) -> Any:
        return await asyncio.get_running_loop().run_in_executor(
            self._db_thread, functools.partial(fn, *args)
        )

    # -- lifecycle -----------------------------------------------------------------------
    async def start(self) -> None:
        if self.switch_interval is not None:
            sys.setswitchinterval(self.switch_interval)
        await self.run_db(self._end_stale_rows)
        if self.publisher is not None:
            await self.run_db(self.publisher.clear)
        self._flusher = asyncio.create_task(self._flush_loop(), name="rgame-writer-flush")

    def _end_stale_rows(self) -> None:
        stale = update(PlaySession).where(PlaySession.state != SessionState.ENDED)
        if self.replica_id:
            stale = stale.where(PlaySession.public_id.startswith(f"{self.replica_id}-"))
        with Session(self.engine) as db, db.begin():
            db.execute(stale.values(state=SessionState.ENDED, ended_at=datetime.now(UTC)))

    async def _flush_loop(self) -> None:
        polls = 0
        while True:
            await asyncio.sleep(self.flush_poll)
            try:
                if self.writer.due():
                    await self.flush()
                    # A writer process does the work: keep it busy while rows wait.
                    while self.writer.due_again() and not self._closing:
                        await self.flush()
                if self.publisher is not None and self.publisher.due() and not self._closing:
                    await self.publish_snapshots()
                    await self.serve_end_requests()
                if self._row_writes and time.monotonic() >= self._row_retry_at:
                    await self.retry_row_writes()
                polls += 1
                if polls % self._idle_every == 0 and not self._closing:
                    await self.end_idle()
            except Exception:  # this loop must outlive any one failure
                log.exception("writer flush loop: unexpected error")

    async def publish_snapshots(self) -> None:
        """Write the sessions' pending snapshots (and drop the ended ones') now."""
        assert self.publisher is not None
        live = {s.db_id for s in self._sessions.values() if s.state is not SessionState.ENDED}
        batch, gone = self.publisher.take(live)
        if batch or gone:
            await self.run_db(self.publisher.write, batch, gone)

    async def serve_end_requests(self) -> list[str]:
        """End the live sessions that another process asked to end (each request taken
        once); their public ids."""
        by_db = {s.db_id: p for p, s in self._sessions.items() if s.state is not SessionState.ENDED}
        asked = await self.run_db(take_end_requests, self.engine, list(by_db))
        ended = []
        for db_id, reason in asked.items():
            public_id = by_db[db_id]
            if public_id not in self._sessions:  # ended meanwhile
                continue
            log.info("session %s: ending it as another process asked (%s)", public_id, reason)
            try:
                if self.on_end_request is not None:
                    await self.on_end_request(public_id, reason)
                else:
                    await self.end(public_id, reason=reason)
            except Exception:  # one failed request must not stop the others
                log.exception("session %s: the requested end failed", public_id)
                await self.end(public_id, reason=reason)
            ended.append(public_id)
        return ended

    async def end_idle(self) -> list[str]:
        """End sessions without a client for ``idle_end_seconds`` (paused, never joined,
        or running without one; on the sessions' clock, :attr:`ticker`); their ids."""
        now = self.ticker.now()
        self._note_clientless(now)
        idle = [
            s.public_id
            for s in self._sessions.values()
            if (since := self._idle_since(s)) is not None and now - since >= self.idle_end_seconds
        ]
        for public_id in idle:
            # A learner that has learned something is saved (its teacher is gone); an
            # untouched one would only clutter the policies.
            live = self._sessions.get(public_id)
            if live is None:  # ended meanwhile (over REST) while an earlier one was ending
                continue
            learned = live.loop.learner.n_seen_ > 0
            log.info(
                "session %s idle: ending it (learner saved: %s)",
                public_id,
                live.saves_learner(learned),
            )
            await self.end(public_id, reason="idle", save_policy=learned)
        ended = [k for k, s in self._sessions.items() if s.state is SessionState.ENDED]
        for public_id in ended:  # failed sessions end themselves; forget them too
            self._sessions.pop(public_id, None)
            self._slots.pop(public_id, None)
        return idle

    def _note_clientless(self, now: float) -> None:
        running = {
            p
            for p, s in self._sessions.items()
            if s.state is SessionState.RUNNING and not s.clients
        }
        for p in list(self._clientless):
            if p not in running:
                del self._clientless[p]
        for p in running:
            self._clientless.setdefault(p, now)

    def _idle_since(self, s: LiveSession) -> float | None:
        """Since when ``s`` has had no client (None: it has one, or has ended)."""
        if s.clients:
            return None
        if s.state is SessionState.PAUSED:
            return s.paused_since
        if s.state is SessionState.CREATED:
            return s.created_mono
        if s.state is SessionState.RUNNING:
            return self._clientless.get(s.public_id)
        return None

    async def flush(self) -> int:
        """Flush the writer in the database thread; failures are logged and retried later
        (the writer keeps the rows)."""
        try:
            return await self.run_db(self.writer.flush)
        except Exception:
            self.flush_errors += 1
            if self.writer.failures == 1:  # the first of a streak with its traceback
                log.exception("sample flush failed; rows kept for the next attempt")
            else:
                log.warning(
                    "sample flush failed again (%d in a row, %d rows waiting): %s",
                    self.writer.failures,
                    self.writer.pending,
                    self.writer.last_error,
                )
            return 0

    # -- the sessions' own rows ----------------------------------------------------------
    async def write_row(self, key: tuple[str, int], fn: Callable[[], None]) -> bool:
        """Run the row write ``fn`` (idempotent: an UPDATE of the row ``key`` names) in the
        database thread; if the database refuses it, keep it for the flush loop to retry
        (a newer write of the same key replaces it). Never raises; returns whether it is
        written. Writes wait behind earlier refused ones, so they reach the database in
        order."""
        if self._row_writes:
            self._row_writes[key] = fn
            return False
        try:
            await self.run_db(fn)
            return True
        except SQLAlchemyError as exc:
            if not is_transient(exc):
                raise
            log.warning("row write %s refused, kept for retry: %s", key, exc.__class__.__name__)
            self._row_writes[key] = fn
            self._row_failed()
            return False

    def _row_failed(self) -> None:
        self.row_write_errors += 1
        self._row_failures += 1
        delay = min(1.0, self.flush_poll * 2 ** min(self._row_failures - 1, 30))
        self._row_retry_at = time.monotonic() + delay

    async def retry_row_writes(self) -> int:
        """Write the kept row writes in order until one fails; returns how many were
        written. A write failing for a non-transient reason (a bug, not an outage) is
        logged and dropped, since retrying cannot make it succeed."""
        done = 0
        while self._row_writes:
            key, fn = next(iter(self._row_writes.items()))
            try:
                await self.run_db(fn)
            except SQLAlchemyError as exc:
                if is_transient(exc):
                    self._row_failed()
                    return done
                log.exception("row write %s cannot be written; dropped", key)
            if self._row_writes.get(key) is fn:  # not replaced while it was being written
                del self._row_writes[key]
            done += 1
        self._row_failures = 0
        return done

    def storage_status(self) -> dict[str, Any]:
        """The writer's :meth:`~backend.storage.writer.SampleWriter.status` plus the kept
        row writes (``row_writes_pending``) and how many live sessions are holding for
        storage (``sessions_held``); ``ok`` only when nothing is failing or waiting."""
        st = self.writer.status()
        st["row_writes_pending"] = len(self._row_writes)
        st["sessions_held"] = sum(s.storage_held for s in self._sessions.values())
        st["ok"] = bool(st["ok"] and not self._row_writes)
        return st

    @property
    def closing(self) -> bool:
        """True from the start of the drain / shutdown: new sessions and joins are refused."""
        return self._closing

    async def drain(self) -> dict[str, Any]:
        """End every live session, saving its learner as a policy, then flush (module
        docstring: Drain). Idempotent: a second call waits for the first. Returns
        :attr:`drain_report`: ``sessions``, ``policies_saved``, ``not_saved`` (public id →
        why), ``not_ended`` (ids still ending at the bound), ``rows_flushed``, ``seconds``."""
        self._closing = True  # at once, not when the drain task first runs
        if self._drain is None:
            self._drain = asyncio.ensure_future(self._run_drain())
        return await asyncio.shield(self._drain)

    async def _run_drain(self) -> dict[str, Any]:
        t0 = time.monotonic()
        self._closing = True
        sessions = [s for s in self._sessions.values() if s.state is not SessionState.ENDED]
        budget = self.drain_seconds
        log.warning("draining %d live session(s) (bound %.1f s)", len(sessions), budget)
        tasks = {
            asyncio.ensure_future(
                s.end(
                    "shutdown",
                    code=ErrorCode.SERVER_SHUTTING_DOWN,
                    message="the server is shutting down; the session has ended",
                    save_policy=True,
                    # leaves time to stop the worker and write the rows within the bound
                    snapshot_timeout=0.75 * budget,
                )
            ): s
            for s in sessions
        }
        pending: set[asyncio.Future[None]] = set()
        if tasks:
            _, pending = await asyncio.wait(tasks, timeout=budget)
        ended_in = time.monotonic() - t0
        rows = await self.flush()
        report = {
            "sessions": len(sessions),
            "policies_saved": sum(s.saved_policy_id is not None for s in sessions),
            "not_saved": {
                s.public_id: s.snapshot_error or "not ended in time"
                for s in sessions
                if s.saved_policy_id is None
            },
            "not_ended": sorted(tasks[t].public_id for t in pending),
            "rows_flushed": rows,
            "end_seconds": round(ended_in, 3),
            "seconds": round(time.monotonic() - t0, 3),
        }
        self.drain_report = report
        log.warning("drain done: %s", json.dumps(report))  # one line, machine-readable
        return report

    async def shutdown(self) -> None:
        """Drain (if not done yet), stop flushing, close the writer (flushing what is
        pending; retried, so the acknowledged ticks are written), stop the pools."""
        report = await self.drain()
        if self._flusher is not None:
            self._flusher.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._flusher
        if self.publisher is not None:
            await self.run_db(self.publisher.clear)
        for attempt in range(5):
            try:
                await self.run_db(self.writer.close)
                break
            except Exception:
                log.exception("closing the sample writer failed (attempt %d)", attempt + 1)
                await asyncio.sleep(0.5)
        for _ in range(3):
            await self.retry_row_writes()
            if not self._row_writes:
                break
            await asyncio.sleep(0.5)
        if self._row_writes:
            # The next start marks the sessions ended anyway (_end_stale_rows).
            log.error("%d session/episode row writes lost at shutdown", len(self._row_writes))
        # A session still ending at the bound may hold a pool thread: do not wait for it.
        stuck = bool(report["not_ended"])
        self._pool.shutdown(wait=not stuck, cancel_futures=stuck)
        self._db_thread.shutdown(wait=True)

    # -- sessions ------------------------------------------------------------------------
    async def create(
        self,
        spec: SessionSpec,
        user_id: int | None,
        snapshot: bytes | None = None,
        policy_id: int | None = None,
        *,
        account: str | None = None,
    ) -> LiveSession:
        """Build a session (its loop reset to episode 0) and its database row; with
        ``snapshot`` its learner starts as the saved policy ``policy_id``. ``account`` is
        the creating user's :func:`account_class`, whose session limit applies (None: no
        per-account limit); the capacity applies to every session.

        Raises
        ------
        SessionLimitError, ServerFullError, NoLiveSessionsError
            Admission control (module docstring); checked before anything is built.
        ValueError
            Bad spec, or a policy snapshot that does not fit it.
        RuntimeError
            The registry is shutting down.
        """
        if self._closing:
            raise RuntimeError("the server is shutting down")
        # Synchronously, before the first await: the place is held from here on.
        ticket = self._admit(spec.learner_kind, user_id, account)
        try:
            await self._admit_across_replicas(user_id, account)
            return await self._build(spec, user_id, snapshot, policy_id)
        finally:
            self._admitting.remove(ticket)

    async def _admit_across_replicas(self, user_id: int | None, account: str | None) -> None:
        """With replicas (shards) sharing the database, the account's limit counts its
        live sessions on the others too, as their rows say (not ended). Two replicas
        admitting the same account at the same instant can each let one through: the
        limit is exact per process, and across processes up to one over per replica."""
        limit = None if account is None else self.sessions_per_account.get(account)
        if limit is None or not self.replica_id or user_id is None:
            return
        elsewhere = await self.run_db(self._live_elsewhere, user_id)
        mine = [s for s in self._live_sessions() if s.user_id == user_id]
        building = sum(u == user_id for u, _ in self._admitting) - 1  # minus this one
        if len(mine) + building + elsewhere >= limit:
            # when another replica's session may end is not known here: the default wait
            # unless one of this process's ends sooner
            raise SessionLimitError(
                self._limit_sentence(limit), self._soonest_idle_end(mine, building)
            )

    def _live_elsewhere(self, user_id: int) -> int:
        q = select(func.count(PlaySession.id)).where(
            PlaySession.user_id == user_id,
            PlaySession.state != SessionState.ENDED,
            ~PlaySession.public_id.startswith(f"{self.replica_id}-"),
        )
        with Session(self.engine) as db:
            return int(db.scalar(q) or 0)

    def _live_sessions(self) -> list[LiveSession]:
        return [s for s in self._sessions.values() if s.state is not SessionState.ENDED]

    def load(self) -> Fraction:
        """The share of this process's capacity the live sessions (and those being built)
        take: Σ 1/capacity[kind]; a new one is admitted while this stays ≤ 1."""
        kinds = [s.spec.learner_kind for s in self._live_sessions()]
        kinds += [kind for _, kind in self._admitting]
        return sum((Fraction(1, self.capacity[k]) for k in kinds if k in self.capacity), Fraction())

    def _admit(self, kind: str, user_id: int | None, account: str | None) -> tuple[int | None, str]:
        if not self.hosts_sessions:
            raise NoLiveSessionsError(
                "This server process only answers the API (RGAME_ROLE=api) and does not run "
                "live sessions; start sessions through the proxy, which sends them to a "
                "session process.",
                self.retry_after_seconds,
            )
        limit = None if account is None else self.sessions_per_account.get(account)
        if limit is not None:
            mine = [s for s in self._live_sessions() if s.user_id == user_id]
            building = sum(u == user_id for u, _ in self._admitting)
            if len(mine) + building >= limit:
                raise SessionLimitError(
                    self._limit_sentence(limit), self._soonest_idle_end(mine, building)
                )
        if kind in self.capacity and self.load() + Fraction(1, self.capacity[kind]) > 1:
            raise ServerFullError(
                "The server is running as many sessions as it can; "
                f"please try again in {self.retry_after_seconds} seconds.",
                self.retry_after_seconds,
            )
        ticket = (user_id, kind)
        self._admitting.append(ticket)
        return ticket

    @staticmethod
    def _limit_sentence(limit: int) -> str:
        if limit == 0:
            return "This account may not start live sessions."
        if limit == 1:
            return "You already have a live session; end it or wait for it to finish."
        return (
            f"You already have {limit} live sessions, the most an account may have; "
            "end one or wait for one to finish."
        )

    def _soonest_idle_end(self, sessions: list[LiveSession], building: int) -> int:
        """Seconds until the first of the user's sessions could be ended idle, so trying
        again then can succeed without the user doing anything: one without a client ends
        ``idle_end_seconds`` after it lost it (or was made); one with a client, or still
        being built (``building`` of them), no sooner than that from now (plus the grace
        period before a left session pauses); each at the first idle check after that.
        Only an account that holds none at all (a limit of 0) gets the default retry."""
        now = self.ticker.now()  # the clock the idle times are on
        check = self._idle_every * self.flush_poll
        due = []
        for s in sessions:
            since = self._idle_since(s)
            if since is not None:
                due.append(since + self.idle_end_seconds - now)
            elif s.clients:
                due.append(self.grace_seconds + self.idle_end_seconds)
            else:  # running without a client, not yet noticed by the idle check
                due.append(self.idle_end_seconds)
        if building:
            due.append(self.idle_end_seconds)
        if not due:
            return self.retry_after_seconds
        return max(1, math.ceil(min(due) + check))

    async def _build(
        self,
        spec: SessionSpec,
        user_id: int | None,
        snapshot: bytes | None,
        policy_id: int | None,
    ) -> LiveSession:
        own = spec.learner_kind in self.process_kinds
        loop, human, hgc = await self.run_learner(
            functools.partial(
                build_loop, spec, snapshot, own_process=own, consolidation=self.consolidation
            )
        )
        try:
            db_id, public_id = await self.run_db(self._insert_row, spec, user_id, policy_id)
        except BaseException:
            # The database refused the row (an outage: the API answers 503): a learner in
            # its own process must not outlive the session that never was.
            with contextlib.suppress(Exception):
                await self.run_learner(loop.learner.close)
            raise
        live = LiveSession(
            db_id=db_id,
            public_id=public_id,
            user_id=user_id,
            spec=spec,
            loop=loop,
            human=human,
            hgc=hgc,
            writer=self.writer,
            db=self.db,
            run_learner=self.run_learner,
            run_db=self.run_db,
            write_row=self.write_row,
            tick_hz=self.tick_hz,
            grace_seconds=self.grace_seconds,
            phase=self._free_slot(public_id) / PHASE_SLOTS,
            ticker=self.ticker,
        )
        live.policy_id = policy_id  # the saved policy it started from (lineage)
        if self.publisher is not None:
            live.on_second = self.publisher.on_second
        if self._closing:  # the drain began while this one was being built
            await live.end("refused: the server is shutting down")
            raise RuntimeError("the server is shutting down")
        self._sessions[public_id] = live
        return live

    def _free_slot(self, public_id: str) -> int:
        """The least used phase slot (live sessions only), spread in bit-reversed order."""
        used = Counter(
            slot
            for p, slot in self._slots.items()
            if (s := self._sessions.get(p)) is not None and s.state is not SessionState.ENDED
        )
        slot = min(_SLOT_ORDER, key=lambda x: used[x])  # first of the least used
        self._slots[public_id] = slot
        return slot

    def _insert_row(
        self, spec: SessionSpec, user_id: int | None, policy_id: int | None = None
    ) -> tuple[int, str]:
        with self.db() as db, db.begin():
            row = PlaySession(
                public_id=new_public_id(self.replica_id),
                user_id=user_id,
                platform=spec.platform,
                task=spec.task,
                demonstrator=spec.demonstrator,
                learner_kind=spec.learner_kind,
                learner_params=dict(spec.learner_params),
                tau=spec.tau,
                learn_from_default=spec.learn_from_default,
                seed=spec.seed,
                start_policy_id=policy_id,
                state=SessionState.CREATED,
            )
            db.add(row)
            db.flush()
            return row.id, row.public_id

    def get(self, public_id: str) -> LiveSession | None:
        return self._sessions.get(public_id)

    def __len__(self) -> int:
        return len(self._sessions)

    def live(self) -> list[LiveSession]:
        return list(self._sessions.values())

    async def end(
        self,
        public_id: str,
        reason: str = "ended",
        save_policy: bool = False,
        *,
        policy_name: str | None = None,
        policy_meta: dict[str, Any] | None = None,
    ) -> None:
        """End a session and drop it from memory (its rows stay); ``save_policy`` saves
        its learner first, named ``policy_name`` with ``policy_meta`` (see
        :meth:`LiveSession.end`)."""
        live = self._sessions.get(public_id)
        if live is None:
            return
        await live.end(
            reason, save_policy=save_policy, policy_name=policy_name, policy_meta=policy_meta
        )
        await self.flush()
        self._sessions.pop(public_id, None)
        self._slots.pop(public_id, None)
