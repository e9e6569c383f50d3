"""Non-finite numbers refused in every JSON request body: pure ASGI middleware.

Python's ``json`` (which FastAPI parses bodies with) accepts ``NaN``, ``Infinity`` and
``-Infinity``, which are not JSON. Let through, they reach pydantic and the app, where a
NaN passes every range check (``NaN <= x`` is false both ways), and an error answer that
echoes one cannot be encoded (a 500). So a JSON body (``application/json``, ``+json``, or
no content type, which FastAPI also parses as JSON) that holds one is answered 422 here,
shaped like FastAPI's validation errors, with ``loc`` naming where it was.

A literal too large for a double (``1e999``, or 400 digits) is read as ``inf`` by the same
parser, so it is refused the same way.

Cheap in the common case: the body is parsed only if its bytes contain ``NaN``,
``Infinity`` or something that might overflow (an exponent of three digits, a run of 309
digits) at all (which a string may, so a parse decides), and a large one is parsed in a
worker thread, off the event loop where every live session ticks. Runs inside
:class:`~backend.api.body_limit.BodyLimit`, so the body is already bounded and in one piece.
"""

from __future__ import annotations

import json
import math
import re
from typing import Any

import anyio.to_thread
from starlette.types import ASGIApp, Message, Receive, Scope, Send

INLINE_PARSE_BYTES = 16 * 1024
"""A suspect body up to this size is parsed on the event loop (well under a millisecond);
a larger one in a worker thread."""
_CONSTANTS = (b"NaN", b"Infinity")
_MAY_OVERFLOW = re.compile(rb"[eE]\+?[0-9]{3}|[0-9]{309}")  # 1e308 is the largest double


class _NonFinite:
    __slots__ = ("text",)

    def __init__(self, text: str) -> None:
        self.text = text


def _float(text: str) -> float | _NonFinite:
    x = float(text)
    return x if math.isfinite(x) else _NonFinite(text if len(text) <= 24 else text[:20] + "...")


def suspect(body: bytes) -> bool:
    """Whether ``body`` may hold a non-finite number (cheap: a byte search, no parse)."""
    return any(c in body for c in _CONSTANTS) or _MAY_OVERFLOW.search(body) is not None


def non_finite_at(body: bytes) -> tuple[list[str | int], str] | None:
    """Where the first ``NaN`` / ``Infinity`` / ``-Infinity`` (or a number that overflows
    to infinity) of a JSON body is (its path and the literal), or None (also for a body that
    is not valid JSON: FastAPI reports that itself)."""
    if not suspect(body):
        return None
    try:
        doc = json.loads(body, parse_constant=_NonFinite, parse_float=_float)
    except (ValueError, RecursionError):
        return None
    return _find(doc, [])


def _find(node: Any, path: list[str | int]) -> tuple[list[str | int], str] | None:
    stack: list[tuple[Any, list[str | int]]] = [(node, path)]
    while stack:  # iterative: a deeply nested body must not exhaust the stack
        node, path = stack.pop()
        if isinstance(node, _NonFinite):
            return path, node.text
        if isinstance(node, dict):
            items = list(node.items())
        elif isinstance(node, list):
            items = list(enumerate(node))
        else:
            continue
        stack.extend((v, [*path, k]) for k, v in reversed(items))
    return None


def _is_json(scope: Scope) -> bool:
    for name, value in scope.get("headers", ()):
        if name == b"content-type":
            media = value.split(b";", 1)[0].strip().lower()
            return media == b"application/json" or media.endswith(b"+json")
    return True  # no content type: FastAPI parses the body as JSON


class FiniteJson:
    """ASGI middleware: 422 for a JSON request body holding NaN or ±Infinity."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or not _is_json(scope):
            await self.app(scope, receive, send)
            return
        first = await receive()
        body = first.get("body", b"") if first["type"] == "http.request" else b""
        # BodyLimit hands the body over in one message; anything else goes through as is.
        found = None
        if not first.get("more_body", False) and suspect(body):
            if len(body) <= INLINE_PARSE_BYTES:
                found = non_finite_at(body)
            else:  # the parse and the walk: ≈ 80 ms for 1 MiB, not on the loop
                found = await anyio.to_thread.run_sync(non_finite_at, body)
        if found is not None:
            path, text = found
            await _refuse(send, path, text)
            return
        given = False

        async def replay() -> Message:
            nonlocal given
            if not given:
                given = True
                return first
            return await receive()

        await self.app(scope, replay, send)


async def _refuse(send: Send, path: list[str | int], text: str) -> None:
    where = ".".join(str(p) for p in path) or "the body"
    detail = [
        {
            "loc": ["body", *path],
            "msg": f"{text} at {where}: JSON numbers must be finite (NaN and Infinity are "
            "not JSON, and a number must fit a double)",
            "type": "finite_number",
        }
    ]
    body = json.dumps({"detail": detail}).encode()
    await send(
        {
            "type": "http.response.start",
            "status": 422,
            "headers": [
                (b"content-type", b"application/json"),
                (b"content-length", str(len(body)).encode()),
            ],
        }
    )
    await send({"type": "http.response.body", "body": body})
