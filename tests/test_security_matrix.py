"""Authorisation matrix: every REST route and every websocket action × five principals.

Principals: ``anon`` (no token), ``guest`` (a guest account), ``user`` (a registered user who
owns the targets: a live AIBO session, a policy saved from it), ``other`` (another
registered user with data of their own) and ``admin``. Each cell has an expected status;
the rules (see ``backend/api/deps.py``) are: no token → 401; admin routes → 403 without the
admin role; another user's session or policy → 404, exactly as a missing one.

Leaks: every body a principal gets back (JSON, CSV, Parquet, zip members, websocket
messages) is searched for the other principals' markers — usernames, session ids, policy
names — except those the request itself named; the admin may see everything.

The routes come from the app itself (``app.routes``): a route added without an entry in
:data:`MATRIX` fails :func:`test_every_route_has_a_matrix_entry`.
"""

from __future__ import annotations

import io
import json
import secrets
import zipfile
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import pyarrow.parquet as pq
import pytest
from fastapi.testclient import TestClient
from service_client import ADMIN, app_routes, hello, open_client, sqlite_url
from starlette.websockets import WebSocketDisconnect

from backend.core.config import RateLimit
from backend.protocol import parse_server_message

__all__ = ["sqlite_url"]  # fixtures

PRINCIPALS = ("anon", "guest", "user", "other", "admin")
PASSWORD = "correct horse battery"


def public(code: int = 200) -> dict[str, int]:
    return dict.fromkeys(PRINCIPALS, code)


def authed(code: int = 200) -> dict[str, int]:
    return {**public(code), "anon": 401}


def owner(code: int = 200) -> dict[str, int]:
    return {"anon": 401, "guest": 404, "other": 404, "user": code, "admin": code}


def admin_only(code: int = 200) -> dict[str, int]:
    return {"anon": 401, "guest": 403, "user": 403, "other": 403, "admin": code}


def researchers(code: int = 200) -> dict[str, int]:
    """Study routes: ``user`` and ``other`` are researchers, a guest is not."""
    return {"anon": 401, "guest": 403, "user": code, "other": code, "admin": code}


def study_owner(code: int = 200) -> dict[str, int]:
    """The user's study: another researcher's is 404, as a missing one."""
    return {"anon": 401, "guest": 403, "user": code, "other": 404, "admin": code}


def participant_only() -> dict[str, int]:
    """A participant's own assignment: nobody here is a participant of the study."""
    return {"anon": 401, "guest": 404, "user": 404, "other": 404, "admin": 404}


@dataclass
class Principal:
    name: str
    username: str | None = None
    password: str | None = None
    token: str | None = None
    markers: set[str] = field(default_factory=set)

    @property
    def headers(self) -> dict[str, str]:
        return {} if self.token is None else {"Authorization": f"Bearer {self.token}"}


