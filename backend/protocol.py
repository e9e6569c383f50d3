"""The websocket wire protocol between a session and its clients (browser, bots), version 1.

Every message is one JSON object with a ``type`` field that selects its model (a pydantic
discriminated union). Client → server: ``hello``, ``action``, ``ping``, ``episode_start``,
``episode_end``. Server → client: ``welcome``, ``frame``, ``ack``, ``pong``, ``error``.
Unknown fields are rejected, numbers must be finite (NaN/inf are errors), vectors are
bounded in length here and checked against the session's space one layer up with
:func:`check_action`. :func:`parse_client_message` turns raw text into a model or raises
:class:`ProtocolError` with an :class:`ErrorCode` the server sends back in an ``error``.

:func:`tick_frame` builds the ``frame`` message of a tick (a :class:`backend.loop.Tick`),
:func:`start_frame` the one of a perception nobody has acted on yet (an episode's first).

``python -m backend.protocol --schema`` prints the JSON schema of every message;
``--write-doc docs/protocol.md`` refreshes the copy embedded in that reference.
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Mapping, Sequence
from enum import StrEnum
from typing import Annotated, Any, Literal, Protocol

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError

PROTOCOL_VERSION = 1
DEFAULT_MAX_MESSAGE_BYTES = 16_384
MAX_VECTOR_LEN = 64  # no platform has more dimensions; bounds the work done on junk
MAX_TEXT = 4096
# No message nests deeper than 2; deeper is refused before parsing, because where json's
# RecursionError strikes depends on the caller's stack (~1000 levels, fewer deep inside a
# server), which made the same message parse in one place and fail in another.
MAX_NESTING = 32


class ControlMode(StrEnum):
    """Mixed initiative (thesis §2.4.3): ``hold`` = the user demonstrates, their latest action
    is applied; ``release`` = the user watches and the learner (or default) acts."""

    HOLD = "hold"
    RELEASE = "release"


class Source(StrEnum):
    """Who produced the action applied at a tick (result of arbitration, Table 3.1)."""

    DEMONSTRATOR = "demonstrator"
    LEARNER = "learner"
    DEFAULT = "default"


class ErrorCode(StrEnum):
    """Machine-readable reason in an ``error`` message."""

    MALFORMED = "malformed"  # not JSON, not an object, missing/extra/wrong-typed fields
    UNKNOWN_TYPE = "unknown_type"  # "type" names no message of this protocol
    UNSUPPORTED_VERSION = "unsupported_version"  # hello with another protocol version
    INVALID_NUMBER = "invalid_number"  # NaN or ±inf anywhere
    WRONG_DIMENSION = "wrong_dimension"  # action length differs from the actuation space
    OUT_OF_RANGE = "out_of_range"  # action value outside its dimension's [low, high]
    BAD_FRAME = "bad_frame"  # answered a frame the server has not sent yet
    TOO_LARGE = "too_large"  # message longer than the size limit
    RATE_LIMITED = "rate_limited"  # more messages per second than allowed
    NOT_JOINED = "not_joined"  # anything but hello before the hello was accepted
    UNAUTHORIZED = "unauthorized"  # missing, invalid or expired token
    FORBIDDEN = "forbidden"  # valid token but no right to this session
    SESSION_NOT_FOUND = "session_not_found"
    SESSION_ENDED = "session_ended"
    # The database refuses writes (down, read-only, disk full): non-fatal while a session is
    # held for it (no frames until a frame with a "storage_resumed" event), fatal on a join
    # that needs the database. Nothing taken in is lost; retry later.
    STORAGE_UNAVAILABLE = "storage_unavailable"
    LEARNER_FAILED = "learner_failed"  # the session's learner raised or its process died
    SERVER_SHUTTING_DOWN = "server_shutting_down"  # the server is draining: sessions end
    INTERNAL = "internal"  # server fault; the message says nothing more


class ProtocolError(ValueError):
    """A client message the server refuses; ``code`` and ``message`` go into an ``error``."""

    def __init__(self, code: ErrorCode, message: str) -> None:
        super().__init__(f"{code.value}: {message}")
        self.code = code
        self.message = message

    def to_message(self, seq: int | None = None, fatal: bool = False) -> ErrorMessage:
        return ErrorMessage(code=self.code, message=self.message, seq=seq, fatal=fatal)


class _Message(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


Vector = Annotated[list[float], Field(min_length=1, max_length=MAX_VECTOR_LEN)]
Seq = Annotated[int | None, Field(default=None, ge=0, description="client sequence number")]
FrameId = Annotated[int, Field(ge=0, description="tick / frame id")]


# -- client → server ----------------------------------------------------------------------
class Hello(_Message):
    """First message on a connection: authenticate and join (or re-join) a session."""

    type: Literal["hello"] = "hello"
    version: int = Field(description="protocol version the client speaks")
    token: str = Field(min_length=1, max_length=MAX_TEXT)
    session_id: str | None = Field(
        default=None, max_length=64, description="session to join; null = the token's own"
    )
    client: str | None = Field(default=None, max_length=128, description="client name/version")


class Action(_Message):
    """The demonstrator's command, paired with the frame the user was looking at.

    ``action`` null means "no input this tick" (ς_D = 0). ``mode`` holds or releases control.
    ``hgc`` switches the human-gated hand-coded controller on/off (null = unchanged); it is
    a state, not a toggle, so a resent message does no harm.
    """

    type: Literal["action"] = "action"
    frame: FrameId
    action: Vector | None = None
    mode: ControlMode = ControlMode.HOLD
    hgc: bool | None = None
    seq: Seq = None


class Ping(_Message):
    type: Literal["ping"] = "ping"
    t: float = Field(description="client clock, echoed in the pong")
    seq: Seq = None


class EpisodeStart(_Message):
    """Start a new trial: the platform is reset (``start`` = the 1-based start location,
    1..13 on aibo; None: the session's default or the task's choice)."""

    type: Literal["episode_start"] = "episode_start"
    start: int | None = Field(default=None, ge=1, description="start location, 1-based")
    seed: int | None = Field(default=None, ge=0, lt=2**63)
    seq: Seq = None


class EpisodeEnd(_Message):
    """End the current trial; ``success`` is the user's verdict when the game has none."""

    type: Literal["episode_end"] = "episode_end"
    success: bool | None = None
    reason: str | None = Field(default=None, max_length=256)
    seq: Seq = None


