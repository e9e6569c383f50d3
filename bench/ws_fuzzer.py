"""Property-based fuzzing of the session websocket (``docs/protocol.md``) with hypothesis.

A :class:`Probe` is one message sent to a joined (or not yet joined) connection together
with what the protocol says the server must answer: the error codes it may refuse it with,
or that it must take it in (``ACCEPTED``). :func:`probes` draws them, half from junk (any
JSON value, random text and binary frames, huge frames, deep nesting, unknown types) and
half by mutating a valid ``hello`` / ``action`` / ``ping`` / ``episode_start`` /
``episode_end`` built from the :mod:`backend.protocol` models (a field dropped, added,
wrongly typed, set to NaN/±inf, out of range; wrong vector dimension; another version).

The expectations are written from the protocol document, not from the parser: a message
over the size limit is ``too_large``; a NaN / Infinity token or a float literal that
overflows (``1e999``) anywhere is ``invalid_number``; every other refusal is the code of the
one mutation applied. :meth:`WsFuzzer.check` sends a probe followed by a sentinel ``ping``
and reads every reply up to the sentinel's ``pong``, so a silent drop, a second reply, a
fatal error, an ``internal`` error or a closed connection are all seen and reported as
violations (:class:`Violation`); nothing is raised, so a long run counts them.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

from hypothesis import strategies as st

from backend.protocol import (
    CLIENT_TYPES,
    DEFAULT_MAX_MESSAGE_BYTES,
    MAX_NESTING,
    MAX_TEXT,
    MAX_VECTOR_LEN,
    PROTOCOL_VERSION,
    SERVER_TYPES,
    Action,
    DimInfo,
    EpisodeEnd,
    EpisodeStart,
    ErrorCode,
    Hello,
    Ping,
    parse_server_message,
)

ACCEPTED = "accepted"  # outcome label: taken in (ack / pong, or nothing for a message without seq)
DOCUMENTED = frozenset(c.value for c in ErrorCode) - {ErrorCode.INTERNAL.value}
ANY_OUTCOME = DOCUMENTED | {ACCEPTED}
SENTINEL_SEQ0 = 7_000_000_000_000  # sentinel pings' seq; fuzzed seqs never draw these

# Placeholders replaced in the serialised text: json.dumps writes NaN / Infinity itself, but
# an overflowing literal has to be spliced in.
_OVERFLOW = {"__fuzz_pos_overflow__": "1e999", "__fuzz_neg_overflow__": "-1e999"}
NON_FINITE = [math.nan, math.inf, -math.inf, *_OVERFLOW]

# Field kinds of the client messages (test_fuzz_ws checks this table against the models).
FIELD_KINDS: dict[str, dict[str, tuple[str, bool]]] = {  # field -> (kind, required)
    "hello": {
        "version": ("int", True),
        "token": ("str", True),
        "session_id": ("str?", False),
        "client": ("str?", False),
    },
    "action": {
        "frame": ("frame", True),
        "action": ("vector?", False),
        "mode": ("mode", False),
        "hgc": ("bool?", False),
        "seq": ("seq", False),
    },
    "ping": {"t": ("float", True), "seq": ("seq", False)},
    "episode_start": {"start": ("start", False), "seed": ("seed", False), "seq": ("seq", False)},
    "episode_end": {
        "success": ("bool?", False),
        "reason": ("reason", False),
        "seq": ("seq", False),
    },
}
MODELS = {"hello": Hello, "action": Action, "ping": Ping}
MODELS |= {"episode_start": EpisodeStart, "episode_end": EpisodeEnd}
NUMERIC_KINDS = {"int", "frame", "float", "seq", "start", "seed"}


@dataclass(frozen=True)
class Target:
    """What a probe needs to know of the session it is sent to."""

    platform: str
    actuation: tuple[DimInfo, ...]
    n_starts: int  # start locations, numbered 1..n_starts (0: the platform has none)
    token: str
    joined: bool = True
    max_bytes: int = DEFAULT_MAX_MESSAGE_BYTES


@dataclass(frozen=True)
class Probe:
    """One fuzz input and the outcomes the protocol allows for it."""

    payload: str | bytes
    kind: str  # which generator made it (statistics, failure reports)
    allowed: frozenset[str]  # error codes, and/or ACCEPTED
    seq: int | None = None  # the seq an error must name (readable non-negative int), if any
    message_type: str | None = None  # for accepted probes: what the reply is


@dataclass
class Violation:
    probe: Probe
    reason: str
    replies: list[str] = field(default_factory=list)

    def __str__(self) -> str:
        shown = self.probe.payload[:300]
        return f"[{self.probe.kind}] {self.reason}: sent {shown!r}; replies {self.replies[:4]}"


# -- serialising and the generic rules ---------------------------------------------------
def dumps(value: Any) -> str:
    text = json.dumps(value, allow_nan=True)
    for marker, literal in _OVERFLOW.items():
        text = text.replace(json.dumps(marker), literal)
    return text


def _non_finite_inside(value: Any, depth: int = 0) -> bool:
    if isinstance(value, float):
        return not math.isfinite(value)
    if isinstance(value, str):
        return value in _OVERFLOW
    if depth > 200:
        return False
    if isinstance(value, dict):
        return any(_non_finite_inside(v, depth + 1) for v in value.values())
    if isinstance(value, list):
        return any(_non_finite_inside(v, depth + 1) for v in value)
    return False


def depth(value: Any) -> int:
    """Nesting depth of a JSON value (a scalar 0, ``[]`` 1, ``{"a": [1]}`` 2)."""
    deepest, stack = 0, [(value, 1)]
    while stack:
        v, d = stack.pop()
        if isinstance(v, dict | list):
            deepest = max(deepest, d)
            stack.extend((x, d + 1) for x in (v.values() if isinstance(v, dict) else v))
    return deepest


def readable_seq(payload: str | bytes) -> int | None:
    """The seq an error must name: the message's ``seq`` if it is a non-negative integer
    (none in a message nested deeper than the protocol's limit: it is refused unread)."""
    try:
        data = json.loads(payload)
    except (ValueError, RecursionError):
        return None
    if depth(data) > MAX_NESTING:
        return None
    seq = data.get("seq") if isinstance(data, dict) else None
    return seq if isinstance(seq, int) and not isinstance(seq, bool) and seq >= 0 else None


def make_probe(
    value: Any,
    kind: str,
    allowed: frozenset[str] | set[str],
    target: Target,
    *,
    message_type: str | None = None,
    binary: bool = False,
    text: str | None = None,
) -> Probe:
    """A probe for ``value`` (or the raw ``text``) whose own refusal would be ``allowed``;
    the protocol's first rules override it: too large, then a non-finite number anywhere."""
    payload = dumps(value) if text is None else text
    raw: str | bytes = payload.encode() if binary else payload
    allowed = frozenset(allowed)
    if len(payload.encode()) > target.max_bytes:
        allowed = frozenset({ErrorCode.TOO_LARGE.value})
    elif text is None and depth(value) > MAX_NESTING:
        allowed = frozenset({ErrorCode.MALFORMED.value})
    elif text is None and _non_finite_inside(value):
        allowed = frozenset({ErrorCode.INVALID_NUMBER.value})
    return Probe(raw, kind, _in_state(allowed, target), readable_seq(raw), message_type)


# Refusals that need the session (its spaces, frames, start locations): before the hello
# the server has none, and refuses any message that parses as not_joined instead.
IN_SESSION = "in_session:"
SESSION_CODES = {ErrorCode.BAD_FRAME, ErrorCode.WRONG_DIMENSION, ErrorCode.OUT_OF_RANGE}
SESSION_MALFORMED = IN_SESSION + ErrorCode.MALFORMED.value


def _in_state(allowed: frozenset[str], target: Target) -> frozenset[str]:
    if target.joined:
        return frozenset(a.removeprefix(IN_SESSION) for a in allowed)
    late = {ACCEPTED, *(c.value for c in SESSION_CODES)}
    return frozenset(
        ErrorCode.NOT_JOINED.value if a in late or a.startswith(IN_SESSION) else a for a in allowed
    )


# -- junk --------------------------------------------------------------------------------
KEYS = st.text(max_size=12)
SCALARS = (
    st.none()
    | st.booleans()
    | st.integers()
    | st.integers(min_value=-(2**80), max_value=2**80)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=40)
)
JSON_VALUES = st.recursive(
    SCALARS,
    lambda kids: st.lists(kids, max_size=6) | st.dictionaries(KEYS, kids, max_size=6),
    max_leaves=30,
)
FINITE_SCALARS = (
    st.none()
    | st.booleans()
    | st.integers(min_value=-(2**70), max_value=2**70)
    | st.floats(allow_nan=False, allow_infinity=False)
    | st.text(max_size=20)
)
FINITE_JSON = st.recursive(
    FINITE_SCALARS,
    lambda kids: st.lists(kids, max_size=4) | st.dictionaries(KEYS, kids, max_size=4),
    max_leaves=12,
)
LETTERS = st.text(alphabet="abcdefghijklmnopqrstuvwxyz", min_size=6, max_size=16)