@dataclass
class World:
    client: TestClient
    who: dict[str, Principal]
    session_id: str  # the user's live AIBO session
    idle_session_id: str  # the user's session nobody has joined (websocket checks)
    policy_id: int  # saved from session_id
    user_id: int
    job_id: int
    watch_id: int
    study_id: int = 0  # the user's open study
    study_slug: str = ""
    export_id: int = 0
    participant_id: int = 0  # an anonymous participant of it
    shootout_id: int = 0  # the user's shootout challenge

    def login(self, name: str) -> None:
        """New credentials for ``name`` (after a revoking call)."""
        p = self.who[name]
        if name == "anon":
            return
        if name == "guest":
            r = self.client.post("/api/auth/guest")
            p.username = r.json()["user"]["username"]
        else:
            r = self.client.post(
                "/api/auth/login", json={"username": p.username, "password": p.password}
            )
        assert r.status_code in (200, 201), r.text
        p.token = r.json()["access_token"]
        assert p.username is not None
        if name != "admin":  # "admin" is a word of the API's own texts; admins own no data
            p.markers.add(p.username)

    def new_session(self, name: str, **spec: Any) -> str:
        body = {"platform": "virtual", "learner_kind": "sogp", "seed": 3, **spec}
        r = self.client.post("/api/sessions", json=body, headers=self.who[name].headers)
        assert r.status_code == 201, r.text
        sid = r.json()["id"]
        self.who[name].markers.add(sid)
        return sid

    def new_policy(self, name: str, session_id: str) -> int:
        label = f"pol-{name}-{secrets.token_hex(4)}"
        self.who[name].markers.add(label)
        r = self.client.post(
            "/api/policies",
            json={"session_id": session_id, "name": label},
            headers=self.who[name].headers,
        )
        assert r.status_code == 201, r.text
        return r.json()["id"]

    def new_study(self, name: str, state: str = "open") -> dict[str, Any]:
        body = {
            "slug": f"m-{secrets.token_hex(5)}",
            "title": "Matrix study",
            "platform": "virtual",
            "completion_codes": {"completed": "CODE1"},
            "conditions": [{"name": "a"}, {"name": "b"}],
        }
        h = self.who[name].headers
        r = self.client.post("/api/studies", json=body, headers=h)
        assert r.status_code == 201, r.text
        if state != "draft":
            r = self.client.post(f"/api/studies/{r.json()['id']}/state", json={"state": state},
                                 headers=h)  # fmt: skip
            assert r.status_code == 200, r.text
        return r.json()

    def wait_exports(self) -> None:
        runner = self.client.app.state.study_exports  # type: ignore[attr-defined]
        for j in runner.list(self.study_id):
            runner.wait(j["id"], 60)  # returns once it has finished (bounded)
        assert not any(j["state"] == "running" for j in runner.list(self.study_id))

    def wait_evaluations(self) -> None:
        adm = self.who["admin"].headers
        runner = self.client.app.state.evaluations  # type: ignore[attr-defined]
        for j in self.client.get("/api/admin/evaluations", headers=adm).json():
            runner.wait(j["id"], 60)  # returns once it has finished (bounded)
        assert not any(
            j["state"] in ("queued", "running")
            for j in self.client.get("/api/admin/evaluations", headers=adm).json()
        ), "evaluation did not finish"


@pytest.fixture(scope="module")
def world(sqlite_url: str) -> Iterator[World]:
    loose = RateLimit(burst=1000, per_minute=1000)  # limits are tested elsewhere
    c = open_client(
        sqlite_url,
        rate_limit_register_ip=loose,
        rate_limit_login_ip=loose,
        rate_limit_guest_ip=loose,  # every study entry is a guest account too
    )
    try:
        who = {n: Principal(n) for n in PRINCIPALS}
        who["admin"].username, who["admin"].password = ADMIN
        for n in ("user", "other"):
            who[n].username, who[n].password = f"{n}-{secrets.token_hex(4)}", PASSWORD
            r = c.post(
                "/api/auth/register", json={"username": who[n].username, "password": PASSWORD}
            )
            assert r.status_code == 201, r.text
        w = World(c, who, "", "", 0, 0, 0, 0)
        for n in ("guest", "user", "other", "admin"):
            w.login(n)
        w.user_id = c.get("/api/users/me", headers=who["user"].headers).json()["id"]
        w.session_id = w.new_session("user", platform="aibo", task="ugs")
        w.idle_session_id = w.new_session("user")
        w.policy_id = w.new_policy("user", w.session_id)
        w.new_policy("other", w.new_session("other"))
        w.new_policy("guest", w.new_session("guest"))
        adm = who["admin"].headers
        job = {"policy_id": w.policy_id, "locations": [1], "max_ticks": 2}
        r = c.post("/api/admin/evaluations", json=job, headers=adm)
        assert r.status_code == 202, r.text
        w.job_id = r.json()["id"]
        w.wait_evaluations()
        r = c.post("/api/admin/watch", json={"policy_id": w.policy_id}, headers=adm)
        assert r.status_code == 201, r.text
        w.watch_id = r.json()["id"]
        for n in ("user", "other"):
            uid = c.get("/api/users/me", headers=who[n].headers).json()["id"]
            r = c.put(f"/api/studies/researchers/{uid}", json={"researcher": True}, headers=adm)
            assert r.status_code == 200, r.text
        study = w.new_study("user")
        w.study_id, w.study_slug = study["id"], study["slug"]
        r = c.post(f"/api/participate/{w.study_slug}", json={"params": {"PROLIFIC_PID": "pp"}})
        assert r.status_code == 200, r.text
        rows = c.get(f"/api/studies/{w.study_id}/participants", headers=who["user"].headers)
        w.participant_id = rows.json()["items"][0]["id"]
        r = c.post(f"/api/studies/{w.study_id}/exports", json={}, headers=who["user"].headers)
        assert r.status_code == 202, r.text
        w.export_id = r.json()["id"]
        w.wait_exports()
        w.shootout_id = _add_shootout(sqlite_url, w.user_id)
        yield w
    finally:
        c.__exit__(None, None, None)