ClientMessage = Annotated[
    Hello | Action | Ping | EpisodeStart | EpisodeEnd, Field(discriminator="type")
]


# -- server → client ----------------------------------------------------------------------
class DimInfo(_Message):
    name: str
    low: float
    high: float
    kind: Literal["continuous", "discrete"]
    unit: str = ""
    doc: str = ""


class Spaces(_Message):
    perception: list[DimInfo]
    actuation: list[DimInfo]


class SessionInfo(_Message):
    session_id: str
    platform: str
    task: str | None = Field(None, description="null in a crowd study's trial, too")
    learner_kind: str = Field(description="'hidden' in a crowd study's trial")
    tau: float | None = Field(
        ge=0, le=1, description="null in a crowd study's trial (participants are not shown it)"
    )
    tick_hz: int = Field(ge=1)
    learn_from_default: bool = False
    demonstrator: str = Field(description="human, hgc, hcc or none")


class Welcome(_Message):
    type: Literal["welcome"] = "welcome"
    version: int = PROTOCOL_VERSION
    session: SessionInfo
    spaces: Spaces
    frame: FrameId = Field(description="the frame the next 'frame' message will carry")


class Frame(_Message):
    """One tick: the perception to show (frame id ``frame``) and the secondary feedback of
    the arbitration at the previous tick."""

    type: Literal["frame"] = "frame"
    frame: FrameId
    t: float = Field(ge=0, description="nominal time, frame / tick_hz seconds")
    perception: Vector
    source: Source
    confidence: float = Field(ge=0, le=1, description="arbitration winner's confidence")
    learner_confidence: float = Field(ge=0, le=1)
    demonstration_requested: bool
    intervention: bool = False
    episode: int | None = None
    events: list[Annotated[str, Field(max_length=64)]] = Field(
        default_factory=list,
        max_length=64,
        description="platform events of the last tick, plus the session's own: 'time_up' "
        "(the trial's time ran out), 'storage_resumed' (first frame after a hold for "
        "storage, see error code 'storage_unavailable')",
    )
    score: int = Field(default=0, ge=0, description="goals in this episode")
    time_left: float | None = Field(
        default=None,
        ge=0,
        description="seconds left in this trial on the server's clock (null: no trial clock, "
        "or a server older than this field); at 0 the episode ends with a 'time_up' event",
    )


