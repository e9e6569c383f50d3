"""Admission control: per-account live-session limits (429 ``session_limit``), the
process's capacity per learner kind (503 ``server_full``), both with ``Retry-After`` and a
sentence the page shows, nothing half-created when refused (no row, no worker process),
concurrent creates that cannot both slip in, and the idle end of a session nobody joined
(its worker process exits)."""

from __future__ import annotations

import asyncio
import os
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import pytest
import waits
from fastapi.testclient import TestClient
from service_client import NO_ADMISSION_LIMITS, admin_headers, guest, open_client, sqlite_url
from sqlalchemy import func, select

from backend.api.accounts import create_guest
from backend.core.config import Settings
from backend.core.db import make_engine
from backend.sessions.factory import SessionSpec
from backend.sessions.registry import ServerFullError, SessionLimitError, SessionRegistry
from backend.sessions.ticker import ManualTicker
from backend.storage.models import PlaySession
from backend.storage.writer import SampleWriter

__all__ = ["sqlite_url"]  # fixture

SPEC = {"platform": "virtual", "learner_kind": "sogp", "seed": 1}
# The product's limits (service_client lifts them for the other tests).
DEFAULT_LIMITS = {
    name: Settings.model_fields[name].get_default(call_default_factory=True)
    for name in NO_ADMISSION_LIMITS
}
GUEST_SENTENCE = "You already have a live session; end it or wait for it to finish."


def _rows(c: TestClient, user_id: int | None = None) -> int:
    with c.app.state.sessionmaker() as db:  # type: ignore[attr-defined]
        q = select(func.count()).select_from(PlaySession)
        if user_id is not None:
            q = q.where(PlaySession.user_id == user_id)
        return int(db.scalar(q) or 0)


def _me(c: TestClient, h: dict[str, str]) -> int:
    return c.get("/api/users/me", headers=h).json()["id"]


def _children() -> set[int]:
    """Pids of this process's live children (from /proc; zombies excluded)."""
    me, out = os.getpid(), set()
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == me and fields[0] not in ("Z", "X"):
            out.add(int(stat.parent.name))
    return out


def _exited(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] in "ZX"
    except OSError:
        return True


def test_defaults_are_the_documented_limits():
    s = Settings(_env_file=None)  # type: ignore[call-arg]
    assert (s.sessions_per_guest, s.sessions_per_registered, s.sessions_per_admin) == (1, 3, None)
    assert s.session_capacity == {"sogp": 20, "roger": 8, "lwpr": 4}  # bench.service figures
    assert s.idle_end_seconds == 300
    assert s.max_body_bytes == 1 << 20
    assert DEFAULT_LIMITS == {
        "sessions_per_guest": 1,
        "sessions_per_registered": 3,
        "session_capacity": {"sogp": 20, "roger": 8, "lwpr": 4},
    }


def test_the_environment_sets_and_lifts_the_limits(monkeypatch: pytest.MonkeyPatch):
    monkeypatch.setenv("RGAME_SESSIONS_PER_GUEST", "none")
    monkeypatch.setenv("RGAME_SESSIONS_PER_REGISTERED", "5")
    monkeypatch.setenv("RGAME_SESSION_CAPACITY", '{"sogp": 40}')
    s = Settings(_env_file=None)  # type: ignore[call-arg]
    assert (s.sessions_per_guest, s.sessions_per_registered) == (None, 5)
    assert s.session_capacity == {"sogp": 40}
    monkeypatch.setenv("RGAME_SESSION_CAPACITY", '{"sogp": 0}')
    with pytest.raises(ValueError, match="session_capacity"):
        Settings(_env_file=None)  # type: ignore[call-arg]


def test_one_guest_asking_for_ten_sessions_gets_one(sqlite_url: str):
    c = open_client(sqlite_url, **DEFAULT_LIMITS, idle_end_seconds=120)
    try:
        _, h = guest(c)
        uid = _me(c, h)
        with ThreadPoolExecutor(10) as pool:  # concurrent: the race must yield one session
            answers = list(
                pool.map(lambda _: c.post("/api/sessions", json=SPEC, headers=h), range(10))
            )
        codes = sorted(r.status_code for r in answers)
        assert codes == [201] + [429] * 9, codes
        for r in answers:
            if r.status_code == 429:
                body = r.json()
                assert body["detail"] == GUEST_SENTENCE
                assert body["code"] == "session_limit"
                assert r.headers["Retry-After"] == str(body["retry_after"]) != "0"
                # Truthful from the first refusal on, also while the one session is still
                # being built: it ends idle (never joined) 120 s after it was made, at
                # the next idle check (5 s apart) — never the 30 s default retry.
                assert 100 <= body["retry_after"] <= 125, body
        assert _rows(c, uid) == 1  # nothing half-created
        r = c.post("/api/sessions", json=SPEC, headers=h)
        assert r.status_code == 429 and 100 <= r.json()["retry_after"] <= 125
        assert sum(s.user_id == uid for s in c.app.state.registry.live()) == 1  # type: ignore[attr-defined]
        # ending it frees the place
        sid = next(r.json()["id"] for r in answers if r.status_code == 201)
        assert c.post(f"/api/sessions/{sid}/end", headers=h).status_code == 200
        assert c.post("/api/sessions", json=SPEC, headers=h).status_code == 201
        # another guest is not affected by the first one's sessions
        _, h2 = guest(c)
        assert c.post("/api/sessions", json=SPEC, headers=h2).status_code == 201
    finally:
        c.__exit__(None, None, None)


