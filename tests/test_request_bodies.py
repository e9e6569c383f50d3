"""Request bodies are bounded and finite: a body above ``max_body_bytes`` is answered 413
before anything parses it (on its ``Content-Length`` unread, or counted as a chunked body
arrives, holding at most the bound and one chunk), so an anonymous 100 MB upload to a real
server neither grows it nor stalls the sessions ticking on it; and ``NaN`` / ``Infinity`` /
``-Infinity`` anywhere in the JSON body of any route is a 422 naming where it was, never a
500 (``backend/api/body_limit.py``, ``backend/api/finite_json.py``)."""

from __future__ import annotations

import asyncio
import contextlib
import json
import re
import select
import socket
import threading
import time
import urllib.request
from pathlib import Path
from typing import Any

import pytest
from service_client import TEST_SECRET, guest, migrate, open_client, settings_for, sqlite_url

from backend.api.finite_json import non_finite_at
from backend.main import create_app
from bench.local_server import local_server
from bench.process_tree import descendants, tree_memory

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


# -- 100 MB at a real server ------------------------------------------------------------
def _call(base: str, path: str, method: str = "GET", body: Any = None, token: str = "") -> Any:
    req = urllib.request.Request(base + path, method=method)
    if body is not None:
        req.data = json.dumps(body).encode()
        req.add_header("content-type", "application/json")
    if token:
        req.add_header("Authorization", f"Bearer {token}")
    with urllib.request.urlopen(req, timeout=30) as r:
        return json.loads(r.read())


def _upload(port: int, total: int, chunked: bool) -> tuple[int | None, int]:
    """POST ``total`` bytes of a JSON-looking body to /api/auth/login over a raw socket, as
    fast as the server takes them; (the status it answered, bytes sent until it did)."""
    head = "POST /api/auth/login HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n"
    head += "Transfer-Encoding: chunked\r\n\r\n" if chunked else f"Content-Length: {total}\r\n\r\n"
    piece = b'{"username": "' + b"a" * (64 * 1024 - 14)
    data = (b"%x\r\n%s\r\n" % (len(piece), piece)) if chunked else piece
    sent, answer = 0, b""
    with socket.create_connection(("127.0.0.1", port), timeout=5) as s:
        s.sendall(head.encode())
        try:
            while sent < total and not answer:
                s.sendall(data)
                sent += len(piece)
                if select.select([s], [], [], 0)[0]:  # it answers long before the end
                    answer = s.recv(65536)
        except (BrokenPipeError, ConnectionResetError, TimeoutError):
            pass  # the server stopped reading, or closed the connection: as it should
        if not answer:
            with contextlib.suppress(ConnectionResetError, TimeoutError):
                answer = s.recv(65536)
    m = re.match(rb"HTTP/1\.1 (\d{3})", answer)
    return (int(m.group(1)) if m else None), sent


@pytest.mark.timeout(180)
def test_a_100_mb_body_is_refused_without_stalling_the_ticks(tmp_path: Path):
    url = migrate(f"sqlite:///{tmp_path / 'big.db'}")
    env = {
        "SECRET_KEY": TEST_SECRET,
        "RGAME_ADMIN_USERNAME": "admin",
        "RGAME_ADMIN_PASSWORD": "admin-password-1",
        "RGAME_LEARNER_KIND": "sogp",
    }
    with local_server(url, tmp_path / "server.log", env=env, lifetime_s=150) as server:
        base = server.base
        port = int(base.rsplit(":", 1)[1])
        tok = _call(base, "/api/auth/guest", "POST", {})["access_token"]
        sid = _call(base, "/api/sessions", "POST", {"platform": "virtual"}, tok)["id"]
        _call(base, f"/api/sessions/{sid}/resume", "POST", {}, tok)  # ticking, no client

        def status() -> dict[str, Any]:
            return _call(base, f"/api/sessions/{sid}", token=tok)["live"]

        deadline = time.monotonic() + 30
        while status()["tick_lateness_ms"]["n"] < 90:  # a full window of ticks first
            assert time.monotonic() < deadline, status()
            time.sleep(0.2)
        rss_before = tree_memory(descendants(server.pid)).rss
        ticks_before = status()["ticks"]

        # Lateness is a window of the last 90 ticks (3 s): read it while the uploads run.
        worst: list[float] = []
        done = threading.Event()

        def watch() -> None:
            while not done.is_set():
                worst.append(status()["tick_lateness_ms"]["max"])
                done.wait(0.5)

        watcher = threading.Thread(target=watch)
        watcher.start()
        t0 = time.monotonic()
        try:
            # 100 MB bodies, declared and chunked, one after another for 2 s (each is
            # refused in milliseconds: a single one would prove nothing about the ticks)
            results = []
            while time.monotonic() - t0 < 2.0:
                results.append(_upload(port, 100 * MB, chunked=len(results) % 2 == 1))
        finally:
            done.set()
            watcher.join()
        elapsed = time.monotonic() - t0
        after = status()
        worst.append(after["tick_lateness_ms"]["max"])
        rss_after = tree_memory(descendants(server.pid)).rss

    assert len(results) >= 4
    for code, sent in results:
        assert code == 413, results
        assert sent < 50 * MB, results  # refused early, not after taking it all
    assert rss_after - rss_before < 30 * MB, (rss_before, rss_after)  # nothing was held
    # the session kept its 30 Hz while the uploads were refused (unbounded, parsing the
    # 100 MB stalled every session for ~0.8 s); the bound leaves room for a loaded machine
    assert after["ticks"] - ticks_before >= 30 * elapsed * 0.8, (after, elapsed)
    assert max(worst) < 250, worst
    print(
        f"100 MB refused: ticks {after['ticks'] - ticks_before} in {elapsed:.2f} s, "
        f"lateness max {max(worst)} ms, rss +{(rss_after - rss_before) / MB:.1f} MB, "
        f"{len(results)} uploads, at most {max(b for _, b in results) / MB:.1f} MB sent"
    )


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