class Ack(_Message):
    """A message with ``seq`` was taken in. For an ``action``, ``frame`` echoes the frame id
    it answered, so a client can pair acks with frames (``tick - frame``: frames the answer
    took to reach the server) without keeping its own ``seq`` table; null for other messages
    and from servers older than this field."""

    type: Literal["ack"] = "ack"
    seq: int = Field(ge=0)
    tick: FrameId = Field(description="server tick when the message was taken in")
    frame: FrameId | None = Field(
        default=None, description="for an action: the frame id it answered; otherwise null"
    )


class Pong(_Message):
    type: Literal["pong"] = "pong"
    t: float
    server_time: float
    seq: Seq = None


class ErrorMessage(_Message):
    type: Literal["error"] = "error"
    code: ErrorCode
    message: str = Field(max_length=MAX_TEXT)
    seq: Seq = None
    fatal: bool = Field(default=False, description="the server closes the connection after it")


ServerMessage = Annotated[Welcome | Frame | Ack | Pong | ErrorMessage, Field(discriminator="type")]

CLIENT_ADAPTER: TypeAdapter[Any] = TypeAdapter(ClientMessage)
SERVER_ADAPTER: TypeAdapter[Any] = TypeAdapter(ServerMessage)
CLIENT_TYPES = frozenset(
    m.model_fields["type"].default for m in (Hello, Action, Ping, EpisodeStart, EpisodeEnd)
)
SERVER_TYPES = frozenset(
    m.model_fields["type"].default for m in (Welcome, Frame, Ack, Pong, ErrorMessage)
)


# -- parsing and checks -------------------------------------------------------------------
def nesting_too_deep(raw: str | bytes, limit: int = MAX_NESTING) -> bool:
    """Whether the JSON text ``raw`` opens more than ``limit`` nested arrays / objects
    (brackets inside strings do not count); linear, and free for ordinary messages."""
    text = raw if isinstance(raw, str) else raw.decode("utf-8", "replace")
    if text.count("[") + text.count("{") <= limit:
        return False
    depth, in_string, escaped = 0, False, False
    for ch in text:
        if in_string:
            if escaped:
                escaped = False
            elif ch == "\\":
                escaped = True
            elif ch == '"':
                in_string = False
        elif ch == '"':
            in_string = True
        elif ch in "[{":
            depth += 1
            if depth > limit:
                return True
        elif ch in "]}":
            depth -= 1
    return False


def _non_finite(token: str) -> float:
    # JSON parsers accept NaN / Infinity / -Infinity tokens anywhere; the protocol does not.
    raise ProtocolError(ErrorCode.INVALID_NUMBER, f"numbers must be finite, got {token}")


def _finite_float(text: str) -> float:
    x = float(text)
    if not math.isfinite(x):  # 1e999 overflows to inf
        raise ProtocolError(ErrorCode.INVALID_NUMBER, f"numbers must be finite, got {text[:32]}")
    return x


def _has_surrogate(value: Any, depth: int = 0) -> bool:
    """Whether a parsed JSON value holds a lone surrogate in any string (keys included)."""
    if isinstance(value, str):
        return not value.isascii() and any("\ud800" <= c <= "\udfff" for c in value)
    if depth > 64:  # deeper than any message; the model refuses it as malformed anyway
        return False
    if isinstance(value, dict):
        return any(_has_surrogate(k) or _has_surrogate(v, depth + 1) for k, v in value.items())
    if isinstance(value, list):
        return any(_has_surrogate(v, depth + 1) for v in value)
    return False


def _validate(
    adapter: TypeAdapter[Any], types: frozenset[str], raw: str | bytes, max_bytes: int
) -> Any:
    # surrogatepass: a str that came from an in-process caller may hold lone surrogates
    # (a real websocket frame cannot); they are counted here and refused by the parser.
    size = len(raw.encode("utf-8", "surrogatepass") if isinstance(raw, str) else raw)
    if size > max_bytes:
        raise ProtocolError(ErrorCode.TOO_LARGE, f"message of {size} bytes exceeds {max_bytes}")
    if nesting_too_deep(raw):
        raise ProtocolError(ErrorCode.MALFORMED, f"nested deeper than {MAX_NESTING} levels")
    try:
        data = json.loads(raw, parse_constant=_non_finite, parse_float=_finite_float)
    except ProtocolError:
        raise
    except (ValueError, RecursionError) as exc:
        raise ProtocolError(ErrorCode.MALFORMED, f"not valid JSON: {exc}") from None
    if _has_surrogate(data):
        # "\ud800" escapes decode to lone surrogates, which no database or encoder takes.
        raise ProtocolError(ErrorCode.MALFORMED, "strings must be valid Unicode (lone surrogate)")
    if not isinstance(data, dict):
        raise ProtocolError(ErrorCode.MALFORMED, "a message must be a JSON object")
    kind = data.get("type")
    if not isinstance(kind, str):
        raise ProtocolError(ErrorCode.MALFORMED, "missing string field 'type'")
    if kind not in types:
        raise ProtocolError(ErrorCode.UNKNOWN_TYPE, f"unknown message type {kind[:64]!r}")
    try:
        return adapter.validate_python(data)
    except ValidationError as exc:
        errors = exc.errors(include_url=False, include_input=False)
        if any(e["type"] == "finite_number" for e in errors):
            raise ProtocolError(ErrorCode.INVALID_NUMBER, "numbers must be finite") from None
        first = errors[0]
        where = ".".join(str(p) for p in first["loc"][1:]) or "message"
        raise ProtocolError(ErrorCode.MALFORMED, f"{kind}: {where}: {first['msg']}") from None