def _any_json(target: Target) -> st.SearchStrategy[Probe]:
    def build(value: Any) -> Probe:
        allowed: set[str] = set(ANY_OUTCOME)
        if not isinstance(value, dict) or not isinstance(value.get("type"), str):
            allowed = {ErrorCode.MALFORMED.value}
        elif value["type"] not in CLIENT_TYPES:
            allowed = {ErrorCode.UNKNOWN_TYPE.value}
        elif set(value) - {"type", *FIELD_KINDS[value["type"]]}:
            allowed = {ErrorCode.MALFORMED.value}
        return make_probe(value, "any_json", allowed, target)

    return JSON_VALUES.map(build)


def _random_text(target: Target) -> st.SearchStrategy[Probe]:
    def build(text: str) -> Probe:
        try:
            json.loads(text)
        except (ValueError, RecursionError):
            return make_probe(None, "random_text", {ErrorCode.MALFORMED.value}, target, text=text)
        return make_probe(None, "random_text", ANY_OUTCOME, target, text=text)

    return st.text(max_size=200).map(build)


def _random_bytes(target: Target) -> st.SearchStrategy[Probe]:
    def build(data: bytes) -> Probe:
        allowed = ANY_OUTCOME
        try:
            value = json.loads(data)
        except (ValueError, RecursionError):
            allowed = frozenset({ErrorCode.MALFORMED.value})
        else:
            if not isinstance(value, dict):
                allowed = frozenset({ErrorCode.MALFORMED.value})
        if len(data) > target.max_bytes:
            allowed = frozenset({ErrorCode.TOO_LARGE.value})
        return Probe(data, "random_bytes", _in_state(allowed, target), readable_seq(data))

    return st.binary(max_size=200).map(build)


