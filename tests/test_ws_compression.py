"""Websocket compression (``ws_deflate``): the real server, as every launcher starts it,
does not negotiate permessage-deflate unless the setting asks for it (a ~400-byte frame at
30 Hz needs no compression, and compressing each one costs CPU on the tick's path)."""

from __future__ import annotations

import asyncio
from pathlib import Path

import websockets
from service_client import migrate

from backend.bots import rest, ws_url
from backend.core.config import Settings, uvicorn_ws_args
from backend.local_server import local_server


def _extensions(args: tuple[str, ...], tmp: Path) -> str | None:
    """The ``Sec-WebSocket-Extensions`` a server started with ``args`` answers a client
    that offers permessage-deflate (websockets' default) with."""
    url = migrate(f"sqlite:///{tmp / 'ws.db'}")
    with local_server(url, tmp / "server.log", lifetime_s=60, uvicorn_args=args) as srv:

        async def handshake() -> str | None:
            token = (await rest(f"{srv.base}/api/auth/guest", "POST", {}))["access_token"]
            body = {"platform": "virtual"}
            sid = (await rest(f"{srv.base}/api/sessions", "POST", body, token))["id"]
            async with websockets.connect(
                ws_url(srv.base, f"/ws/sessions/{sid}"), compression="deflate"
            ) as ws:
                return ws.response.headers.get("Sec-WebSocket-Extensions")

        return asyncio.run(handshake())


def test_the_server_does_not_compress_frames_by_default(tmp_path: Path):
    assert Settings().ws_deflate is False
    assert uvicorn_ws_args(Settings()) == ["--ws-per-message-deflate", "false"]
    assert _extensions((), tmp_path) is None  # local_server: the settings' args


def test_the_setting_turns_compression_on(tmp_path: Path):
    on = tuple(uvicorn_ws_args(Settings(ws_deflate=True)))
    assert on == ("--ws-per-message-deflate", "true")
    assert "permessage-deflate" in (_extensions(on, tmp_path) or "")