def _add_shootout(url: str, user_id: int) -> int:
    """An abandoned shootout of ``user_id`` (its row only: no crowd policy in this world).
    Not a finished one: the leaderboard publishes registered users' names by design (its
    shootout rows as its entries), which the leak check here would count."""
    from sqlalchemy import create_engine
    from sqlalchemy.orm import Session

    from backend.storage.models import Shootout, ShootoutState

    engine = create_engine(url)
    try:
        with Session(engine) as db, db.begin():
            row = Shootout(user_id=user_id, scope="aibo/goalie", version_number=1,
                           human_role="scorer", locations=[3], seed=1, shot_seconds=5.0,
                           state=ShootoutState.ABANDONED, human_points=1, robot_points=0,
                           shots=[{"location": 3, "seed": 7, "goal": True,
                                   "ticks": 40}])  # fmt: skip
            db.add(row)
            db.flush()
            return row.id
    finally:
        engine.dispose()


Body = Callable[[World, str], Any]


@dataclass(frozen=True)
class Case:
    """One request of a route; ``fresh`` makes a new target per principal (the call uses
    it up) or new credentials (the call revokes them)."""

    expect: dict[str, int]
    body: Body | None = None
    fresh: str | None = None  # "session" | "policy" | "study" | "login"
    before: Callable[[World], None] | None = None
    label: str = ""


def _register_body(w: World, name: str) -> dict[str, str]:
    return {"username": f"new-{name}-{secrets.token_hex(4)}", "password": PASSWORD}


def _password_body(w: World, name: str) -> dict[str, str]:
    p = w.who[name].password or "irrelevant-password"
    return {"current_password": p, "new_password": p}


def _study_body() -> dict[str, Any]:
    return {
        "slug": f"n-{secrets.token_hex(5)}",
        "title": "New study",
        "platform": "virtual",
        "completion_codes": {"completed": "CODE2"},
        "conditions": [{"name": "only"}],
    }


_EVAL_BODY: Body = lambda w, n: {"policy_id": w.policy_id, "locations": [1], "max_ticks": 2}  # noqa: E731