def test_registered_users_get_three_and_admins_no_limit(sqlite_url: str):
    c = open_client(sqlite_url, **DEFAULT_LIMITS)
    try:
        creds = {"username": "admission-reg", "password": "password-123"}
        r = c.post("/api/auth/register", json=creds)
        assert r.status_code == 201, r.text
        h = {"Authorization": f"Bearer {r.json()['access_token']}"}
        codes = [c.post("/api/sessions", json=SPEC, headers=h).status_code for _ in range(4)]
        assert codes == [201, 201, 201, 429]
        r = c.post("/api/sessions", json=SPEC, headers=h)
        assert r.json()["detail"].startswith("You already have 3 live sessions")
        ah = admin_headers(c)
        assert all(
            c.post("/api/sessions", json=SPEC, headers=ah).status_code == 201 for _ in range(5)
        )
    finally:
        c.__exit__(None, None, None)


def test_server_full_is_503_with_retry_after_and_nothing_half_created(sqlite_url: str):
    c = open_client(
        sqlite_url,
        sessions_per_guest=None,
        session_capacity={"sogp": 2, "roger": 1},
        learner_process_kinds=["roger"],
        admission_retry_seconds=17,
    )
    try:
        _, h = guest(c)
        roger = {**SPEC, "learner_kind": "roger", "learner_params": {"particles": 2}}
        assert c.post("/api/sessions", json=roger, headers=h).status_code == 201  # the whole server
        rows, children = _rows(c), _children()
        for spec in (SPEC, roger):
            r = c.post("/api/sessions", json=spec, headers=h)
            assert r.status_code == 503, r.text
            assert r.headers["Retry-After"] == "17"
            assert r.json() == {
                "detail": "The server is running as many sessions as it can; "
                "please try again in 17 seconds.",
                "code": "server_full",
                "retry_after": 17,
            }
        assert _rows(c) == rows  # no row
        assert _children() <= children  # no learner process left behind
        # a mix shares the machine: half of it is one SOGP session (capacity 2)
        [sid] = [s.public_id for s in c.app.state.registry.live()]  # type: ignore[attr-defined]
        c.post(f"/api/sessions/{sid}/end", headers=h)
        assert [c.post("/api/sessions", json=SPEC, headers=h).status_code for _ in range(3)] == [
            201,
            201,
            503,
        ]
        assert c.post("/api/sessions", json=roger, headers=h).status_code == 503
    finally:
        c.__exit__(None, None, None)


def test_the_refusals_are_in_the_openapi(sqlite_url: str):
    c = open_client(sqlite_url)
    try:
        op = c.get("/openapi.json").json()["paths"]["/api/sessions"]["post"]
        for code in ("429", "503"):
            resp = op["responses"][code]
            assert "Retry-After" in resp["headers"]
            ref = resp["content"]["application/json"]["schema"]["$ref"]
            assert ref.endswith("/AdmissionRefusal")
    finally:
        c.__exit__(None, None, None)


def test_concurrent_creates_at_the_registry_hold_their_place(sqlite_url: str):
    """Creates racing each other (each awaits its build) cannot overshoot either limit."""
    engine = make_engine(sqlite_url)
    writer = SampleWriter(engine)

    async def main() -> tuple[list[object], list[object]]:
        reg = SessionRegistry(
            engine, writer, sessions_per_account={"guest": 2}, capacity={"sogp": 3}
        )
        await reg.start()
        with reg.db() as db:
            me, *them = (create_guest(db).id for _ in range(4))
        spec = SessionSpec(platform="virtual", task=None, learner_kind="sogp")
        mine = await asyncio.gather(
            *(reg.create(spec, me, account="guest") for _ in range(5)), return_exceptions=True
        )
        others = await asyncio.gather(
            *(reg.create(spec, u, account="guest") for u in them), return_exceptions=True
        )
        await reg.shutdown()
        return list(mine), list(others)

    mine, others = asyncio.run(main())
    assert sum(not isinstance(x, Exception) for x in mine) == 2
    assert all(isinstance(x, SessionLimitError) for x in mine if isinstance(x, Exception))
    assert sum(not isinstance(x, Exception) for x in others) == 1  # 3 in all
    assert sum(isinstance(x, ServerFullError) for x in others) == 2
    engine.dispose()


