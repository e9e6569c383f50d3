"""The websocket's Origin check: same origin and configured origins are let in, a missing
Origin (bots, CLI clients) is let in, another site's page is refused with a fatal
``forbidden`` error and close code 1008 (reason "cross-site origin not allowed") before
the hello is read; bots keep working against a real server."""

from __future__ import annotations

import asyncio
import contextlib
import json
from pathlib import Path

import pytest
import websockets
from fastapi.testclient import TestClient
from pydantic import ValidationError
from service_client import (
    ADMIN,
    TEST_SECRET,
    client,
    guest,
    hello,
    migrate,
    new_session,
    open_client,
    sqlite_url,
)
from starlette.websockets import WebSocketDisconnect

from backend.api.ws import ORIGIN_REFUSED, POLICY_VIOLATION
from backend.bots import BotConfig, rest, run_bots, ws_url
from backend.core.config import Settings
from backend.core.origins import normalize_origin, origin_allowed
from backend.local_server import local_server
from backend.protocol import parse_server_message

__all__ = ["client", "sqlite_url"]  # fixtures


@pytest.mark.parametrize(
    ("origin", "host", "allowed", "ok"),
    [
        (None, "rgame.example", [], True),  # not a browser
        (None, None, [], True),
        ("http://127.0.0.1:8000", "127.0.0.1:8000", [], True),
        ("https://rgame.example", "rgame.example", [], True),  # TLS ended at a proxy
        ("https://rgame.example:443", "rgame.example", [], True),
        ("HTTPS://RGame.Example", "rgame.example", [], True),
        ("http://[::1]:8000", "[::1]:8000", [], True),
        ("http://127.0.0.1:5173", "127.0.0.1:8000", [], False),  # other port, other origin
        ("http://localhost:8080", "localhost", [], True),  # nginx's $host drops the port
        ("http://evil.example:8080", "localhost", [], False),
        ("https://evil.example", "rgame.example", [], False),
        ("https://rgame.example.evil.example", "rgame.example", [], False),
        ("null", "rgame.example", [], False),  # sandboxed frame, file: page
        ("", "rgame.example", [], False),
        ("rgame.example", "rgame.example", [], False),  # no scheme
        ("ftp://rgame.example", "rgame.example", [], False),
        ("https://rgame.example/path", "rgame.example", [], False),
        ("https://user@rgame.example", "rgame.example", [], False),
        ("http://rgame.example:99999", "rgame.example:99999", [], False),
        ("https://app.example", "api.example", ["https://app.example"], True),
        ("http://app.example", "api.example", ["https://app.example"], False),  # scheme
        ("https://app.example:8443", "api.example", ["https://app.example"], False),
        ("https://any.example", "api.example", ["*"], True),
        ("https://evil.example", None, [], False),
    ],
)
def test_origin_rules(origin: str | None, host: str | None, allowed: list[str], ok: bool):
    assert origin_allowed(origin, host, allowed) is ok


def test_allowed_origins_setting_is_validated():
    s = Settings(allowed_origins=["https://app.example", "*"])
    assert normalize_origin(s.allowed_origins[0]) == ("https", "app.example", 443)
    for bad in (["app.example"], ["https://app.example/x"], ["null"]):
        with pytest.raises(ValidationError):
            Settings(allowed_origins=bad)


def _refused(c: TestClient, sid: str, origin: str, token: str) -> None:
    with c.websocket_connect(f"/ws/sessions/{sid}", headers={"origin": origin}) as ws:
        ws.send_text(hello(token))  # never read
        err = parse_server_message(ws.receive_text())
        assert err.type == "error" and err.code.value == "forbidden" and err.fatal
        assert origin in err.message
        with pytest.raises(WebSocketDisconnect) as closed:
            ws.receive_text()
        assert closed.value.code == POLICY_VIOLATION and closed.value.reason == ORIGIN_REFUSED


def _joins(c: TestClient, sid: str, token: str, headers: dict[str, str]) -> None:
    with c.websocket_connect(f"/ws/sessions/{sid}", headers=headers) as ws:
        ws.send_text(hello(token))
        assert parse_server_message(ws.receive_text()).type == "welcome"


def test_cross_site_origin_is_refused_before_the_session_is_touched(client: TestClient):
    tok, h = guest(client)
    sid = new_session(client, h)
    for origin in ("https://evil.example", "null", "http://testserver.evil.example"):
        _refused(client, sid, origin, tok)
    # the hello sent with them was never read: the session was not started
    assert client.get(f"/api/sessions/{sid}", headers=h).json()["state"] == "created"
    # the TestClient's Host is "testserver": its own origin, and no Origin at all, join
    _joins(client, sid, tok, {"origin": "http://testserver"})
    _joins(client, sid, tok, {})


def test_configured_origins_are_let_in(sqlite_url: str):
    c = open_client(sqlite_url, allowed_origins=["https://play.example"])
    try:
        tok, h = guest(c)
        sid = new_session(c, h)
        _joins(c, sid, tok, {"origin": "https://play.example"})
        _refused(c, sid, "https://other.example", tok)
    finally:
        c.__exit__(None, None, None)


def test_real_server_bots_work_and_cross_site_is_closed_with_a_reason(tmp_path: Path):
    """On the wire: bots (no Origin) play; a cross-site upgrade gets close 1008 + reason."""
    url = migrate(f"sqlite:///{tmp_path / 'origin.db'}")
    env = {
        "SECRET_KEY": TEST_SECRET,
        "RGAME_ADMIN_USERNAME": ADMIN[0],
        "RGAME_ADMIN_PASSWORD": ADMIN[1],
        "RGAME_LEARNER_KIND": "sogp",
    }
    with local_server(url, tmp_path / "server.log", env=env, lifetime_s=90) as srv:
        summary = asyncio.run(
            run_bots(BotConfig(url=srv.base, controller="identity", seconds=2), 2)
        )
        assert summary.errors == 0, summary.error_codes
        assert summary.ticks > 0 and summary.actions_acked > 0

        async def cross_site() -> tuple[int, str, dict]:
            login = await rest(f"{srv.base}/api/auth/guest", "POST", {})
            sess = await rest(
                f"{srv.base}/api/sessions",
                "POST",
                {"platform": "virtual", "learner_kind": "sogp"},
                login["access_token"],
            )
            sid = sess["id"]
            async with websockets.connect(
                ws_url(srv.base, f"/ws/sessions/{sid}"), origin="https://evil.example"
            ) as ws:
                # the refusal may already be on its way: a send after the close is fine
                with contextlib.suppress(websockets.ConnectionClosed):
                    await ws.send(hello(login["access_token"]))
                first = json.loads(await ws.recv())
                with pytest.raises(websockets.ConnectionClosed):
                    await ws.recv()
                assert ws.close_code is not None and ws.close_reason is not None
                state = await rest(f"{srv.base}/api/sessions/{sid}", token=login["access_token"])
                return ws.close_code, ws.close_reason, {**first, "state": state["state"]}

        code, reason, first = asyncio.run(cross_site())
        assert (code, reason) == (POLICY_VIOLATION, ORIGIN_REFUSED)
        assert first["code"] == "forbidden" and first["fatal"] and first["state"] == "created"
