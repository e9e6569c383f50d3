"""Wire protocol v1: every message validates and round-trips; bad input gets the right code."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from backend.protocol import (
    DEFAULT_MAX_MESSAGE_BYTES,
    PROTOCOL_VERSION,
    Ack,
    Action,
    ControlMode,
    DimInfo,
    EpisodeEnd,
    EpisodeStart,
    ErrorCode,
    ErrorMessage,
    Frame,
    Hello,
    Ping,
    Pong,
    ProtocolError,
    SessionInfo,
    Source,
    Spaces,
    Welcome,
    check_action,
    check_frame,
    encode,
    json_schema,
    main,
    parse_client_message,
    parse_server_message,
)
from backend.sim.aibo_spaces import AIBO_ACTUATION, AIBO_PERCEPTION

REPO = Path(__file__).resolve().parents[1]


def code_of(raw: str | bytes, **kw) -> ErrorCode:
    with pytest.raises(ProtocolError) as info:
        parse_client_message(raw, **kw)
    return info.value.code


CLIENT_MESSAGES = [
    Hello(version=PROTOCOL_VERSION, token="t0k3n", session_id="abc", client="bot/1"),
    Hello(version=PROTOCOL_VERSION, token="t"),
    Action(frame=12, action=[0.1] * 10, mode=ControlMode.HOLD, hgc=True, seq=4),
    Action(frame=0, action=None, mode=ControlMode.RELEASE),
    Ping(t=123.5, seq=1),
    EpisodeStart(start=3, seed=7, seq=2),
    EpisodeEnd(success=True, reason="goal"),
]


@pytest.mark.parametrize("msg", CLIENT_MESSAGES, ids=lambda m: m.type)
def test_client_messages_round_trip(msg):
    raw = encode(msg)
    assert json.loads(raw)["type"] == msg.type
    assert parse_client_message(raw) == msg
    assert parse_client_message(raw.encode()) == msg  # bytes frames too


def _welcome() -> Welcome:
    dims = lambda space: [DimInfo(**d) for d in space.describe()]  # noqa: E731
    return Welcome(
        session=SessionInfo(
            session_id="s1",
            platform="aibo",
            task="ugs",
            learner_kind="roger",
            tau=0.1,
            tick_hz=30,
            demonstrator="human",
        ),
        spaces=Spaces(perception=dims(AIBO_PERCEPTION), actuation=dims(AIBO_ACTUATION)),
        frame=0,
    )


SERVER_MESSAGES = [
    _welcome(),
    Frame(
        frame=31,
        t=31 / 30,
        perception=[-2.0] * 24,
        source=Source.DEFAULT,
        confidence=0.1,
        learner_confidence=0.0,
        demonstration_requested=True,
        events=["goal"],
        score=1,
    ),
    Ack(seq=4, tick=32),
    Pong(t=123.5, server_time=1.7e9),
    ErrorMessage(code=ErrorCode.RATE_LIMITED, message="slow down", fatal=False),
]


@pytest.mark.parametrize("msg", SERVER_MESSAGES, ids=lambda m: m.type)
def test_server_messages_round_trip(msg):
    assert parse_server_message(encode(msg)) == msg


def test_wire_vocabulary():
    raw = json.loads(encode(CLIENT_MESSAGES[3]))
    assert raw == {
        "type": "action",
        "frame": 0,
        "action": None,
        "mode": "release",
        "hgc": None,
        "seq": None,
    }
    assert {s.value for s in Source} == {"demonstrator", "learner", "default"}
    assert json.loads(encode(SERVER_MESSAGES[1]))["source"] == "default"
    # the welcome carries the spaces exactly as the platform describes them
    w = json.loads(encode(_welcome()))
    assert w["version"] == 1
    assert w["spaces"]["actuation"] == AIBO_ACTUATION.describe()


@pytest.mark.parametrize(
    "raw",
    [
        "not json",
        "{",
        "[1, 2]",
        '"hello"',
        "{}",
        '{"type": 5}',
        '{"type": "action"}',  # frame missing
        '{"type": "action", "frame": "abc"}',
        '{"type": "action", "frame": -1}',
        '{"type": "action", "frame": 1, "mode": "grab"}',
        '{"type": "action", "frame": 1, "action": []}',
        '{"type": "action", "frame": 1, "action": ["x"]}',
        '{"type": "action", "frame": 1, "action": [' + ",".join(["0"] * 65) + "]}",
        '{"type": "action", "frame": 1, "surprise": true}',
        '{"type": "hello", "version": 1}',  # token missing
        '{"type": "hello", "version": 1, "token": ""}',
        '{"type": "ping"}',
        '{"type": "episode_start", "start": -2}',
        '{"type": "episode_start", "start": 0}',  # locations are 1-based
        "[" * 5000 + "]" * 5000,  # deeper than the JSON decoder's recursion limit
    ],
)
def test_malformed_messages(raw):
    assert code_of(raw) is ErrorCode.MALFORMED


def test_malformed_error_names_the_field():
    with pytest.raises(ProtocolError, match="action: mode"):
        parse_client_message('{"type": "action", "frame": 1, "mode": "grab"}')


@pytest.mark.parametrize("kind", ["welcome", "frame", "shout", "", "ACTION"])
def test_unknown_or_server_only_types_are_refused(kind):
    assert code_of(json.dumps({"type": kind})) is ErrorCode.UNKNOWN_TYPE


@pytest.mark.parametrize(
    "raw",
    [
        '{"type": "action", "frame": 1, "action": [0.1, NaN]}',
        '{"type": "action", "frame": 1, "action": [Infinity]}',
        '{"type": "action", "frame": 1, "action": [-Infinity, 0]}',
        '{"type": "action", "frame": 1, "action": [1e999]}',  # overflows to inf
        '{"type": "ping", "t": NaN}',
    ],
)
def test_non_finite_numbers_are_refused(raw):
    assert code_of(raw) is ErrorCode.INVALID_NUMBER


def test_size_limit():
    base = '{"type": "ping", "t": 1.0, "seq": 1}'
    pad = " " * (DEFAULT_MAX_MESSAGE_BYTES - len(base))
    assert isinstance(parse_client_message(base + pad), Ping)  # exactly at the limit
    assert code_of(base + pad + " ") is ErrorCode.TOO_LARGE
    assert code_of(base, max_bytes=len(base) - 1) is ErrorCode.TOO_LARGE
    # counted in bytes, not characters
    assert code_of('{"type": "episode_end", "reason": "' + "é" * 40 + '"}', max_bytes=60) is (
        ErrorCode.TOO_LARGE
    )


def test_protocol_version_is_checked():
    assert code_of('{"type": "hello", "version": 2, "token": "t"}') is (
        ErrorCode.UNSUPPORTED_VERSION
    )


def test_check_action_against_the_session_space():
    good = list(AIBO_ACTUATION.low + 0.25 * (AIBO_ACTUATION.high - AIBO_ACTUATION.low))
    a = check_action(Action(frame=1, action=good), AIBO_ACTUATION)
    np.testing.assert_allclose(a, good)
    assert check_action(Action(frame=1, action=None), AIBO_ACTUATION) is None
    with pytest.raises(ProtocolError) as info:
        check_action(Action(frame=1, action=good[:9]), AIBO_ACTUATION)
    assert info.value.code is ErrorCode.WRONG_DIMENSION and "9" in info.value.message
    high = list(good)
    high[2] = 99.0
    with pytest.raises(ProtocolError) as info:
        check_action(Action(frame=1, action=high), AIBO_ACTUATION)
    assert info.value.code is ErrorCode.OUT_OF_RANGE and "walk_turn" in info.value.message
    # the error becomes an error message carrying the same code
    err = info.value.to_message(seq=3)
    assert json.loads(encode(err))["code"] == "out_of_range" and err.seq == 3


def test_check_frame():
    assert check_frame(5, newest_sent=5) == 5
    with pytest.raises(ProtocolError) as info:
        check_frame(6, newest_sent=5)
    assert info.value.code is ErrorCode.BAD_FRAME


def test_schema_command_and_doc_are_current(capsys):
    main(["--schema"])
    printed = json.loads(capsys.readouterr().out)
    assert printed == json_schema()
    client_types = set(printed["client_to_server"]["discriminator"]["mapping"])
    server_types = set(printed["server_to_client"]["discriminator"]["mapping"])
    assert client_types == {"hello", "action", "ping", "episode_start", "episode_end"}
    assert server_types == {"welcome", "frame", "ack", "pong", "error"}
    assert printed["error_codes"] == [c.value for c in ErrorCode]
    # docs/protocol.md embeds the generated schema verbatim: regenerate it when this fails
    doc = (REPO / "docs" / "protocol.md").read_text()
    assert json.dumps(json_schema(), indent=2) in doc
    for code in ErrorCode:
        assert f"`{code.value}`" in doc