def parse_client_message(
    raw: str | bytes, max_bytes: int = DEFAULT_MAX_MESSAGE_BYTES
) -> Hello | Action | Ping | EpisodeStart | EpisodeEnd:
    """Parse and validate one client message.

    Parameters
    ----------
    raw
        The websocket text (or bytes) as received.
    max_bytes
        Size limit, checked before any parsing.

    Raises
    ------
    ProtocolError
        With ``TOO_LARGE``, ``MALFORMED``, ``UNKNOWN_TYPE``, ``INVALID_NUMBER`` or
        ``UNSUPPORTED_VERSION`` (a ``hello`` for another protocol version).

    Examples
    --------
    >>> parse_client_message('{"type": "action", "frame": 3, "action": null}').frame
    3
    """
    msg = _validate(CLIENT_ADAPTER, CLIENT_TYPES, raw, max_bytes)
    if isinstance(msg, Hello) and msg.version != PROTOCOL_VERSION:
        raise ProtocolError(
            ErrorCode.UNSUPPORTED_VERSION,
            f"server speaks protocol version {PROTOCOL_VERSION}, client sent {msg.version}",
        )
    return msg


def parse_server_message(
    raw: str | bytes, max_bytes: int = 1 << 20
) -> Welcome | Frame | Ack | Pong | ErrorMessage:
    """Parse one server message (for bots and tests); same errors as the client side."""
    return _validate(SERVER_ADAPTER, SERVER_TYPES, raw, max_bytes)


# -- frames from ticks ---------------------------------------------------------------------
MAX_EVENTS = 64  # Frame.events bounds
MAX_EVENT_LEN = 64


class TickOutcome(Protocol):
    """What a ``frame`` shows of a tick (``backend.loop.Tick`` has all of it)."""

    tick: int
    episode: int
    next_perception: np.ndarray
    source: Source
    confidence: float
    learner_confidence: float
    demonstration_requested: bool
    intervention: bool
    info: Mapping[str, Any]


def _unit(x: float) -> float:
    return min(max(float(x), 0.0), 1.0) if math.isfinite(x) else 0.0


def _frame(
    frame: int,
    perception: np.ndarray,
    dt: float,
    source: Source,
    confidence: float,
    learner_confidence: float,
    requested: bool,
    intervention: bool,
    episode: int,
    info: Mapping[str, Any],
    time_left: float | None,
    extra_events: tuple[str, ...],
) -> Frame:
    # Platform events are cut to the message's bounds, leaving room for the session's own.
    events = [str(e)[:MAX_EVENT_LEN] for e in (info.get("events") or [])]
    del events[MAX_EVENTS - len(extra_events) :]
    events.extend(extra_events)
    return Frame(
        frame=frame,
        t=frame * dt,
        perception=np.asarray(perception, dtype=float).tolist(),
        source=source,
        confidence=_unit(confidence),
        learner_confidence=_unit(learner_confidence),
        demonstration_requested=bool(requested),
        intervention=bool(intervention),
        episode=episode,
        events=events,
        score=max(int(info.get("score", 0) or 0), 0),
        time_left=time_left,
    )


def tick_frame(
    tick: TickOutcome,
    *,
    dt: float,
    time_left: float | None = None,
    extra_events: tuple[str, ...] = (),
) -> Frame:
    """The ``frame`` message after ``tick``: the next perception (frame ``tick.tick + 1``)
    with the tick's arbitration as its secondary feedback, its events and score.

    Parameters
    ----------
    dt
        Seconds per tick (``t`` = frame · dt).
    time_left
        Seconds left in the trial on the session's clock.
    extra_events
        The session's own events (``time_up``, ``storage_resumed``), after the platform's.
    """
    return _frame(
        tick.tick + 1,
        tick.next_perception,
        dt,
        tick.source,
        tick.confidence,
        tick.learner_confidence,
        tick.demonstration_requested,
        tick.intervention,
        tick.episode,
        tick.info,
        time_left,
        extra_events,
    )


