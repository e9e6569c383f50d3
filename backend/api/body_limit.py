"""A bound on request bodies, enforced before anything reads them: pure ASGI middleware.

A request whose ``Content-Length`` exceeds the bound is answered 413 at once, unread; a body
without one (chunked) is counted as it arrives and answered 413 as soon as it passes the
bound. Either way at most ``max_bytes`` (plus one network chunk) is ever held, nothing is
parsed, and the 413 says ``Connection: close`` so the server drops the rest instead of
reading it. Below the bound the body reaches the app unchanged, in one piece. Websockets
and bodiless requests pass through untouched.
"""

from __future__ import annotations

import json
from collections.abc import Callable

from starlette.types import ASGIApp, Message, Receive, Scope, Send


class BodyLimit:
    """ASGI middleware: 413 for a request body above ``max_bytes``.

    Parameters
    ----------
    app
        The wrapped application.
    max_bytes
        The bound, or a callable returning it (read per request, so the app's settings,
        made in its lifespan, can supply it).
    """

    def __init__(self, app: ASGIApp, max_bytes: int | Callable[[], int]) -> None:
        self.app = app
        self._max = max_bytes

    @property
    def max_bytes(self) -> int:
        return self._max() if callable(self._max) else self._max

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        limit = self.max_bytes
        length = _content_length(scope)
        if length is not None and length > limit:
            await _too_large(send, limit)
            return
        chunks: list[bytes] = []
        size = 0
        while True:
            message = await receive()
            if message["type"] != "http.request":  # the client went away
                await self.app(scope, _replay([], message), send)
                return
            chunk = message.get("body", b"")
            size += len(chunk)
            if size > limit:
                await _too_large(send, limit)
                return
            chunks.append(chunk)
            if not message.get("more_body", False):
                break
        await self.app(scope, _replay(chunks, None, receive), send)


def _content_length(scope: Scope) -> int | None:
    for name, value in scope.get("headers", ()):
        if name == b"content-length":
            try:
                return int(value)
            except ValueError:
                return None  # malformed: the server refuses it; count the body instead
    return None


def _replay(chunks: list[bytes], last: Message | None, receive: Receive | None = None) -> Receive:
    """A ``receive`` giving the buffered body as one message, then ``last`` (or what the
    real ``receive`` says next: the disconnect)."""
    pending: list[Message] = [
        {"type": "http.request", "body": b"".join(chunks), "more_body": False}
    ]
    if last is not None:
        pending = [last]

    async def replay() -> Message:
        if pending:
            return pending.pop(0)
        if receive is not None:
            return await receive()
        return {"type": "http.disconnect"}

    return replay


async def _too_large(send: Send, limit: int) -> None:
    body = json.dumps(
        {"detail": f"request body too large: at most {limit} bytes", "max_bytes": limit}
    ).encode()
    await send(
        {
            "type": "http.response.start",
            "status": 413,
            "headers": [
                (b"content-type", b"application/json"),
                (b"content-length", str(len(body)).encode()),
                (b"connection", b"close"),
            ],
        }
    )
    await send({"type": "http.response.body", "body": body})
