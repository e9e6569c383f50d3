"""What a live session writes: its episodes, every tick's row, its state, its policies, and
the holds while the database refuses writes. :class:`SessionRecorder` does it for one
:class:`~backend.sessions.live.LiveSession`, which calls it from its event loop and never
waits on the database there itself (rows go to the database thread via ``run_db``).

Trial clock. Each episode lasts ``spec.trial_seconds`` of ticks (the clock stops while the
session is paused or held). The frame of the tick that uses the last of it carries a
``time_up`` event and ``time_left`` 0; at the top of the next tick the episode is closed with
the game's verdict (a goalie that conceded nothing held out, anything else failed) and the
next one starts (a session that stops at its time up closes it at once and starts none:
:meth:`SessionRecorder.close_trial`). Every frame carries ``time_left``, so clients show
the server's clock.

Logging. Every tick's :class:`~backend.loop.Tick` goes as it is to the shared
:class:`~backend.storage.writer.SampleWriter` (flushed by the registry in a worker thread),
with the session's and the episode's row ids. Its ``info`` carries the tick's action ids
(:class:`~backend.loop.TickInput`): the client ``seq`` of every action taken in
(acknowledged) since the previous tick's arbitration (``action_seqs``, arrival order) and the
``seq`` of the action the demonstrator gave the arbitration (``demonstrator_seq``), so the
log tells for each acknowledged action at which tick it was seen and whether it was applied
or superseded (a newer answer came in first, an episode reset or a released control dropped
it).

Storage faults. A session never drops a tick's row and never dies of an outage: while the
shared writer is :attr:`~backend.storage.writer.SampleWriter.held` (its buffer at the bound
because the database refuses writes) the session **holds**: it stops ticking (no new
samples; the trial clock stops), each client gets one non-fatal ``error`` with code
``storage_unavailable``, and once a flush succeeds it carries on by itself, the first frame
after carrying a ``storage_resumed`` event (actions sent meanwhile are taken in and acted on
then). A new episode's row, whose id the samples need, is retried until the database takes
it, the session holding meanwhile; its state and an episode's end go through the registry's
kept-and-retried row writes, so a refused one neither raises nor is lost.

Policies. :meth:`SessionRecorder.save_policy` stores the learner's ``snapshot()`` bytes in
the ``policies`` table, with lineage to the policy the session started from
(:attr:`SessionRecorder.policy_id`) and ``meta.saved_by`` = the reason. A learner whose
worker process died has no state left to read: no policy then, and the message says so; a
snapshot not answered within its time is given up (the worker is killed, which unblocks the
pool thread waiting on its pipe).
"""

from __future__ import annotations

import asyncio
import functools
import logging
from collections.abc import Awaitable, Callable
from datetime import UTC, datetime
from typing import Any

from sqlalchemy import update
from sqlalchemy.exc import SQLAlchemyError
from sqlalchemy.orm import Session, sessionmaker

from backend.loop import DoggedLoop, Tick
from backend.protocol import ErrorCode
from backend.sessions.factory import (
    SessionSpec,
    episode_location,
    episode_start,
    episode_verdict,
)
from backend.sessions.ticker import Ticker
from backend.storage.models import Episode, PlaySession, Policy, SessionState
from backend.storage.writer import SampleWriter, WriterClosedError, is_transient

log = logging.getLogger(__name__)

STORAGE_POLL_S = 0.05  # how often a held session looks whether the writer recovered
RETRY_MAX_S = 1.0  # longest wait between attempts at a refused episode row
EPISODE_SCORES_KEPT = 100
STORAGE_NOTICE = (
    "the database is refusing writes: the session is paused and resumes by itself once they "
    "succeed again; nothing recorded is lost"
)

RowWrite = Callable[[tuple[str, int], Callable[[], None]], Awaitable[bool]]


