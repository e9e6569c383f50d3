"""The crowd trainer as a service: its REST views (current policy, versions, learning
curve), new sessions started from the current crowd policy, the worker process the server
starts (and restarts), and ``python -m backend.crowd`` killed in mid-evaluation and run
again (it resumes the version, nothing is duplicated)."""

from __future__ import annotations

import asyncio
import os
import signal
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest
from crowd_log import add_session, add_user
from db_servers import running_postgres
from service_client import REPO, admin_headers, guest, migrate, open_client
from sqlalchemy import Engine, create_engine, func, select
from sqlalchemy.orm import Session
from test_crowd_trainer import SCOPE, _hcc, _quality
from waits import process_exit, until_sync

from backend.core.db import make_engine
from backend.crowd import versions
from backend.crowd.trainer import CrowdTrainer, TrainerConfig
from backend.crowd.training_set import Mode
from backend.storage.models import CrowdVersion, Evaluation, PlaySession, Policy

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


@pytest.fixture
def url(tmp_path: Path) -> str:
    return migrate(f"sqlite:///{tmp_path / 'crowd.db'}")


@pytest.fixture
def engine(url: str) -> Iterator[Engine]:
    e = create_engine(url)
    yield e
    e.dispose()


def _two_versions(engine: Engine) -> None:
    """v1 from three good demonstrators (promoted), v2 after a burst of random ones
    (pooled: worse, rejected)."""
    trainer = CrowdTrainer(
        engine,
        [SCOPE],
        TrainerConfig(mode=Mode.POOLED, min_new_pairs=200, min_pairs=20),
        evaluator=_quality,
        hcc_evaluator=_hcc,
    )
    for i in range(3):
        add_session(engine, add_user(engine), 400, seed=10 + i)
    trainer.step()
    for i in range(6):
        add_session(engine, add_user(engine), 400, seed=200 + i, random_actions=True)
    trainer.step()


def test_crowd_rest_views_and_sessions_started_from_the_crowd_policy(url: str, engine: Engine):
    _two_versions(engine)
    c = open_client(url)
    try:
        admin = admin_headers(c)
        _, guest_h = guest(c)
        # current policy, versions (newest first), curve (oldest first)
        cur = c.get("/api/crowd/aibo/ugs/current", headers=admin)
        assert cur.status_code == 200, cur.text
        cur = cur.json()
        assert cur["number"] == 1 and cur["status"] == "promoted" and cur["current"]
        assert cur["field_test"]["successes"] == 13 and cur["field_test"]["hcc_rate"] == 12 / 13
        assert cur["field_test"]["learned_over_hcc"] == pytest.approx(13 / 12, abs=1e-4)
        assert cur["participants"] == 3 and len(cur["demonstrators"]) == 3
        vs = c.get("/api/crowd/aibo/ugs/versions", headers=admin).json()
        assert [v["number"] for v in vs] == [2, 1]
        v2 = vs[0]
        assert v2["status"] == "rejected" and not v2["current"]
        assert v2["parent_number"] == 1 and v2["decision"]["reason"].startswith("worse")
        assert v2["window"]["after_sample_id"] == cur["window"]["through_sample_id"]
        assert v2["participants"] == 9 and v2["pairs_new"] > 0
        curve = c.get("/api/crowd/aibo/ugs/curve", headers=admin).json()
        assert curve["current_number"] == 1
        assert [(p["number"], p["current"]) for p in curve["points"]] == [(1, True), (2, False)]
        assert curve["points"][1]["success_rate"] < curve["points"][0]["success_rate"]
        assert curve["points"][1]["pairs_total"] > curve["points"][0]["pairs_total"]
        scopes = {s["scope"]: s for s in c.get("/api/crowd/scopes", headers=admin).json()}
        assert scopes["aibo/ugs"]["versions"] == 2 and scopes["aibo/ugs"]["current"]["number"] == 1
        assert scopes["aibo/goalie"] == {"scope": "aibo/goalie", "versions": 0, "current": None}
        trainer = c.get("/api/crowd/trainer", headers=admin).json()
        assert trainer["enabled"] is False and trainer["worker"] is None  # off in tests
        assert trainer["scopes"] == list(scopes)
        # refusals
        assert c.get("/api/crowd/aibo/goalie/current", headers=admin).status_code == 404
        assert c.get("/api/crowd/aibo/chess/versions", headers=admin).status_code == 404
        assert c.get("/api/crowd/aibo/ugs/versions", headers=guest_h).status_code == 403
        assert c.get("/api/crowd/aibo/ugs/curve").status_code == 401

        # a guest's new session starts from the current crowd policy (version 1)
        r = c.post(
            "/api/sessions",
            json={"platform": "aibo", "task": "ugs", "start_policy": "crowd", "seed": 3},
            headers=guest_h,
        )
        assert r.status_code == 201, r.text
        s = r.json()
        assert s["start_policy_id"] == cur["policy_id"]
        assert s["learner_kind"] == "sogp" and s["learner_params"]["capacity"] == 150
        live = c.get(f"/api/sessions/{s['id']}/learner", headers=guest_h).json()
        assert live["points_seen"] == cur["training_points"]
        with Session(engine) as db:
            row = db.scalar(select(PlaySession).where(PlaySession.public_id == s["id"]))
            assert row is not None and row.start_policy_id == cur["policy_id"]
        c.post(f"/api/sessions/{s['id']}/end", headers=guest_h)
        # no crowd policy yet for the goalie; the option and a policy id together
        r = c.post(
            "/api/sessions",
            json={"platform": "aibo", "task": "goalie", "start_policy": "crowd"},
            headers=guest_h,
        )
        assert r.status_code == 409 and "no crowd policy" in r.json()["detail"]
        r = c.post(
            "/api/sessions",
            json={"task": "ugs", "start_policy": "crowd", "policy_id": cur["policy_id"]},
            headers=guest_h,
        )
        assert r.status_code == 422
        r = c.post(
            "/api/sessions", json={"platform": "virtual", "start_policy": "crowd"}, headers=guest_h
        )
        assert r.status_code == 422
    finally:
        c.__exit__(None, None, None)


