"""Property-based fuzzing of the session websocket (``bench/ws_fuzzer.py``) through
TestClient, derandomised: junk and mutated valid messages on a joined connection (each
must get its documented error, or be taken in, and a valid action after it is acked),
junk before the hello (refused, then the hello still joins), joins with bad credentials
(a fatal refusal and close 1008). Afterwards the session and a bystander session are still
running and ticking, and their logged ticks hold only finite, in-bounds values.
``python -m bench.fuzz`` runs the same for longer."""

from __future__ import annotations

import json
from collections.abc import Iterator
from typing import Any

import pytest
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given, settings
from service_client import open_client, sqlite_url

from backend.protocol import DimInfo, Pong, encode
from bench.rest_fuzzer import FUZZ_SETTINGS
from bench.ws_fuzzer import FIELD_KINDS, MODELS, Target, WsFuzzer, fuzz_app, probes

__all__ = ["sqlite_url"]  # fixture


@pytest.fixture(scope="module")
def client(sqlite_url: str) -> Iterator[TestClient]:
    # No rate limit in the way: the fuzzer sends as fast as the server answers.
    c = open_client(sqlite_url, max_messages_per_second=1e6, **FUZZ_SETTINGS)
    yield c
    c.__exit__(None, None, None)


def _assert_clean(report: dict[str, Any]) -> None:
    assert report["crashes"] == 0, report["first_violations"]
    assert report["violations"] == 0, report["first_violations"]
    assert report["server_errors_logged"] == []
    assert report["after_ok"], report["after"]


def test_fuzz_virtual_session(client: TestClient):
    report = fuzz_app(
        client, platform="virtual", examples=120, before_hello_examples=15, join_examples=40
    )
    _assert_clean(report)
    # every kind of refusal the virtual platform has was reached, and valid input taken in
    assert report["accepted"] >= 120
    for code in ("malformed", "unknown_type", "invalid_number", "too_large", "not_joined",
                 "wrong_dimension", "unauthorized"):  # fmt: skip
        assert report["codes"].get(code, 0) > 0, (code, report["codes"])
    # Not "out_of_range": only an out-of-range mutation that picks the action vector (not
    # frame or seq) earns it, and which one is picked depends on the frame ids the server
    # sent, i.e. on timing — in full-suite runs it was reached in none of 120 examples.
    # The directed case in tests/test_ws.py (an action of 7.0 in [-1, 1]) asserts it.


def test_fuzz_aibo_session(client: TestClient):
    report = fuzz_app(
        client, platform="aibo", task="ugs", examples=80, before_hello_examples=5, join_examples=5
    )
    _assert_clean(report)
    # the AIBO-only message was exercised (its start locations are the AIBO's 1..13)
    kinds = report["kinds"]
    assert sum(v for k, v in kinds.items() if k.startswith("episode_start:")) > 0, kinds
    assert report["accepted"] >= 80


def test_the_field_table_matches_the_protocol_models():
    for kind, model in MODELS.items():
        fields = set(model.model_fields) - {"type"}
        assert set(FIELD_KINDS[kind]) == fields, kind
        for name, (_, required) in FIELD_KINDS[kind].items():
            assert model.model_fields[name].is_required() == required, (kind, name)


class _DroppingServer:
    """A fake connection that answers only the fuzzer's sentinel pings: it drops every
    other message silently, which the fuzzer must report for each refusable probe."""

    def __init__(self) -> None:
        self.out: list[str] = []

    def send_text(self, data: str) -> None:
        msg = json.loads(data) if data.startswith("{") else None
        if isinstance(msg, dict) and msg.get("type") == "ping" and msg.get("seq", 0) > 10**12:
            self.out.append(encode(Pong(t=0.0, server_time=0.0, seq=msg["seq"])))

    def send_bytes(self, data: bytes) -> None:
        pass

    def receive_text(self) -> str:
        return self.out.pop(0)


TARGET = Target("virtual", (DimInfo(name="y", low=-1, high=1, kind="continuous"),), 0, "t.k")


@settings(max_examples=60, derandomize=True, database=None, deadline=None,
          suppress_health_check=list(HealthCheck))  # fmt: skip
@given(probes(TARGET))
def test_the_fuzzer_reports_a_server_that_drops_bad_messages(probe):
    fuzzer = WsFuzzer(_DroppingServer(), TARGET)
    violations = fuzzer.check(probe)
    if "accepted" not in probe.allowed:
        assert len(violations) == 1 and violations[0].reason.startswith("silently dropped")
    elif probe.message_type == "ping":  # a valid ping must get its pong
        assert len(violations) == 1 and "got 0 pong" in violations[0].reason


def _at_stack_depth(n: int, fn):
    return fn() if n == 0 else _at_stack_depth(n - 1, fn)


def test_a_deep_message_is_refused_alike_at_any_stack_depth():
    """Found by the fuzzer under uvicorn: a ~900-deep message parsed (and named its seq)
    in process but hit RecursionError deeper inside a server. The nesting limit is
    checked before parsing, so the answer no longer depends on the caller's stack."""
    from backend.api.ws import _seq_of
    from backend.protocol import MAX_NESTING, ProtocolError, parse_client_message

    def answer(raw: str) -> tuple[str, str, int | None]:
        try:
            parse_client_message(raw)
        except ProtocolError as exc:
            return exc.code.value, exc.message, _seq_of(raw)
        return "accepted", "", _seq_of(raw)

    for d in (MAX_NESTING - 1, 900):  # the whole message: d + 1 levels
        raw = f'{{"type": "action", "frame": 0, "action": {"[" * d}{"]" * d}, "seq": 11}}'
        shallow = answer(raw)
        assert shallow == _at_stack_depth(600, lambda raw=raw: answer(raw))
        assert shallow[0] == "malformed"
        assert shallow[2] == (None if d + 1 > MAX_NESTING else 11)
