"""Request bodies are bounded and finite: a body above ``max_body_bytes`` is answered 413
before anything parses it (on its ``Content-Length`` unread, or counted as a chunked body
arrives, holding at most the bound and one chunk; 100 MB at a real server:
``test_request_bodies_server.py``); and ``NaN`` / ``Infinity`` /
``-Infinity`` anywhere in the JSON body of any route is a 422 naming where it was, never a
500 (``backend/api/body_limit.py``, ``backend/api/finite_json.py``)."""

from __future__ import annotations

import asyncio
import json
import re
from typing import Any

from service_client import guest, open_client, settings_for, sqlite_url

from backend.api.finite_json import non_finite_at
from backend.main import create_app

__all__ = ["sqlite_url"]  # fixture

MB = 1 << 20


# -- the limit, in the process: what the app reads --------------------------------------
def _asgi_post(app: Any, path: str, chunks: list[bytes], headers: list[tuple[bytes, bytes]]):
    """POST ``chunks`` straight to the ASGI app; (status, body, bytes it read)."""
    read = 0
    sent: list[dict[str, Any]] = []
    todo = list(chunks)

    async def receive() -> dict[str, Any]:
        nonlocal read
        if not todo:
            return {"type": "http.disconnect"}
        chunk = todo.pop(0)
        read += len(chunk)
        return {"type": "http.request", "body": chunk, "more_body": bool(todo)}

    async def send(message: dict[str, Any]) -> None:
        sent.append(message)

    scope = {
        "type": "http",
        "asgi": {"version": "3.0"},
        "http_version": "1.1",
        "method": "POST",
        "scheme": "http",
        "path": path,
        "raw_path": path.encode(),
        "query_string": b"",
        "root_path": "",
        "headers": [(b"host", b"test"), *headers],
        "client": ("127.0.0.1", 5000),
        "server": ("test", 80),
    }
    asyncio.run(app(scope, receive, send))
    start = next(m for m in sent if m["type"] == "http.response.start")
    body = b"".join(m.get("body", b"") for m in sent if m["type"] == "http.response.body")
    return start["status"], dict(start["headers"]), body, read


def test_a_body_above_the_limit_is_refused_before_it_is_read(sqlite_url: str):
    app = create_app(settings_for(sqlite_url, max_body_bytes=64 * 1024))
    json_type = (b"content-type", b"application/json")
    big = [b"x" * 4096] * 100  # 400 kB in 4 kB chunks
    # declared too large: answered at once, nothing read, the connection closed
    length = (b"content-length", str(100 * MB).encode())
    status, headers, body, read = _asgi_post(app, "/api/auth/login", big, [json_type, length])
    assert status == 413 and read == 0
    assert headers[b"connection"] == b"close"
    assert json.loads(body) == {
        "detail": "request body too large: at most 65536 bytes",
        "max_bytes": 65536,
    }
    # chunked (no length): counted as it arrives, refused one chunk past the bound
    status, _, _, read = _asgi_post(app, "/api/auth/login", big, [json_type])
    assert status == 413 and 64 * 1024 < read <= 64 * 1024 + 4096
    # a lying Content-Length (small, then more arrives) is counted all the same
    small = (b"content-length", b"100")
    status, _, _, read = _asgi_post(app, "/api/auth/login", big, [json_type, small])
    assert status == 413 and read <= 64 * 1024 + 4096


def test_a_body_below_the_limit_reaches_the_route_whole(sqlite_url: str):
    c = open_client(sqlite_url, max_body_bytes=4096)
    try:
        login = b'{"username": "nobody-at-all", "password": "not-the-password"}'
        json_type = {"content-type": "application/json"}
        padded = login + b" " * (4000 - len(login))  # JSON whitespace: 4000 bytes, under it
        assert c.post("/api/auth/login", content=padded, headers=json_type).status_code == 401
        r = c.post("/api/auth/login", content=padded + b" " * 97, headers=json_type)
        assert r.status_code == 413 and r.json()["max_bytes"] == 4096
        _, h = guest(c)  # and the app goes on serving
        assert c.get("/api/users/me", headers=h).status_code == 200
    finally:
        c.__exit__(None, None, None)


# -- non-finite numbers in every JSON route ---------------------------------------------
def _json_body_routes(c: Any) -> list[tuple[str, str]]:
    """(method, path) of every route taking a JSON body, from the app's OpenAPI."""
    out = []
    for path, ops in c.get("/openapi.json").json()["paths"].items():
        for method, op in ops.items():
            if "application/json" in op.get("requestBody", {}).get("content", {}):
                out.append((method.upper(), re.sub(r"\{[^}]+\}", "1", path)))
    return out


def test_nan_and_infinity_in_every_json_route_are_422(sqlite_url: str):
    c = open_client(sqlite_url)
    try:
        routes = _json_body_routes(c)
        assert {
            ("POST", "/api/auth/login"),
            ("POST", "/api/sessions"),
            ("POST", "/api/policies"),
        } <= set(routes)
        assert len(routes) >= 8  # auth, sessions, policies, admin evaluations and watch
        _, h = guest(c)
        for method, path in routes:
            for raw, loc in (
                ('{"a": NaN}', ["body", "a"]),
                ('{"a": {"b": [1, Infinity]}}', ["body", "a", "b", 1]),
                ("-Infinity", ["body"]),
                ('{"a": [2, -1e999]}', ["body", "a", 1]),
                ('{"username": NaN, "password": "x"}', ["body", "username"]),
            ):
                r = c.request(
                    method, path, content=raw, headers={**h, "content-type": "application/json"}
                )
                assert r.status_code == 422, (method, path, raw, r.status_code, r.text)
                [err] = r.json()["detail"]
                assert err["loc"] == loc and "finite" in err["msg"], (path, err)
        # the examples: a 500 or a reset before
        for path, raw in (
            ("/api/auth/login", '{"username": NaN, "password": "x"}'),
            ("/api/sessions", '{"platform": "virtual", "trial_seconds": Infinity}'),
            ("/api/sessions", '{"learner_kind": "sogp", "learner_params": {"w": 1e999}}'),
        ):
            r = c.post(path, content=raw, headers={**h, "content-type": "application/json"})
            assert r.status_code == 422, (path, r.text)
        assert c.get("/api/sessions", headers=h).json() == []  # nothing made
    finally:
        c.__exit__(None, None, None)


def test_the_words_nan_and_infinity_in_strings_are_not_refused(sqlite_url: str):
    c = open_client(sqlite_url)
    try:
        body = {"username": "NaN-Infinity", "password": "Infinity and NaN"}
        assert c.post("/api/auth/login", json=body).status_code == 401  # parsed, checked
        assert non_finite_at(b'{"a": "NaN", "b": [1.5e300, -2]}') is None
        assert non_finite_at(b'{"a": [{"b": -Infinity}]}') == (["a", 0, "b"], "-Infinity")
        assert non_finite_at(b'{"a": 1e308, "b": "1e999"}') is None
        assert non_finite_at(b'{"a": 1E+400}') == (["a"], "1E+400")
        assert non_finite_at(b"[NaN") is None  # not JSON: FastAPI answers that itself
    finally:
        c.__exit__(None, None, None)