# (method, path) → cases. Paths are the app's route templates.
MATRIX: dict[tuple[str, str], list[Case]] = {
    ("GET", "/api/health"): [Case(public())],
    ("GET", "/api/platforms/aibo"): [Case(public())],
    ("GET", "/api/learners"): [Case(public())],
    ("GET", "/api/tasks"): [Case(public())],
    ("GET", "/openapi.json"): [Case(public())],
    ("GET", "/docs"): [Case(public())],
    ("GET", "/docs/oauth2-redirect"): [Case(public())],
    ("GET", "/redoc"): [Case(public())],
    ("POST", "/api/auth/guest"): [Case(public(201))],
    ("POST", "/api/auth/register"): [Case(public(201), _register_body)],
    ("POST", "/api/auth/login"): [
        Case(public(200), lambda w, n: {"username": w.who["user"].username, "password": PASSWORD}),
        Case(
            public(401),
            lambda w, n: {"username": w.who["user"].username, "password": "wrong-password"},
            label="wrong password",
        ),
    ],
    ("GET", "/api/users/me"): [Case(authed())],
    ("GET", "/api/users/me/lag"): [Case(authed())],
    ("GET", "/api/users"): [Case(admin_only())],
    ("GET", "/api/users/{user_id}"): [Case(admin_only())],
    ("POST", "/api/sessions"): [
        Case(authed(201), lambda w, n: {"platform": "virtual", "learner_kind": "sogp"}),
        Case(
            owner(201),
            lambda w, n: {"platform": "aibo", "policy_id": w.policy_id},
            label="from the user's policy",
        ),
        Case(
            authed(409),
            lambda w, n: {"platform": "aibo", "task": "ugs", "start_policy": "crowd"},
            label="from the crowd policy, none yet",
        ),
    ],
    ("GET", "/api/sessions"): [Case(authed())],
    ("GET", "/api/sessions/{session_id}"): [Case(owner())],
    ("POST", "/api/sessions/{session_id}/pause"): [Case(owner())],
    ("POST", "/api/sessions/{session_id}/resume"): [Case(owner())],
    ("POST", "/api/sessions/{session_id}/end"): [Case(owner(), fresh="session")],
    ("GET", "/api/sessions/{session_id}/lag"): [Case(owner())],
    ("GET", "/api/sessions/{session_id}/learner"): [Case(owner())],
    ("GET", "/api/sessions/{session_id}/learner/history"): [Case(owner())],
    ("GET", "/api/sessions/{session_id}/samples.csv"): [Case(owner())],
    ("GET", "/api/sessions/{session_id}/samples.parquet"): [Case(owner())],
    ("GET", "/api/sessions/{session_id}/lerobot.zip"): [Case(owner())],
    ("POST", "/api/policies"): [Case(owner(201), lambda w, n: {"session_id": w.session_id})],
    ("GET", "/api/policies"): [Case(authed())],
    ("GET", "/api/leaderboard"): [Case(authed())],
    ("GET", "/api/shootouts/opponents"): [Case(authed())],
    ("POST", "/api/shootouts"): [
        Case(authed(409), lambda w, n: {"scope": "aibo/goalie"}, label="no crowd policy yet")
    ],
    ("GET", "/api/shootouts"): [Case(authed())],
    ("GET", "/api/shootouts/{shootout_id}"): [Case(owner())],
    ("GET", "/api/policies/{policy_id}"): [Case(owner())],
    ("DELETE", "/api/policies/{policy_id}"): [Case(owner(204), fresh="policy")],
    ("GET", "/api/admin/users"): [Case(admin_only())],
    ("GET", "/api/admin/users/{user_id}/lag"): [Case(admin_only())],
    ("GET", "/api/admin/sessions"): [Case(admin_only())],
    ("GET", "/api/admin/sessions/{session_id}/live"): [Case(admin_only())],
    ("GET", "/api/admin/stats"): [Case(admin_only())],
    ("GET", "/api/admin/demonstrators"): [Case(admin_only())],
    ("POST", "/api/admin/evaluations"): [
        Case(admin_only(202), _EVAL_BODY, before=World.wait_evaluations)
    ],
    ("GET", "/api/admin/evaluations"): [Case(admin_only())],
    ("GET", "/api/admin/evaluations/{job_id}"): [Case(admin_only())],
    ("GET", "/api/crowd/trainer"): [Case(admin_only())],
    ("GET", "/api/crowd/scopes"): [Case(admin_only())],
    ("GET", "/api/crowd/{platform}/{name}/current"): [
        Case({**admin_only(), "admin": 404}, label="no version yet")
    ],
    ("GET", "/api/crowd/{platform}/{name}/versions"): [Case(admin_only())],
    ("GET", "/api/crowd/{platform}/{name}/curve"): [Case(admin_only())],
    ("POST", "/api/admin/watch"): [Case(admin_only(201), lambda w, n: {"policy_id": w.policy_id})],
    ("POST", "/api/admin/watch/{watch_id}/step"): [Case(admin_only(), lambda w, n: {"ticks": 1})],
    ("POST", "/api/studies"): [Case(researchers(201), lambda w, n: _study_body())],
    ("GET", "/api/studies"): [Case(researchers())],
    ("PUT", "/api/studies/researchers/{user_id}"): [
        Case(admin_only(), lambda w, n: {"researcher": True})
    ],
    ("GET", "/api/studies/{study_id}"): [Case(study_owner())],
    ("PATCH", "/api/studies/{study_id}"): [
        Case(study_owner(), lambda w, n: {"description": "changed"})
    ],
    ("POST", "/api/studies/{study_id}/state"): [
        Case(study_owner(), lambda w, n: {"state": "open"}, fresh="study")
    ],
    ("GET", "/api/studies/{study_id}/counts"): [Case(study_owner())],
    ("POST", "/api/studies/{study_id}/exports"): [
        Case(study_owner(202), lambda w, n: {}, before=World.wait_exports)
    ],
    ("GET", "/api/studies/{study_id}/exports"): [Case(study_owner())],
    ("GET", "/api/studies/{study_id}/exports/{export_id}"): [Case(study_owner())],
    ("GET", "/api/studies/{study_id}/exports/{export_id}/download"): [
        Case(study_owner(), before=World.wait_exports)
    ],
    ("GET", "/api/studies/{study_id}/timeline"): [Case(study_owner())],
    ("GET", "/api/studies/{study_id}/participants"): [Case(study_owner())],
    ("GET", "/api/studies/{study_id}/participants.csv"): [Case(study_owner())],
    ("GET", "/api/studies/{study_id}/answers.csv"): [Case(study_owner())],
    ("GET", "/api/studies/{study_id}/trial-learners"): [Case(study_owner())],
    ("DELETE", "/api/studies/{study_id}/trial-learners"): [Case(study_owner())],
    ("GET", "/api/studies/{study_id}/participants/{participant_id}/live"): [Case(study_owner())],
    # the matrix's participant has no live trial: the owner gets past the checks to the 409
    ("GET", "/api/studies/{study_id}/participants/{participant_id}/learner"): [
        Case(study_owner(409))
    ],
    ("POST", "/api/studies/{study_id}/participants/{participant_id}/end-session"): [
        Case(study_owner())
    ],
    ("POST", "/api/studies/{study_id}/participants/{participant_id}/exclude"): [
        Case(study_owner(), lambda w, n: {"reason": "matrix"})
    ],
    ("GET", "/api/participate/{slug}"): [Case(public())],
    ("POST", "/api/participate/{slug}"): [Case(public(), lambda w, n: {"params": {}})],
    ("GET", "/api/participate/{slug}/me"): [Case(participant_only())],
    ("POST", "/api/participate/{slug}/heartbeat"): [Case(participant_only(), lambda w, n: {})],
    ("POST", "/api/participate/{slug}/consent"): [
        Case(participant_only(), lambda w, n: {"accept": True})
    ],
    ("POST", "/api/participate/{slug}/practice"): [Case(participant_only())],
    ("POST", "/api/participate/{slug}/trials"): [Case(participant_only())],
    ("GET", "/api/participate/{slug}/trials/{index}"): [Case(participant_only())],
    ("POST", "/api/participate/{slug}/trials/{index}/end"): [Case(participant_only())],
    ("POST", "/api/participate/{slug}/questionnaire"): [
        Case(participant_only(), lambda w, n: {"likert": []})
    ],
    ("POST", "/api/participate/{slug}/complete"): [Case(participant_only())],
    # revoking calls last: each principal logs in afresh before and after
    ("POST", "/api/auth/password"): [
        Case({**authed(), "guest": 409}, _password_body, fresh="login")
    ],
    ("POST", "/api/auth/logout"): [Case(authed(204), fresh="login")],
    ("WS", "/ws/sessions/{session_id}"): [],  # the websocket matrix below
}
# Present only when the frontend is built (frontend/dist): public static files.
OPTIONAL = {("MOUNT", "")}
MATRIX[("MOUNT", "")] = []