def test_the_session_limit_says_when_the_first_session_could_end_idle(sqlite_url: str):
    """The ``Retry-After`` of a ``session_limit`` refusal, on the registry's own clock: the
    idle end of a session without a client counts down; one being played or still being
    built holds for at least the idle end from now (plus the grace period of a client that
    leaves); the idle check's period is added, as that is when the end happens."""
    engine = make_engine(sqlite_url)
    writer = SampleWriter(engine)
    idle, grace = 300.0, 10.0

    async def main() -> dict[str, int]:
        reg = SessionRegistry(
            engine,
            writer,
            idle_end_seconds=idle,
            grace_seconds=grace,
            flush_poll=0.05,
            idle_check_seconds=5.0,
            sessions_per_account={"guest": 1},
            retry_after_seconds=30,
        )
        reg.ticker = clock = ManualTicker(1000.0)
        await reg.start()
        with reg.db() as db:
            me = create_guest(db).id
        spec = SessionSpec(platform="virtual", task=None, learner_kind="sogp")
        check = 5.0  # idle_check_seconds
        got: dict[str, int] = {}

        def refusal() -> int:
            with pytest.raises(SessionLimitError) as info:
                reg._admit("sogp", me, "guest")
            return info.value.retry_after

        building = asyncio.ensure_future(reg.create(spec, me, account="guest"))
        await asyncio.sleep(0)  # its place is held from the first instant
        got["building"] = refusal()
        live = await building
        clock.advance(100)  # made, never joined: 200 s of its idle time left
        got["never joined"] = refusal()
        client = _Client()
        await live.attach(client)
        got["played"] = refusal()
        driver = asyncio.ensure_future(waits.drive(clock))  # it ticks on to its end
        await reg.end(live.public_id)
        await reg.shutdown()
        driver.cancel()
        assert got == {
            "building": idle + check,
            "never joined": idle - 100 + check,
            "played": grace + idle + check,
        }, got
        return got

    asyncio.run(main())
    engine.dispose()


class _Client:
    """A subscriber that takes frames and notices and does nothing with them."""

    def push_frame(self, text: str) -> None:
        pass

    def session_closed(self, code: object, message: str) -> None:
        pass

    def session_notice(self, code: object, message: str) -> None:
        pass


@pytest.mark.timeout(60)
def test_sessions_without_a_client_end_idle_and_their_workers_exit(sqlite_url: str):
    """Never joined, left by its client (paused by the grace period), or running without a
    client (resumed over REST): each ends after ``idle_end_seconds`` by the registry's own
    periodic check, and a learner worker process exits with its session."""
    engine = make_engine(sqlite_url)
    writer = SampleWriter(engine)
    idle = 0.5

    async def main() -> tuple[list[int], dict[str, float]]:
        reg = SessionRegistry(
            engine,
            writer,
            idle_end_seconds=idle,
            idle_check_seconds=0.1,
            flush_poll=0.05,
            grace_seconds=0.1,
            process_kinds=("roger",),
        )
        await reg.start()
        loop = asyncio.get_running_loop()
        roger = {"learner_kind": "roger", "learner_params": {"particles": 2}}
        made: dict[str, tuple[Any, float]] = {}
        pids: list[int] = []
        for name in ("never joined", "left", "running alone"):
            spec = SessionSpec(platform="virtual", task=None, **roger)  # type: ignore[arg-type]
            t0 = loop.time()  # no idle clock starts before this
            live = await reg.create(spec, None)
            pid = live.loop.learner.pid  # type: ignore[attr-defined]
            assert pid is not None and not _exited(pid)
            pids.append(pid)
            if name == "left":
                client = _Client()
                await live.attach(client)
                live.detach(client)  # paused after the 0.1 s grace period
            elif name == "running alone":
                await live.resume()
            made[name] = (live, t0)
        ended_after: dict[str, float] = {}

        async def ended(name: str, live: Any, t0: float) -> None:
            await live.wait_ended()  # the registry's own idle check ends them
            ended_after[name] = loop.time() - t0

        waiting = (ended(name, live, t0) for name, (live, t0) in made.items())
        await asyncio.wait_for(asyncio.gather(*waiting), 20)
        exits = await asyncio.gather(*(waits.process_exit(p, 20) for p in pids))
        assert exits == [True] * len(pids), "a worker is still running"
        await waits.until(lambda: all(reg.get(lv.public_id) is None for lv, _ in made.values()))
        await reg.shutdown()
        return pids, ended_after

    pids, ended_after = asyncio.run(main())
    assert all(_exited(p) for p in pids)
    # not before the idle time (plus the grace period for the one that was left)
    assert ended_after["never joined"] >= idle and ended_after["running alone"] >= idle
    assert ended_after["left"] >= idle + 0.1, ended_after
    engine.dispose()