def _huge(target: Target) -> st.SearchStrategy[Probe]:
    def build(args: tuple[int, str, bool]) -> Probe:
        extra, fill, binary = args
        body = {"type": "ping", "t": 1.0, "seq": 5, "pad": ""}
        room = target.max_bytes - len(dumps(body)) + 1 + extra
        body["pad"] = (fill * (room // len(fill) + 1))[:room]
        return make_probe(body, "huge", {ErrorCode.TOO_LARGE.value}, target, binary=binary)

    sizes = st.integers(0, 4 * target.max_bytes) | st.integers(0, 64)
    fills = st.sampled_from(["x", "é", "🦴", "\\", " "])
    return st.tuples(sizes, fills, st.booleans()).map(build)


def _deep(target: Target) -> st.SearchStrategy[Probe]:
    def build(args: tuple[int, str, str]) -> Probe:
        depth, where, bracket = args
        open_, close = ("[", "]") if bracket == "list" else ('{"a":', "}")
        nest = open_ * depth + ("1" if bracket == "dict" else "") + close * depth
        if where == "bare":
            text = nest
        elif where == "vector":
            text = f'{{"type": "action", "frame": 0, "action": {nest}, "seq": 11}}'
        else:
            text = f'{{"type": "ping", "t": 0.0, "seq": 12, "deep": {nest}}}'
        allowed = {ErrorCode.MALFORMED.value}
        if len(text.encode()) > target.max_bytes:
            allowed = {ErrorCode.TOO_LARGE.value}
        return make_probe(None, f"deep_{where}", allowed, target, text=text)

    depths = st.integers(1, 6000) | st.sampled_from([900, 1000, 1100, 3000, 8100])
    return st.tuples(
        depths, st.sampled_from(["bare", "vector", "field"]), st.sampled_from(["list", "dict"])
    ).map(build)


def _unknown_type(target: Target) -> st.SearchStrategy[Probe]:
    names = st.sampled_from([*sorted(SERVER_TYPES), "Action", "HELLO", "", " ping"]) | st.text(
        max_size=30
    )

    def build(args: tuple[str, dict[str, Any]]) -> Probe:
        name, rest = args
        allowed = {ErrorCode.UNKNOWN_TYPE.value}
        if name in CLIENT_TYPES:
            allowed = ANY_OUTCOME
        return make_probe({**rest, "type": name}, "unknown_type", allowed, target)

    return st.tuples(names, st.dictionaries(KEYS, FINITE_SCALARS, max_size=3)).map(build)


def _non_string_type(target: Target) -> st.SearchStrategy[Probe]:
    return FINITE_JSON.filter(lambda v: not isinstance(v, str)).map(
        lambda v: make_probe(
            {"type": v, "seq": 3}, "type_not_string", {ErrorCode.MALFORMED.value}, target
        )
    )


def _surrogates(target: Target) -> st.SearchStrategy[Probe]:
    """A string field holding a lone surrogate (the JSON escape ``\\ud800`` is valid
    JSON, but no encoder or database takes the string it decodes to)."""
    fields = [("hello", "token"), ("hello", "client"), ("episode_end", "reason"), ("ping", "x")]

    def build(args: tuple[tuple[str, str], str, str]) -> Probe:
        (kind, name), before, after = args
        body: dict[str, Any] = {"type": kind, "seq": 21}
        if kind == "hello":
            body |= {"version": PROTOCOL_VERSION, "token": target.token}
        elif kind == "ping":
            body["t"] = 0.0
        body[name] = before + chr(0xD800 + len(after) % 0x800) + after
        return make_probe(body, "surrogate", {ErrorCode.MALFORMED.value}, target)

    return st.tuples(st.sampled_from(fields), st.text(max_size=8), st.text(max_size=8)).map(build)


# -- valid messages ----------------------------------------------------------------------
SEQS = st.none() | st.integers(0, 2**31) | st.integers(0, 2**64)


def _vector(dims: Sequence[DimInfo]) -> st.SearchStrategy[list[float]]:
    return st.tuples(*(st.floats(d.low, d.high) for d in dims)).map(list)


def valid_messages(target: Target) -> st.SearchStrategy[tuple[str, dict[str, Any]]]:
    """(type, body) of valid client messages built from the protocol models; the action's
    frame is 0, which every joined client has been sent."""
    dims = target.actuation
    actions = st.builds(
        Action,
        frame=st.just(0),
        action=st.none() | _vector(dims),
        mode=st.sampled_from(["hold", "release"]),
        hgc=st.none() | st.booleans(),
        seq=SEQS,
    )
    pings = st.builds(Ping, t=st.floats(allow_nan=False, allow_infinity=False), seq=SEQS)
    starts = st.none() if target.n_starts == 0 else st.none() | st.integers(1, target.n_starts)
    ep_start = st.builds(
        EpisodeStart, start=starts, seed=st.none() | st.integers(0, 2**63 - 1), seq=SEQS
    )
    ep_end = st.builds(
        EpisodeEnd,
        success=st.none() | st.booleans(),
        reason=st.none() | st.text(max_size=256),
        seq=SEQS,
    )
    hellos = st.builds(
        Hello,
        version=st.just(PROTOCOL_VERSION),
        token=st.just(target.token),
        session_id=st.none(),
        client=st.none() | st.text(max_size=128),
    )
    by_kind = {"action": actions, "ping": pings, "episode_start": ep_start}
    by_kind |= {"episode_end": ep_end, "hello": hellos}
    # Actions carry the demonstration (the deepest path): drawn as often as the rest.
    kinds = st.sampled_from(["action"] * 4 + sorted(set(by_kind) - {"action"}))
    models = kinds.flatmap(lambda k: by_kind[k])
    return models.map(lambda m: (m.type, m.model_dump(mode="json")))


def _accepted_outcome(kind: str, target: Target) -> set[str]:
    if kind == "hello":  # a second hello on a joined connection
        return {ErrorCode.MALFORMED.value} if target.joined else {ACCEPTED}
    return {ACCEPTED}


# -- mutations of valid messages ---------------------------------------------------------
def _wrong_typed(kind: str) -> st.SearchStrategy[Any]:
    """Values no lax conversion turns into ``kind`` (so the model must refuse them)."""
    containers = st.lists(FINITE_SCALARS, max_size=3) | st.dictionaries(
        KEYS, FINITE_SCALARS, max_size=3
    )
    base = kind.rstrip("?")
    if base in ("str", "reason"):
        return (
            containers
            | st.integers()
            | st.floats(allow_nan=False, allow_infinity=False)
            | st.booleans()
        )
    if base in ("bool",):
        return containers | LETTERS | st.integers(2, 2**40) | st.floats(0.01, 0.99)
    if base == "vector":
        bad_item = (
            LETTERS
            | st.none()
            | st.lists(st.floats(0, 1), max_size=2)
            | st.dictionaries(KEYS, FINITE_SCALARS)
        )
        return (
            st.dictionaries(KEYS, FINITE_SCALARS, max_size=3)
            | LETTERS
            | st.integers()
            | st.booleans()
            | st.just([])
            | st.lists(
                st.floats(-1e6, 1e6), min_size=MAX_VECTOR_LEN + 1, max_size=MAX_VECTOR_LEN + 40
            )
            | st.lists(bad_item, min_size=1, max_size=4)
        )
    if base == "mode":
        return containers | LETTERS.filter(lambda s: s not in ("hold", "release")) | st.integers()
    # numbers (int-like kinds refuse fractions too)
    numbers = containers | LETTERS
    if base in ("int", "frame", "seq", "start", "seed"):
        return numbers | st.floats(0.01, 1e12).filter(lambda x: not float(x).is_integer())
    return numbers


def _out_of_range(kind: str, target: Target) -> st.SearchStrategy[Any] | None:
    big = st.integers(2**63, 2**200)
    if kind in ("frame", "seq", "start", "seed"):
        low = st.integers(-(2**70), -1)
        if kind == "seed":
            return low | big
        if kind == "start":  # locations are 1-based: 0 is out of range as a message
            low = st.integers(-(2**70), 0)
            return (
                low | st.integers(target.n_starts + 1, 2**70)
                if target.n_starts
                else low | st.integers(1, 2**70)
            )
        return low
    if kind == "str":  # token
        return st.just("") | st.text(min_size=MAX_TEXT + 1, max_size=MAX_TEXT + 20)
    if kind == "str?":
        return st.text(min_size=129, max_size=200)
    if kind == "reason":
        return st.text(min_size=257, max_size=300)
    return None


def _ops(kind: str) -> list[str]:
    """The mutations that apply to a message type."""
    ops = ["keep", "drop", "drop_type", "extra", "wrong_type", "non_finite", "out_of_range"]
    if kind == "action":
        ops += ["dimension", "bad_frame"]
    if kind == "hello":
        ops += ["version"]
    return ops


def _mutations(target: Target) -> st.SearchStrategy[Probe]:
    malformed = {ErrorCode.MALFORMED.value}

    @st.composite
    def mutate(draw: st.DrawFn) -> Probe:
        kind, body = draw(valid_messages(target))
        fields = FIELD_KINDS[kind]
        op = draw(st.sampled_from(_ops(kind)))
        # the field the op applies to (any field for the generic ops)
        candidates = [
            f
            for f, (fk, _) in sorted(fields.items())
            if op not in ("non_finite", "out_of_range")
            or (op == "non_finite" and (fk in NUMERIC_KINDS or fk == "vector?"))
            or (op == "out_of_range" and (fk == "vector?" or _out_of_range(fk, target) is not None))
        ]
        name = draw(st.sampled_from(candidates))
        fkind, required = fields[name]
        body = dict(body)
        allowed: set[str]
        if op == "keep":
            allowed = _accepted_outcome(kind, target)
        elif op == "drop":
            body.pop(name, None)
            allowed = malformed if required else _accepted_outcome(kind, target)
        elif op == "drop_type":
            body.pop("type")
            allowed = malformed
        elif op == "extra":
            key = draw(KEYS.filter(lambda k: k not in fields and k != "type"))
            body[key] = draw(FINITE_JSON)
            allowed = malformed
        elif op == "wrong_type":
            body[name] = draw(_wrong_typed(fkind))
            allowed = malformed
        elif op == "non_finite" and (fkind in NUMERIC_KINDS or fkind == "vector?"):
            bad = draw(st.sampled_from(NON_FINITE))
            if fkind == "vector?":
                vec = list(draw(_vector(target.actuation)))
                vec[draw(st.integers(0, len(vec) - 1))] = bad
                body[name] = vec
            else:
                body[name] = bad
            allowed = {ErrorCode.INVALID_NUMBER.value}
        elif op == "out_of_range" and fkind == "vector?":
            vec = list(draw(_vector(target.actuation)))
            i = draw(st.integers(0, len(vec) - 1))
            d = target.actuation[i]
            margin = 1e-6 * (1 + abs(d.high) + abs(d.low))
            vec[i] = draw(st.floats(d.high + margin, 1e300) | st.floats(-1e300, d.low - margin))
            body[name] = vec
            allowed = {ErrorCode.OUT_OF_RANGE.value}
        elif op == "out_of_range" and (strategy := _out_of_range(fkind, target)) is not None:
            body[name] = draw(strategy)
            allowed = malformed
            if fkind == "start" and body[name] >= 1:  # no such start location: session-level
                allowed = {SESSION_MALFORMED}
        elif op == "dimension" and kind == "action":
            n = len(target.actuation)
            size = draw(st.integers(1, MAX_VECTOR_LEN).filter(lambda k: k != n))
            body["action"] = draw(st.lists(st.floats(-0.1, 0.1), min_size=size, max_size=size))
            body["mode"] = "hold"
            allowed = {ErrorCode.WRONG_DIMENSION.value}
        elif op == "bad_frame" and kind == "action":
            body["frame"] = draw(st.integers(10**12, 2**64) | st.integers(2**64, 2**300))
            allowed = {ErrorCode.BAD_FRAME.value}
        elif op == "version" and kind == "hello":
            body["version"] = draw(st.integers().filter(lambda v: v != PROTOCOL_VERSION))
            allowed = {ErrorCode.UNSUPPORTED_VERSION.value}
        else:
            allowed = _accepted_outcome(kind, target)
            op = "keep"
        if kind == "hello" and not target.joined and ACCEPTED in allowed:
            # A valid hello would join: before the hello, send another version instead.
            body = {**body, "version": draw(st.integers().filter(lambda v: v != PROTOCOL_VERSION))}
            allowed, op = {ErrorCode.UNSUPPORTED_VERSION.value}, "version"
        return make_probe(body, f"{kind}:{op}", allowed, target, message_type=kind)

    return mutate()


def probes(target: Target) -> st.SearchStrategy[Probe]:
    """Any probe: junk or a mutated valid message (before the hello: no valid hello)."""
    junk = [
        _any_json(target),
        _random_text(target),
        _random_bytes(target),
        _huge(target),
        _deep(target),
        _unknown_type(target),
        _non_string_type(target),
        _surrogates(target),
    ]
    # Mutations of valid messages, which reach the deepest code, are drawn as often as
    # all kinds of junk together (one_of alone would weigh each branch alike).
    mutated, any_junk = _mutations(target), st.one_of(junk)
    return st.booleans().flatmap(lambda m: mutated if m else any_junk)


# -- joins with bad credentials ----------------------------------------------------------
REFUSALS = frozenset(
    c.value for c in (ErrorCode.UNAUTHORIZED, ErrorCode.FORBIDDEN, ErrorCode.SESSION_NOT_FOUND)
)


@dataclass(frozen=True)
class JoinProbe:
    """A join attempt: URL path and query token, then one hello (or junk) frame."""

    path_id: str | None  # None: the real session's id
    query_token: str | None
    hello: str
    origin: str | None = None  # the upgrade's Origin header (None: none sent, like a bot)


def tokens(real: str) -> st.SearchStrategy[str]:
    """Tokens that must all be refused: random text, two dot-joined parts (the shape of a
    real token, so the signature is checked), non-ASCII, a real token tampered with."""
    text = st.text(max_size=60)
    chars = st.characters(exclude_categories=["Cs"])  # a URL query cannot carry surrogates
    tampered = st.tuples(st.integers(0, len(real) - 1), chars).map(
        lambda a: real[: a[0]] + a[1] + real[a[0] + 1 :] if real[a[0]] != a[1] else real + "x"
    )
    return text | st.tuples(text, text).map(".".join) | tampered | st.just(real + "." + real)


# What an HTTP header can carry: latin-1 without control characters.
HEADER_TEXT = st.text(
    alphabet=st.characters(min_codepoint=0x20, max_codepoint=0xFF, exclude_characters="\x7f"),
    max_size=60,
).map(str.strip)


def join_probes(real_token: str) -> st.SearchStrategy[JoinProbe]:
    bad = tokens(real_token)
    # in the hello also a lone surrogate (valid JSON escape, no valid string)
    hello_tokens = bad | st.just(real_token) | st.just(real_token[:9] + "\ud800" + real_token[9:])
    path_ids = st.none() | st.text(alphabet="0123456789abcdef", min_size=1, max_size=64)

    @st.composite
    def build(draw: st.DrawFn) -> JoinProbe:
        token = draw(hello_tokens)
        body: dict[str, Any] = {"type": "hello", "version": PROTOCOL_VERSION, "token": token}
        if draw(st.booleans()):
            body["session_id"] = draw(st.text(max_size=64))
        query = draw(st.none() | bad | st.just(real_token))
        path_id = draw(path_ids)
        origin = draw(st.none() | st.sampled_from(["http://testserver", "null"]) | HEADER_TEXT)
        if token == real_token and query in (None, real_token) and path_id is None:
            body["session_id"] = "0" * 65  # that would join: make it refused
        return JoinProbe(path_id, query, json.dumps(body), origin)

    return build()


# -- sending and checking ----------------------------------------------------------------
class Connection(Protocol):
    """A websocket client (TestClient session or a real one) as the fuzzer uses it."""

    def send_text(self, data: str) -> None: ...
    def send_bytes(self, data: bytes) -> None: ...
    def receive_text(self) -> str: ...


@dataclass
class WsFuzzer:
    """Sends probes on one connection and checks each reply against the protocol."""

    conn: Connection
    target: Target
    stats: Counter[str] = field(default_factory=Counter)
    newest_frame: int = 0
    _sentinel: int = SENTINEL_SEQ0
    on_violation: Callable[[Violation], None] | None = None

    def _send(self, payload: str | bytes) -> None:
        if isinstance(payload, bytes):
            self.conn.send_bytes(payload)
        else:
            self.conn.send_text(payload)

    def _replies_until_sentinel(self, seq: int, limit: int = 2000) -> list[Any]:
        """Every non-frame message up to the sentinel reply (a pong, or not_joined before
        the hello) carrying ``seq``."""
        out = []
        for _ in range(limit):
            msg = parse_server_message(self.conn.receive_text())
            if msg.type == "frame":
                self.newest_frame = max(self.newest_frame, msg.frame)
                continue
            if msg.seq == seq and (
                msg.type == "pong" or (msg.type == "error" and msg.code.value == "not_joined")
            ):
                return out
            out.append(msg)
        raise AssertionError(f"no reply to the sentinel ping within {limit} messages")

    def check(self, probe: Probe) -> list[Violation]:
        """Send ``probe`` and a sentinel ping; the violations of the protocol seen."""
        self.stats["inputs"] += 1
        self.stats[f"kind:{probe.kind}"] += 1
        self._sentinel += 1
        sentinel = self._sentinel
        try:
            self._send(probe.payload)
            self.conn.send_text(json.dumps({"type": "ping", "t": 0.0, "seq": sentinel}))
            replies = self._replies_until_sentinel(sentinel)
        except Exception as exc:  # the connection died: the worst kind of violation
            self.stats["crashes"] += 1
            self.stats["connection_lost"] += 1
            v = Violation(probe, f"connection lost: {type(exc).__name__}: {exc}")
            self._report(v)
            return [v]
        shown = [m.model_dump_json()[:200] for m in replies]
        errors = [m for m in replies if m.type == "error"]
        problems: list[str] = []
        for e in errors:
            self.stats[f"code:{e.code.value}"] += 1
            if e.code.value not in DOCUMENTED:
                self.stats["crashes"] += 1
                problems.append(f"undocumented / internal error code {e.code.value}")
            if e.fatal:
                problems.append(f"fatal error {e.code.value}")
            if not e.message:
                problems.append("error without a message")
        if errors:
            codes = {e.code.value for e in errors}
            if len(errors) > 1:
                problems.append(f"{len(errors)} errors for one message")
            if not codes <= probe.allowed:
                problems.append(f"error {sorted(codes)} where {sorted(probe.allowed)} allowed")
            if errors[0].seq != probe.seq:
                problems.append(f"error names seq {errors[0].seq}, message had {probe.seq}")
        else:
            if ACCEPTED not in probe.allowed:
                problems.append(f"silently dropped; expected {sorted(probe.allowed)}")
            elif probe.message_type is not None:
                problems += self._check_accepted(probe, replies)
            self.stats["accepted"] += 1
        violations = [Violation(probe, p, shown) for p in problems]
        for v in violations:
            self._report(v)
        return violations

    def _check_accepted(self, probe: Probe, replies: list[Any]) -> list[str]:
        body = json.loads(probe.payload)
        seq = body.get("seq")
        want = "pong" if probe.message_type == "ping" else "ack"
        if probe.message_type == "ping" or seq is not None:
            got = [m for m in replies if m.type == want and m.seq == seq]
            if len(got) != 1:
                return [f"valid {probe.message_type} got {len(got)} {want} with seq {seq}"]
            if want == "ack" and probe.message_type == "action" and got[0].frame != body["frame"]:
                return [f"ack names frame {got[0].frame}, action answered {body['frame']}"]
        return []

    def valid_action(self, seq: int) -> list[Violation]:
        """A valid action answering the newest frame seen must be acked (between probes)."""
        mid = [(d.low + d.high) / 2 for d in self.target.actuation]
        body = Action(frame=self.newest_frame, action=mid, seq=seq).model_dump(mode="json")
        probe = Probe(json.dumps(body), "valid_action", frozenset({ACCEPTED}), seq, "action")
        return self.check(probe)

    def _report(self, v: Violation) -> None:
        self.stats["violations"] += 1
        if self.on_violation is not None:
            self.on_violation(v)


# -- a whole run against an app ----------------------------------------------------------
def stored_sample_problems(
    engine: Any, session_public_id: str, actuation: Sequence[DimInfo]
) -> list[str]:
    """What is wrong with a session's logged ticks: non-finite numbers anywhere, or a
    demonstrator action outside the actuation bounds (nothing refused may reach the log)."""
    import numpy as np
    from sqlalchemy import select
    from sqlalchemy.orm import Session

    from backend.storage.models import PlaySession, SampleRecord

    low = np.array([d.low for d in actuation]) - 1e-9
    high = np.array([d.high for d in actuation]) + 1e-9
    problems: list[str] = []
    with Session(engine) as db:
        sid = db.scalar(select(PlaySession.id).where(PlaySession.public_id == session_public_id))
        rows = db.scalars(select(SampleRecord).where(SampleRecord.session_id == sid)).all()
        for r in rows:
            vectors = {
                "perception": r.perception,
                "learner_action": r.learner_action,
                "applied_action": r.applied_action,
                "demonstrator_action": r.demonstrator_action,
            }
            for name, v in vectors.items():
                if v is not None and not np.all(np.isfinite(np.asarray(v, dtype=float))):
                    problems.append(f"tick {r.tick}: non-finite {name}")
            scalars = (r.confidence, r.learner_confidence, r.nominal_time, r.wall_time)
            if not all(math.isfinite(x) for x in scalars):
                problems.append(f"tick {r.tick}: non-finite confidence or time")
            d = r.demonstrator_action
            if d is not None and (np.any(d < low) or np.any(d > high)):
                problems.append(f"tick {r.tick}: demonstrator action out of bounds {list(d)}")
    if not rows:
        problems.append("no tick logged")
    return problems[:20]


class _ErrorLog(logging.Handler):
    """Collects ERROR records (a handler that failed logs one) while a run lasts."""

    def __init__(self) -> None:
        super().__init__(logging.ERROR)
        self.records: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(f"{record.name}: {record.getMessage()}"[:300])


def _join(ws: Any, token: str) -> Any:
    ws.send_text(json.dumps({"type": "hello", "version": PROTOCOL_VERSION, "token": token}))
    for _ in range(50):
        msg = parse_server_message(ws.receive_text())
        if msg.type == "welcome":
            return msg
    raise AssertionError("no welcome")


def _target(welcome: Any, token: str, joined: bool = True) -> Target:
    from backend.sim.task import n_locations

    platform = welcome.session.platform
    n_starts = n_locations() if platform == "aibo" else 0
    return Target(platform, tuple(welcome.spaces.actuation), n_starts, token, joined)


def fuzz_app(
    client: Any,
    *,
    platform: str = "virtual",
    task: str | None = None,
    examples: int = 100,
    before_hello_examples: int = 20,
    join_examples: int = 20,
    seed: int | None = None,
    fail_fast: bool = True,
    log: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Fuzz one session of a started app (``TestClient``) and check the session afterwards.

    ``examples`` hypothesis examples of 1–3 probes each go to a joined connection, each
    followed by a valid action that must be acked; ``before_hello_examples`` examples of
    up to 9 probes go to fresh connections before their hello, which must then join. A
    second ("bystander") session is joined the whole time. Afterwards both sessions must
    be running with their tick advanced and no error, the bystander must answer a ping,
    and their logged ticks must hold only finite, in-bounds values.

    ``seed`` None runs hypothesis derandomised (the same inputs every run); with
    ``fail_fast`` the first violation raises (and hypothesis shrinks it), otherwise they
    are counted. Returns ``inputs``, ``crashes`` (lost connections, ``internal`` errors,
    server errors logged), ``violations``, ``accepted``, per-kind and per-code counts, the
    checks after the run and the first violations.
    """
    from contextlib import ExitStack

    from hypothesis import HealthCheck, given, settings
    from hypothesis import seed as hypothesis_seed

    r = client.post("/api/auth/guest")
    token = r.json()["access_token"]
    headers = {"Authorization": f"Bearer {token}"}
    spec: dict[str, Any] = {"platform": platform, "learner_kind": "sogp", "seed": 1}
    if task is not None:
        spec["task"] = task
    sid = client.post("/api/sessions", json=spec, headers=headers).json()["id"]
    other = client.post("/api/sessions", json={"platform": "virtual", "seed": 2}, headers=headers)
    other_id = other.json()["id"]
    first: list[str] = []
    stats: Counter[str] = Counter()

    def note(v: Violation) -> None:
        if len(first) < 10:
            first.append(str(v))
            if log is not None:
                log(str(v))

    handler = _ErrorLog()
    logging.getLogger().addHandler(handler)
    stack = ExitStack()
    try:
        bystander = stack.enter_context(client.websocket_connect(f"/ws/sessions/{other_id}"))
        other_welcome = _join(bystander, token)
        state = {"ws": None, "fuzzer": None, "seq": 0}

        def connect() -> WsFuzzer:
            ws = stack.enter_context(client.websocket_connect(f"/ws/sessions/{sid}"))
            welcome = _join(ws, token)
            fz = WsFuzzer(ws, _target(welcome, token), stats=stats, on_violation=note)
            fz.newest_frame = welcome.frame
            state["fuzzer"] = fz
            return fz

        fuzzer = connect()
        tick0 = client.get(f"/api/sessions/{sid}", headers=headers).json()["live"]["tick"]
        other_tick0 = client.get(f"/api/sessions/{other_id}", headers=headers).json()["live"][
            "tick"
        ]

        common = {
            "database": None,
            "deadline": None,
            "suppress_health_check": list(HealthCheck),
            "derandomize": seed is None,
            "print_blob": False,
        }

        @settings(max_examples=examples, **common)
        @given(st.data())
        def joined(data: st.DataObject) -> None:
            fz: WsFuzzer = state["fuzzer"]
            batch = data.draw(st.lists(probes(fz.target), min_size=1, max_size=3), label="probes")
            violations: list[Violation] = []
            for p in batch:
                violations += fz.check(p)
            state["seq"] += 1
            violations += fz.valid_action(SENTINEL_SEQ0 // 2 + state["seq"])
            if any("connection lost" in v.reason for v in violations):
                connect()  # go on with a fresh connection (the session must still be there)
            if fail_fast and violations:
                raise AssertionError("\n".join(str(v) for v in violations))

        @settings(max_examples=before_hello_examples, **common)
        @given(st.data())
        def before_hello(data: st.DataObject) -> None:
            with client.websocket_connect(f"/ws/sessions/{sid}") as ws:
                target = _target(other_welcome, token, joined=False)
                if platform != "virtual":
                    target = Target(
                        platform, fuzzer.target.actuation, fuzzer.target.n_starts, token, False
                    )
                fz = WsFuzzer(ws, target, stats=stats, on_violation=note)
                batch = data.draw(st.lists(probes(target), min_size=1, max_size=9), label="probes")
                violations: list[Violation] = []
                for p in batch:
                    violations += fz.check(p)
                if not any("connection lost" in v.reason for v in violations):
                    try:
                        _join(ws, token)  # still let in after the refusals
                    except Exception as exc:
                        stats["crashes"] += 1
                        v = Violation(batch[-1], f"not let in after refused messages: {exc!r}")
                        stats["violations"] += 1
                        note(v)
                        violations.append(v)
                if fail_fast and violations:
                    raise AssertionError("\n".join(str(v) for v in violations))

        @settings(max_examples=join_examples, **common)
        @given(join_probes(token))
        def bad_joins(jp: JoinProbe) -> None:
            stats["inputs"] += 1
            stats["kind:join"] += 1
            problem = _check_join(client, sid if jp.path_id is None else jp.path_id, jp, stats)
            if problem is not None:
                stats["violations"] += 1
                where = f"path id {jp.path_id!r}, query {jp.query_token!r}, origin {jp.origin!r}"
                v = Violation(Probe(jp.hello, "join", REFUSALS), f"{problem} ({where})")
                note(v)
                if fail_fast:
                    raise AssertionError(str(v))

        for run in (joined, before_hello, bad_joins):
            if seed is not None:
                run = hypothesis_seed(seed)(run)
            run()

        after = _after_checks(client, headers, sid, other_id, tick0, other_tick0, bystander)
        engine = client.app.state.engine
        after["samples"] = stored_sample_problems(engine, sid, fuzzer.target.actuation)
        after["bystander_samples"] = stored_sample_problems(
            engine, other_id, other_welcome.spaces.actuation
        )
    finally:
        stack.close()
        logging.getLogger().removeHandler(handler)
        for s in (sid, other_id):
            client.post(f"/api/sessions/{s}/end", headers=headers)
    stats["crashes"] += len(handler.records)
    problems = [k for k, v in after.items() if v]
    return {
        "platform": platform,
        "inputs": stats["inputs"],
        "crashes": stats["crashes"],
        "violations": stats["violations"],
        "accepted": stats["accepted"],
        # the websocket's 5xx: an internal error, or the connection dropped by an exception
        "errors_5xx": stats["code:internal"] + stats["connection_lost"],
        "codes": {k[5:]: v for k, v in sorted(stats.items()) if k.startswith("code:")},
        "kinds": {k[5:]: v for k, v in sorted(stats.items()) if k.startswith("kind:")},
        "server_errors_logged": handler.records[:10],
        "after": after,
        "after_ok": not problems,
        "first_violations": first,
    }


def _check_join(client: Any, path_id: str, jp: JoinProbe, stats: Counter[str]) -> str | None:
    """None if a bad join was refused as the protocol says: a fatal error with a refusal
    code and close 1008, or (a hello that does not parse) a non-fatal error and the
    connection left open; otherwise what went wrong."""
    from urllib.parse import quote

    url = f"/ws/sessions/{quote(path_id, safe='')}"
    if jp.query_token is not None:
        url += f"?token={quote(jp.query_token, safe='')}"
    try:
        # latin-1 bytes: what a browser's header carries (httpx would encode str as ASCII)
        headers = {} if jp.origin is None else {"origin": jp.origin.encode("latin-1")}
        with client.websocket_connect(url, headers=headers) as ws:
            # A refusal before the hello (a cross-site Origin) may have closed the socket
            # already: a real client then fails to send, but can still read the error.
            with contextlib.suppress(Exception):
                ws.send_text(jp.hello)
            msg = parse_server_message(ws.receive_text())
            if msg.type != "error":
                return f"joined: got {msg.type}"
            stats[f"code:{msg.code.value}"] += 1
            if msg.code.value not in DOCUMENTED:
                stats["crashes"] += 1
                return f"internal error: {msg.model_dump_json()}"
            if msg.fatal != (msg.code.value in REFUSALS):
                return f"error {msg.code.value} with fatal={msg.fatal}"
            if msg.fatal:
                try:
                    ws.receive_text()
                except Exception as exc:
                    code = getattr(exc, "code", None)
                    return None if code == 1008 else f"closed with {code} after refusal"
                return "still open after a fatal error"
            ws.send_text(json.dumps({"type": "ping", "t": 0.0, "seq": 9}))
            reply = parse_server_message(ws.receive_text())
            if reply.type != "error" or reply.code.value != ErrorCode.NOT_JOINED.value:
                return f"after a non-fatal refusal got {reply.model_dump_json()[:200]}"
            return None
    except Exception as exc:  # an exception out of the app, or a close without an error
        stats["crashes"] += 1
        stats["connection_lost"] += 1
        return f"connection lost: {type(exc).__name__}: {exc}"[:400]


def _after_checks(
    client: Any,
    headers: dict[str, str],
    sid: str,
    other_id: str,
    tick0: int,
    other_tick0: int,
    bystander: Any,
) -> dict[str, Any]:
    """Both sessions still running, ticking, without error; the bystander still answers."""
    import time

    problems: dict[str, Any] = {}
    time.sleep(0.2)  # a few ticks, so "advanced" does not depend on how long the run took
    for name, s, t0 in (("session", sid, tick0), ("bystander", other_id, other_tick0)):
        body = client.get(f"/api/sessions/{s}", headers=headers).json()
        live = body.get("live") or {}
        if (
            body.get("state") != "running"
            or live.get("error") is not None
            or live.get("tick", 0) <= t0
        ):
            problems[name] = {
                "state": body.get("state"),
                "error": live.get("error"),
                "tick": live.get("tick"),
            }
        client.get(f"/api/sessions/{s}/lag", headers=headers)  # flushes the writer
    bystander.send_text(json.dumps({"type": "ping", "t": 1.5, "seq": 77}))
    for _ in range(5000):
        msg = parse_server_message(bystander.receive_text())
        if msg.type == "pong" and msg.seq == 77:
            break
        if msg.type == "error":
            problems["bystander_ping"] = msg.model_dump_json()
            break
    return {"sessions": problems}
