"""The shootout challenge over the API (backend/api/routes/shootouts.py): the crowd robots
one may challenge, a shootout started and played over the websocket (the person idle: the
robot's shots and saves decide it), its result stored and shown on the leaderboard (and
not counted as score attempts nor as crowd demonstrations), bounded parameters, and the
403 / 404 / 409 cases; on SQLite and PostgreSQL. Sessions tick on a manual clock run free
(waits.drive), so a shot of seconds takes milliseconds."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import waits
from fastapi.testclient import TestClient
from service_client import (
    admin_headers,
    guest,
    hello,
    is_error,
    migrate,
    open_client,
    pg_server,
    recv_until,
)
from shootout_crowd import Still, crowd_learner, crowd_snapshot
from sqlalchemy import Engine, create_engine, select, update
from sqlalchemy.orm import Session

from backend.crowd.learning import LearnerSpec
from backend.crowd.scope import TaskScope
from backend.loop.policy import LearnedPolicy
from backend.protocol import parse_server_message
from backend.sessions.ticker import ManualTicker
from backend.sim.shootout import ShootoutPlan, play_shootout
from backend.storage.models import (
    CrowdVersion,
    CrowdVersionStatus,
    Episode,
    Participant,
    ParticipantStatus,
    PlaySession,
    Policy,
    Shootout,
    Study,
    StudyCondition,
    StudyState,
)

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")
__all__ = ["pg_server"]  # fixture


def add_crowd_version(engine: Engine, scope: str, task: str, number: int = 1) -> int:
    """A promoted crowd version of ``scope`` whose policy learned ``task``; its policy id."""
    with Session(engine) as db, db.begin():
        p = Policy(kind="sogp", params={}, snapshot=crowd_snapshot(task), points_seen=1000,
                   meta={"crowd_scope": scope})  # fmt: skip
        db.add(p)
        db.flush()
        db.add(
            CrowdVersion(
                scope=scope, number=number, policy_id=p.id, status=CrowdVersionStatus.PROMOTED,
                mode="filtered", threshold=0.5, applied_mode="filtered", learner_kind="sogp",
                after_sample_id=0, through_sample_id=1, pairs_total=1000, pairs_new=1000,
                pairs_held=1000, training_points=1000, participants=1, demonstrators=[],
                success_rate=0.6,
            )
        )  # fmt: skip
        return p.id


@pytest.fixture(params=["sqlite", "postgresql"])
def url(request: pytest.FixtureRequest, tmp_path: Path) -> str:
    if request.param == "sqlite":
        return migrate(f"sqlite:///{tmp_path / 'shootout.db'}")
    return migrate(request.getfixturevalue("pg_server").create_database("rgame_shootout"))


@pytest.fixture
def engine(url: str) -> Iterator[Engine]:
    e = create_engine(url)
    yield e
    e.dispose()


@pytest.fixture
def client(url: str, engine: Engine) -> Iterator[TestClient]:
    add_crowd_version(engine, "aibo/goalie", "goalie")
    add_crowd_version(engine, "aibo/ugs", "ugs", number=2)
    c = open_client(url)
    clock = ManualTicker()
    c.app.state.registry.ticker = clock  # sessions made from here on tick on it
    driver = c.portal.start_task_soon(waits.drive, clock)
    try:
        yield c
    finally:
        driver.cancel()
        c.__exit__(None, None, None)


def _play(c: TestClient, token: str, out: dict[str, Any]) -> list[str]:
    """Join the shootout's session and read until it ends itself; the frames' events."""
    events: list[str] = []
    with c.websocket_connect(out["websocket"]) as ws:
        ws.send_text(hello(token))
        for _ in range(100_000):
            m = parse_server_message(ws.receive_text())
            if m.type == "frame":
                events += m.events
            if is_error("session_ended")(m):
                assert "the shootout is over" in m.message
                return events
    raise AssertionError("the shootout did not end")


def test_a_shootout_against_the_crowd_goalie_is_played_stored_and_ranked(
    client: TestClient, engine: Engine
):
    c = client
    tok, h = guest(c)
    opp = {o["scope"]: o for o in c.get("/api/shootouts/opponents", headers=h).json()}
    assert set(opp) == {"aibo/goalie", "aibo/ugs"}  # mgs has no crowd policy
    assert opp["aibo/goalie"]["robot_role"] == "goalie"
    assert opp["aibo/goalie"]["human_role"] == "scorer"
    assert opp["aibo/ugs"]["human_role"] == "goalie" and opp["aibo/ugs"]["version_number"] == 2
    assert opp["aibo/goalie"]["robot"] == "crowd robot (goalie, version 1)"

    r = c.post("/api/shootouts", json={"scope": "aibo/goalie", "shots": 3, "shot_seconds": 5,
                                       "seed": 9}, headers=h)  # fmt: skip
    assert r.status_code == 201, r.text
    out = r.json()
    assert out["state"] == "playing" and out["played"] == 0 and out["human_role"] == "scorer"
    plan = ShootoutPlan.draw("scorer", 3, 9, 5.0)
    assert out["locations"] == list(plan.locations) and out["shot_seconds"] == 5.0
    events = _play(c, tok, out)
    assert events.count("shot_over") == 3
    # the person never touched the controls: the core's score with a still person
    want = play_shootout(plan, Still(), LearnedPolicy(crowd_learner("goalie")))
    waits.until_sync(
        lambda: c.get(f"/api/shootouts/{out['id']}", headers=h).json()["state"] == "finished",
        what="the result stored",
    )
    got = c.get(f"/api/shootouts/{out['id']}", headers=h).json()
    assert got["played"] == 3 and got["winner"] == want.winner
    assert (got["human_points"], got["robot_points"]) == (want.human_points, want.robot_points)
    assert [(s["location"], s["goal"]) for s in got["shots"]] == [
        (o.location, o.goal) for o in want.outcomes
    ]
    with Session(engine) as db:
        row = db.get(Shootout, out["id"])
        assert row is not None and row.finished_at is not None and len(row.shots) == 3
        sess = db.get(PlaySession, row.session_id)
        assert sess is not None and sess.public_id == out["session_id"]
        assert (sess.task, sess.demonstrator, sess.start_policy_id) == ("ugs", "human", None)
        # the episodes are the shots, judged for the person (a goal is their success)
        eps = db.scalars(select(Episode).where(Episode.session_id == sess.id)
                         .order_by(Episode.number)).all()  # fmt: skip
        assert [e.success for e in eps] == [o.goal for o in want.outcomes]
        assert [e.start["start_location"] for e in eps] == list(plan.locations)
        # not a demonstration for the crowd trainer
        scope = TaskScope("aibo", "ugs", LearnerSpec("sogp"))
        assert sess.id not in set(db.scalars(scope.sessions()))
    assert c.get("/api/shootouts", headers=h).json()[0]["id"] == out["id"]

    board = c.get("/api/leaderboard", headers=h).json()
    assert board["shootouts"][0] == {
        "id": out["id"], "name": "guest", "you": True,
        "robot": "crowd robot (goalie, version 1)", "scope": "aibo/goalie",
        "human_role": "scorer", "human_points": want.human_points,
        "robot_points": want.robot_points, "shots": 3, "winner": want.winner,
        "finished_at": board["shootouts"][0]["finished_at"],
    }  # fmt: skip
    assert board["shootout_totals"][want.winner] == 1
    assert board["me"] is None  # the shots are no score attempts
    # another viewer sees the row, not as theirs
    _, h2 = guest(c)
    assert c.get("/api/leaderboard", headers=h2).json()["shootouts"][0]["you"] is False
    assert c.get(f"/api/shootouts/{out['id']}", headers=h2).status_code == 404


def test_keeping_goal_against_the_crowd_scorer(client: TestClient):
    tok, h = guest(client)
    r = client.post("/api/shootouts", json={"scope": "aibo/ugs", "shots": 3, "shot_seconds": 20,
                                            "seed": 3}, headers=h)  # fmt: skip
    assert r.status_code == 201, r.text
    out = r.json()
    assert (out["human_role"], out["robot_role"]) == ("goalie", "scorer")
    _play(client, tok, out)
    plan = ShootoutPlan.draw("goalie", 3, 3, 20.0)
    want = play_shootout(plan, Still(), LearnedPolicy(crowd_learner("ugs")))
    assert want.goals == 1  # the crowd scorer scores once past the idle keeper (core)
    waits.until_sync(
        lambda: client.get(f"/api/shootouts/{out['id']}", headers=h).json()["state"] == "finished",
        what="the result stored",
    )
    got = client.get(f"/api/shootouts/{out['id']}", headers=h).json()
    # the person's points are saves, the robot's goals: shot for shot the core's
    assert got["human_points"] == want.saves == 2 and got["robot_points"] == want.goals
    assert got["winner"] == "human"
    assert [(x["location"], x["goal"], x["seconds"]) for x in got["shots"]] == [
        (o.location, o.goal, round(o.ticks / 30, 2)) for o in want.outcomes
    ]


def test_bounds_and_refusals(client: TestClient, engine: Engine):
    c = client
    _, h = guest(c)
    for body in (
        {"scope": "aibo/goalie", "shots": 0},
        {"scope": "aibo/goalie", "shots": 14},
        {"scope": "aibo/goalie", "shot_seconds": 4},
        {"scope": "aibo/goalie", "shot_seconds": 61},
        {"scope": "aibo/chess"},
        {"scope": "study/x"},
        {"scope": "aibo/goalie", "seed": -1},
        {"scope": "aibo/goalie", "robot": "mine"},
    ):
        assert c.post("/api/shootouts", json=body, headers=h).status_code == 422, body
    assert c.post("/api/shootouts", json={"scope": "aibo/goalie"}).status_code == 401
    r = c.post("/api/shootouts", json={"scope": "aibo/mgs"}, headers=h)
    assert r.status_code == 409 and "no crowd policy" in r.json()["detail"]
    assert c.post("/api/shootouts", json={"scope": "study/999"}, headers=h).status_code == 404
    assert c.get("/api/shootouts/999", headers=h).status_code == 404

    # a study's robot: its participants once they have finished, its researcher, admins
    with Session(engine) as db, db.begin():
        s = Study(slug="keepers", title="t", platform="aibo", task="goalie",
                  state=StudyState.OPEN)  # fmt: skip
        s.conditions = [StudyCondition(name="arm", learner_kind="sogp")]
        db.add(s)
        db.flush()
        study_id = s.id
    add_crowd_version(engine, f"study/{study_id}", "goalie")
    entry = c.post("/api/participate/keepers", json={})
    assert entry.status_code == 200, entry.text
    ph = {"Authorization": f"Bearer {entry.json()['token']}"}
    scope = {"scope": f"study/{study_id}", "shots": 1, "shot_seconds": 5}
    r = c.post("/api/shootouts", json=scope, headers=ph)
    assert r.status_code == 403 and "finish the study" in r.json()["detail"]
    assert c.get("/api/shootouts/opponents", headers=ph).json() == []
    # a participant plays their own study's robot, not the task's
    r = c.post("/api/shootouts", json={"scope": "aibo/goalie"}, headers=ph)
    assert r.status_code == 403
    with Session(engine) as db, db.begin():
        db.execute(update(Participant).values(status=ParticipantStatus.COMPLETED))
    opp = c.get("/api/shootouts/opponents", headers=ph).json()
    assert [o["scope"] for o in opp] == [f"study/{study_id}"]
    assert opp[0]["robot"] == f"crowd robot (study {study_id}, version 1)"
    r = c.post("/api/shootouts", json=scope, headers=ph)
    assert r.status_code == 201, r.text
    assert r.json()["human_role"] == "scorer"
    # anyone else: 403; the admin may
    assert c.post("/api/shootouts", json=scope, headers=h).status_code == 403
    assert c.post("/api/shootouts", json=scope, headers=admin_headers(c)).status_code == 201


def test_a_shootout_left_early_is_stored_as_abandoned(client: TestClient):
    tok, h = guest(client)
    r = client.post("/api/shootouts", json={"scope": "aibo/goalie", "shots": 3, "shot_seconds": 30,
                                            "seed": 2}, headers=h)  # fmt: skip
    assert r.status_code == 201, r.text
    out = r.json()
    # a shot played, then the person ends the session (the clock runs free: the second shot
    # may be decided too before the end arrives, never the third, 1800 ticks later)
    live = client.app.state.registry.get(out["session_id"])
    with client.websocket_connect(out["websocket"]) as ws:
        ws.send_text(hello(tok))
        # the shots follow the plan: a client may not start an episode of its own
        ws.send_text(json.dumps({"type": "episode_start", "start": 2, "seed": 1, "seq": 1}))
        refused = recv_until(ws, is_error("forbidden"), limit=100_000)
        assert not refused.fatal and "shots follow one another" in refused.message
        waits.client_tick_until(client, out["session_id"], lambda s: s.match.score.played == 1)
        mid = client.get(f"/api/shootouts/{out['id']}", headers=h).json()
        assert mid["state"] == "playing" and mid["played"] >= 1  # the live score
        assert client.post(f"/api/sessions/{out['session_id']}/end", headers=h).status_code == 200
    assert live is not None and live.end_reason == "ended"
    waits.until_sync(
        lambda: client.get(f"/api/shootouts/{out['id']}", headers=h).json()["state"] == "abandoned",
        what="the abandoned shootout stored",
    )
    got = client.get(f"/api/shootouts/{out['id']}", headers=h).json()
    played = live.match.score.played
    assert 1 <= played < 3 and got["played"] == len(got["shots"]) == played
    assert got["winner"] is None
    # not on the leaderboard: only finished shootouts are
    assert all(
        s["id"] != out["id"] for s in client.get("/api/leaderboard", headers=h).json()["shootouts"]
    )