FAST_EVAL = {
    "RGAME_CROWD_EVAL_LOCATIONS": "[1]",
    "RGAME_CROWD_EVAL_MAX_TICKS": "30",
}


def _wait(pred, what: str, timeout: float = 120.0) -> None:
    """Until the trainer's process has done something (only it can tell: polled)."""
    until_sync(pred, timeout, what)


def _decided(engine: Engine) -> list[CrowdVersion]:
    with Session(engine) as db:
        return [v for v in versions.list_versions(db, "aibo/ugs") if v.decided_at is not None]


def test_the_server_starts_restarts_and_stops_the_trainer_process(url: str, engine: Engine):
    for i in range(2):
        add_session(engine, add_user(engine), 150, seed=i)
    c = open_client(
        url,
        crowd_trainer=True,
        crowd_scopes=["aibo/ugs"],
        crowd_min_new_pairs=150,
        crowd_min_pairs=20,
        crowd_poll_seconds=0.2,
        crowd_eval_locations=[1],
        crowd_eval_max_ticks=30,
        crowd_learner_params={"capacity": 50},
        crowd_max_points=200,
    )
    try:
        admin = admin_headers(c)
        status = c.get("/api/crowd/trainer", headers=admin).json()
        assert status["enabled"] and status["worker"]["running"]
        pid = status["worker"]["pid"]
        _wait(lambda: len(_decided(engine)) == 1, "version 1 decided")
        (v,) = _decided(engine)
        assert v.status.value == "promoted" and v.trials == 1  # the real field test, 1 trial
        assert v.learner_kind == "sogp" and v.training_points == min(200, v.pairs_total)
        # the worker dies: the server starts another, which goes on from version 1
        os.kill(pid, signal.SIGKILL)
        _wait(
            lambda: c.get("/api/crowd/trainer", headers=admin).json()["worker"]["restarts"],
            "the worker restarted",
        )
        new = c.get("/api/crowd/trainer", headers=admin).json()["worker"]
        assert new["running"] and new["pid"] != pid and new["last_exit"] == -signal.SIGKILL
        add_session(engine, add_user(engine), 250, seed=9)
        _wait(lambda: len(_decided(engine)) == 2, "version 2 decided")
        assert [x.number for x in _decided(engine)] == [1, 2]
        pid = new["pid"]
    finally:
        c.__exit__(None, None, None)
    assert asyncio.run(process_exit(pid, 10))  # the lifespan's shutdown stopped it


def _worker(url: str, *args: str, **env: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "backend.crowd", "--holder", "test-trainer", *args],
        cwd=REPO,
        env={
            **os.environ,
            "DATABASE_URL": url,
            "RGAME_CROWD_SCOPES": '["aibo/ugs"]',
            "RGAME_CROWD_MIN_NEW_PAIRS": "150",
            "RGAME_CROWD_MIN_PAIRS": "20",
            "RGAME_CROWD_LEARNER_PARAMS": '{"capacity": 50}',
            "RGAME_CROWD_MAX_POINTS": "200",
            **env,
        },
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )


def test_killed_in_mid_evaluation_the_trainer_resumes_and_duplicates_nothing(
    url: str, engine: Engine
):
    for i in range(2):
        add_session(engine, add_user(engine), 150, seed=i)
    # a long field test (13 locations, full-length trials that a weak policy fails)
    p = _worker(url, RGAME_CROWD_POLL_SECONDS="0.2")
    try:
        _wait(lambda: any(v.status.value == "evaluating" for v in _all(engine)), "evaluating")
        p.send_signal(signal.SIGKILL)
        p.wait(30)
    finally:
        if p.poll() is None:
            p.kill()
    (v,) = _all(engine)
    assert v.status.value == "evaluating" and v.decided_at is None
    # run again (the same lease name, as the server's restarts use): one pass resumes it
    again = _worker(url, "--once", **FAST_EVAL)
    _, err = again.communicate(timeout=300)
    assert again.returncode == 0, err
    (v,) = _all(engine)
    assert v.status.value == "promoted" and v.trials == 1
    with Session(engine) as db:
        assert db.scalar(select(func.count()).select_from(Policy)) == 1
        (ev,) = db.scalars(select(Evaluation)).all()
        assert ev.id == v.evaluation_id and ev.status.value == "done"


def _all(engine: Engine) -> list[CrowdVersion]:
    with Session(engine) as db:
        return versions.list_versions(db, "aibo/ugs")


def test_the_worker_refuses_a_database_behind_the_migrations(tmp_path: Path):
    url = f"sqlite:///{tmp_path / 'empty.db'}"
    create_engine(url).connect().close()
    p = _worker(url, "--once")
    _, err = p.communicate(timeout=120)
    assert p.returncode == 2 and "make migrate" in err


def test_the_trainer_survives_a_database_restart_in_mid_step():
    # a PostgreSQL server of this test's own, stopped while a version is being evaluated:
    # storing the result fails, the loop goes on, and once the database is back the next
    # step finishes that version (nothing lost, nothing stored twice)
    with running_postgres() as server:
        url = migrate(server.create_database("rgame_crowd_restart"))
        engine = make_engine(url)
        try:
            for i in range(2):
                add_session(engine, add_user(engine), 400, seed=i)
            halted = threading.Event()
            calls = []

            def evaluate(learner, plan, progress):
                calls.append(1)
                if len(calls) == 1:
                    server.halt("fast")
                    halted.set()
                return _quality(learner, plan, progress)

            trainer = CrowdTrainer(
                engine,
                [SCOPE],
                TrainerConfig(min_new_pairs=200, min_pairs=20, poll_seconds=0.1),
                evaluator=evaluate,
                hcc_evaluator=_hcc,
            )
            stop = threading.Event()
            loop = threading.Thread(target=trainer.run, args=(stop,))
            loop.start()
            try:
                assert halted.wait(120)
                server.restart()
                _wait(lambda: len(_decided(engine)) == 1, "version 1 decided after the restart")
            finally:
                stop.set()
                loop.join(60)
            assert not loop.is_alive()
            (v,) = _all(engine)
            assert v.status.value == "promoted" and len(calls) == 2  # evaluated again, once
            with Session(engine) as db:
                assert db.scalar(select(func.count()).select_from(Policy)) == 1
                assert db.scalar(select(func.count()).select_from(Evaluation)) == 1
        finally:
            engine.dispose()


def test_the_current_crowd_policy_is_on_the_leaderboard_as_the_robot(url: str, engine: Engine):
    _two_versions(engine)  # v1 promoted, v2 rejected; their "field test" of the score game
    with Session(engine) as db, db.begin():
        for ev in db.scalars(select(Evaluation)):
            ev.result = {
                "task": "score",
                "trials": [{"location": i, "success": i <= 10, "ticks": 300} for i in range(1, 14)],
            }
    c = open_client(url)
    try:
        _, g = guest(c)
        board = c.get("/api/leaderboard", headers=g).json()
        (robot,) = [e for e in board["entries"] if e["kind"] == "robot"]
        with Session(engine) as db:
            current = versions.current_version(db, "aibo/ugs")
        assert robot["policy_id"] == current.policy_id and robot["name"] == (
            "crowd robot (ugs, version 1)"
        )
        assert robot["goals"] == 10 and robot["attempts"] == 13 and robot["rank"] == 1
    finally:
        c.__exit__(None, None, None)