def test_every_route_has_a_matrix_entry(world: World):
    routes = app_routes(world.client)
    missing = routes - set(MATRIX)
    assert not missing, f"routes without an authorisation rule in MATRIX: {sorted(missing)}"
    stale = set(MATRIX) - OPTIONAL - routes
    assert not stale, f"MATRIX names routes the app does not have: {sorted(stale)}"
    # the OpenAPI schema lists the same REST operations
    schema = world.client.get("/openapi.json").json()
    documented = {(m.upper(), p) for p, ops in schema["paths"].items() for m in ops}
    assert documented <= set(MATRIX)


def _texts(r: Any) -> str:
    """Everything readable in a response body (zip members and Parquet cells included)."""
    ctype = r.headers.get("content-type", "")
    if "zip" in ctype:
        with zipfile.ZipFile(io.BytesIO(r.content)) as z:
            return "\n".join(z.read(n).decode("latin-1") for n in z.namelist())
    if "parquet" in ctype:
        t = pq.read_table(io.BytesIO(r.content))
        return json.dumps(t.to_pylist(), default=str) + str(t.schema.metadata)
    return r.content.decode("latin-1")


def _leaks(w: World, name: str, text: str, sent: str) -> list[str]:
    if name == "admin":
        return []
    return sorted(
        f"{owner_name}:{m}"
        for owner_name, p in w.who.items()
        if owner_name != name
        for m in p.markers
        if m in text and m not in sent
    )


