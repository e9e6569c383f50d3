"""A study's crowd policy: the study scope learns from its participants' real trials only
(not the practice, not excluded participants — also those excluded after their pairs were
read — and not sessions outside the study, which belong to the task scope), its learner
is the study's crowd condition's, and a participant's trial in that condition starts from
the study's current crowd policy. The researcher sees their study's versions and curve."""

from __future__ import annotations

import secrets
from pathlib import Path

from crowd_log import add_session, add_user, pairs_of
from fastapi.testclient import TestClient
from service_client import admin_headers, guest, migrate, open_client
from sqlalchemy import Engine, create_engine, select
from sqlalchemy.orm import Session
from test_crowd_trainer import _hcc, _quality

from backend.crowd import versions
from backend.crowd.learning import task_learner
from backend.crowd.scope import StudyScope, TaskScope, study_scopes
from backend.crowd.trainer import CrowdTrainer, TrainerConfig
from backend.crowd.training_set import Mode
from backend.storage.models import (
    Participant,
    ParticipantStatus,
    ParticipantTrial,
    PlaySession,
    Study,
    StudyCondition,
)

LEARNER = {"w": 0.2, "capacity": 120}


def _researcher(c: TestClient) -> dict[str, str]:
    name = f"res-{secrets.token_hex(4)}"
    r = c.post("/api/auth/register", json={"username": name, "password": "pass-word-123"})
    uid = r.json()["user"]["id"]
    c.put(f"/api/studies/researchers/{uid}", json={"researcher": True}, headers=admin_headers(c))
    r = c.post("/api/auth/login", json={"username": name, "password": "pass-word-123"})
    return {"Authorization": f"Bearer {r.json()['access_token']}"}


def _study(c: TestClient, h: dict[str, str]) -> dict:
    body = {
        "slug": f"crowd-{secrets.token_hex(3)}",
        "title": "Teach the dog together",
        "platform": "aibo",
        "task": "ugs",
        "trials_per_participant": 2,
        "trial_seconds": 30,
        "extra_trials": 0,
        "practice": False,
        "consent_md": "I agree.",
        "instructions_md": "Score.",
        "completion_codes": {"completed": "DONE"},
        "conditions": [
            {"name": "fresh", "learner_kind": "sogp", "learner_params": {"w": 0.3}},
            {
                "name": "crowd",
                "learner_kind": "sogp",
                "learner_params": LEARNER,
                "start_policy": "crowd",
            },
        ],
        "target_per_condition": 100,
    }
    r = c.post("/api/studies", json=body, headers=h)
    assert r.status_code == 201, r.text
    s = r.json()
    r = c.post(f"/api/studies/{s['id']}/state", json={"state": "open"}, headers=h)
    assert r.status_code == 200, r.text
    return r.json()


def _participant(engine: Engine, study_id: int, *, practice_random: bool = True, seed: int) -> int:
    """A participant with a random-answer practice trial and two good real trials."""
    uid = add_user(engine)
    with Session(engine) as db, db.begin():
        cond = db.scalar(  # "fresh": assignment then sends newcomers to "crowd"
            select(StudyCondition).where(
                StudyCondition.study_id == study_id, StudyCondition.name == "fresh"
            )
        )
        p = Participant(study_id=study_id, condition_id=cond.id, user_id=uid)
        db.add(p)
        db.flush()
        pid = p.id
    trials = [(0, True, add_session(engine, uid, 200, seed=seed, random_actions=practice_random))]
    trials += [(k, False, add_session(engine, uid, 300, seed=seed + k)) for k in (1, 2)]
    with Session(engine) as db, db.begin():
        for index, practice, sid in trials:
            db.add(ParticipantTrial(participant_id=pid, index=index, practice=practice,
                                    session_id=sid, trial_ticks=900))  # fmt: skip
    return uid


def _used(engine: Engine, scope: str) -> list[dict[int, int]]:
    with Session(engine) as db:
        return [
            {d["user_id"]: d["used"] for d in v.demonstrators}
            for v in versions.list_versions(db, scope)
        ]


