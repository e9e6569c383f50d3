"""Crowd studies over the API: a researcher's study from creation to the CSVs, and a
participant's journey from the link to the completion code (on SQLite and PostgreSQL:
the completion rules read the logged ticks), resume, decline, refusals with a sentence,
hostile entry parameters, blinding (nothing of the condition reaches a participant) and
idle trials. Trials are 1-s virtual-platform sessions played over the websocket."""

from __future__ import annotations

import csv
import io
import json
import re
import secrets
import time
from collections.abc import Iterator
from datetime import UTC, datetime, timedelta
from typing import Any

import pytest
from fastapi.testclient import TestClient
from service_client import (
    admin_headers,
    guest,
    hello,
    is_error,
    is_type,
    migrate,
    open_client,
    pg_server,
    recv_until,
    sqlite_url,
)
from sqlalchemy import create_engine, func, select
from sqlalchemy.orm import Session

from backend.api.routes.participate import REMOTE_END_WAIT_S
from backend.api.study_deps import study_clock
from backend.storage.models import Episode, ParticipantTrial, PlaySession, SampleRecord
from research.hyperparams import training_settings

__all__ = ["pg_server", "sqlite_url"]  # fixtures

XSS = '<img src=x onerror="alert(1)"><script>alert(1)</script>'
# Condition names and a tau nobody else uses: a participant must never see them.
SECRET_NAMES = ("arm-quokka", "arm-wombat")
SECRET_TAU = 0.137