def _call(w: World, method: str, path: str, case: Case, name: str) -> tuple[int, list[str]]:
    target = {
        "session_id": w.session_id,
        "policy_id": w.policy_id,
        "user_id": w.user_id,
        "job_id": w.job_id,
        "watch_id": w.watch_id,
        "study_id": w.study_id,
        "export_id": w.export_id,
        "slug": w.study_slug,
        "participant_id": w.participant_id,
        "shootout_id": w.shootout_id,
        "index": 1,
        "platform": "aibo",
        "name": "ugs",
    }
    if case.fresh == "study":
        target["study_id"] = w.new_study("user", state="draft")["id"]
    elif case.fresh == "session":
        target["session_id"] = w.new_session("user")
    elif case.fresh == "policy":
        target["policy_id"] = w.new_policy("user", w.session_id)
    elif case.fresh == "login":
        w.login(name)
    if case.before is not None:
        case.before(w)
    url = path.format(**target)
    body = None if case.body is None else case.body(w, name)
    r = w.client.request(method, url, json=body, headers=w.who[name].headers)
    if r.status_code == 201 and path == "/api/sessions":
        w.who[name].markers.add(r.json()["id"])
    if case.fresh == "login":
        w.login(name)
    return r.status_code, _leaks(w, name, _texts(r), url + json.dumps(body))


CASES = [
    pytest.param(m, p, case, id=f"{m} {p}{' (' + case.label + ')' if case.label else ''}")
    for (m, p), cases in MATRIX.items()
    for case in cases
]


@pytest.mark.parametrize(("method", "path", "case"), CASES)
def test_rest_matrix(world: World, method: str, path: str, case: Case):
    assert set(case.expect) == set(PRINCIPALS)
    wrong, leaks = [], []
    for name in PRINCIPALS:
        status, leaked = _call(world, method, path, case, name)
        if status != case.expect[name]:
            wrong.append(f"{name}: {status} (expected {case.expect[name]})")
        leaks += [f"{name} saw {x}" for x in leaked]
    assert not wrong, f"{method} {path}: " + "; ".join(wrong)
    assert not leaks, f"{method} {path} leaks: " + "; ".join(leaks)


# -- websocket ----------------------------------------------------------------------------
def _ws_token(w: World, name: str) -> str:
    # anon has no account: its best try is a made-up token
    return w.who[name].token or "not.a-token"


def _ws_messages(ws: Any, limit: int = 400) -> Iterator[Any]:
    for _ in range(limit):
        try:
            yield parse_server_message(ws.receive_text())
        except WebSocketDisconnect:
            return


def _join(w: World, name: str, sid: str, **hello_extra: Any) -> tuple[str, list[Any]]:
    """Hello from ``name``: ``welcome`` or the refusal's error code, and what came back."""
    with w.client.websocket_connect(f"/ws/sessions/{sid}") as ws:
        ws.send_text(hello(_ws_token(w, name), **hello_extra))
        got = []
        for msg in _ws_messages(ws):
            got.append(msg)
            if msg.type == "welcome" or (msg.type == "error" and msg.fatal):
                break
        first = got[0]
        return ("welcome" if first.type == "welcome" else first.code.value), got


def _ws_leaks(w: World, name: str, msgs: list[Any], sent: str) -> list[str]:
    text = "\n".join(m.model_dump_json() for m in msgs)
    return _leaks(w, name, text, sent)


WS_JOIN = {"anon": "unauthorized", "guest": "session_not_found", "other": "session_not_found",
           "user": "welcome", "admin": "welcome"}  # fmt: skip


