"""GET /api/leaderboard: humans' goals from the standard start locations and policies' field
tests, ranked by goals, then fewest attempts, then least time; on SQLite and PostgreSQL."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest
from fastapi.testclient import TestClient
from service_client import (
    admin_headers,
    guest,
    hello,
    migrate,
    new_session,
    open_client,
    pg_server,
    recv_until,
)
from sqlalchemy import select

from backend.sessions.snapshot import learner_to_bytes
from backend.storage.leaderboard import episode_location
from backend.storage.models import Episode, PlaySession, Policy, User
from research.train_batch import make_learner

__all__ = ["pg_server"]  # fixture


@pytest.fixture(scope="module", params=["sqlite", "postgresql"])
def app_client(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[TestClient]:
    """A started app on a fresh database of each kind (the board counts every row)."""
    if request.param == "sqlite":
        url = f"sqlite:///{tmp_path_factory.mktemp('lb') / 'lb.db'}"
    else:
        url = request.getfixturevalue("pg_server").create_database("rgame_leaderboard")
    c = open_client(migrate(url))
    yield c
    c.__exit__(None, None, None)


def _register(c: TestClient, name: str) -> tuple[int, dict[str, str]]:
    r = c.post("/api/auth/register", json={"username": name, "password": "long-enough-pw"})
    assert r.status_code == 201, r.text
    return r.json()["user"]["id"], {"Authorization": f"Bearer {r.json()['access_token']}"}


def _me(c: TestClient, h: dict[str, str]) -> int:
    return c.get("/api/users/me", headers=h).json()["id"]


def _played(
    c: TestClient,
    user_id: int,
    episodes: list[tuple[Any, bool | None]],
    *,
    task: str = "ugs",
    demonstrator: str = "human",
    ticks: int = 90,
) -> None:
    """A session of ``user_id`` with ended episodes ``(start document, success)``."""
    with c.app.state.sessionmaker() as db, db.begin():  # type: ignore[attr-defined]
        s = PlaySession(
            user_id=user_id,
            platform="aibo",
            task=task,
            demonstrator=demonstrator,
            learner_kind="sogp",
        )
        db.add(s)
        db.flush()
        for n, (start, success) in enumerate(episodes):
            db.add(
                Episode(
                    session_id=s.id,
                    number=n,
                    start_tick=n * ticks,
                    end_tick=None if success is None else (n + 1) * ticks - 1,
                    start=start,
                    success=success,
                )
            )


def _at(location0: int) -> dict[str, Any]:
    """An episode row written before locations were 1-based (0-based "location")."""
    return {"seed": 1, "start": None, "location": location0}


def _loc(location: int | None) -> dict[str, Any]:
    """An episode row as sessions write it: the 1-based "start_location"."""
    return {"seed": 1, "start": None, "start_location": location}


def _board(c: TestClient, h: dict[str, str], **params: Any) -> dict[str, Any]:
    r = c.get("/api/leaderboard", params={"task": "score", **params}, headers=h)
    assert r.status_code == 200, r.text
    return r.json()


def test_ranking_names_and_who_may_see_it(app_client: TestClient) -> None:
    c = app_client
    alice, ha = _register(c, "alice")
    _, hb = guest(c)
    bob = _me(c, hb)
    carol, _ = _register(c, "carol")
    dave, _ = _register(c, "dave")
    # alice: 3 goals in 5 attempts at locations 1, 1, 2, 13, 13 (0-based 0, 0, 1, 12, 12).
    _played(c, alice, [(_at(0), True), (_loc(1), False), (_loc(2), True)])
    _played(c, alice, [(_at(12), True), (_at(12), False)], task="mgs")
    # bob (a guest): 3 goals in 4 attempts; an older row names the location as "start".
    _played(c, bob, [(_at(4), True), (_at(5), True), ({"seed": 2, "start": 6}, True)])
    _played(c, bob, [(_at(4), False)])
    # carol: as many goals and attempts as alice, but slower attempts.
    _played(c, carol, [(_at(2), True), (_at(3), True), (_at(3), True), (_at(3), False)])
    _played(c, carol, [(_at(7), False)], ticks=300)
    # None of these count: not a standard location, still open, a goalie session, an HCC
    # demonstrating, a location out of range.
    _played(c, dave, [({"seed": 3, "start": None, "location": None}, True), (_at(0), None)])
    _played(c, dave, [(_at(0), True)], task="goalie")
    _played(c, dave, [(_at(0), True)], demonstrator="hcc")
    _played(c, dave, [(_at(13), True), ({"seed": 1, "start": True}, True)])
    _played(c, dave, [(_loc(14), True), (_loc(0), True), (_loc(None), True)])

    board = _board(c, hb)
    assert board["task"] == "score" and board["locations"] == 13
    rows = [(e["name"], e["goals"], e["attempts"]) for e in board["entries"]]
    assert rows == [("guest", 3, 4), ("alice", 3, 5), ("carol", 3, 5)]
    assert [e["rank"] for e in board["entries"]] == [1, 2, 3]
    top, second, third = board["entries"]
    assert top["you"] and board["me"] == top  # the viewer sees themself as "you"
    assert not second["you"] and not third["you"]
    assert second["seconds"] == pytest.approx(5 * 3.0) and third["seconds"] > second["seconds"]
    assert second["goals_per_location"][:2] == [1, 1] and second["goals_per_location"][12] == 1
    assert second["attempts_per_location"][0] == 2 and second["locations_scored"] == 3
    assert top["goals_per_location"][4:7] == [1, 1, 1] and top["attempts_per_location"][4] == 2
    assert all(e["kind"] == "human" and e["policy_id"] is None for e in board["entries"])

    # alice sees the same board, with her own row marked; a guest is never named.
    seen = _board(c, ha)
    assert [e["name"] for e in seen["entries"]] == ["guest", "alice", "carol"]
    assert [e["you"] for e in seen["entries"]] == [False, True, False]
    assert seen["me"]["rank"] == 2
    with c.app.state.sessionmaker() as db:  # type: ignore[attr-defined]
        bob_name = db.get(User, bob).username  # type: ignore[union-attr]
    assert bob_name not in str(seen)

    # limit cuts the list, not the viewer's own entry or the total.
    cut = _board(c, ha, limit=1)
    assert len(cut["entries"]) == 1 and cut["total"] == 3 and cut["me"]["name"] == "alice"
    assert _board(c, guest(c)[1])["me"] is None  # a newcomer has no entry yet

    # Logged-in users only; bad parameters are clear 422s.
    assert c.get("/api/leaderboard").status_code == 401
    for bad in ({"task": "goalie"}, {"limit": 0}, {"limit": 201}):
        r = c.get("/api/leaderboard", params=bad, headers=ha)
        assert r.status_code == 422, bad

    # A policy's finished field evaluation on the score task enters the same ranking.
    with c.app.state.sessionmaker() as db, db.begin():  # type: ignore[attr-defined]
        pol = Policy(
            name="alice's secret",
            kind="sogp",
            snapshot=learner_to_bytes(make_learner("ugs", "sogp", 0)),
        )
        db.add(pol)
        db.flush()
        pid = pol.id
    adm = admin_headers(c)
    body = {"policy_id": pid, "task": "score", "locations": [13, 2], "max_ticks": 20}
    job = c.post("/api/admin/evaluations", json=body, headers=adm)
    assert job.status_code == 202, job.text
    done = c.app.state.evaluations.wait(job.json()["id"], 60)  # type: ignore[attr-defined]
    assert done is not None and done["state"] == "done", done
    state = c.get(f"/api/admin/evaluations/{job.json()['id']}", headers=adm).json()["state"]
    assert state == "done"
    board = _board(c, ha)
    (entry,) = [e for e in board["entries"] if e["kind"] == "policy"]
    assert entry["policy_id"] == pid and entry["name"] == f"policy {pid} (sogp)"
    assert entry["attempts"] == 2 and entry["attempts_per_location"][12] == 1
    assert entry["seconds"] == pytest.approx(2 * 20 / 30, abs=0.01) or entry["goals"] > 0
    assert "secret" not in str(board)
    # An untrained policy scores nothing in 20 ticks: it ranks below every human with goals.
    assert entry["rank"] == 4 and board["total"] == 4


def test_played_session_counts_per_start_location(app_client: TestClient) -> None:
    """Through the real websocket protocol: a score session started at location 13 whose
    trials run out, then a requested location 3; the episodes record where they started."""
    c = app_client
    tok, h = guest(c)
    sid = new_session(
        c, h, platform="aibo", task="ugs", demonstrator="human", trial_seconds=1, start=13
    )
    with c.websocket_connect(f"/ws/sessions/{sid}?token={tok}") as ws:
        ws.send_text(hello(tok))
        recv_until(ws, lambda m: m.type == "frame" and m.episode == 1, limit=200)
        ws.send_text('{"type": "episode_start", "start": 3}')
        recv_until(ws, lambda m: m.type == "frame" and m.episode == 2, limit=200)
        ws.send_text('{"type": "episode_end", "success": false}')
        recv_until(ws, lambda m: m.type == "frame" and m.episode == 3, limit=200)
    assert c.post(f"/api/sessions/{sid}/end", headers=h).status_code == 200
    with c.app.state.sessionmaker() as db:  # type: ignore[attr-defined]
        sess = db.scalar(select(PlaySession).where(PlaySession.public_id == sid))
        assert sess is not None
        eps = list(
            db.scalars(
                select(Episode).where(Episode.session_id == sess.id).order_by(Episode.number)
            )
        )
    assert [episode_location(e.start) for e in eps[:3]] == [13, 13, 3]
    me = _board(c, h)["me"]
    assert me is not None and me["name"] == "guest" and me["goals"] == 0
    ended = [e for e in eps if e.success is not None]
    assert me["attempts"] == len(ended) >= 3
    assert me["attempts_per_location"][12] >= 2 and me["attempts_per_location"][2] == 1
