"""The session websocket, ``/ws/sessions/{id}?token=…`` (protocol: ``docs/protocol.md``).

Origin: an upgrade whose ``Origin`` header is another site's (:mod:`backend.core.origins`,
setting ``allowed_origins``) is accepted only to be refused at once: a fatal ``forbidden``
error, then close code 1008 with the reason :data:`ORIGIN_REFUSED` — before any message is
read or any session or account looked up. A request without ``Origin`` (bots) is allowed.

Join: the connection is accepted, then the first message must be ``hello`` (protocol
version 1) with a valid, unrevoked token; a token in the query string, if given, must name
the same user. Only the session's owner (or an admin) may join; another user's session is
refused exactly as one that does not exist (``session_not_found``), so a refusal does not
tell which session ids exist. The reply is ``welcome`` (spaces, next frame id) followed by
the newest ``frame``; from then on one ``frame`` per tick.

The join's database reads (the tokens' users, the session row) run in the thread pool,
never on the event loop that ticks every live session.

A client that sends :data:`MAX_BEFORE_HELLO` messages without a valid ``hello``, or none
within :data:`HELLO_TIMEOUT` seconds, is disconnected.

Input: every message is size-checked and parsed with :func:`backend.protocol.
parse_client_message`, actions are checked against the session's actuation space; each
refusal is an ``error`` with its code and the session goes on. A per-connection token bucket
(``max_messages_per_second``, one second of burst) drops excess messages with a
``rate_limited`` error (at most one per second); a client that keeps flooding at more than
:data:`FLOOD_FACTOR` times the limit gets a fatal error and is disconnected.

Output goes through one :class:`Outbox` per connection drained by one sender task, so a
slow client never blocks the session's tick: control replies (ack, pong, error) are never
dropped; frames beyond :data:`MAX_QUEUED_FRAMES` drop the oldest (a client that cannot keep
up sees the newest perception, and its actions name the frame it saw). A client with
:data:`MAX_QUEUED_CONTROL` unsent replies is not reading and is disconnected.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import time
from collections import deque
from collections.abc import Callable

from fastapi import APIRouter, Query, WebSocket, WebSocketDisconnect
from pydantic import BaseModel
from sqlalchemy import select
from sqlalchemy.exc import SQLAlchemyError
from sqlalchemy.orm import Session, sessionmaker
from starlette.concurrency import run_in_threadpool

from backend.api.accounts import user_for_token
from backend.core.config import Settings
from backend.core.origins import origin_allowed
from backend.core.security import MAX_TOKEN_LENGTH, TokenError
from backend.protocol import (
    Ack,
    Action,
    EpisodeEnd,
    EpisodeStart,
    ErrorCode,
    ErrorMessage,
    Hello,
    Ping,
    Pong,
    ProtocolError,
    encode,
    nesting_too_deep,
    parse_client_message,
)
from backend.sessions.live import LiveSession
from backend.sessions.registry import SessionRegistry
from backend.storage.models import PlaySession, Role, SessionState, User

log = logging.getLogger(__name__)
router = APIRouter(tags=["websocket"])

MAX_QUEUED_FRAMES = 16
MAX_QUEUED_CONTROL = 1024  # unsent replies before a client that does not read is dropped
FLOOD_FACTOR = 4.0
HELLO_TIMEOUT = 10.0
MAX_BEFORE_HELLO = 20  # messages refused before a hello until the connection is closed
POLICY_VIOLATION = 1008
ORIGIN_REFUSED = "cross-site origin not allowed"  # close reason (<= 123 bytes)


class Outbox:
    """Outgoing messages of one connection (the session's ``Subscriber``)."""

    def __init__(self) -> None:
        self._control: deque[str] = deque()
        self._frames: deque[str] = deque(maxlen=MAX_QUEUED_FRAMES)
        self._wake = asyncio.Event()
        self._closing = False
        self.frames_dropped = 0

    def send(self, msg: BaseModel) -> None:
        if self._closing:
            return
        if len(self._control) >= MAX_QUEUED_CONTROL:
            # The client sends but does not read: stop queueing replies for it.
            self.close(
                ErrorMessage(
                    code=ErrorCode.RATE_LIMITED, message="replies are not being read", fatal=True
                )
            )
            return
        self._control.append(encode(msg))
        self._wake.set()

    def push_frame(self, text: str) -> None:
        if len(self._frames) == self._frames.maxlen:
            self.frames_dropped += 1
        self._frames.append(text)
        self._wake.set()

    def session_closed(self, code: ErrorCode, message: str) -> None:
        self.close(ErrorMessage(code=code, message=message, fatal=True))

    def session_notice(self, code: ErrorCode, message: str) -> None:
        self.send(ErrorMessage(code=code, message=message))

    def close(self, last: BaseModel | None = None) -> None:
        if last is not None:
            self._control.append(encode(last))
        self._closing = True
        self._wake.set()

    async def get(self) -> str | None:
        """The next text to send; None once closed and drained of control messages."""
        while True:
            if self._control:
                return self._control.popleft()
            if self._closing:
                return None
            if self._frames:
                return self._frames.popleft()
            self._wake.clear()
            await self._wake.wait()


class RateLimiter:
    """Token bucket: ``rate`` messages per second, a burst of one second's worth."""

    def __init__(self, rate: float, clock: Callable[[], float] = time.monotonic) -> None:
        self.rate = rate
        self.tokens = rate
        self._clock = clock
        self._t = clock()
        self.dropped_in_window = 0
        self._window = self._t
        self.reported = False

    def allow(self) -> bool:
        now = self._clock()
        self.tokens = min(self.rate, self.tokens + (now - self._t) * self.rate)
        self._t = now
        if now - self._window >= 1.0:
            self._window, self.dropped_in_window, self.reported = now, 0, False
        if self.tokens >= 1.0:
            self.tokens -= 1.0
            return True
        self.dropped_in_window += 1
        return False


def _seq_of(raw: str | bytes | None) -> int | None:
    # Errors for messages that failed validation still name their seq when it is readable
    # (too deeply nested is not: parse_client_message refuses it unread).
    if not raw or nesting_too_deep(raw):
        return None
    try:
        seq = json.loads(raw).get("seq")  # type: ignore[union-attr]
    except (ValueError, AttributeError, RecursionError):
        return None
    return seq if isinstance(seq, int) and not isinstance(seq, bool) and seq >= 0 else None


async def _refuse(ws: WebSocket, code: ErrorCode, message: str, reason: str | None = None) -> None:
    with contextlib.suppress(Exception):
        await ws.send_text(encode(ErrorMessage(code=code, message=message, fatal=True)))
        await ws.close(code=POLICY_VIOLATION, reason=reason)


async def _refuse_storage(ws: WebSocket, exc: SQLAlchemyError) -> None:
    log.warning("websocket join refused, database unavailable: %s", type(exc).__name__)
    await _refuse(
        ws, ErrorCode.STORAGE_UNAVAILABLE, "the database is unavailable; try again shortly"
    )


async def _raw(ws: WebSocket) -> str | bytes | None:
    msg = await ws.receive()
    if msg["type"] == "websocket.disconnect":
        raise WebSocketDisconnect(msg.get("code", 1000))
    return msg.get("text") if msg.get("text") is not None else msg.get("bytes")


def _user_id_for(db_factory: sessionmaker[Session], token: str, settings: Settings) -> int:
    with db_factory() as db:
        return user_for_token(db, token, settings).id


def _user_and_session(
    db_factory: sessionmaker[Session], token: str, session_id: str, settings: Settings
) -> tuple[User, PlaySession | None]:
    with db_factory() as db:
        user = user_for_token(db, token, settings)
        row = db.scalar(select(PlaySession).where(PlaySession.public_id == session_id))
        return user, row


async def _join(
    ws: WebSocket, session_id: str, query_token: str | None, settings: Settings
) -> tuple[LiveSession, Hello] | None:
    """Authenticate and authorise; None (after a fatal error) if refused."""
    app = ws.app
    registry: SessionRegistry = app.state.registry
    db_factory = app.state.sessionmaker
    query_user = None
    if query_token is not None:
        try:
            query_user = await run_in_threadpool(_user_id_for, db_factory, query_token, settings)
        except TokenError as exc:
            await _refuse(ws, ErrorCode.UNAUTHORIZED, str(exc))
            return None
    for attempt in range(MAX_BEFORE_HELLO + 1):
        if attempt == MAX_BEFORE_HELLO:
            await _refuse(ws, ErrorCode.NOT_JOINED, "too many messages without a hello")
            return None
        raw = await asyncio.wait_for(_raw(ws), HELLO_TIMEOUT)
        try:
            msg = parse_client_message(raw or "", settings.max_message_bytes)
        except ProtocolError as exc:
            await ws.send_text(encode(exc.to_message(seq=_seq_of(raw))))
            continue
        if not isinstance(msg, Hello):
            err = ErrorMessage(
                code=ErrorCode.NOT_JOINED,
                message="send 'hello' first",
                seq=getattr(msg, "seq", None),
            )
            await ws.send_text(encode(err))
            continue
        break
    try:
        user, row = await run_in_threadpool(
            _user_and_session, db_factory, msg.token, session_id, settings
        )
    except TokenError as exc:
        await _refuse(ws, ErrorCode.UNAUTHORIZED, str(exc))
        return None
    if query_user is not None and query_user != user.id:
        await _refuse(ws, ErrorCode.UNAUTHORIZED, "hello and query tokens name different users")
        return None
    if msg.session_id is not None and msg.session_id != session_id:
        await _refuse(ws, ErrorCode.FORBIDDEN, "hello names another session than the URL")
        return None
    if row is None or (row.user_id != user.id and user.role is not Role.ADMIN):
        # another user's session answers as a missing one: no oracle of session ids
        await _refuse(ws, ErrorCode.SESSION_NOT_FOUND, f"no session {session_id[:64]!r}")
        return None
    if registry.closing:
        await _refuse(ws, ErrorCode.SERVER_SHUTTING_DOWN, "the server is shutting down")
        return None
    live = registry.get(session_id)
    if live is None or live.state is SessionState.ENDED:
        await _refuse(ws, ErrorCode.SESSION_ENDED, "the session has ended")
        return None
    return live, msg


def _handle(live: LiveSession, msg: object, out: Outbox) -> None:
    """Apply one parsed message; ProtocolError goes back as a non-fatal error."""
    seq = getattr(msg, "seq", None)
    try:
        if isinstance(msg, Action):
            tick = live.submit_action(msg)
        elif isinstance(msg, Ping):
            out.send(Pong(t=msg.t, server_time=time.time(), seq=seq))
            return
        elif isinstance(msg, EpisodeStart):
            live.request_episode(msg.start, msg.seed, None)
            tick = live.loop.frame
        elif isinstance(msg, EpisodeEnd):
            live.request_episode(None, None, msg.success)
            tick = live.loop.frame
        else:  # a second hello
            out.send(ErrorMessage(code=ErrorCode.MALFORMED, message="already joined", seq=seq))
            return
    except ProtocolError as exc:
        out.send(exc.to_message(seq=seq))
        return
    if seq is not None:
        frame = msg.frame if isinstance(msg, Action) else None
        out.send(Ack(seq=seq, tick=tick, frame=frame))


async def _receive_loop(ws: WebSocket, live: LiveSession, out: Outbox, settings: Settings) -> None:
    limiter = RateLimiter(settings.max_messages_per_second)
    flood_limit = FLOOD_FACTOR * settings.max_messages_per_second
    while True:
        raw = await _raw(ws)
        if not limiter.allow():
            if limiter.dropped_in_window > flood_limit:
                out.close(
                    ErrorMessage(
                        code=ErrorCode.RATE_LIMITED,
                        message="flooding: disconnected",
                        fatal=True,
                    )
                )
                return
            if not limiter.reported:
                limiter.reported = True
                out.send(
                    ErrorMessage(
                        code=ErrorCode.RATE_LIMITED,
                        message=(
                            f"more than {settings.max_messages_per_second:g} messages/s; "
                            "excess messages are dropped"
                        ),
                        seq=_seq_of(raw),
                    )
                )
            continue
        try:
            msg = parse_client_message(raw or "", settings.max_message_bytes)
        except ProtocolError as exc:
            out.send(exc.to_message(seq=_seq_of(raw)))
            continue
        try:
            _handle(live, msg, out)
        except Exception:
            log.exception("session %s: message handling failed", live.public_id)
            out.send(ErrorMessage(code=ErrorCode.INTERNAL, message="internal error"))


async def _send_loop(ws: WebSocket, out: Outbox) -> None:
    while (text := await out.get()) is not None:
        await ws.send_text(text)


@router.websocket("/ws/sessions/{session_id}")
async def session_socket(
    websocket: WebSocket,
    session_id: str,
    token: str | None = Query(None, max_length=MAX_TOKEN_LENGTH),
) -> None:
    settings: Settings = websocket.app.state.settings
    origin = websocket.headers.get("origin")
    if not origin_allowed(origin, websocket.headers.get("host"), settings.allowed_origins):
        # Accepted only to say why: a refused handshake reaches a page as a bare 1006.
        await websocket.accept()
        await _refuse(
            websocket,
            ErrorCode.FORBIDDEN,
            f"origin {(origin or '')[:200]!r} may not open this websocket",
            reason=ORIGIN_REFUSED,
        )
        return
    await websocket.accept()
    try:
        joined = await _join(websocket, session_id, token, settings)
    except (WebSocketDisconnect, TimeoutError):
        with contextlib.suppress(Exception):
            await websocket.close(code=POLICY_VIOLATION)
        return
    except SQLAlchemyError as exc:
        await _refuse_storage(websocket, exc)
        return
    if joined is None:
        return
    live, _hello = joined
    out = Outbox()
    try:
        await live.attach(out)
    except ProtocolError as exc:
        await _refuse(websocket, exc.code, exc.message)
        return
    except SQLAlchemyError as exc:
        live.detach(out)
        await _refuse_storage(websocket, exc)
        return
    out.send(live.welcome())
    out.push_frame(live.last_frame)
    sender = asyncio.create_task(_send_loop(websocket, out))
    receiver = asyncio.create_task(_receive_loop(websocket, live, out, settings))
    try:
        done, _ = await asyncio.wait({sender, receiver}, return_when=asyncio.FIRST_COMPLETED)
        if receiver in done and not sender.done():
            out.close()  # flush what is queued (e.g. a fatal error), then close
            with contextlib.suppress(Exception):
                await asyncio.wait_for(sender, 2.0)
    finally:
        for t in (sender, receiver):
            t.cancel()
        for t in (sender, receiver):
            with contextlib.suppress(BaseException):
                await t
        live.detach(out)
        with contextlib.suppress(Exception):
            await websocket.close()