def test_ws_hello_matrix(world: World):
    """hello to the user's session; another user's session answers as a missing one."""
    missing = secrets.token_hex(16)
    for name in PRINCIPALS:
        code, msgs = _join(world, name, world.session_id)
        assert code == WS_JOIN[name], name
        assert not _ws_leaks(world, name, msgs, world.session_id), name
        if code == "session_not_found":
            code2, msgs2 = _join(world, name, missing)
            assert code2 == code
            assert msgs2[0].message.replace(missing, "X") == msgs[0].message.replace(
                world.session_id, "X"
            )


def test_ws_ended_session_is_not_found_for_others(world: World):
    sid = world.new_session("user")
    world.client.post(f"/api/sessions/{sid}/end", headers=world.who["user"].headers)
    expect = {**WS_JOIN, "user": "session_ended", "admin": "session_ended"}
    for name in PRINCIPALS:
        assert _join(world, name, sid)[0] == expect[name], name


@pytest.mark.parametrize(
    "msg",
    [
        {"type": "action", "frame": 0, "action": [0.5], "seq": 1},
        {"type": "episode_start", "seq": 2},
        {"type": "episode_end", "success": True, "seq": 3},
        {"type": "ping", "t": 1.0, "seq": 4},
    ],
    ids=lambda m: m["type"],
)
def test_ws_actions_before_or_without_a_join_change_nothing(world: World, msg: dict):
    """Every action sent before a hello, or after a refused one, is refused and leaves the
    session untouched (never started, no action received)."""
    sid = world.idle_session_id
    for name in PRINCIPALS:
        with world.client.websocket_connect(f"/ws/sessions/{sid}") as ws:
            ws.send_text(json.dumps(msg))
            err = parse_server_message(ws.receive_text())
            assert err.type == "error" and err.code.value == "not_joined" and not err.fatal
            assert not _ws_leaks(world, name, [err], sid)
        if name in ("user", "admin"):
            continue  # their hello would start the session
        with world.client.websocket_connect(f"/ws/sessions/{sid}") as ws:
            ws.send_text(hello(_ws_token(world, name)))
            ws.send_text(json.dumps(msg))
            msgs = list(_ws_messages(ws))
            assert msgs[0].type == "error" and msgs[0].fatal and len(msgs) == 1, name
    status = world.client.get(f"/api/sessions/{sid}", headers=world.who["user"].headers).json()
    assert status["state"] == "created" and status["live"]["actions_received"] == 0


def test_ws_owner_and_admin_actions_are_taken(world: World):
    """Joined, the owner's and the admin's action, episode_start/end and ping are acked."""
    for name in ("user", "admin"):
        with world.client.websocket_connect(f"/ws/sessions/{world.session_id}") as ws:
            ws.send_text(hello(_ws_token(world, name)))
            frame = next(m for m in _ws_messages(ws) if m.type == "frame")
            sent = [
                {"type": "action", "frame": frame.frame, "action": [0.0] * 10, "seq": 1},
                {"type": "episode_start", "seq": 2},
                {"type": "episode_end", "success": False, "seq": 3},
                {"type": "ping", "t": 1.0, "seq": 4},
            ]
            for m in sent:
                ws.send_text(json.dumps(m))
            seen: set[int] = set()
            for m in _ws_messages(ws):
                assert m.type != "error", (name, m)
                if m.type in ("ack", "pong") and m.seq is not None:
                    seen.add(m.seq)
                if seen >= {1, 2, 3, 4}:
                    break
            assert seen >= {1, 2, 3, 4}, name


def test_ws_hello_naming_another_session_or_user_is_refused(world: World):
    other_sid = next(iter(m for m in world.who["other"].markers if len(m) == 32))
    code, _ = _join(world, "user", world.session_id, session_id=other_sid)
    assert code == "forbidden"  # hello's session differs from the URL's
    # a query token of one user and a hello of another
    url = f"/ws/sessions/{world.session_id}?token={world.who['other'].token}"
    with world.client.websocket_connect(url) as ws:
        ws.send_text(hello(_ws_token(world, "user")))
        err = parse_server_message(ws.receive_text())
        assert err.type == "error" and err.code.value == "unauthorized" and err.fatal
