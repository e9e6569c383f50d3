"""A client of a real RGame server shaped like FastAPI's ``TestClient`` (the parts the
fuzzers use: ``get`` / ``post``, ``websocket_connect`` with ``send_text`` / ``send_bytes``
/ ``receive_text``, and ``app.state.engine`` for reading the database back), so the same
fuzz run goes through uvicorn, its websocket implementation and a loopback socket.

Every receive has a timeout: a server that stops answering is a failure, not a hang.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from types import SimpleNamespace
from typing import Any

import httpx
from sqlalchemy import create_engine
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import ClientConnection, connect

RECEIVE_TIMEOUT_S = 30.0


class LiveDisconnectError(Exception):
    """The server closed the websocket (``code`` as in starlette's WebSocketDisconnect)."""

    def __init__(self, code: int | None, reason: str = "") -> None:
        super().__init__(f"closed {code} {reason}")
        self.code = code
        self.reason = reason


class LiveWebSocket:
    def __init__(self, ws: ClientConnection) -> None:
        self._ws = ws

    def send_text(self, data: str) -> None:
        self._guard(lambda: self._ws.send(data))

    def send_bytes(self, data: bytes) -> None:
        self._guard(lambda: self._ws.send(data))

    def receive_text(self) -> str:
        msg = self._guard(lambda: self._ws.recv(timeout=RECEIVE_TIMEOUT_S))
        return msg.decode() if isinstance(msg, bytes) else msg

    def _guard(self, fn: Any) -> Any:
        try:
            return fn()
        except ConnectionClosed as exc:
            rcvd = exc.rcvd
            raise LiveDisconnectError(
                None if rcvd is None else rcvd.code, "" if rcvd is None else rcvd.reason
            ) from None


class LiveClient:
    """HTTP and websocket access to ``base`` (``http://127.0.0.1:PORT``); the database at
    ``database_url`` is what the server writes to."""

    def __init__(self, base: str, database_url: str) -> None:
        self.base = base
        self._http = httpx.Client(base_url=base, timeout=60.0)
        self.app = SimpleNamespace(state=SimpleNamespace(engine=create_engine(database_url)))

    def get(self, path: str, **kwargs: Any) -> httpx.Response:
        return self._http.get(path, **kwargs)

    def post(self, path: str, **kwargs: Any) -> httpx.Response:
        return self._http.post(path, **kwargs)

    @contextmanager
    def websocket_connect(
        self, path: str, headers: dict[str, str | bytes] | None = None
    ) -> Iterator[LiveWebSocket]:
        extra = {
            k: v.decode("latin-1") if isinstance(v, bytes) else v
            for k, v in (headers or {}).items()
        }
        uri = "ws" + self.base.removeprefix("http") + path
        try:
            # max_queue=None: keep reading (and answering the server's keepalive pings)
            # while the caller does not, as a browser tab does.
            ws = connect(
                uri, additional_headers=extra, max_size=None, max_queue=None, open_timeout=30
            )
        except ConnectionClosed as exc:
            code = None if exc.rcvd is None else exc.rcvd.code
            raise LiveDisconnectError(code) from None
        try:
            yield LiveWebSocket(ws)
        finally:
            ws.close()

    def close(self) -> None:
        self._http.close()
        self.app.state.engine.dispose()
