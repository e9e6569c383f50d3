"""A 100 MB request body at a real server (uvicorn on loopback) is refused 413 before it is
read, again and again for 2 s, declared (``Content-Length``) and chunked, while a session
ticks on the same server: the session keeps its 30 Hz and its tick lateness stays small,
and the server does not grow (unbounded, one such upload was parsed, +383 MB, and stalled
every session for 0.8 s). The in-process checks of the limit: ``test_request_bodies.py``."""

from __future__ import annotations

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
import waits
from service_client import TEST_SECRET, migrate

from backend.local_server import local_server
from bench.process_tree import descendants, tree_memory

MB = 1 << 20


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

        # a full window of ticks first (the server is another process: asked over REST)
        waits.until_sync(lambda: status()["tick_lateness_ms"]["n"] >= 90, 30, "90 ticks")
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
