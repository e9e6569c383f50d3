"""A live play session: one Dogged Learning loop ticked at 30 Hz by an asyncio task.

Schedule. Tick k is due at ``t0 + k·dt`` on the monotonic clock; the task
sleeps until the next deadline, so time spent in a tick never accumulates as drift. A tick
that overruns by more than :data:`MAX_BEHIND` periods re-anchors the schedule instead of
bursting to catch up (the robot would "fast-forward"); ``overruns`` counts them.

Work placement. The learner's two halves (``predict``, ``learn``) and the platform step
(``apply``) run in the registry's thread pool, so a slow learner stalls only its own
session; demonstrator input and arbitration (``decide``) stay on the event loop, where the
websocket handler also feeds the :class:`~backend.loop.HumanDemonstrator`, so they never
race. ``learn`` runs alongside ``apply`` and is awaited before the next ``predict``. A lock
keeps policy snapshots from reading the learner while it is being written. Small work
runs inline instead: while a moving average of a tick's learner + platform CPU time is
under :data:`INLINE_MAX_S` (entering at half of it), the whole tick runs on the event loop,
because three thread-pool hops and their GIL hand-offs cost more than the ≈ 0.4–0.8 ms of
SOGP + AIBO work and delay every other session's tick. A learner in its own process
(``ProcessLearner``) always runs off the loop; a learner that grows slow moves back to the
pool by itself.

Timing. ``lateness_ms`` holds how late each of the last :data:`TIMING_WINDOW` ticks started
against its deadline, ``rtt_ms`` the time from a frame being published to the first action
answering it arriving; ``status()`` reports both (p50, p99, max; for lateness also how many
ticks were later than :data:`LATENESS_BUDGET_MS`, so a pooled p99 over sessions can be
checked against it).

States: ``created`` (built, not ticking) → ``running`` ⇄ ``paused`` → ``ended``. The first
client to join starts the session.

Disconnects. When the last client drops, the user's held action is released (the learner or
the default controller acts: mixed initiative, the user "let go") and the session **keeps
running** for the reconnect grace period; a client that rejoins within it (any valid token
of the same user) carries on in the same session, same tick counter and learner. If nobody
rejoins in time the session **pauses**; a later join resumes it.

Trial clock. Each episode lasts ``spec.trial_seconds`` of ticks (the clock stops while the
session is paused). The frame of the tick that uses the last of it carries a ``time_up``
event and ``time_left`` 0; at the top of the next tick the episode is closed with the game's
verdict (a goalie that conceded nothing held out, anything else failed) and the next one
starts. Every frame carries ``time_left``, so clients show the server's clock.

Learner history. Once a second (every ``tick_hz`` ticks) the thread that runs the
prediction also takes the learner's ``introspect()`` (for a learner in its own process that
is one pipe call a second) and the session keeps a few figures of it in a ring buffer of
:data:`HISTORY_LEN` entries (:meth:`LiveSession.learner_history`).

Storage faults. A session never drops a tick's row and never dies of an outage: while the
shared writer is :attr:`~backend.storage.writer.SampleWriter.held` (its buffer at the bound
because the database refuses writes) the session **holds**: it stops ticking (no new
samples; the trial clock stops), each client gets one non-fatal ``error`` with code
``storage_unavailable``, and once a flush succeeds it carries on by itself, the first frame
after carrying a ``storage_resumed`` event (actions sent meanwhile are taken in and acted on
then). A new episode's row, whose id the samples need, is retried until the database takes
it, the session holding meanwhile; its state and an episode's end go through the registry's
kept-and-retried row writes, so a refused one neither raises nor is lost.

Ending. :meth:`LiveSession.end` stops the tick task (no update in flight), optionally saves
the learner as a policy (``save_policy``: its ``Learner.save`` bytes in the ``policies``
table, lineage to the policy it started from, ``meta.saved_by`` = the reason), then stops a
learner process, closes the episode, marks the row ended and sends every client a fatal
``error`` with the code it was given. The server ends sessions itself, saving the learner,
in three cases: shutdown (``server_shutting_down``), idle end (no client for the registry's
idle period) and a failed learner (``learner_failed``).

Failures. An exception from the learner (``predict``, ``update``; in the event loop, the
thread pool or a worker process, where a failed update is reported at the next
``predict``) or the platform ends only this session: ``error`` in its status, the clients
get ``learner_failed`` with the reason, and the learner's state is saved as a policy if it
can still be read — the state at the failure, i.e. after the last completed update plus
whatever the failing call changed before it raised. A worker process that died has no
state left to read: no policy then, and the message says so. Every tick that ran before the
failure is logged and flushed; the failing tick is not.

Logging. Every tick's :class:`~backend.loop.Sample` goes to the shared
:class:`~backend.storage.writer.SampleWriter` (flushed by the registry in a worker thread).
Reaction lag: the first tick at which a newly received action is applied, minus the frame it
answered; actions applied after the tick they answered are *late* and logged with their lag
in frames. Action ids: the client ``seq`` of every action taken in (acknowledged) since the
previous tick's arbitration is logged in that tick's ``info["action_seqs"]`` (arrival order),
and the ``seq`` of the action the demonstrator gave the arbitration in
``info["demonstrator_seq"]``, so the log tells for each acknowledged action at which tick
it was seen and whether it was applied or superseded (a newer answer came in first, an
episode reset or a released control dropped it).
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Awaitable, Callable
from datetime import UTC, datetime
from typing import Any, Protocol

import numpy as np
from sqlalchemy import update
from sqlalchemy.exc import SQLAlchemyError
from sqlalchemy.orm import Session, sessionmaker

from backend.loop import (
    ControlMode,
    Decision,
    DoggedLoop,
    HumanDemonstrator,
    HumanGatedController,
    Sample,
    Source,
)
from backend.protocol import (
    Action,
    DimInfo,
    ErrorCode,
    Frame,
    ProtocolError,
    SessionInfo,
    Spaces,
    Welcome,
    check_action,
    check_frame,
    encode,
)
from backend.sessions.factory import SessionSpec, episode_start
from backend.sessions.snapshot import learner_to_bytes
from backend.sim.spaces import Space, SpaceError
from backend.storage.lag import lag_summary
from backend.storage.models import Episode, PlaySession, Policy, SessionState
from backend.storage.writer import SampleWriter, WriterClosedError, is_transient

log = logging.getLogger(__name__)

MAX_BEHIND = 3  # periods a tick may overrun before the schedule re-anchors
LAG_WINDOW = 100_000  # reaction lags kept in memory per session
TIMING_WINDOW = 90  # ticks (3 s at 30 Hz) over which status() reports lateness and RTT
SENT_FRAMES_KEPT = 64  # frames whose publish time is kept for the round trip
INLINE_MAX_S = 0.003  # a tick's learner + platform work below this runs on the event loop
LATENESS_BUDGET_MS = 5.0  # status() counts the ticks that started later than this
WORK_EMA_ALPHA = 0.1
HISTORY_LEN = 3600  # learner-history entries kept (an hour at one a second)
TIME_UP_EVENT = "time_up"
EPISODE_SCORES_KEPT = 100
STORAGE_RESUMED_EVENT = "storage_resumed"
STORAGE_POLL_S = 0.05  # how often a held session looks whether the writer recovered
RETRY_MAX_S = 1.0  # longest wait between attempts at a refused episode row
SNAPSHOT_TIMEOUT_S = 10.0  # a learner that does not answer a snapshot in time is given up


def _experts(info: dict[str, Any]) -> int | None:
    """The "how big is the model" count of an ``introspect()`` result: ROGER's experts in
    its best particle, SOGP's basis vectors, LWPR's receptive fields."""
    if "points_per_expert" in info:
        return len(info["points_per_expert"])
    for key in ("basis_vectors", "receptive_fields"):
        v = info.get(key)
        if isinstance(v, int | float):
            return int(v)
    return None


def _percentiles(xs: deque[float], budget: float | None = None) -> dict[str, Any]:
    out: dict[str, Any] = {"n": len(xs), "p50": None, "p99": None, "max": None}
    if budget is not None:
        out["budget"] = budget
        out["over_budget"] = 0
    if not xs:
        return out
    a = np.fromiter(xs, dtype=float, count=len(xs))
    p50, p99 = np.percentile(a, [50, 99])
    out.update(p50=round(p50, 3), p99=round(p99, 3), max=round(a.max(), 3))
    if budget is not None:
        out["over_budget"] = int(np.count_nonzero(a > budget))
    return out


class Subscriber(Protocol):
    """A connected client as the session sees it (implemented by the websocket layer)."""

    def push_frame(self, text: str) -> None:
        """Queue an encoded ``frame`` message (must not block)."""

    def session_closed(self, code: ErrorCode, message: str) -> None:
        """The session ended: tell the client and close."""

    def session_notice(self, code: ErrorCode, message: str) -> None:
        """Tell the client something (a non-fatal ``error``); the session goes on."""


def _dims(space: Space) -> list[DimInfo]:
    return [DimInfo(**d) for d in space.describe()]  # type: ignore[arg-type]


class LiveSession:
    """One running play session (see module docstring).

    Parameters
    ----------
    db_id, public_id, user_id
        The ``sessions`` row's key, its wire id, and the owner.
    spec
        The configuration the loop was built from.
    loop, human, hgc
        From :func:`backend.sessions.factory.build_loop`.
    writer
        Shared sample writer.
    db
        Session factory for the few rows a session writes itself (episodes, its state).
    run_learner, run_db
        Run a callable in the learner pool / the database thread and await the result.
    write_row
        ``write_row(key, fn)`` runs the idempotent row write ``fn`` (key: what it updates)
        and keeps it for retry if the database refuses it
        (:meth:`~backend.sessions.registry.SessionRegistry.write_row`); default: run it
        with ``run_db`` (errors propagate).
    tick_hz, grace_seconds
        Tick rate and reconnect grace period.
    phase
        Where in the tick period this session's ticks fall, as a fraction of it on the
        shared monotonic clock (None: wherever the session starts). The registry spreads
        sessions over the period so their ticks do not queue behind each other on the
        event loop.
    """

    def __init__(
        self,
        *,
        db_id: int,
        public_id: str,
        user_id: int | None,
        spec: SessionSpec,
        loop: DoggedLoop,
        human: HumanDemonstrator | None,
        hgc: HumanGatedController | None,
        writer: SampleWriter,
        db: sessionmaker[Session],
        run_learner: Callable[..., Awaitable[Any]],
        run_db: Callable[..., Awaitable[Any]],
        write_row: Callable[[tuple[str, int], Callable[[], None]], Awaitable[bool]] | None = None,
        tick_hz: int = 30,
        grace_seconds: float = 30.0,
        phase: float | None = None,
    ) -> None:
        self.db_id = db_id
        self.public_id = public_id
        self.user_id = user_id
        self.spec = spec
        self.loop = loop
        self.human = human
        self.hgc = hgc
        self.writer = writer
        self._db = db
        self._run_learner = run_learner
        self._run_db = run_db
        self._write_row = write_row or self._write_row_now
        self.dt = 1.0 / tick_hz
        self.tick_hz = tick_hz
        self.grace_seconds = grace_seconds
        if phase is not None and not 0.0 <= phase < 1.0:
            raise ValueError(f"phase must be in [0, 1), got {phase}")
        self.phase = phase

        self.state = SessionState.CREATED
        self.error: str | None = None
        self.ticks = 0
        self.overruns = 0
        self.late_actions = 0
        self.lags: deque[int] = deque(maxlen=LAG_WINDOW)
        # Milliseconds: how late each tick started against its deadline on the schedule,
        # and frame published -> first action answering it received (the client's loop).
        self.lateness_ms: deque[float] = deque(maxlen=TIMING_WINDOW)
        self.rtt_ms: deque[float] = deque(maxlen=TIMING_WINDOW)
        self._sent_at: dict[int, float] = {}
        # Learner + platform seconds per tick (moving average) decide where they run.
        self._work_ema = INLINE_MAX_S  # start in the pool until measured
        self._inline = False
        self._in_process = hasattr(loop.learner, "close")  # a ProcessLearner: always off-loop
        self.actions_received = 0
        self._seqs_in: list[int] = []  # seqs taken in since the last arbitration
        self._demo_seq: int | None = None  # seq of the human's latest accepted action
        self._action_ids: dict[str, Any] = {}  # this tick's, for its sample's info
        self._lag_frame = -1  # frame of the last action whose lag was recorded
        self._learner_lock = threading.Lock()
        self._subscribers: set[Subscriber] = set()
        self._running = asyncio.Event()
        self._stop = False
        self._task: asyncio.Task[None] | None = None
        self._failing: asyncio.Task[None] | None = None  # the end after a failure
        self._grace: asyncio.TimerHandle | None = None
        self._paused_by_disconnect = False
        self._commands: list[tuple[str, dict[str, Any]]] = []
        self._episode_db_id: int | None = None
        self._episode_seed = spec.seed
        self.trial_ticks = max(1, round(spec.trial_seconds * tick_hz))
        self._episode_start_frame = loop.frame
        self._time_up = False  # this episode's time ran out; the next tick starts a new one
        self.history_every_seconds = 1.0
        self._history: deque[dict[str, Any]] = deque(maxlen=HISTORY_LEN)
        self._ended = asyncio.Event()
        self._tick_lock = asyncio.Lock()  # held for the duration of one tick
        self.paused_since: float | None = None  # monotonic time of the last pause
        self.created_mono = time.monotonic()
        self.policy_id: int | None = None  # saved policy the learner started from
        # A crowd study's trial: its welcome hides the learner kind and tau, which the
        # participant must not see (docs/studies.md).
        self.blind = False
        # Goals of each ended episode (the newest EPISODE_SCORES_KEPT): a study trial is
        # the session's first episode, ended before the trial's outcome is recorded.
        self.episode_scores: dict[int, int] = {}
        # The server tick of the newest input: an action in ``hold`` mode (demonstrating)
        # or an HGC switch. A study's idle rule counts from it (docs/studies.md).
        self.last_input_tick: int | None = None
        self.storage_held = False  # not ticking because the database refuses writes
        self.storage_holds = 0
        self.storage_held_seconds = 0.0
        self._storage_resumed = False  # the next frame carries STORAGE_RESUMED_EVENT
        self.saved_policy_id: int | None = None  # policy saved when the session ended
        self.end_reason: str | None = None
        self.snapshot_error: str | None = None  # why no policy could be saved at the end
        self.newest_frame = loop.frame
        self._frame_text = encode(
            self._frame_message(None, loop.frame, loop.perception)  # type: ignore[arg-type]
        )

    # -- description ---------------------------------------------------------------------
    @property
    def perception_space(self) -> Space:
        return self.loop.platform.perception_space

    @property
    def actuation_space(self) -> Space:
        return self.loop.platform.actuation_space

    def welcome(self) -> Welcome:
        return Welcome(
            session=SessionInfo(
                session_id=self.public_id,
                platform=self.spec.platform,
                task=self.spec.task,
                learner_kind="hidden" if self.blind else self.spec.learner_kind,
                tau=None if self.blind else self.spec.tau,
                tick_hz=self.tick_hz,
                learn_from_default=self.spec.learn_from_default,
                demonstrator=self.spec.demonstrator,
            ),
            spaces=Spaces(
                perception=_dims(self.perception_space), actuation=_dims(self.actuation_space)
            ),
            frame=self.newest_frame,
        )

    @property
    def last_frame(self) -> str:
        """The encoded ``frame`` message of the newest perception."""
        return self._frame_text

    @property
    def time_left(self) -> float:
        """Seconds left in the current trial (ticks, so a pause stops the clock)."""
        left = self.trial_ticks - (self.loop.frame - self._episode_start_frame)
        return max(left, 0) / self.tick_hz

    def learner_history(self) -> list[dict[str, Any]]:
        """The recorded learner figures, oldest first: ``tick``, ``t`` (seconds),
        ``episode``, ``points_seen``, ``experts`` (see :func:`_experts`), ``memory_bytes``."""
        return list(self._history)

    def lag_stats(self) -> dict[str, Any]:
        """Reaction lag (frames) of the actions applied so far, flushed or not."""
        return lag_summary(self.lags)

    def status(self) -> dict[str, Any]:
        return {
            "state": self.state.value,
            "tick": self.loop.frame,
            "episode": self.loop.episode,
            "ticks": self.ticks,
            "overruns": self.overruns,
            "clients": len(self._subscribers),
            "actions_received": self.actions_received,
            "late_actions": self.late_actions,
            "learner_updates": self.loop.updates,
            "error": self.error,
            "learner_pid": getattr(self.loop.learner, "pid", None),  # its worker process
            "end_reason": self.end_reason,
            "saved_policy_id": self.saved_policy_id,
            "inline": self._inline,
            "work_ms": round(self._work_ema * 1000, 3),
            "tick_lateness_ms": _percentiles(self.lateness_ms, LATENESS_BUDGET_MS),
            "frame_rtt_ms": _percentiles(self.rtt_ms),
            "trial_seconds": self.spec.trial_seconds,
            "time_left": self.time_left,
            "learner_history_entries": len(self._history),
            "storage_held": self.storage_held,
            "storage_holds": self.storage_holds,
            "storage_held_seconds": round(self.storage_held_seconds, 3),
        }

    # -- lifecycle -----------------------------------------------------------------------
    async def start(self) -> None:
        """Open episode 0 and start ticking (idempotent)."""
        if self._task is not None or self.state is SessionState.ENDED:
            return
        self._episode_db_id = await self._run_db(self._insert_episode, None)
        self._task = asyncio.create_task(self._run(), name=f"session-{self.public_id}")
        self._running.set()
        await self._set_state(SessionState.RUNNING)

    async def pause(self, *, by_disconnect: bool = False) -> None:
        """Stop ticking; returns once no tick is in flight (the tick counter is final).
        A pause ``by_disconnect`` (grace period over) is undone by the next join."""
        if self.state is SessionState.RUNNING:
            self._paused_by_disconnect = by_disconnect
            async with self._tick_lock:
                self._running.clear()
            self.paused_since = time.monotonic()
            await self._set_state(SessionState.PAUSED)

    async def resume(self) -> None:
        if self.state is SessionState.CREATED:
            await self.start()
        elif self.state is SessionState.PAUSED:
            self._paused_by_disconnect = False
            self.paused_since = None
            self._running.set()
            await self._set_state(SessionState.RUNNING)

    async def end(
        self,
        reason: str = "ended",
        *,
        code: ErrorCode = ErrorCode.SESSION_ENDED,
        message: str | None = None,
        save_policy: bool = False,
        snapshot_timeout: float = SNAPSHOT_TIMEOUT_S,
    ) -> None:
        """Stop ticking, optionally save the learner as a policy, close the episode, mark
        the row ended and tell the clients (a fatal ``error`` with ``code``; ``message``,
        default "session <reason>", gets what happened to the learner appended).

        Ending an ended session waits for the first ``end`` to finish and does nothing else.
        """
        if self.state is SessionState.ENDED:
            await self._ended.wait()
            return
        self.state = SessionState.ENDED  # refuses input from here on
        self.end_reason = reason
        self._stop = True
        self._running.set()
        if self._grace is not None:
            self._grace.cancel()
        text = message or f"session {reason}"
        try:
            if self._task is not None:
                with contextlib.suppress(asyncio.CancelledError):
                    await self._task
            if save_policy:
                text += "; " + await self._save_policy(reason, snapshot_timeout)
            close = getattr(self.loop.learner, "close", None)  # a learner in its own process
            if close is not None:
                try:
                    await self._run_learner(close)
                except Exception:
                    log.exception("session %s: stopping the learner process failed", self.public_id)
            if self._episode_db_id is not None:
                await self._end_episode(self._episode_db_id, None)
            await self._write_row(
                ("session_state", self.db_id),
                functools.partial(self._write_state, SessionState.ENDED, datetime.now(UTC)),
            )
        finally:
            for sub in list(self._subscribers):
                sub.session_closed(code, text[:4000])
            self._subscribers.clear()
            self._ended.set()

    async def _save_policy(self, reason: str, timeout: float) -> str:
        """Snapshot the learner into a ``policies`` row; what happened, for the clients."""
        learner = self.loop.learner
        if getattr(learner, "alive", True) is False:
            code = getattr(learner, "exitcode", None)
            self.snapshot_error = f"the learner process died (exit code {code})"
            return f"{self.snapshot_error}: its state is lost, no policy was saved"
        try:
            data = await asyncio.wait_for(self.learner_snapshot(), max(timeout, 0.1))
        except Exception as exc:
            if isinstance(exc, TimeoutError):
                kill = getattr(learner, "kill", None)
                if kill is not None:  # unblocks the pool thread waiting on its pipe
                    kill()
            self.snapshot_error = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
            log.warning("session %s: learner not saved: %s", self.public_id, self.snapshot_error)
            return f"the learner could not be saved ({self.snapshot_error})"
        meta = {"saved_by": reason}
        if self.error is not None:
            meta["error"] = self.error[:1000]
        row = self.policy_row(data, name=f"{reason} snapshot", meta=meta)
        try:
            self.saved_policy_id = await self._run_db(self._insert_policy, row)
        except Exception as exc:
            self.snapshot_error = f"{type(exc).__name__}: {exc}"
            log.exception("session %s: storing the learner snapshot failed", self.public_id)
            return f"the learner could not be stored ({type(exc).__name__})"
        log.info(
            "session %s: learner saved as policy %d (%s)",
            self.public_id,
            self.saved_policy_id,
            reason,
        )
        return f"its learner was saved as policy {self.saved_policy_id}"

    def policy_row(
        self, data: bytes, *, name: str | None = None, meta: dict[str, Any] | None = None
    ) -> Policy:
        """A ``policies`` row for learner ``data`` (from :meth:`learner_snapshot`) with this
        session's lineage (the policy it started from) and where the snapshot was taken."""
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

    def _insert_policy(self, row: Policy) -> int:
        with self._db() as db, db.begin():
            db.add(row)
            db.flush()
            return row.id

    async def _fail(self) -> None:
        """End after a learner or platform exception: save what can be saved, flush."""
        await self.end(
            "failed",
            code=ErrorCode.LEARNER_FAILED,
            message=f"the session failed ({self.error}) and has ended",
            save_policy=True,
        )
        try:
            await self._run_db(self.writer.flush)
        except Exception:  # the registry's periodic flush retries (the writer keeps rows)
            log.exception("session %s: flush after the failure failed", self.public_id)

    # -- clients -------------------------------------------------------------------------
    async def attach(self, sub: Subscriber) -> None:
        """A client joined: cancel the grace timer; start or resume as needed."""
        if self.state is SessionState.ENDED:
            raise ProtocolError(ErrorCode.SESSION_ENDED, "the session has ended")
        self._subscribers.add(sub)
        if self._grace is not None:
            self._grace.cancel()
            self._grace = None
        if self.state is SessionState.CREATED:
            await self.start()
        elif self.state is SessionState.PAUSED and self._paused_by_disconnect:
            await self.resume()

    def detach(self, sub: Subscriber) -> None:
        """A client left; with nobody left, release control and start the grace timer."""
        self._subscribers.discard(sub)
        if self._subscribers or self.state is SessionState.ENDED:
            return
        if self.human is not None:
            self.human.release()
        loop = asyncio.get_running_loop()
        self._grace = loop.call_later(
            self.grace_seconds, lambda: asyncio.ensure_future(self._grace_expired())
        )

    async def _grace_expired(self) -> None:
        self._grace = None
        if not self._subscribers and self.state is SessionState.RUNNING:
            log.info(
                "session %s: no client within %.0f s, pausing", self.public_id, self.grace_seconds
            )
            await self.pause(by_disconnect=True)

    @property
    def clients(self) -> int:
        return len(self._subscribers)

    # -- input from clients --------------------------------------------------------------
    def submit_action(self, msg: Action) -> int:
        """Take in an ``action`` message; returns the server tick (for the ``ack``).

        Raises
        ------
        ProtocolError
            ``session_ended``, ``bad_frame``, ``wrong_dimension``, ``out_of_range``;
            nothing changes then.
        """
        if self.state is SessionState.ENDED:
            raise ProtocolError(ErrorCode.SESSION_ENDED, "the session has ended")
        check_frame(msg.frame, self.newest_frame)
        a = check_action(msg, self.actuation_space)
        sent = self._sent_at.pop(msg.frame, None)  # first answer to that frame only
        if sent is not None:
            self.rtt_ms.append((time.monotonic() - sent) * 1000)
        if self.human is not None:
            try:
                if self.human.submit(a, msg.frame, ControlMode(msg.mode)):
                    self._demo_seq = msg.seq
            except SpaceError as exc:
                raise ProtocolError(ErrorCode.OUT_OF_RANGE, str(exc)) from None
        if self.hgc is not None and msg.hgc is not None:
            self.hgc.set_enabled(msg.hgc)
        if (msg.mode == ControlMode.HOLD and msg.action is not None) or msg.hgc is not None:
            self.last_input_tick = self.loop.frame
        self.actions_received += 1
        if msg.seq is not None:
            self._seqs_in.append(msg.seq)
        return self.loop.frame

    def request_episode(self, start: int | None, seed: int | None, success: bool | None) -> None:
        """End the current episode (verdict ``success``) and begin the next one at the
        top of the next tick, from ``start`` (index) with ``seed``.

        Raises
        ------
        ProtocolError
            ``session_ended``, or ``malformed`` for a start index the platform lacks.
        """
        if self.state is SessionState.ENDED:
            raise ProtocolError(ErrorCode.SESSION_ENDED, "the session has ended")
        try:
            episode_start(self.spec, self.loop.episode + 1, start, 0)
        except ValueError as exc:
            raise ProtocolError(ErrorCode.MALFORMED, str(exc)) from None
        self._commands.append(("episode", {"start": start, "seed": seed, "success": success}))

    # -- learner access (policies) -------------------------------------------------------
    async def learner_snapshot(self) -> bytes:
        """The learner's ``save`` bytes, taken between updates."""
        return await self._run_learner(self._locked, learner_to_bytes, self.loop.learner)

    async def learner_introspect(self) -> dict[str, Any]:
        return await self._run_learner(self._locked, lambda: self.loop.learner.introspect())

    def _locked(self, fn: Callable[..., Any], *args: Any) -> Any:
        with self._learner_lock:
            return fn(*args)

    # -- the tick task -------------------------------------------------------------------
    async def _run(self) -> None:
        # time.monotonic, not the loop's clock: uvloop's is cached per loop iteration with
        # millisecond resolution, which would hide (and quantise) the lateness measured here.
        clock = time.monotonic
        # Tick k is due at t0 + k·dt; the first one a period after the start, so a client
        # that has just joined sees frame 0 before it is acted on.
        t0, k = self._aligned(clock() + self.dt), 0
        try:
            while not self._stop:
                if not self._running.is_set():
                    await self._running.wait()
                    t0, k = self._aligned(clock() + self.dt), 0  # a pause is not lag
                    continue
                if self.writer.held:
                    await self._hold_for_storage()
                    t0, k = self._aligned(clock() + self.dt), 0  # nor is a hold
                    continue
                await asyncio.sleep(max(0.0, t0 + k * self.dt - clock()))
                async with self._tick_lock:
                    if self._stop or not self._running.is_set():
                        continue
                    self.lateness_ms.append((clock() - (t0 + k * self.dt)) * 1000)
                    await self._commands_due()
                    if self._stop:  # ended while a command waited for the database
                        continue
                    await self._step()
                k += 1
                now = clock()
                if now - (t0 + k * self.dt) > MAX_BEHIND * self.dt:
                    self.overruns += 1
                    t0, k = self._aligned(now), 0
        except asyncio.CancelledError:
            raise
        except Exception as exc:
            # A broken learner or platform ends this session, never the server.
            log.exception("session %s failed at tick %d", self.public_id, self.loop.frame)
            self.error = f"{type(exc).__name__}: {exc}"
            self._failing = asyncio.get_running_loop().create_task(self._fail())

    async def _commands_due(self) -> None:
        while self._commands:
            kind, args = self._commands.pop(0)
            if kind == "episode":
                await self._next_episode(**args)

    # -- storage faults ------------------------------------------------------------------
    def _storage_hold_begin(self, reason: str) -> float:
        if not self.storage_held:
            self.storage_held = True
            self.storage_holds += 1
            log.warning(
                "session %s: holding, the database refuses writes (%s)", self.public_id, reason
            )
            for sub in list(self._subscribers):
                sub.session_notice(
                    ErrorCode.STORAGE_UNAVAILABLE,
                    "the database is refusing writes: the session is paused and resumes by "
                    "itself once they succeed again; nothing recorded is lost",
                )
        return time.monotonic()

    def _storage_hold_end(self, since: float) -> None:
        self.storage_held_seconds += time.monotonic() - since
        if self.storage_held:
            self.storage_held = False
            self._storage_resumed = True
            log.info("session %s: storage recovered, ticking again", self.public_id)

    async def _hold_for_storage(self) -> None:
        """Wait (not ticking) while the writer is held, the session runs and is not ending."""
        since = self._storage_hold_begin(self.writer.last_error or "write buffer full")
        try:
            while self.writer.held and self._running.is_set() and not self._stop:
                await asyncio.sleep(STORAGE_POLL_S)
        finally:
            self._storage_hold_end(since)

    async def _write_row_now(self, key: tuple[str, int], fn: Callable[[], None]) -> bool:
        await self._run_db(fn)
        return True

    async def _insert_episode_retrying(self, start: int | None) -> int | None:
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
                    if self._stop:
                        return None
                    if since is None:
                        since = self._storage_hold_begin(type(exc).__name__)
                await asyncio.sleep(delay)
                delay = min(2 * delay, RETRY_MAX_S)
        finally:
            if since is not None:
                self._storage_hold_end(since)

    async def _end_episode(self, episode_id: int, success: bool | None) -> None:
        # The row's values are taken now, on the event loop; writing them may wait.
        score = int(self.loop.platform.info().get("score", 0) or 0)
        self.episode_scores[self.loop.episode] = score
        if len(self.episode_scores) > EPISODE_SCORES_KEPT:
            self.episode_scores.pop(next(iter(self.episode_scores)))
        if success is None and self.spec.platform == "aibo" and self.spec.task in ("ugs", "mgs"):
            success = score > 0
        await self._write_row(
            ("episode_end", episode_id),
            functools.partial(
                self._close_episode, episode_id, self.loop.frame - 1, success, datetime.now(UTC)
            ),
        )

    async def _next_episode(
        self, start: int | None, seed: int | None, success: bool | None
    ) -> None:
        if self._episode_db_id is not None:
            await self._end_episode(self._episode_db_id, success)
        n = self.loop.episode + 1
        self._episode_seed = seed if seed is not None else self.spec.seed + n
        cfg = episode_start(self.spec, n, start, self._episode_seed)
        await self._run_learner(self.loop.reset, self._episode_seed, cfg)
        self._episode_start_frame = self.loop.frame
        self._time_up = False
        # Again on the event loop, where input arrives: nothing submitted while the reset
        # ran (answering the old episode's frames) carries over.
        self.loop.demonstrator.reset()
        self._episode_db_id = await self._insert_episode_retrying(start)
        if self._episode_db_id is not None:
            self._publish(None)

    def _predict(self, introspect: bool = False) -> tuple[Any, dict[str, Any] | None, float]:
        """The prediction, plus (when asked) the learner's introspection and the CPU
        seconds it took, which the caller keeps out of the tick's work figure."""
        with self._learner_lock:
            pred = self.loop.predict()
            if not introspect:
                return pred, None, 0.0
            t = time.thread_time()
            try:
                info: dict[str, Any] | None = self.loop.learner.introspect()
            except Exception:
                log.exception("session %s: learner introspection failed", self.public_id)
                info = None
            return pred, info, time.thread_time() - t

    def _learn(self, decision: Decision) -> None:
        # An update that raises ends the session (module docstring: Failures): a learner
        # left half-updated must not go on acting, nor silently stop learning.
        with self._learner_lock:
            self.loop.learn(decision)

    def _aligned(self, t: float) -> float:
        """The first time ≥ ``t`` at this session's phase of the tick grid."""
        if self.phase is None:
            return t
        offset = self.phase * self.dt
        return math.ceil((t - offset) / self.dt) * self.dt + offset

    def _inline_now(self) -> bool:
        # Small work runs on the event loop: three thread-pool hops a tick cost more than
        # the work itself (and the GIL hand-offs delay every other session's tick).
        return (
            self._work_ema < (INLINE_MAX_S if self._inline else INLINE_MAX_S / 2)
            and not self._in_process
            and not self._learner_lock.locked()  # a policy snapshot is reading it
        )

    def _step_inline(self, introspect: bool) -> tuple[Sample, dict[str, Any] | None]:
        t = time.thread_time()
        pred, info, t_info = self._predict(introspect)
        decision = self.loop.decide(pred)
        self._record_lag(decision)
        self._take_action_ids(decision)
        if decision.learn:
            self._learn(decision)
        sample = self.loop.apply(decision)
        self._work(time.thread_time() - t - t_info)
        return sample, info

    def _timed(self, fn: Callable[..., Any], *args: Any) -> tuple[Any, float]:
        # CPU time of this thread: waiting for the GIL or for a core is not work.
        t = time.thread_time()
        out = fn(*args)
        return out, time.thread_time() - t

    def _work(self, seconds: float) -> None:
        self._work_ema += WORK_EMA_ALPHA * (seconds - self._work_ema)

    async def _step(self) -> None:
        self._inline = self._inline_now()
        introspect = self.ticks % self.tick_hz == 0  # once a second
        if self._inline:
            sample, info = self._step_inline(introspect)
        else:
            sample, info = await self._step_in_pool(introspect)
        self.ticks += 1
        if info is not None:
            self._record_history(info)
        if self._action_ids:
            sample.info.update(self._action_ids)
        try:
            self.writer.add(sample, session_id=self.db_id, episode_id=self._episode_db_id)
        except WriterClosedError:
            self._stop = True  # shutting down: the registry ends us next
        if not self._time_up and self.time_left <= 0:
            self._time_up = True
            # Out of time: a scorer failed; a goalie that conceded nothing held out.
            conceded = int(sample.info.get("score", 0) or 0)
            success = self.spec.task == "goalie" and conceded == 0
            if not any(kind == "episode" for kind, _ in self._commands):
                self._commands.append(
                    ("episode", {"start": None, "seed": None, "success": success})
                )
            self._publish(sample, extra_events=(TIME_UP_EVENT,))
        else:
            self._publish(sample)

    def _record_history(self, info: dict[str, Any]) -> None:
        mem = info.get("memory_bytes")
        self._history.append(
            {
                "tick": self.loop.frame,
                "t": round(self.loop.frame * self.dt, 3),
                "episode": self.loop.episode,
                "points_seen": int(info.get("points_seen", 0) or 0),
                "experts": _experts(info),
                "memory_bytes": None if mem is None else int(mem),
            }
        )

    async def _step_in_pool(self, introspect: bool) -> tuple[Sample, dict[str, Any] | None]:
        (pred, info, t_info), t_pred = await self._run_learner(
            self._timed, self._predict, introspect
        )
        t_pred -= t_info
        decision = self.loop.decide(pred)
        self._record_lag(decision)
        self._take_action_ids(decision)
        learning = (
            asyncio.ensure_future(self._run_learner(self._timed, self._learn, decision))
            if decision.learn
            else None
        )  # runs alongside apply()
        t_learn = 0.0
        try:
            sample, t_apply = await self._run_learner(self._timed, self.loop.apply, decision)
        finally:
            if learning is not None:
                _, t_learn = await learning
        self._work(t_pred + t_learn + t_apply)
        return sample, info

    def _take_action_ids(self, decision: Decision) -> None:
        # Taken at arbitration, on the event loop: an action arriving while the platform
        # steps in the pool belongs to the next tick's list, so each seq is logged once.
        ids: dict[str, Any] = {}
        if self._seqs_in:
            ids["action_seqs"], self._seqs_in = self._seqs_in, []
        human_demo = self.human is not None and decision.demonstration is not None
        if human_demo and self._demo_seq is not None:
            ids["demonstrator_seq"] = self._demo_seq
        self._action_ids = ids

    def _record_lag(self, decision: Decision) -> None:
        d = decision.demonstration
        if self.human is None or d is None or d.frame == self._lag_frame:
            return
        self._lag_frame = d.frame
        lag = decision.frame - d.frame
        self.lags.append(lag)
        if lag > 0:
            self.late_actions += 1
            log.debug(
                "session %s: action for frame %d applied at tick %d (%d frames late)",
                self.public_id,
                d.frame,
                decision.frame,
                lag,
            )

    def _frame_message(
        self,
        sample: Sample | None,
        frame: int,
        perception: np.ndarray,
        extra_events: tuple[str, ...] = (),
    ) -> Frame:
        if sample is None:  # no arbitration yet in this episode
            source, conf, lconf, req, interv, info = (
                Source.DEFAULT,
                self.spec.tau,
                0.0,
                True,
                False,
                {},
            )
        else:
            source, conf, lconf = sample.source, sample.confidence, sample.learner_confidence
            req, interv, info = sample.demonstration_requested, sample.intervention, sample.info
        if self._storage_resumed:
            self._storage_resumed = False
            extra_events = (*extra_events, STORAGE_RESUMED_EVENT)
        events = [str(e)[:64] for e in (info.get("events") or [])][: 64 - len(extra_events)]
        events.extend(extra_events)
        return Frame(
            frame=frame,
            t=frame * self.dt,
            perception=[float(v) for v in perception],
            source=source,
            confidence=min(max(float(conf), 0.0), 1.0),
            learner_confidence=min(max(float(lconf), 0.0), 1.0) if math.isfinite(lconf) else 0.0,
            demonstration_requested=bool(req),
            intervention=bool(interv),
            episode=self.loop.episode,
            events=events,
            score=max(int(info.get("score", 0) or 0), 0),
            time_left=self.time_left,
        )

    def _publish(self, sample: Sample | None, extra_events: tuple[str, ...] = ()) -> None:
        assert self.loop.perception is not None
        self._frame_text = encode(
            self._frame_message(sample, self.loop.frame, self.loop.perception, extra_events)
        )
        self.newest_frame = frame = self.loop.frame
        if self._subscribers:
            self._sent_at[frame] = time.monotonic()
            if len(self._sent_at) > SENT_FRAMES_KEPT:  # unanswered frames: drop the oldest
                self._sent_at.pop(next(iter(self._sent_at)))
        for sub in list(self._subscribers):
            sub.push_frame(self._frame_text)

    # -- rows this session writes itself (run in the database thread) --------------------
    def _insert_episode(self, start: int | None) -> int:
        # "location": the start-location index the episode actually used (a requested one
        # or the session's default), so the leaderboard can count goals per location.
        cfg = episode_start(self.spec, self.loop.episode, start, self._episode_seed)
        location = cfg if isinstance(cfg, int) else None
        start_cfg = {"seed": self._episode_seed, "start": start, "location": location}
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

    def _write_state(self, state: SessionState, ended_at: datetime | None = None) -> None:
        values: dict[str, Any] = {"state": state}
        if ended_at is not None:
            values["ended_at"] = ended_at
        with self._db() as db, db.begin():
            db.execute(update(PlaySession).where(PlaySession.id == self.db_id).values(**values))

    async def _set_state(self, state: SessionState) -> None:
        self.state = state
        await self._write_row(
            ("session_state", self.db_id), functools.partial(self._write_state, state)
        )