class SessionRecorder:
    """Episodes, rows, holds and policy saves of one session (see module docstring).

    Parameters
    ----------
    db_id, name
        The ``sessions`` row's key, and the session's public id (for the log).
    spec, loop, tick_hz
        The session's configuration, its loop (read for episode numbers and frames) and
        tick rate (the trial clock counts ticks).
    writer
        Shared sample writer.
    db
        Session factory for the rows the session writes itself (episodes, state, policies).
    run_db, write_row
        Run a callable in the database thread; run an idempotent row write kept for retry
        if the database refuses it (default: ``run_db``, errors propagate).
    ticker
        The session's clock (hold polls and retry back-off sleep on it).
    notify
        ``notify(code, message)`` tells every client something non-fatal.
    """

    def __init__(
        self,
        *,
        db_id: int,
        name: str,
        spec: SessionSpec,
        loop: DoggedLoop,
        tick_hz: int,
        writer: SampleWriter,
        db: sessionmaker[Session],
        run_db: Callable[..., Awaitable[Any]],
        write_row: RowWrite | None,
        ticker: Ticker,
        notify: Callable[[ErrorCode, str], None],
    ) -> None:
        self.db_id = db_id
        self.name = name
        self.spec = spec
        self.loop = loop
        self.tick_hz = tick_hz
        self.writer = writer
        self._db = db
        self._run_db = run_db
        self._write_row = write_row or self._write_row_now
        self._ticker = ticker
        self._notify = notify
        self.episode_id: int | None = None  # the current episode's row
        self.episode_seed = spec.seed
        self.trial_ticks = max(1, round(spec.trial_seconds * tick_hz))
        self.episode_start_frame = loop.frame
        self.time_up = False  # this episode's time ran out; the next tick starts a new one
        self.storage_held = False  # not ticking because the database refuses writes
        self.storage_holds = 0
        self.storage_held_seconds = 0.0
        self._storage_resumed = False  # the next frame carries the storage_resumed event
        self.policy_id: int | None = None  # saved policy the learner started from
        self.saved_policy_id: int | None = None  # policy saved when the session ended
        self.snapshot_error: str | None = None  # why no policy could be saved at the end
        # Goals of each ended episode (the newest EPISODE_SCORES_KEPT): a study's trial is
        # its session's first episode, ended before the trial's outcome is recorded.
        self.episode_scores: dict[int, int] = {}

    # -- trial clock ---------------------------------------------------------------------
    @property
    def time_left(self) -> float:
        """Seconds left in the current trial (ticks, so a pause stops the clock)."""
        left = self.trial_ticks - (self.loop.frame - self.episode_start_frame)
        return max(left, 0) / self.tick_hz

    def ran_out(self) -> bool:
        """Whether the tick just recorded used the last of the trial (true once a trial)."""
        if self.time_up or self.time_left > 0:
            return False
        self.time_up = True
        return True

    def verdict_out_of_time(self, tick: Tick) -> bool:
        """The game's verdict on a trial whose time ran out at ``tick``: a scorer failed;
        a goalie that conceded nothing held out."""
        return self.spec.task == "goalie" and tick.score == 0

    # -- ticks ---------------------------------------------------------------------------
    def record(self, tick: Tick) -> bool:
        """Buffer the tick's row; False if the writer is closed (the server shuts down)."""
        try:
            self.writer.add(tick, session_id=self.db_id, episode_id=self.episode_id)
        except WriterClosedError:
            return False
        return True

    def take_resumed(self) -> bool:
        """Whether the next frame is the first after a storage hold (asked once)."""
        resumed, self._storage_resumed = self._storage_resumed, False
        return resumed

    # -- episodes ------------------------------------------------------------------------
    async def open_first(self) -> None:
        """Insert episode 0's row (a refusal raises: the session does not start)."""
        self.episode_id = await self._run_db(self._insert_episode, None)

    async def next_episode(
        self,
        start: int | None,
        seed: int | None,
        success: bool | None,
        reset: Callable[[int, Any], Awaitable[Any]],
        stopping: Callable[[], bool],
    ) -> bool:
        """Close the current episode (verdict ``success``), ``reset(seed, start_config)``
        the loop and open the next episode's row; False if the session ended meanwhile."""
        if self.episode_id is not None:
            await self.end_episode(success)
        n = self.loop.episode + 1
        self.episode_seed = seed if seed is not None else self.spec.seed + n
        await reset(self.episode_seed, episode_start(self.spec, n, start, self.episode_seed))
        self.episode_start_frame = self.loop.frame
        self.time_up = False
        # Again on the event loop, where input arrives: nothing submitted while the reset
        # ran (answering the old episode's frames) carries over.
        self.loop.demonstrator.reset()
        self.episode_id = await self._insert_episode_retrying(start, stopping)
        return self.episode_id is not None

    async def end_episode(self, success: bool | None) -> None:
        """Close the current episode's row (kept for retry if refused)."""
        if self.episode_id is None:
            return
        # The row's values are taken now, on the event loop; writing them may wait.
        self.episode_scores[self.loop.episode] = int(self.loop.platform.info().get("score", 0) or 0)
        if len(self.episode_scores) > EPISODE_SCORES_KEPT:
            self.episode_scores.pop(next(iter(self.episode_scores)))
        if success is None:  # the task's referee: a goal scored, a shot held out
            success = episode_verdict(self.spec, self.loop.platform)
        await self._write_row(
            ("episode_end", self.episode_id),
            functools.partial(
                self._close_episode,
                self.episode_id,
                self.loop.frame - 1,
                success,
                datetime.now(UTC),
            ),
        )

    async def close_trial(self, success: bool) -> None:
        """Close the current episode for good: the session logs no more ticks (a session
        that stops at its time up); ending the session later leaves the row as it is."""
        await self.end_episode(success)
        self.episode_id = None

    async def _insert_episode_retrying(
        self, start: int | None, stopping: Callable[[], bool]
    ) -> int | None:
        """The new episode's row id; while the database refuses the insert, retried with
        back-off, the session holding (the samples of the episode need the id). None if
        the session is ended meanwhile (it logs no more ticks, so needs no row)."""
        delay, since = STORAGE_POLL_S, None
        try:
            while True:
                try:
                    return await self._run_db(self._insert_episode, start)
                except SQLAlchemyError as exc:
                    if not is_transient(exc):
                        raise
                    if stopping():
                        return None
                    if since is None:
                        since = self.hold_begin(type(exc).__name__)
                await self._ticker.sleep_until(self._ticker.now() + delay)
                delay = min(2 * delay, RETRY_MAX_S)
        finally:
            if since is not None:
                self.hold_end(since)

    # -- storage holds -------------------------------------------------------------------
    def hold_begin(self, reason: str) -> float:
        """Enter a hold (tell the clients once); returns when, on the session's clock."""
        if not self.storage_held:
            self.storage_held = True
            self.storage_holds += 1
            log.warning("session %s: holding, the database refuses writes (%s)", self.name, reason)
            self._notify(ErrorCode.STORAGE_UNAVAILABLE, STORAGE_NOTICE)
        return self._ticker.now()

    def hold_end(self, since: float) -> None:
        self.storage_held_seconds += self._ticker.now() - since
        if self.storage_held:
            self.storage_held = False
            self._storage_resumed = True
            log.info("session %s: storage recovered, ticking again", self.name)

    async def hold_for_storage(self, keep_holding: Callable[[], bool]) -> None:
        """Wait (not ticking) while the writer is held and ``keep_holding()``."""
        since = self.hold_begin(self.writer.last_error or "write buffer full")
        try:
            while self.writer.held and keep_holding():
                await self._ticker.sleep_until(self._ticker.now() + STORAGE_POLL_S)
        finally:
            self.hold_end(since)

    # -- session state -------------------------------------------------------------------
    async def write_state(self, state: SessionState, ended_at: datetime | None = None) -> None:
        """Record the session's state (and end time) on its row (kept for retry)."""
        await self._write_row(
            ("session_state", self.db_id), functools.partial(self._write_state, state, ended_at)
        )

    # -- policies ------------------------------------------------------------------------
    async def save_policy(
        self,
        reason: str,
        timeout: float,
        snapshot: Callable[[], Awaitable[bytes]],
        error: str | None,
        *,
        name: str | None = None,
        meta: dict[str, Any] | None = None,
    ) -> str:
        """Snapshot the learner into a ``policies`` row (``name``, default "<reason>
        snapshot"; ``meta`` added to its metadata); says what happened, for the clients
        (see module docstring)."""
        learner = self.loop.learner
        if not learner.alive:
            self.snapshot_error = f"the learner process died (exit code {learner.exitcode})"
            return f"{self.snapshot_error}: its state is lost, no policy was saved"
        try:
            data = await asyncio.wait_for(snapshot(), max(timeout, 0.1))
        except Exception as exc:
            if isinstance(exc, TimeoutError):
                learner.kill()  # unblocks the pool thread waiting on its pipe
            self.snapshot_error = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
            log.warning("session %s: learner not saved: %s", self.name, self.snapshot_error)
            return f"the learner could not be saved ({self.snapshot_error})"
        info: dict[str, Any] = {**(meta or {}), "saved_by": reason}
        if error is not None:
            info["error"] = error[:1000]
        row = self.policy_row(data, name=name or f"{reason} snapshot", meta=info)
        try:
            self.saved_policy_id = await self._run_db(self._insert_policy, row)
        except Exception as exc:
            self.snapshot_error = f"{type(exc).__name__}: {exc}"
            log.exception("session %s: storing the learner snapshot failed", self.name)
            return f"the learner could not be stored ({type(exc).__name__})"
        log.info(
            "session %s: learner saved as policy %d (%s)", self.name, self.saved_policy_id, reason
        )
        return f"its learner was saved as policy {self.saved_policy_id}"

    def policy_row(
        self, data: bytes, *, name: str | None = None, meta: dict[str, Any] | None = None
    ) -> Policy:
        """A ``policies`` row for learner ``data`` with this session's lineage (the policy
        it started from) and where the snapshot was taken."""
        learner = self.loop.learner
        return Policy(
            name=name,
            kind=learner.kind,
            params=learner.config.model_dump(mode="json"),
            snapshot=data,
            points_seen=learner.n_seen_,
            session_id=self.db_id,
            parent_id=self.policy_id,
            meta={
                "platform": self.spec.platform,
                "task": self.spec.task,
                "tick": self.loop.frame,
                "updates": self.loop.updates,
                **(meta or {}),
            },
        )

    # -- rows (run in the database thread) -----------------------------------------------
    async def _write_row_now(self, key: tuple[str, int], fn: Callable[[], None]) -> bool:
        await self._run_db(fn)
        return True

    def _insert_episode(self, start: int | None) -> int:
        # "start_location": the 1-based location the episode actually used (requested, the
        # session's default or the task's choice), so the leaderboard counts per location.
        location = episode_location(self.spec, self.loop.episode, start)
        start_cfg = {"seed": self.episode_seed, "start": start, "start_location": location}
        with self._db() as db, db.begin():
            ep = Episode(
                session_id=self.db_id,
                number=self.loop.episode,
                start_tick=self.loop.frame,
                start=start_cfg,
            )
            db.add(ep)
            db.flush()
            return ep.id

    def _close_episode(
        self, episode_id: int, end_tick: int, success: bool | None, ended_at: datetime
    ) -> None:
        with self._db() as db, db.begin():
            db.execute(
                update(Episode)
                .where(Episode.id == episode_id)
                .values(end_tick=end_tick, success=success, ended_at=ended_at)
            )

    def _write_state(self, state: SessionState, ended_at: datetime | None) -> None:
        values: dict[str, Any] = {"state": state}
        if ended_at is not None:
            values["ended_at"] = ended_at
        with self._db() as db, db.begin():
            db.execute(update(PlaySession).where(PlaySession.id == self.db_id).values(**values))

    def _insert_policy(self, row: Policy) -> int:
        with self._db() as db, db.begin():
            db.add(row)
            db.flush()
            return row.id