@pytest.fixture(params=["sqlite", "postgresql"])
def db_url(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> str:
    if request.param == "sqlite":
        return migrate(f"sqlite:///{tmp_path_factory.mktemp('studies') / 'rgame.db'}")
    return migrate(request.getfixturevalue("pg_server").create_database())


@pytest.fixture
def client(sqlite_url: str) -> Iterator[TestClient]:
    c = open_client(sqlite_url, study_idle_nudge_seconds=0.2, study_idle_inactive_seconds=0.6)
    yield c
    c.__exit__(None, None, None)


def researcher(c: TestClient) -> dict[str, str]:
    """A registered user made a researcher by the admin; their headers."""
    name = f"res-{secrets.token_hex(4)}"
    r = c.post("/api/auth/register", json={"username": name, "password": "pass-word-123"})
    assert r.status_code == 201, r.text
    uid = r.json()["user"]["id"]
    r = c.put(
        f"/api/studies/researchers/{uid}", json={"researcher": True}, headers=admin_headers(c)
    )
    assert r.status_code == 200 and r.json()["role"] == "researcher", r.text
    r = c.post("/api/auth/login", json={"username": name, "password": "pass-word-123"})
    return {"Authorization": f"Bearer {r.json()['access_token']}"}


def study_body(**kw: Any) -> dict[str, Any]:
    body: dict[str, Any] = {
        "slug": f"s-{secrets.token_hex(4)}",
        "title": "Teach the dog",
        "description": "Play a short game.",
        "platform": "virtual",
        "trials_per_participant": 2,
        "trial_seconds": 1,
        "extra_trials": 0,
        "practice": True,
        "practice_seconds": 1,
        "consent_md": "I agree.",
        "instructions_md": "Move the stick.",
        "questionnaire": {"likert": [{"prompt": "It was fun"}], "free_text": "Anything else?"},
        "completion_codes": {"completed": "DONE42", "declined": "NOPE7"},
        "completion_redirect": "https://app.prolific.com/submissions/complete?cc={code}",
        "conditions": [
            {"name": SECRET_NAMES[0], "tau": SECRET_TAU},
            {"name": SECRET_NAMES[1], "tau": SECRET_TAU, "learner_params": {"w": 0.3}},
        ],
        "min_active_share": 0.5,
        "target_per_condition": 10,
    }
    body.update(kw)
    return body


def new_study(c: TestClient, h: dict[str, str], state: str = "open", **kw: Any) -> dict:
    r = c.post("/api/studies", json=study_body(**kw), headers=h)
    assert r.status_code == 201, r.text
    s = r.json()
    if state != "draft":
        r = c.post(f"/api/studies/{s['id']}/state", json={"state": state}, headers=h)
        assert r.status_code == 200, r.text
        s = r.json()
    return s


class Participant:
    """A participant's page over the API, keeping every JSON it was sent."""

    def __init__(self, c: TestClient, slug: str) -> None:
        self.c, self.slug, self.seen, self.token = c, slug, [], None

    @property
    def h(self) -> dict[str, str]:
        return {} if self.token is None else {"Authorization": f"Bearer {self.token}"}

    def call(self, method: str, path: str, body: Any = None, expect: int | None = 200) -> Any:
        r = self.c.request(method, f"/api/participate/{self.slug}{path}", json=body, headers=self.h)
        self.seen.append(r.text)
        if expect is not None:
            assert r.status_code == expect, (path, r.status_code, r.text)
        return r.json() if r.headers.get("content-type", "").startswith("application/") else r

    def enter(self, params: dict[str, str] | None = None, expect: int = 200) -> dict:
        out = self.call("POST", "", {"params": params or {}, "device": "keyboard"}, expect)
        if expect == 200 and out["token"]:
            self.token = out["token"]
        return out

    def play(self, kind: str = "trials", active: bool = True) -> dict:
        """Start the next trial (or the practice), play it to its time up over the
        websocket (answering every frame in hold mode when ``active``), and end it."""
        view = self.call("POST", f"/{kind}", expect=201)
        assert view["live"] and view["websocket"], view
        with self.c.websocket_connect(view["websocket"]) as ws:
            ws.send_text(hello(self.token))
            welcome = recv_until(ws, is_type("welcome"))
            assert welcome.session.learner_kind == "hidden" and welcome.session.tau is None
            self.seen.append(welcome.model_dump_json())
            while True:
                fr = recv_until(ws, is_type("frame"))
                if active:
                    ws.send_text(json.dumps({"type": "action", "frame": fr.frame, "action": [0.4]}))
                if "time_up" in fr.events:
                    break
        return self.call("POST", f"/trials/{view['index']}/end")

    def blinded(self) -> None:
        """Nothing of the condition was ever sent to this participant."""
        text = "\n".join(self.seen)
        for word in (*SECRET_NAMES, str(SECRET_TAU), '"seed"', "start_loc", "learner_p"):
            assert word not in text, word
        # learner kinds and task codes (the task by its title only)
        assert not re.search(r"\b(sogp|roger|lwpr|ugs|mgs)\b", text, re.I), text
        assert not re.search(r'"tau":\s*[^n\s]', text)  # the welcome's tau is null
        assert not re.search(r'"task":\s*"', text)  # nor its task


@pytest.fixture
def journey_client(db_url: str) -> Iterator[TestClient]:
    c = open_client(db_url)
    yield c
    c.__exit__(None, None, None)


def test_whole_journey_to_the_code_and_no_retake(journey_client: TestClient):
    c = journey_client
    h = researcher(c)
    s = new_study(c, h)
    pid = {"PROLIFIC_PID": XSS, "STUDY_ID": "st1", "SESSION_ID": "se1"}
    p = Participant(c, s["slug"])
    info = p.call("GET", "")
    assert info["accepting"] is True and info["task_title"] is None  # virtual: no task
    # a soccer study's task is shown by its title, never by its code
    soccer = Participant(c, new_study(c, h, platform="aibo", task="mgs")["slug"])
    assert soccer.call("GET", "")["task_title"] == "Multimap goal scorer"
    assert soccer.enter({"PROLIFIC_PID": "soc"})["study"]["task_title"] == "Multimap goal scorer"
    soccer.blinded()
    first = p.enter(pid)
    a = first["assignment"]
    assert not first["resumed"] and a["status"] == "arrived" and a["next_step"] == "consent"
    assert a["study"]["consent_md"] == "I agree." and a["trials_needed"] == 2
    # nothing can be played before consent
    assert p.call("POST", "/practice", expect=409)["reason"] == "conflict"
    a = p.call("POST", "/consent", {"accept": True})["assignment"]
    assert a["status"] == "consented" and a["next_step"] == "practice"
    # the practice first, never learned from and never counted
    assert (
        p.call("POST", "/trials", expect=409)["detail"] == "Please play the practice trial first."
    )
    practice = p.play("practice")
    assert practice["practice"] and practice["counted"] is False
    assert practice["active_share"] == pytest.approx(1.0, abs=0.1)
    me = p.call("GET", "/me")
    assert me["status"] == "practising" and me["next_step"] == "trial"
    t1 = p.play()
    assert t1["index"] == 1 and t1["counted"] is True
    me = p.call("GET", "/me")
    assert me["trial_k"] == 1 and me["trials_counted"] == 1 and me["next_step"] == "trial"
    # the code is withheld while the rules do not hold
    assert p.call("POST", "/complete", expect=409)["detail"] == "1 of 2 trials done."
    assert p.play()["counted"] is True
    assert p.call("GET", "/me")["next_step"] == "questionnaire"
    assert "questionnaire" in p.call("POST", "/complete", expect=409)["detail"]
    bad = p.call("POST", "/questionnaire", {"likert": [9], "free_text": ""}, expect=422)
    assert "between 1 and 5" in json.dumps(bad)
    a = p.call("POST", "/questionnaire", {"likert": [4], "free_text": XSS})
    assert a["next_step"] == "complete" and a["questionnaire_done"]
    done = p.call("POST", "/complete")
    assert done == {
        "code": "DONE42",
        "redirect_url": "https://app.prolific.com/submissions/complete?cc=DONE42",
        "mturk_submit": None,
    }
    assert p.call("POST", "/complete") == done  # asking again: the same code
    me = p.call("GET", "/me")
    assert me["status"] == "completed" and me["next_step"] == "done"
    assert me["completion"]["code"] == "DONE42"
    # no retake: a new page with the same platform id resumes the finished participant
    again = Participant(c, s["slug"])
    back = again.enter(pid)
    assert back["resumed"] and back["assignment"]["next_step"] == "done"
    assert again.call("POST", "/trials", expect=409)["reason"] == "conflict"
    p.blinded()
    again.blinded()
    # the researcher sees one participant, with the platform id as it came (JSON-escaped)
    rows = c.get(f"/api/studies/{s['id']}/participants", headers=h).json()
    assert rows["total"] == 1
    row = rows["items"][0]
    assert row["platform_pid"] == XSS and row["status"] == "completed"
    assert row["trials_played"] == 2 and row["trials_counted"] == 2 and row["active_share"] > 0.9
    assert row["condition"] in SECRET_NAMES and row["completion_code"] == "DONE42"


def test_resume_by_token_one_live_trial_and_hidden_sessions(client: TestClient):
    h = researcher(client)
    s = new_study(client, h, practice=False, trial_seconds=30)
    p = Participant(client, s["slug"])
    p.enter({"workerId": "W1", "assignmentId": "A1", "hitId": "H1", "turkSubmitTo": "https://x"})
    p.call("POST", "/consent", {"accept": True})
    view = p.call("POST", "/trials", expect=201)
    # a second start (a double click, a second tab) is the same live trial
    assert p.call("POST", "/trials", expect=201)["session_id"] == view["session_id"]
    # the participant's sessions are not theirs to inspect through the session routes
    assert client.get(f"/api/sessions/{view['session_id']}", headers=p.h).status_code == 404
    assert client.get("/api/sessions", headers=p.h).json() == []
    # closing the tab and coming back with the stored token resumes the live trial
    back = p.enter({"workerId": "W1", "assignmentId": "A1", "hitId": "H1"})
    assert back["resumed"]
    cur = back["assignment"]["current"]
    assert cur["session_id"] == view["session_id"] and cur["live"]
    assert back["assignment"]["next_step"] == "trial" and back["assignment"]["trial_k"] == 1
    # without the token, the same worker id finds the same participant
    other_tab = Participant(client, s["slug"])
    assert other_tab.enter({"workerId": "W1", "assignmentId": "A1", "hitId": "H1"})["resumed"]
    # and the researcher can end it
    rows = client.get(f"/api/studies/{s['id']}/participants", headers=h).json()["items"]
    assert len(rows) == 1 and rows[0]["session_id"] == view["session_id"]
    assert rows[0]["platform"] == "mturk" and rows[0]["platform_session"] == "A1"
    live = client.get(f"/api/studies/{s['id']}/participants/{rows[0]['id']}/live", headers=h)
    assert live.status_code == 200 and live.json()["session_id"] == view["session_id"]
    assert live.json()["frame"] is not None and live.json()["state"] == "created"
    # the trial's learner, for the study's researcher only (a SOGP in either condition)
    learner = f"/api/studies/{s['id']}/participants/{rows[0]['id']}/learner"
    got = client.get(learner, headers=h)
    assert got.status_code == 200 and got.json()["kind"] == "sogp", got.text
    assert got.json()["live"] is True and got.json()["trial_index"] == 1
    assert "basis_vectors" in got.json()
    assert client.get(learner, headers=researcher(client)).status_code == 404
    assert client.get(learner, headers=p.h).status_code in (401, 403)
    r = client.post(f"/api/studies/{s['id']}/participants/{rows[0]['id']}/end-session", headers=h)
    assert r.status_code == 200 and r.json()["session_id"] is None
    # no live trial now, and the ended one learned nothing (never joined), so kept none
    assert client.get(learner, headers=h).status_code == 409
    ended = p.call("GET", "/trials/1")
    assert ended["ended_at"] is not None and ended["counted"] is False and not ended["live"]
    p.blinded()


def test_a_link_for_someone_else_is_their_entry_not_a_resume(client: TestClient):
    """A shared or lab browser still holding the last person's token: a link with another
    platform id enters that person; the same id, or a link without one, resumes."""
    h = researcher(client)
    s = new_study(client, h)
    first = Participant(client, s["slug"])
    a = first.enter({"PROLIFIC_PID": "first-person"})
    assert not a["resumed"]
    first.call("POST", "/consent", {"accept": False})  # done: the declined page
    # the next person, in the same browser (the first one's token is still sent)
    b = first.enter({"PROLIFIC_PID": "next-person"})
    assert not b["resumed"] and b["assignment"]["next_step"] == "consent", b
    rows = client.get(f"/api/studies/{s['id']}/participants", headers=h).json()["items"]
    assert sorted(r["platform_pid"] for r in rows) == ["first-person", "next-person"]
    # the same person again, and a link without an id, resume the token's participant
    assert first.enter({"PROLIFIC_PID": "next-person"})["resumed"]
    assert first.enter({})["resumed"]


def test_declined_consent(client: TestClient):
    h = researcher(client)
    s = new_study(client, h)
    p = Participant(client, s["slug"])
    p.enter({"PROLIFIC_PID": "decliner"})
    out = p.call("POST", "/consent", {"accept": False})
    assert (
        out["assignment"]["status"] == "declined" and out["assignment"]["next_step"] == "declined"
    )
    assert out["completion"]["code"] == "NOPE7"
    assert out["completion"]["redirect_url"].endswith("cc=NOPE7")
    assert p.call("POST", "/consent", {"accept": True}, expect=409)["reason"] == "conflict"
    assert p.call("POST", "/practice", expect=409)["reason"] == "conflict"
    assert p.call("POST", "/complete", expect=409)["detail"].startswith("You declined")
    # coming back (the same token, or the same platform id) shows the same page and code
    for a in (
        p.call("GET", "/me"),
        Participant(client, s["slug"]).enter({"PROLIFIC_PID": "decliner"})["assignment"],
    ):
        assert a["next_step"] == "declined" and a["detail"].startswith("You declined")
        assert a["completion"]["code"] == "NOPE7"
        assert a["completion"]["redirect_url"].endswith("cc=NOPE7")
    counts = client.get(f"/api/studies/{s['id']}/counts", headers=h).json()
    assert counts["totals"]["declined"] == 1
    assert sum(c["holding"] for c in counts["conditions"]) == 0  # a decline frees the slot


def test_idle_trials_do_not_count_and_the_code_waits(client: TestClient):
    h = researcher(client)
    s = new_study(client, h, practice=False, trials_per_participant=1, extra_trials=1,
                  questionnaire=None)  # fmt: skip
    p = Participant(client, s["slug"])
    p.enter({"PROLIFIC_PID": "idler"})
    p.call("POST", "/consent", {"accept": True})
    idle = p.play(active=False)
    assert idle["counted"] is False and idle["active_share"] == 0.0
    assert p.call("POST", "/complete", expect=409)["detail"] == "0 of 1 trials done."
    me = p.call("GET", "/me")
    assert me["trials_left"] == 1 and me["next_step"] == "trial"
    assert p.play()["counted"] is True
    assert p.call("POST", "/complete")["code"] == "DONE42"
    row = client.get(f"/api/studies/{s['id']}/participants", headers=h).json()["items"][0]
    assert "trial_not_counted" in row["flags"]


def test_no_trials_left_no_code(client: TestClient):
    h = researcher(client)
    s = new_study(client, h, practice=False, trials_per_participant=1, questionnaire=None)
    p = Participant(client, s["slug"])
    p.enter()
    p.call("POST", "/consent", {"accept": True})
    p.play(active=False)
    refused = p.call("POST", "/complete", expect=409)
    assert "no completion code can be given" in refused["detail"]
    assert p.call("POST", "/trials", expect=409)["reason"] == "conflict"
    # the page is told the study has ended for them, with why (not to start a trial again)
    me = p.call("GET", "/me")
    assert me["next_step"] == "ended" and "no completion code" in me["detail"]


def test_an_idle_participant_is_nudged_then_the_trial_ends_inactive(client: TestClient):
    # the client's idle rules: nudge after 0.2 s, inactive after 0.6 s without input
    h = researcher(client)
    s = new_study(client, h, practice=False, trial_seconds=60, questionnaire=None)
    p = Participant(client, s["slug"])
    p.enter()
    p.call("POST", "/consent", {"accept": True})
    view = p.call("POST", "/trials", expect=201)
    nudged = False
    with client.websocket_connect(view["websocket"]) as ws:
        ws.send_text(hello(p.token))
        recv_until(ws, is_type("welcome"))
        # the trial's start and length are the study's: no episode of one's own
        ws.send_text(json.dumps({"type": "episode_start", "start": 3}))
        refused = recv_until(ws, is_error("forbidden"))
        assert not refused.fatal
        start = recv_until(ws, is_type("frame")).frame
        ws.send_text(json.dumps({"type": "action", "frame": start, "action": [0.1]}))
        for _ in range(600):  # at most 20 s of frames
            fr = recv_until(ws, lambda m: m.type in ("frame", "error"))
            if fr.type == "error":
                break  # the trial was ended as inactive
            if fr.frame % 3 == 0:
                state = p.call("GET", "/trials/1")
                nudged = nudged or state["nudge"]
                if state["ended_at"] is not None:
                    break
    state = p.call("GET", "/trials/1")
    assert nudged and state["inactive"] and state["counted"] is False
    assert state["ended_at"] is not None


def test_refusals_are_sentences(client: TestClient):
    h = researcher(client)
    for path in ("/api/participate/no-such-study", "/api/participate/no-such-study/me"):
        r = client.get(path)
        assert r.status_code in (401, 404)
    r = client.post("/api/participate/no-such-study", json={"params": {}})
    assert r.status_code == 404 and "no study at this address" in r.json()["detail"]
    draft = new_study(client, h, state="draft")
    assert client.get(f"/api/participate/{draft['slug']}").status_code == 404
    paused = new_study(client, h)
    client.post(f"/api/studies/{paused['id']}/state", json={"state": "paused"}, headers=h)
    r = client.post(f"/api/participate/{paused['slug']}", json={"params": {}})
    assert r.status_code == 423 and r.json()["reason"] == "paused"
    assert int(r.headers["Retry-After"]) > 0 and r.json()["detail"].endswith(".")
    closed = new_study(client, h)
    client.post(f"/api/studies/{closed['id']}/state", json={"state": "closed"}, headers=h)
    r = client.post(f"/api/participate/{closed['slug']}", json={"params": {}})
    assert r.status_code == 403 and r.json()["reason"] == "closed"
    assert client.get(f"/api/participate/{closed['slug']}").json()["accepting"] is False
    soon = datetime.now(UTC) + timedelta(hours=1)
    early = new_study(client, h, opens_at=soon.isoformat())
    r = client.post(f"/api/participate/{early['slug']}", json={"params": {}})
    assert r.status_code == 403 and r.json()["reason"] == "not_open"
    assert 3000 < r.json()["retry_after"] <= 3600
    full = new_study(client, h, target_per_condition=1)
    for i in range(2):
        Participant(client, full["slug"]).enter({"PROLIFIC_PID": f"f{i}"})
    r = client.post(f"/api/participate/{full['slug']}", json={"params": {"PROLIFIC_PID": "f2"}})
    assert r.status_code == 503 and r.json()["reason"] == "full"
    assert int(r.headers["Retry-After"]) > 0 and "try again" in r.json()["detail"]


def test_entry_parameters(client: TestClient):
    h = researcher(client)
    s = new_study(client, h, entry_params=["src"])
    # an MTurk preview shows the study and assigns no one
    prev = Participant(client, s["slug"]).enter(
        {"assignmentId": "ASSIGNMENT_ID_NOT_AVAILABLE", "hitId": "H"}
    )
    assert prev["preview"] and prev["token"] is None and prev["assignment"] is None
    for bad in (
        {"PROLIFIC_PID": "x" * 129},
        {"PROLIFIC_PID": "a\u0000b"},
        {"PROLIFIC_PID": "line\nbreak"},
        {"bad name!": "1"},
        {f"p{i}": "1" for i in range(21)},
        {"assignmentId": "A1"},  # MTurk with no worker
    ):
        r = client.post(f"/api/participate/{s['slug']}", json={"params": bad})
        assert r.status_code == 422, (bad, r.text)
    p = Participant(client, s["slug"])
    p.enter({"PROLIFIC_PID": '=HYPERLINK("http://evil")', "src": XSS, "junk": "dropped"})
    text = client.get(f"/api/studies/{s['id']}/participants.csv", headers=h).text
    row = next(csv.DictReader(io.StringIO(text)))
    assert row["platform_pid"] == '\'=HYPERLINK("http://evil")'  # no formula in a sheet
    params = json.loads(row["entry_params"])
    assert params["src"] == XSS and "junk" not in params
    assert client.get("/api/studies", headers=h).json()[0]["entry_params"] == ["src"]


def test_researcher_routes_and_authorisation(client: TestClient):
    h, h2 = researcher(client), researcher(client)
    _, guest_h = guest(client)
    adm = admin_headers(client)
    s = new_study(client, h, state="draft")
    sid = s["id"]
    assert s["link"] == f"/s/{s['slug']}" and [c["name"] for c in s["conditions"]] == list(
        SECRET_NAMES
    )
    assert client.get(f"/api/studies/{sid}", headers=h2).status_code == 404
    assert client.get(f"/api/studies/{sid}", headers=guest_h).status_code == 403
    assert client.get(f"/api/studies/{sid}").status_code == 401
    assert client.get(f"/api/studies/{sid}", headers=adm).status_code == 200
    assert [x["id"] for x in client.get("/api/studies", headers=h2).json()] == []
    assert sid in [x["id"] for x in client.get("/api/studies", headers=adm).json()]
    assert client.post("/api/studies", json=study_body(), headers=guest_h).status_code == 403
    # a draft's conditions change; an open study's do not
    r = client.patch(f"/api/studies/{sid}", json={"conditions": [{"name": "solo"}]}, headers=h)
    assert r.status_code == 200 and [c["name"] for c in r.json()["conditions"]] == ["solo"]
    # null clears only what may be empty; any other null is a 422 naming it, nothing applied
    for field in ("conditions", "entry_params", "locations", "slug", "trial_seconds", "title"):
        r = client.patch(f"/api/studies/{sid}", json={field: None, "description": "x"}, headers=h)
        assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", field], r.text
    r = client.patch(f"/api/studies/{sid}", json={"questionnaire": None}, headers=h)
    assert r.status_code == 200 and r.json()["questionnaire"] is None
    assert r.json()["description"] == s["description"]
    client.post(f"/api/studies/{sid}/state", json={"state": "open"}, headers=h)
    r = client.patch(f"/api/studies/{sid}", json={"trials_per_participant": 9}, headers=h)
    assert r.status_code == 409
    r = client.patch(f"/api/studies/{sid}", json={"description": "new words"}, headers=h)
    assert r.status_code == 200 and r.json()["description"] == "new words"
    # states: open -> paused -> open -> closed, and nothing after closed
    for state, code in [("paused", 200), ("open", 200), ("closed", 200), ("open", 409)]:
        r = client.post(f"/api/studies/{sid}/state", json={"state": state}, headers=h)
        assert r.status_code == code, (state, r.text)
    taken = study_body(slug=s["slug"])
    assert client.post("/api/studies", json=taken, headers=h).status_code == 409
    for bad in (
        {"locations": {"scheme": "fixed", "indices": [99]}, "platform": "aibo", "task": "ugs"},
        {"conditions": [{"name": "c", "start_policy": "crowd"}]},  # virtual: no field test
        {"conditions": [{"name": "c", "start_policy": "policy"}]},
        {"conditions": [{"name": "c"}, {"name": "c"}]},
        {"conditions": [{"name": "c", "hgc_offered": True}]},  # virtual has no HGC
        {"completion_redirect": "javascript:alert(1)"},
        {"completion_redirect": "https://x/{pid}"},
        {"completion_codes": {"completed": "has space"}},
        {"conditions": [{"name": "c", "learner_params": {"capacity": 10**9}}]},
    ):
        r = client.post("/api/studies", json=study_body(**bad), headers=h)
        assert r.status_code == 422, (bad, r.text)
    # a missing code is told in a sentence, not as a regular expression
    r = client.post("/api/studies", json=study_body(completion_codes={"completed": ""}), headers=h)
    (err,) = r.json()["detail"]
    assert err["loc"][-1] == "completed" and "enter the code" in err["msg"], err
    # the researcher role is the admin's to grant, and only to registered users
    uid = client.get("/api/users/me", headers=guest_h).json()["id"]
    r = client.put(f"/api/studies/researchers/{uid}", json={"researcher": True}, headers=adm)
    assert r.status_code == 409
    r = client.put(f"/api/studies/researchers/{uid}", json={"researcher": True}, headers=h)
    assert r.status_code == 403


def test_report_table_exclude_and_csv(client: TestClient):
    h = researcher(client)
    q = {"likert": [{"prompt": "Fun", "points": 7}], "free_text": "Say"}
    s = new_study(client, h, practice=False, trials_per_participant=1, trial_seconds=2,
                  questionnaire=q)  # fmt: skip
    sid = s["id"]
    ps = []
    for i in range(5):
        p = Participant(client, s["slug"])
        p.enter({"PROLIFIC_PID": f"pid-{i}"})
        ps.append(p)
    for p in ps[:2]:
        p.call("POST", "/consent", {"accept": True})
        p.play()
        p.call("POST", "/questionnaire", {"likert": [6], "free_text": "ok, fine"})
        p.call("POST", "/complete")
    ps[2].call("POST", "/consent", {"accept": False})
    counts = client.get(f"/api/studies/{sid}/counts", headers=h).json()
    assert counts["totals"]["completed"] == 2 and counts["totals"]["arrived"] == 2
    assert [c["holding"] for c in counts["conditions"]] in ([2, 2], [3, 1], [1, 3])
    page = client.get(
        f"/api/studies/{sid}/participants",
        params={"status": "completed", "sort": "platform_pid", "order": "desc"},
        headers=h,
    ).json()
    assert page["total"] == 2 and [r["platform_pid"] for r in page["items"]] == ["pid-1", "pid-0"]
    # both played the same actions: as consistent with each other as can be
    assert [r["reliability"] for r in page["items"]] == [1.0, 1.0]
    # beside it, the frames it rests on: each played their whole 2 s trial (60 ticks)
    assert [r["reliability_frames"] for r in page["items"]] == [60, 60], page["items"]
    page = client.get(
        f"/api/studies/{sid}/participants", params={"limit": 2, "offset": 2}, headers=h
    ).json()
    assert page["total"] == 5 and [r["platform_pid"] for r in page["items"]] == ["pid-2", "pid-3"]
    found = client.get(f"/api/studies/{sid}/participants", params={"q": "d-4"}, headers=h).json()
    assert [r["platform_pid"] for r in found["items"]] == ["pid-4"]
    assert (
        client.get(
            f"/api/studies/{sid}/participants", params={"sort": "nope"}, headers=h
        ).status_code
        == 422
    )
    first = next(r for r in page["items"] if r["platform_pid"] == "pid-3")
    r = client.post(
        f"/api/studies/{sid}/participants/{first['id']}/exclude",
        json={"reason": "bot-like"},
        headers=h,
    )
    assert r.status_code == 200 and r.json()["status"] == "excluded"
    assert "excluded" in r.json()["flags"]
    assert ps[3].call("GET", "/me")["next_step"] == "ended"
    rows = list(csv.DictReader(io.StringIO(
        client.get(f"/api/studies/{sid}/participants.csv", headers=h).text)))  # fmt: skip
    assert "pid-3" not in [r["platform_pid"] for r in rows] and len(rows) == 4
    assert [r["reliability"] for r in rows] == ["1.0", "1.0", "", ""]
    assert [r["reliability_frames"] for r in rows] == ["60", "60", "", ""]
    every = client.get(
        f"/api/studies/{sid}/participants.csv", params={"include_excluded": True}, headers=h
    )
    assert "bot-like" in every.text
    assert every.headers["content-disposition"].endswith(f'{s["slug"]}-participants.csv"')
    answers = list(csv.DictReader(io.StringIO(
        client.get(f"/api/studies/{sid}/answers.csv", headers=h).text)))  # fmt: skip
    assert len(answers) == 4 and {a["item"] for a in answers} == {"likert_0", "free_text"}
    assert {a["value"] for a in answers} == {"6", "ok, fine"} and answers[0]["prompt"] == "Fun"
    assert answers[0]["answered_at"].endswith("Z")
    tl = client.get(f"/api/studies/{sid}/timeline", headers=h).json()
    assert tl[-1]["arrived"] == 5 and tl[-1]["completed"] == 2
    assert [p["arrived"] for p in tl] == sorted(p["arrived"] for p in tl)


def test_abandoned_assignments_free_their_slots(client: TestClient):
    now = [datetime.now(UTC)]
    client.app.dependency_overrides[study_clock] = lambda: lambda: now[0]  # type: ignore[attr-defined]
    try:
        h = researcher(client)
        s = new_study(client, h, target_per_condition=1, abandon_after_seconds=600,
                      conditions=[{"name": "only"}])  # fmt: skip
        a = Participant(client, s["slug"])
        a.enter({"PROLIFIC_PID": "a"})
        now[0] += timedelta(seconds=300)
        a.call("POST", "/heartbeat", {"device": "touch"})  # a sign of life
        now[0] += timedelta(seconds=500)
        r = client.post(f"/api/participate/{s['slug']}", json={"params": {"PROLIFIC_PID": "b"}})
        assert r.status_code == 503 and r.json()["retry_after"] == pytest.approx(100, abs=1)
        now[0] += timedelta(seconds=101)
        b = Participant(client, s["slug"])
        assert not b.enter({"PROLIFIC_PID": "b"})["resumed"]
        me = a.call("GET", "/me")
        assert me["status"] == "abandoned" and me["next_step"] == "ended"
        assert a.call("POST", "/consent", {"accept": True}, expect=409)["reason"] == "conflict"
        counts = client.get(f"/api/studies/{s['id']}/counts", headers=h).json()
        assert counts["totals"]["abandoned"] == 1 and counts["conditions"][0]["holding"] == 1
    finally:
        client.app.dependency_overrides.clear()  # type: ignore[attr-defined]


def test_a_trial_stops_at_its_time_up_and_logs_only_the_trial(client: TestClient, sqlite_url: str):
    """At its time up a trial's session closes its one episode and stops ticking, and the
    trial is ended and recorded then, before the page asks (a page closed at the last
    second loses nothing): nothing after the trial is learned or logged (a session that
    ran on logged a second episode the export kept)."""
    h = researcher(client)
    s = new_study(client, h, practice=False, trials_per_participant=1, questionnaire=None)
    p = Participant(client, s["slug"])
    p.enter({"PROLIFIC_PID": "on-time"})
    p.call("POST", "/consent", {"accept": True})
    view = p.call("POST", "/trials", expect=201)
    live = client.app.state.registry.get(view["session_id"])
    with client.websocket_connect(view["websocket"]) as ws:
        ws.send_text(hello(p.token))
        while True:
            fr = recv_until(ws, is_type("frame"))
            ws.send_text(json.dumps({"type": "action", "frame": fr.frame, "action": [0.4]}))
            if "time_up" in fr.events:
                break
        for _ in range(200):  # bounded: the stop follows the time-up tick at once
            if live.status()["stopped_at_time_up"]:
                break
            time.sleep(0.01)
        st = live.status()
        assert st["stopped_at_time_up"] and st["ticks"] == 30
        time.sleep(0.3)  # nine ticks' worth: none comes
        assert live.status()["ticks"] == 30 and live.loop.frame == fr.frame
    engine = create_engine(sqlite_url)
    for _ in range(500):  # bounded: the server ends the trial by itself, nobody asks
        with Session(engine) as db:
            ended = db.scalar(
                select(ParticipantTrial.ended_at)
                .join(PlaySession)
                .where(PlaySession.public_id == view["session_id"])
            )
        if ended is not None:
            break
        time.sleep(0.01)
    assert ended is not None and live.state.value == "ended"
    out = p.call("GET", "/trials/1")
    assert out["ended_at"] is not None and not out["live"] and out["counted"] is True
    with Session(engine) as db:
        sess = db.scalar(select(PlaySession).where(PlaySession.public_id == view["session_id"]))
        assert sess is not None
        eps = list(db.scalars(select(Episode).where(Episode.session_id == sess.id)))
        assert [(e.number, e.start_tick, e.end_tick, e.success) for e in eps] == [
            (0, 0, 29, False)
        ]  # out of time, not a goalie's: failed; closed at the time up and not again
        n = db.scalar(select(func.count()).where(SampleRecord.session_id == sess.id))
        assert n == 30
        taught = db.scalar(
            select(func.count()).where(
                SampleRecord.session_id == sess.id, SampleRecord.source == "demonstrator"
            )
        )
    # what the participant taught is kept: the researcher reads it after the trial
    pid = client.get(f"/api/studies/{s['id']}/participants", headers=h).json()["items"][0]["id"]
    got = client.get(f"/api/studies/{s['id']}/participants/{pid}/learner", headers=h)
    assert got.status_code == 200, got.text
    kept = got.json()
    assert kept["live"] is False and kept["trial_index"] == 1 and kept["kind"] == "sogp"
    assert 0 < kept["points_seen"] == taught <= 30  # nothing learned after the time up
    policy = client.get(f"/api/policies/{kept['policy_id']}", headers=admin_headers(client))
    assert policy.status_code == 200, policy.text
    assert policy.json()["name"] == f"study {s['id']} participant {pid} trial 1"
    meta = policy.json()["meta"]
    assert {k: meta[k] for k in ("study_id", "participant_id", "trial_index", "saved_by")} == {
        "study_id": s["id"], "participant_id": pid, "trial_index": 1, "saved_by": "trial over"
    }  # fmt: skip
    assert meta["tick"] == 30 and meta["updates"] == taught
    assert policy.json()["session_id"] == view["session_id"]


def test_a_study_that_keeps_no_trial_learners_saves_none(journey_client: TestClient):
    """A large study can keep its trials' learners off the disk: the trial is recorded as
    ever, its learner is not saved (the study page then has none to show); the choice can
    change once the study has opened, and the next trial keeps its learner. Kept learners
    are counted, weighed and deleted in one go (on both databases: the size is the
    snapshots' length in SQL)."""
    client = journey_client
    h = researcher(client)
    s = new_study(client, h, practice=False, trials_per_participant=2, questionnaire=None,
                  keep_trial_learners=False, trial_seconds=1)  # fmt: skip
    assert s["keep_trial_learners"] is False
    p = Participant(client, s["slug"])
    p.enter({"PROLIFIC_PID": "no-keep"})
    p.call("POST", "/consent", {"accept": True})
    policies = lambda: len(client.get("/api/policies", headers=admin_headers(client)).json())  # noqa: E731
    before = policies()
    out = p.play()
    assert out["counted"] is True and out["ended_at"] is not None
    assert policies() == before
    pid = client.get(f"/api/studies/{s['id']}/participants", headers=h).json()["items"][0]["id"]
    learner = f"/api/studies/{s['id']}/participants/{pid}/learner"
    got = client.get(learner, headers=h)
    assert got.status_code == 409 and "keeps no trial learners" in got.text, got.text
    r = client.patch(f"/api/studies/{s['id']}", json={"keep_trial_learners": True}, headers=h)
    assert r.status_code == 200 and r.json()["keep_trial_learners"] is True, r.text
    p.play()
    got = client.get(learner, headers=h)
    assert got.status_code == 200 and got.json()["trial_index"] == 2, got.text
    r = client.patch(f"/api/studies/{s['id']}", json={"keep_trial_learners": None}, headers=h)
    assert r.status_code == 422, r.text
    # what they weigh, and their deletion in one go: but not one a condition starts from
    kept = f"/api/studies/{s['id']}/trial-learners"
    t = client.get(kept, headers=h).json()
    assert t["count"] == 1 and t["bytes"] > 1000 and t["in_use"] == 0, t
    # a participant's learner is the study's researcher's to reuse (a later study's start),
    # and no other researcher's to see
    saved = got.json()["policy_id"]
    assert client.get(f"/api/policies/{saved}", headers=h).status_code == 200
    assert saved in [q["id"] for q in client.get("/api/policies", headers=h).json()]
    stranger = researcher(client)
    assert client.get(f"/api/policies/{saved}", headers=stranger).status_code == 404
    assert client.get("/api/policies", headers=stranger).json() == []
    theirs = [{"name": "A", "start_policy": "policy", "start_policy_id": saved}]
    body = study_body(slug=f"not-{secrets.token_hex(3)}", conditions=theirs)
    r = client.post("/api/studies", headers=stranger, json=body)
    assert r.status_code == 404, r.text
    other = new_study(client, h, state="draft", slug=f"from-{secrets.token_hex(3)}",
                      conditions=[{"name": "A", "start_policy": "policy",
                                   "start_policy_id": got.json()["policy_id"]}])  # fmt: skip
    assert client.get(kept, headers=h).json()["in_use"] == 1
    r = client.delete(f"/api/policies/{saved}", headers=h)  # not one by one either
    assert r.status_code == 409 and other["slug"] in r.text, r.text
    gone = client.delete(kept, headers=h).json()
    assert gone["count"] == 0 and client.get(learner, headers=h).status_code == 200
    r = client.patch(f"/api/studies/{other['id']}", json={"conditions": [{"name": "A"}]}, headers=h)
    assert r.status_code == 200, r.text
    gone = client.delete(kept, headers=h).json()
    assert gone["count"] == 1 and gone["bytes"] == t["bytes"], gone
    assert client.get(kept, headers=h).json() == {
        "count": 0, "bytes": 0, "in_use": 0, "keep_trial_learners": True
    }  # fmt: skip
    assert client.get(learner, headers=h).status_code == 409
    assert p.call("GET", "/me")["trials_counted"] == 2  # the trials stay


def test_mturk_worker_gets_the_hit_submit_form_for_mturk_hosts_only(client: TestClient):
    h = researcher(client)
    s = new_study(client, h, practice=False, trials_per_participant=1, questionnaire=None,
                  min_active_share=0.0)  # fmt: skip
    for submit_to, action in [
        ("https://workersandbox.mturk.com", "https://workersandbox.mturk.com/mturk/externalSubmit"),
        ("https://www.mturk.com/", "https://www.mturk.com/mturk/externalSubmit"),
        ("https://evil.example", None),
    ]:
        p = Participant(client, s["slug"])
        p.enter({"workerId": f"W-{submit_to[-5:]}", "assignmentId": "ASG1", "hitId": "H",
                 "turkSubmitTo": submit_to})  # fmt: skip
        p.call("POST", "/consent", {"accept": True})
        p.play(active=False)
        done = p.call("POST", "/complete")
        assert done["code"] == "DONE42"
        if action is None:
            assert done["mturk_submit"] is None
        else:
            assert done["mturk_submit"] == {"action": action, "assignment_id": "ASG1"}


def test_a_researcher_on_the_api_process_watches_and_ends_a_trial_on_a_shard(sqlite_url: str):
    """The sharded layout: the participant's trial ticks on a shard, the researcher's
    requests reach the API process. The watch view comes from the shard's published
    snapshot (with the newest frame); "end their trial" asks the shard through the
    database, and the shard ends the live session and records the outcome."""
    shard = open_client(sqlite_url, replica_id="s1", role="sessions")
    api = open_client(sqlite_url, replica_id="api", role="api")
    try:
        h = researcher(api)
        s = new_study(api, h, practice=False, trial_seconds=60)
        p = Participant(shard, s["slug"])  # nginx sends a participant's calls to a shard
        p.enter({"PROLIFIC_PID": "on-a-shard"})
        p.call("POST", "/consent", {"accept": True})
        view = p.call("POST", "/trials", expect=201)
        sid = view["session_id"]
        assert sid.startswith("s1-") and shard.app.state.registry.get(sid) is not None
        base = f"/api/studies/{s['id']}/participants"
        row = api.get(base, headers=h).json()["items"][0]
        with shard.websocket_connect(view["websocket"]) as ws:
            ws.send_text(hello(p.token))
            recv_until(ws, is_type("welcome"))
            seen = 0
            t0 = time.monotonic()
            while time.monotonic() - t0 < 20:
                fr = recv_until(ws, is_type("frame"))
                ws.send_text(json.dumps({"type": "action", "frame": fr.frame, "action": [0.4]}))
                if fr.frame % 15 == 0:
                    live = api.get(f"{base}/{row['id']}/live", headers=h).json()
                    if live["frame"] is not None and live["frame"]["frame"] > 0:
                        seen += 1
                        if seen == 2:
                            break
            assert seen == 2, live  # the API process never held the session
            assert live["session_id"] == sid and live["state"] == "running"
            assert live["clients"] == 1 and 0 < live["time_left"] < 60
            assert live["age_seconds"] is not None and 0 <= live["age_seconds"] < 10
            assert api.app.state.registry.get(sid) is None

            t0 = time.monotonic()
            r = api.post(f"{base}/{row['id']}/end-session", headers=h)
            took = time.monotonic() - t0
            assert r.status_code == 200 and r.json()["session_id"] is None, r.text
        # the shard ended its live session itself, in less time than the API process
        # would have waited before recording the outcome on its own
        assert took < REMOTE_END_WAIT_S and shard.app.state.registry.get(sid) is None
        ended = p.call("GET", "/trials/1")
        assert ended["ended_at"] is not None and not ended["live"]
        session = shard.get(f"/api/sessions/{sid}", headers=admin_headers(shard)).json()
        assert session["state"] == "ended"
        # nothing of it is live any more, on either side
        assert api.get(f"{base}/{row['id']}/live", headers=h).json()["session_id"] is None
    finally:
        api.__exit__(None, None, None)
        shard.__exit__(None, None, None)


# The soccer study's multimap settings for the temporal ROGER (docs/studies.md's row).
TEMPORAL_MGS = training_settings("mgs", "roger_temporal").config


def test_a_condition_takes_every_live_learner_kind_and_bounds_its_settings(client: TestClient):
    c = client
    h = researcher(c)
    kinds = c.get("/api/learners").json()
    assert "roger_temporal" in kinds

    def conditions(kind: str, params: dict[str, Any]) -> list[dict[str, Any]]:
        return [{"name": "T", "learner_kind": kind, "learner_params": params}]

    s = new_study(
        c, h, platform="aibo", task="mgs", conditions=conditions("roger_temporal", TEMPORAL_MGS)
    )
    r = c.get(f"/api/studies/{s['id']}", headers=h)
    (cond,) = r.json()["conditions"]
    assert cond["learner_kind"] == "roger_temporal" and cond["learner_params"] == TEMPORAL_MGS
    # a participant plays a trial of it (the trial session builds the learner); the kind
    # stays hidden from them
    p = Participant(c, s["slug"])
    p.enter({"PROLIFIC_PID": "temporal"})
    p.call("POST", "/consent", {"accept": True})
    assert p.play("practice")["practice"] is True
    p.blinded()

    def refused(kind: str, params: dict[str, Any], field: tuple[str, ...] = ()) -> str:
        body = study_body(platform="aibo", task="mgs", conditions=conditions(kind, params))
        r = c.post("/api/studies", json=body, headers=h)
        assert r.status_code == 422, r.text
        (err,) = r.json()["detail"]
        assert err["loc"] == ["body", "conditions", 0, *field]  # shown next to the condition
        return err["msg"]

    msg = refused("roger_tempral", {}, ("learner_kind",))
    assert "unknown learner kind" in msg and "roger_temporal" in msg
    over = {
        **TEMPORAL_MGS,
        "consolidation": {**TEMPORAL_MGS["consolidation"], "max_experts": 10**6},
    }
    assert "max_experts" in refused("roger_temporal", over)
    assert "consolidation" in refused("roger", TEMPORAL_MGS)  # plain ROGER has no such setting
