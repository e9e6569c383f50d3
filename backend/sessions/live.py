"""A live play session: the async shell around one Dogged Learning loop.

The tick itself is one synchronous call, :meth:`backend.loop.DoggedLoop.tick`, which returns
a frozen :class:`~backend.loop.Tick`; what a session writes (episodes, rows, state, policies,
holds for storage, the trial clock) is :class:`~backend.sessions.recorder.SessionRecorder`'s;
the ``frame`` message of a tick is built by :func:`backend.protocol.tick_frame`. What is
left here: the clock, where the tick's work runs, the clients, and the lifecycle.

Schedule. Tick k is due at ``t0 + k·dt`` on the session's :class:`~backend.sessions.ticker.
Ticker` (the real monotonic clock in the server; a manual one in tests, which then run
faster than real time without sleeping); the task sleeps until the next deadline, so time
spent in a tick never accumulates as drift. A tick that overruns by more than
:data:`MAX_BEHIND` periods re-anchors the schedule instead of bursting to catch up (the robot
would "fast-forward"); ``overruns`` counts them.

Work placement. Small work runs inline: while a moving average of a tick's learner +
platform CPU time is under :data:`INLINE_MAX_S` (entering at half of it), the whole tick
(``loop.tick``) runs on the event loop, because thread-pool hops and their GIL hand-offs
cost more than the ≈ 0.4–0.8 ms of SOGP + AIBO work and delay every other session's tick.
Otherwise the tick runs in its phases: the prediction in the registry's thread pool (so a
slow learner stalls only its own session), demonstrator input and arbitration
(``decide``) on the event loop, where the websocket handler also feeds the
:class:`~backend.loop.HumanDemonstrator`, so they never race, then the update and the
platform step in one more pool hop. A lock keeps policy snapshots from reading the learner
while it is being written. A learner in its own process (``learner.in_own_process``)
always runs off the loop; a learner that grows slow moves to the pool by itself.

Timing. ``lateness_ms`` holds how late each of the last :data:`TIMING_WINDOW` ticks started
against its deadline, ``rtt_ms`` the time from a frame being published to the first action
answering it arriving; ``status()`` reports both (p50, p99, max, and how many ticks were
later than :data:`LATENESS_BUDGET_MS` and round trips longer than :data:`RTT_BUDGET_MS`, so
a pooled p99 over sessions can be checked against each).

Reaction lag. The loop gives each tick that first applies a newly received human action its
lag (``Tick.reaction_lag``: the tick minus the frame it answered); the session keeps the
last :data:`LAG_WINDOW` of them (:meth:`LiveSession.lag_stats`) and counts the *late* ones
(applied after the tick they answered).

States: ``created`` (built, not ticking) → ``running`` ⇄ ``paused`` → ``ended``. The first
client to join starts the session.

Disconnects. When the last client drops, the user's held action is released (the learner or
the default controller acts: mixed initiative, the user "let go") and the session **keeps
running** for the reconnect grace period (on the session's clock); a client that rejoins
within it (any valid token of the same user) carries on in the same session, same tick
counter and learner. If nobody rejoins in time the session **pauses**; a later join resumes
it.

Learner history. Once a second (every ``tick_hz`` ticks) the tick also takes the learner's
``introspect()`` (in the pool thread that predicts, when the tick runs there; for a learner
in its own process that is one more pipe call a second) and the session keeps a few figures
of it in a ring buffer of :data:`HISTORY_LEN` entries (:meth:`LiveSession.learner_history`).

Ending. :meth:`LiveSession.end` stops the tick task (no update in flight), optionally saves
the learner as a policy (``save_policy``, see the recorder), then stops the learner
(``close``: a worker process ends), closes the episode, marks the row ended and sends every
client a fatal ``error`` with the code it was given. The server ends sessions itself,
saving the learner, in three cases: shutdown (``server_shutting_down``), idle end (no client
for the registry's idle period) and a failed learner (``learner_failed``); a spec that
says not to ``keep_learner`` (a study keeping no trial learners) saves in none.

Shootouts. A session with a :attr:`LiveSession.match` (a :class:`~backend.loop.shootout.
ShootoutMatch`, set by the shootout service before the first join) asks it after every tick
whether the shot is over: a shot that ends (a goal, or its time up) closes its episode with
the person's verdict at the top of the next tick and starts the next shot from its seed;
its frame carries a ``shot_over`` event. After the last shot the session ends itself
(reason ``shootout_over``). Its episodes are the plan's: a client may not ask for one.

One trial. A session whose spec says ``stop_at_time_up`` (a study's trial) closes its
episode with the game's verdict right after the tick that used the last of the trial and
stops ticking (``stopped_at_time_up`` in its status): clients stay joined and see the final
frame, nothing more is learned or logged, and it stays live until it is ended. Its
``on_time_up`` hook, if set, then runs as a task (the study ends the trial and records its
outcome, so a page closed at the last second loses nothing).

Failures. An exception from the learner (``predict``, ``update``; on the event loop, in the
thread pool or in a worker process, where a failed update is reported at the next
``predict``) or the platform ends only this session: ``error`` in its status, the clients
get ``learner_failed`` with the reason, and the learner's state is saved as a policy if it
can still be read — the state at the failure, i.e. after the last completed update plus
whatever the failing call changed before it raised. A worker process that died has no
state left to read: no policy then, and the message says so. Every tick that ran before the
failure is logged and flushed; the failing tick is not.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Awaitable, Callable
from datetime import UTC, datetime
from typing import Any, Protocol

import numpy as np
from sqlalchemy.orm import Session, sessionmaker

from backend.loop import (
    NO_INPUT,
    ControlMode,
    Decision,
    DoggedLoop,
    HumanDemonstrator,
    HumanGatedController,
    Prediction,
    Tick,
    TickInput,
)
from backend.loop.shootout import SHOT_OVER_EVENT, ShootoutMatch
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
    start_frame,
    tick_frame,
)
from backend.sessions.factory import SessionSpec, episode_start
from backend.sessions.recorder import RowWrite, SessionRecorder
from backend.sessions.ticker import MonotonicTicker, Ticker
from backend.sim.spaces import Space, SpaceError
from backend.storage.lag import lag_summary
from backend.storage.models import Policy, SessionState
from backend.storage.writer import SampleWriter

log = logging.getLogger(__name__)

MAX_BEHIND = 3  # periods a tick may overrun before the schedule re-anchors
LAG_WINDOW = 100_000  # reaction lags kept in memory per session
TIMING_WINDOW = 90  # ticks (3 s at 30 Hz) over which status() reports lateness and RTT
SENT_FRAMES_KEPT = 64  # frames whose publish time is kept for the round trip
INLINE_MAX_S = 0.003  # a tick's learner + platform work below this runs on the event loop
LATENESS_BUDGET_MS = 5.0  # status() counts the ticks that started later than this
# ... and the round trips that took longer than this: the target for bots on the server's
# machine (a browser's round trip also holds the network and its frame loop)
RTT_BUDGET_MS = 5.0
WORK_EMA_ALPHA = 0.1
HISTORY_LEN = 3600  # learner-history entries kept (an hour at one a second)
HISTORY_EVERY_SECONDS = 1.0  # one learner-history entry a second (every tick_hz ticks)
TIME_UP_EVENT = "time_up"
SHOOTOUT_OVER = "shootout_over"  # the end reason of a shootout whose last shot was played
STORAGE_RESUMED_EVENT = "storage_resumed"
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
    ticker
        The clock the session ticks by (default: real time, :class:`MonotonicTicker`).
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
        write_row: RowWrite | None = None,
        tick_hz: int = 30,
        grace_seconds: float = 30.0,
        phase: float | None = None,
        ticker: Ticker | None = None,
    ) -> None:
        self.db_id = db_id
        self.public_id = public_id
        self.user_id = user_id
        self.spec = spec
        self.loop = loop
        self.human = human
        self.hgc = hgc
        self.writer = writer
        self._run_learner = run_learner
        self._run_db = run_db
        self._ticker: Ticker = ticker or MonotonicTicker()
        self.dt = 1.0 / tick_hz
        self.tick_hz = tick_hz
        self.grace_seconds = grace_seconds
        if phase is not None and not 0.0 <= phase < 1.0:
            raise ValueError(f"phase must be in [0, 1), got {phase}")
        self.phase = phase
        self.recorder = SessionRecorder(
            db_id=db_id,
            name=public_id,
            spec=spec,
            loop=loop,
            tick_hz=tick_hz,
            writer=writer,
            db=db,
            run_db=run_db,
            write_row=write_row,
            ticker=self._ticker,
            notify=self._notify,
        )

        self.state = SessionState.CREATED
        self.error: str | None = None
        self.end_reason: str | None = None
        self.ticks = 0
        self.overruns = 0
        self.late_actions = 0
        self.actions_received = 0
        self.lags: deque[int] = deque(maxlen=LAG_WINDOW)
        # Milliseconds: how late each tick started against its deadline on the schedule,
        # and frame published -> first action answering it received (the client's loop).
        self.lateness_ms: deque[float] = deque(maxlen=TIMING_WINDOW)
        self.rtt_ms: deque[float] = deque(maxlen=TIMING_WINDOW)
        self._sent_at: dict[int, float] = {}
        # Learner + platform seconds per tick (moving average) decide where they run.
        self._work_ema = INLINE_MAX_S  # start in the pool until measured
        self._inline = False
        self._seqs_in: list[int] = []  # seqs taken in since the last arbitration
        self._demo_seq: int | None = None  # seq of the human's latest accepted action
        self._learner_lock = threading.Lock()
        self._subscribers: set[Subscriber] = set()
        self._running = asyncio.Event()
        self._stop = False
        self._time_up_verdict: bool | None = None  # set at a time up that stops the session
        self.stopped_at_time_up = False  # its trial is over; nothing ticks until it ends
        # Called (as a task) once it has stopped at its time up: a study's trial records its
        # outcome then, whether or not its page is still there to ask.
        self.on_time_up: Callable[[], Awaitable[None]] | None = None
        self._time_up_task: asyncio.Task[None] | None = None
        self._task: asyncio.Task[None] | None = None
        self._failing: asyncio.Task[None] | None = None  # the end after a failure
        self._ending: asyncio.Task[None] | None = None  # a shootout's end after its last shot
        self._grace: asyncio.Future[None] | None = None
        self._paused_by_disconnect = False
        self._commands: list[tuple[str, dict[str, Any]]] = []
        self._tick_waiters: list[tuple[int, asyncio.Future[None]]] = []
        self.history_every_seconds = HISTORY_EVERY_SECONDS
        self._history: deque[dict[str, Any]] = deque(maxlen=HISTORY_LEN)
        # Called once a second with (db id, status, lag, learner internals, history entry)
        # when the registry publishes live snapshots (backend/sessions/publisher.py).
        self.on_second: Callable[..., None] | None = None
        self._ended = asyncio.Event()
        self._tick_lock = asyncio.Lock()  # held for the duration of one tick
        # On the session's clock (the registry's idle check compares with its ticker).
        self.paused_since: float | None = None
        self.created_mono = self._ticker.now()
        # A crowd study's trial: its welcome hides the learner kind and tau, which the
        # participant must not see (docs/studies.md).
        self.blind = False
        # The server tick of the newest input: an action in ``hold`` mode (demonstrating)
        # or an HGC switch. A study's idle rule counts from it (docs/studies.md).
        self.last_input_tick: int | None = None
        # A shootout challenge's shots (module docstring: Shootouts); None for play.
        self.match: ShootoutMatch | None = None
        self.newest_frame = loop.frame
        self._frame_text = encode(self._start_frame(()))

    # -- what the recorder holds, under the names the service reads ----------------------
    @property
    def policy_id(self) -> int | None:
        """The saved policy the learner started from (lineage of the policies it saves)."""
        return self.recorder.policy_id

    @policy_id.setter
    def policy_id(self, value: int | None) -> None:
        self.recorder.policy_id = value

    @property
    def saved_policy_id(self) -> int | None:
        return self.recorder.saved_policy_id

    @property
    def snapshot_error(self) -> str | None:
        return self.recorder.snapshot_error

    @property
    def storage_held(self) -> bool:
        return self.recorder.storage_held

    @property
    def storage_holds(self) -> int:
        return self.recorder.storage_holds

    @property
    def trial_ticks(self) -> int:
        return self.recorder.trial_ticks

    @property
    def episode_scores(self) -> dict[int, int]:
        """Goals of each ended episode, by number (the newest ones)."""
        return self.recorder.episode_scores

    @property
    def time_left(self) -> float:
        """Seconds left in the current trial (ticks, so a pause stops the clock)."""
        return self.recorder.time_left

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
                task=None if self.blind else self.spec.task,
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

    def learner_history(self) -> list[dict[str, Any]]:
        """The recorded learner figures, oldest first: ``tick``, ``t`` (seconds),
        ``episode``, ``points_seen``, ``experts`` (see :func:`_experts`), ``memory_bytes``."""
        return list(self._history)

    def lag_stats(self) -> dict[str, Any]:
        """Reaction lag (frames) of the actions applied so far, flushed or not."""
        return lag_summary(self.lags)

    def status(self) -> dict[str, Any]:
        rec = self.recorder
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
            "learner_pid": self.loop.learner.pid,  # its worker process, if it has one
            "end_reason": self.end_reason,
            "saved_policy_id": rec.saved_policy_id,
            "inline": self._inline,
            "work_ms": round(self._work_ema * 1000, 3),
            "tick_lateness_ms": _percentiles(self.lateness_ms, LATENESS_BUDGET_MS),
            "frame_rtt_ms": _percentiles(self.rtt_ms, RTT_BUDGET_MS),
            "trial_seconds": self.spec.trial_seconds,
            "time_left": rec.time_left,
            "stopped_at_time_up": self.stopped_at_time_up,
            "learner_history_entries": len(self._history),
            "storage_held": rec.storage_held,
            "storage_holds": rec.storage_holds,
            "storage_held_seconds": round(rec.storage_held_seconds, 3),
        }

    async def wait_ticks(self, n: int) -> None:
        """Return once the session has run ``n`` ticks (``ticks >= n``), has ended or has
        stopped at its time up."""
        if self.ticks >= n or self._ended.is_set() or self.stopped_at_time_up:
            return
        fut: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        self._tick_waiters.append((n, fut))
        await fut

    async def wait_ended(self) -> None:
        """Return once the session has ended (:meth:`end` done: clients told, rows
        written or kept for retry)."""
        await self._ended.wait()

    def _wake_tick_waiters(self, everyone: bool = False) -> None:
        keep = []
        for n, fut in self._tick_waiters:
            if everyone or self.ticks >= n:
                if not fut.done():
                    fut.set_result(None)
            else:
                keep.append((n, fut))
        self._tick_waiters = keep

    # -- lifecycle -----------------------------------------------------------------------
    async def start(self) -> None:
        """Open episode 0 and start ticking (idempotent)."""
        if self._task is not None or self.state is SessionState.ENDED:
            return
        await self.recorder.open_first()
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
            self.paused_since = self._ticker.now()
            await self._set_state(SessionState.PAUSED)

    async def resume(self) -> None:
        if self.state is SessionState.CREATED:
            await self.start()
        elif self.state is SessionState.PAUSED:
            self._paused_by_disconnect = False
            self.paused_since = None
            self._running.set()
            await self._set_state(SessionState.RUNNING)

    async def _set_state(self, state: SessionState) -> None:
        self.state = state
        await self.recorder.write_state(state)

    def saves_learner(self, save_policy: bool) -> bool:
        """Whether :meth:`end` with ``save_policy`` saves the learner: never when the spec
        says not to ``keep_learner`` (a study keeping no trial learners)."""
        return save_policy and self.spec.keep_learner

    async def end(
        self,
        reason: str = "ended",
        *,
        code: ErrorCode = ErrorCode.SESSION_ENDED,
        message: str | None = None,
        save_policy: bool = False,
        snapshot_timeout: float = SNAPSHOT_TIMEOUT_S,
        policy_name: str | None = None,
        policy_meta: dict[str, Any] | None = None,
    ) -> None:
        """Stop ticking, optionally save the learner as a policy (named ``policy_name``,
        default "<reason> snapshot", ``policy_meta`` added to its metadata; never when the
        spec says not to ``keep_learner``), close the
        episode, mark the row ended and tell the clients (a fatal ``error`` with ``code``;
        ``message``, default "session <reason>", gets what happened to the learner
        appended).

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
            if self.saves_learner(save_policy):
                text += "; " + await self.recorder.save_policy(
                    reason,
                    snapshot_timeout,
                    self.learner_snapshot,
                    self.error,
                    name=policy_name,
                    meta=policy_meta,
                )
            try:
                await self._run_learner(self.loop.learner.close)  # a worker process ends
            except Exception:
                log.exception("session %s: stopping the learner failed", self.public_id)
            await self.recorder.end_episode(None)
            await self.recorder.write_state(SessionState.ENDED, datetime.now(UTC))
        finally:
            for sub in list(self._subscribers):
                sub.session_closed(code, text[:4000])
            self._subscribers.clear()
            self._ended.set()
            self._wake_tick_waiters(everyone=True)

    def policy_row(
        self, data: bytes, *, name: str | None = None, meta: dict[str, Any] | None = None
    ) -> Policy:
        """A ``policies`` row for learner ``data`` (from :meth:`learner_snapshot`) with this
        session's lineage (the policy it started from) and where the snapshot was taken."""
        return self.recorder.policy_row(data, name=name, meta=meta)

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
        if self._grace is None:
            self._grace = asyncio.ensure_future(self._grace_period())

    async def _grace_period(self) -> None:
        await self._ticker.sleep_until(self._ticker.now() + self.grace_seconds)
        self._grace = None  # from here on a join does not cancel this, it resumes
        if not self._subscribers and self.state is SessionState.RUNNING:
            log.info(
                "session %s: no client within %.0f s, pausing", self.public_id, self.grace_seconds
            )
            await self.pause(by_disconnect=True)

    @property
    def clients(self) -> int:
        return len(self._subscribers)

    def _notify(self, code: ErrorCode, message: str) -> None:
        for sub in list(self._subscribers):
            sub.session_notice(code, message)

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
            ``session_ended``, ``malformed`` for a start index the platform lacks, or
            ``forbidden`` in a crowd study's trial (its start and length are the study's).
        """
        if self.state is SessionState.ENDED:
            raise ProtocolError(ErrorCode.SESSION_ENDED, "the session has ended")
        if self.blind:
            raise ProtocolError(ErrorCode.FORBIDDEN, "a study trial starts and ends by itself")
        if self.match is not None:
            raise ProtocolError(ErrorCode.FORBIDDEN, "a shootout's shots follow one another")
        try:
            episode_start(self.spec, self.loop.episode + 1, start, 0)
        except ValueError as exc:
            raise ProtocolError(ErrorCode.MALFORMED, str(exc)) from None
        self._commands.append(("episode", {"start": start, "seed": seed, "success": success}))

    # -- learner access (policies) -------------------------------------------------------
    async def learner_snapshot(self) -> bytes:
        """The learner's ``snapshot()`` (its ``save`` bytes), taken between updates."""
        return await self._run_learner(self._locked, self.loop.learner.snapshot)

    async def learner_introspect(self) -> dict[str, Any]:
        return await self._run_learner(self._locked, self.loop.learner.introspect)

    def _locked(self, fn: Callable[..., Any], *args: Any) -> Any:
        with self._learner_lock:
            return fn(*args)

    # -- the tick task -------------------------------------------------------------------
    async def _run(self) -> None:
        clock = self._ticker.now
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
                    await self.recorder.hold_for_storage(
                        lambda: self._running.is_set() and not self._stop
                    )
                    t0, k = self._aligned(clock() + self.dt), 0  # nor is a hold
                    continue
                await self._ticker.sleep_until(t0 + k * self.dt)
                async with self._tick_lock:
                    if self._stop or not self._running.is_set():
                        continue
                    self.lateness_ms.append((clock() - (t0 + k * self.dt)) * 1000)
                    await self._commands_due()
                    if self._stop:  # ended while a command waited for the database
                        continue
                    await self._step()
                    if self._time_up_verdict is not None:
                        await self.recorder.close_trial(self._time_up_verdict)
                        self.stopped_at_time_up = True
                        self._wake_tick_waiters(everyone=True)  # no tick will come
                        if self.on_time_up is not None:
                            self._time_up_task = asyncio.get_running_loop().create_task(
                                self._call_on_time_up(self.on_time_up)
                            )
                        return  # live, not ticking, until ended (spec.stop_at_time_up)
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

    async def _call_on_time_up(self, hook: Callable[[], Awaitable[None]]) -> None:
        try:
            await hook()
        except Exception:  # the session stays live; whoever ends it records the trial
            log.exception("session %s: the time-up hook failed", self.public_id)

    async def _commands_due(self) -> None:
        while self._commands:
            kind, args = self._commands.pop(0)
            if kind == "episode":
                await self._next_episode(**args)

    async def _next_episode(
        self, start: int | None, seed: int | None, success: bool | None
    ) -> None:
        async def reset(seed: int, cfg: Any) -> None:
            await self._run_learner(self.loop.reset, seed, cfg)

        if await self.recorder.next_episode(start, seed, success, reset, lambda: self._stop):
            self._publish(None)

    def _aligned(self, t: float) -> float:
        """The first time ≥ ``t`` at this session's phase of the tick grid."""
        if self.phase is None:
            return t
        offset = self.phase * self.dt
        return math.ceil((t - offset) / self.dt) * self.dt + offset

    def _inline_now(self) -> bool:
        # Small work runs on the event loop: pool hops a tick cost more than the work
        # itself (and the GIL hand-offs delay every other session's tick).
        return (
            self._work_ema < (INLINE_MAX_S if self._inline else INLINE_MAX_S / 2)
            and not self.loop.learner.in_own_process
            and not self._learner_lock.locked()  # a policy snapshot is reading it
        )

    def _take_input(self) -> TickInput:
        # Taken at arbitration, on the event loop: an action arriving while the platform
        # steps in the pool belongs to the next tick's list, so each seq is logged once.
        if not self._seqs_in and self._demo_seq is None:
            return NO_INPUT
        seqs, self._seqs_in = tuple(self._seqs_in), []
        return TickInput(seqs, self._demo_seq)

    def _introspect(self) -> tuple[dict[str, Any] | None, float]:
        """The learner's introspection (None if it failed) and the CPU seconds it took,
        which the caller keeps out of the tick's work figure."""
        t = time.thread_time()
        try:
            info: dict[str, Any] | None = self.loop.learner.introspect()
        except Exception:
            log.exception("session %s: learner introspection failed", self.public_id)
            info = None
        return info, time.thread_time() - t

    def _work(self, seconds: float) -> None:
        self._work_ema += WORK_EMA_ALPHA * (seconds - self._work_ema)

    async def _step(self) -> None:
        self._inline = self._inline_now()
        introspect = self.ticks % self.tick_hz == 0  # once a second
        if self._inline:
            tick, info = self._tick_inline(introspect)
        else:
            tick, info = await self._tick_in_pool(introspect)
        self.ticks += 1
        if info is not None:
            self._record_history(info)
            if self.on_second is not None:
                self._publish_snapshot(info)
        if tick.reaction_lag is not None and self.human is not None:
            self._record_lag(tick)
        if not self.recorder.record(tick):
            self._stop = True  # the writer is closed, shutting down: the registry ends us
        if self.match is not None:
            self._shootout_step(tick)
        elif self.recorder.ran_out():
            verdict = self.recorder.verdict_out_of_time(tick)
            if self.spec.stop_at_time_up:
                self._time_up_verdict = verdict
                self._commands.clear()  # a next episode asked for meanwhile never comes
            elif not any(kind == "episode" for kind, _ in self._commands):
                self._commands.append(
                    ("episode", {"start": None, "seed": None, "success": verdict})
                )
            self._publish(tick, (TIME_UP_EVENT,))
        else:
            self._publish(tick)
        if self._tick_waiters:
            self._wake_tick_waiters()

    def _shootout_step(self, tick: Tick) -> None:
        """After a shootout's tick: end the shot if it is decided (module docstring)."""
        assert self.match is not None
        time_up = self.recorder.ran_out()
        ticks = self.loop.frame - self.recorder.episode_start_frame
        end = self.match.after_tick(self.loop.platform, ticks, time_up)  # type: ignore[arg-type]
        events = (TIME_UP_EVENT,) if time_up else ()
        if end is None:
            self._publish(tick, events)
            return
        self._publish(tick, (*events, SHOT_OVER_EVENT))
        if not end.over:
            self._commands.append(
                ("episode", {"start": None, "seed": end.next_seed, "success": end.success})
            )
            return
        # The last shot: no more ticks; end() closes its episode with the same verdict.
        self._stop = True
        s = self.match.score
        text = f"the shootout is over: you {s.human_points}, the robot {s.robot_points}"
        self._ending = asyncio.get_running_loop().create_task(self.end(SHOOTOUT_OVER, message=text))

    def _tick_inline(self, introspect: bool) -> tuple[Tick, dict[str, Any] | None]:
        t = time.thread_time()
        with self._learner_lock:
            info, t_info = self._introspect() if introspect else (None, 0.0)
            tick = self.loop.tick(self._take_input())
        self._work(time.thread_time() - t - t_info)
        return tick, info

    async def _tick_in_pool(self, introspect: bool) -> tuple[Tick, dict[str, Any] | None]:
        (pred, info, t_info), t_pred = await self._run_learner(self._predict, introspect)
        decision = self.loop.decide(pred, self._take_input())
        tick, t_rest = await self._run_learner(self._learn_and_apply, decision)
        self._work(t_pred - t_info + t_rest)
        return tick, info

    def _predict(
        self, introspect: bool
    ) -> tuple[tuple[Prediction, dict[str, Any] | None, float], float]:
        """Pool half 1: the prediction (plus the introspection when asked), and the CPU
        seconds of this thread it all took (waiting for the GIL or a core is not work)."""
        t = time.thread_time()
        with self._learner_lock:
            pred = self.loop.predict()
            info, t_info = self._introspect() if introspect else (None, 0.0)
        return (pred, info, t_info), time.thread_time() - t

    def _learn_and_apply(self, decision: Decision) -> tuple[Tick, float]:
        """Pool half 2: the update (a learner in its own process is sent it without
        waiting, and learns while the platform steps here) and the platform step."""
        t = time.thread_time()
        if decision.learn:
            # An update that raises ends the session (module docstring: Failures): a
            # learner left half-updated must not go on acting, nor silently stop learning.
            with self._learner_lock:
                self.loop.learn(decision)
        tick = self.loop.apply(decision)
        return tick, time.thread_time() - t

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

    def _publish_snapshot(self, info: dict[str, Any]) -> None:
        assert self.on_second is not None
        try:
            learner = {"kind": self.spec.learner_kind, **info}
            self.on_second(
                self.db_id,
                self.status(),
                self.lag_stats(),
                learner,
                self._history[-1],
                self.last_frame or None,
            )
        except Exception:  # a view's figures must never stop the session
            log.exception("session %s: publishing its snapshot failed", self.public_id)

    def _record_lag(self, tick: Tick) -> None:
        lag = tick.reaction_lag
        assert lag is not None
        self.lags.append(lag)
        if lag > 0:
            self.late_actions += 1
            log.debug(
                "session %s: action for frame %d applied at tick %d (%d frames late)",
                self.public_id,
                tick.demonstrator_frame,
                tick.tick,
                lag,
            )

    # -- frames --------------------------------------------------------------------------
    def _start_frame(self, extra_events: tuple[str, ...]) -> Frame:
        assert self.loop.perception is not None
        return start_frame(
            self.loop.frame,
            self.loop.perception,
            episode=self.loop.episode,
            tau=self.spec.tau,
            dt=self.dt,
            time_left=self.recorder.time_left,
            extra_events=extra_events,
        )

    def _publish(self, tick: Tick | None, extra_events: tuple[str, ...] = ()) -> None:
        """Send the newest frame: after ``tick``, or (None) an episode's first."""
        if self.recorder.take_resumed():
            extra_events = (*extra_events, STORAGE_RESUMED_EVENT)
        if tick is None:
            msg = self._start_frame(extra_events)
        else:
            msg = tick_frame(
                tick, dt=self.dt, time_left=self.recorder.time_left, extra_events=extra_events
            )
        self._frame_text = encode(msg)
        self.newest_frame = frame = self.loop.frame
        if self._subscribers:
            self._sent_at[frame] = time.monotonic()
            if len(self._sent_at) > SENT_FRAMES_KEPT:  # unanswered frames: drop the oldest
                self._sent_at.pop(next(iter(self._sent_at)))
        for sub in list(self._subscribers):
            sub.push_frame(self._frame_text)