def test_a_study_has_its_own_crowd_policy_from_its_participants_real_trials(tmp_path: Path):
    url = migrate(f"sqlite:///{tmp_path / 'crowd.db'}")
    c = open_client(url)
    engine = create_engine(url)
    try:
        h = _researcher(c)
        s = _study(c, h)
        users = [_participant(engine, s["id"], seed=10 * i) for i in range(3)]
        outsider = add_user(engine)  # plays ugs outside the study
        add_session(engine, outsider, 400, seed=99)
        with Session(engine) as db:
            (scope,) = study_scopes(db)
            assert isinstance(scope, StudyScope) and scope.key == f"study/{s['id']}"
            spec = scope.learner(db)  # the crowd condition's learner, as given
            assert (spec.kind, spec.params, spec.max_points) == ("sogp", LEARNER, 3000)
        task = TaskScope("aibo", "ugs", task_learner("ugs", "sogp", {"capacity": 100}, 500))
        trainer = CrowdTrainer(
            engine,
            lambda db: [task, *study_scopes(db)],
            TrainerConfig(mode=Mode.POOLED, min_new_pairs=150, min_pairs=20),
            evaluator=_quality,
            hcc_evaluator=_hcc,
        )
        reports = {r.scope: r for r in trainer.step()}
        assert reports["aibo/ugs"].built == 1 and reports[scope.key].built == 1
        # the study's version: its participants' real trials only (no practice: the
        # random answers would have been pooled in): both real trials' pairs each
        (study_v1,) = _used(engine, scope.key)
        assert set(study_v1) == set(users) and set(study_v1.values()) == {2 * pairs_of(300)}
        # the task scope: the outsider only, none of the study's trials
        assert _used(engine, "aibo/ugs") == [{outsider: pairs_of(400)}]

        # a participant excluded after their pairs were read is dropped from the next one
        with Session(engine) as db, db.begin():
            p = db.scalar(select(Participant).where(Participant.user_id == users[0]))
            p.status = ParticipantStatus.EXCLUDED
        late = _participant(engine, s["id"], seed=70)
        (r,) = [r for r in trainer.step() if r.scope == scope.key]
        assert r.built == 2
        assert set(_used(engine, scope.key)[1]) == {users[1], users[2], late}

        # the researcher sees the study's curve; another researcher and a guest do not
        curve = c.get(f"/api/crowd/study/{s['id']}/curve", headers=h)
        assert curve.status_code == 200, curve.text
        assert [p["number"] for p in curve.json()["points"]] == [1, 2]
        assert c.get(f"/api/crowd/study/{s['id']}/curve", headers=_researcher(c)).status_code == 404
        _, g = guest(c)
        assert c.get(f"/api/crowd/study/{s['id']}/versions", headers=g).status_code == 403
        assert c.get("/api/crowd/aibo/ugs/versions", headers=h).status_code == 403  # admins'
        scopes = {x["scope"] for x in c.get("/api/crowd/scopes", headers=admin_headers(c)).json()}
        assert scope.key in scopes

        # a participant assigned the crowd condition starts from the study's current policy
        with Session(engine) as db:
            current = versions.current_version(db, scope.key)
            assert current is not None
            crowd_policy = current.policy_id
            study = db.get(Study, s["id"])
            crowd_cond = next(x for x in study.conditions if x.name == "crowd")
        for _ in range(4):  # balanced assignment: within four entrants one gets "crowd"
            tok = c.post(f"/api/participate/{s['slug']}", json={"params": {}}).json()["token"]
            ph = {"Authorization": f"Bearer {tok}"}
            c.post(f"/api/participate/{s['slug']}/consent", json={"accept": True}, headers=ph)
            view = c.post(f"/api/participate/{s['slug']}/trials", headers=ph)
            assert view.status_code == 201, view.text
            with Session(engine) as db:
                row = db.scalar(
                    select(PlaySession).where(PlaySession.public_id == view.json()["session_id"])
                )
                me = db.scalar(select(Participant).where(Participant.user_id == row.user_id))
                assert row is not None and me is not None
                if me.condition_id == crowd_cond.id:
                    assert row.start_policy_id == crowd_policy
                    assert row.learner_params["capacity"] == LEARNER["capacity"]
                    break
                assert row.start_policy_id is None  # the fresh condition
        else:
            raise AssertionError("nobody was assigned the crowd condition")
    finally:
        c.__exit__(None, None, None)
        engine.dispose()