def start_frame(
    frame: int,
    perception: np.ndarray,
    *,
    episode: int,
    tau: float,
    dt: float,
    time_left: float | None = None,
    extra_events: tuple[str, ...] = (),
) -> Frame:
    """The ``frame`` message of a perception no arbitration has acted on yet (a session's
    or an episode's first): the default controller's τ, a demonstration requested."""
    return _frame(
        frame,
        perception,
        dt,
        Source.DEFAULT,
        tau,
        0.0,
        True,
        False,
        episode,
        {},
        time_left,
        extra_events,
    )


def encode(msg: BaseModel) -> str:
    """Serialise a message to the JSON text sent on the wire."""
    return msg.model_dump_json()


class BoundedSpace(Protocol):
    """What :func:`check_action` needs of a space (``backend.sim.spaces.Space`` fits)."""

    names: Sequence[str]
    low: np.ndarray
    high: np.ndarray


def check_action(msg: Action, space: BoundedSpace, tol: float = 1e-9) -> np.ndarray | None:
    """The action of ``msg`` as a vector of the session's actuation space, or None.

    Raises
    ------
    ProtocolError
        ``WRONG_DIMENSION`` if the length differs from the space, ``OUT_OF_RANGE`` if a value
        is outside its dimension's bounds (the message names the dimensions).
    """
    if msg.action is None:
        return None
    a = np.asarray(msg.action, dtype=float)
    n = len(space.names)
    if a.shape != (n,):
        raise ProtocolError(
            ErrorCode.WRONG_DIMENSION, f"action has {a.size} values, the space has {n}"
        )
    if not np.all(np.isfinite(a)):  # models reject these already; kept for direct callers
        raise ProtocolError(ErrorCode.INVALID_NUMBER, "numbers must be finite")
    bad = np.flatnonzero((a < space.low - tol) | (a > space.high + tol))
    if bad.size:
        names = ", ".join(
            f"{space.names[i]}={a[i]:g} not in [{space.low[i]:g}, {space.high[i]:g}]"
            for i in bad[:5]
        )
        raise ProtocolError(ErrorCode.OUT_OF_RANGE, names)
    return a


def check_frame(frame: int, newest_sent: int) -> int:
    """``frame`` if the server has sent it (``frame <= newest_sent``), else ``BAD_FRAME``."""
    if frame > newest_sent:
        raise ProtocolError(
            ErrorCode.BAD_FRAME, f"frame {frame} has not been sent yet (newest {newest_sent})"
        )
    return frame


def json_schema() -> dict[str, Any]:
    """JSON schema of both directions plus the error codes (printed by ``--schema``)."""
    return {
        "protocol_version": PROTOCOL_VERSION,
        "client_to_server": CLIENT_ADAPTER.json_schema(),
        "server_to_client": SERVER_ADAPTER.json_schema(),
        "error_codes": [c.value for c in ErrorCode],
    }


SCHEMA_BEGIN = "<!-- schema:begin (python -m backend.protocol --write-doc docs/protocol.md) -->"
SCHEMA_END = "<!-- schema:end -->"


def write_doc(path: str) -> None:
    """Replace the schema block of a Markdown file (between the markers) by the current one."""
    with open(path, encoding="utf-8") as f:
        text = f.read()
    head, sep, rest = text.partition(SCHEMA_BEGIN)
    _, sep2, tail = rest.partition(SCHEMA_END)
    if not (sep and sep2):
        raise SystemExit(f"{path}: schema markers not found")
    block = f"\n```json\n{json.dumps(json_schema(), indent=2)}\n```\n"
    with open(path, "w", encoding="utf-8") as f:
        f.write(head + SCHEMA_BEGIN + block + SCHEMA_END + tail)


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m backend.protocol", description=__doc__)
    parser.add_argument("--schema", action="store_true", help="print the JSON schema")
    parser.add_argument("--write-doc", metavar="PATH", help="update the schema block of a doc")
    args = parser.parse_args(argv)
    if args.write_doc:
        write_doc(args.write_doc)
    elif args.schema:
        print(json.dumps(json_schema(), indent=2))
    else:
        parser.print_help()


if __name__ == "__main__":
    main()
