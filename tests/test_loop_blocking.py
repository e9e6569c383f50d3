"""No route blocks the event loop: every route of the app (and the websocket join) is hit
while asyncio's debug mode logs each callback that holds the loop for more than
:data:`SLOW` seconds (``slow_callback_duration``), and none may.

The loop is the one every live session ticks on, so a slow callback is a late tick for all
of them. The database holds a long ended session (:data:`HISTORY_ROWS` logged ticks), so
a route that read it on the loop (its reaction lag, an export, a user's lag) would take
well over 20 ms there. Only a route's own callbacks count (:data:`BACKGROUND`). A slow
callback can also be the machine's doing (the process preempted mid-callback), so a route
is retried: it fails only when each of :data:`ATTEMPTS` tries logged one. A route the app
gains without an entry in :data:`CALLS` fails :func:`test_every_route_is_probed`.
"""

from __future__ import annotations

import asyncio
import json
import logging
import secrets
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import pytest
from fastapi.testclient import TestClient
from service_client import ADMIN, app_routes, hello, migrate, settings_for

from backend.core.config import RateLimit
from backend.main import create_app
from backend.protocol import parse_server_message
from bench.admin_load import seed_history

SLOW = 0.02
"""Seconds a callback may hold the loop (``loop.slow_callback_duration``)."""
ATTEMPTS = 3
HISTORY_ROWS = 40_000
PASSWORD = "correct horse battery"


BACKGROUND = ("name='session-", "name='rgame-", "HeapTrimmer.run", "_read_from_self")
"""Callbacks that are not a route's: the sessions' tick tasks, the registry's flush loop,
the heap trimmer, and the loop's own wake-up read. While a route's work runs in a thread
beside the loop they can be slowed by it (the GIL, a machine preempting a thread that holds
it); ``bench.admin_load`` measures that cost on the ticks. A route's own blocking work is
in its request's callbacks, which are all kept."""


class SlowCallbacks(logging.Handler):
    """Keeps asyncio's "Executing <handle> took N seconds" warnings of the callbacks that
    are not :data:`BACKGROUND`."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.lines: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        if record.msg == "Executing %s took %.3f seconds":
            handle, seconds = record.args  # type: ignore[misc]
            text = str(handle)
            if not any(b in text for b in BACKGROUND):
                self.lines.append(f"{text[:240]} took {seconds:.3f} s")


def _settle(c: TestClient) -> None:
    """Return once the loop has run one more callback. The warning of a slow callback is
    logged after it returns, and a portal call's caller may wake before that; a later
    callback runs only after it."""
    c.portal.call(lambda: None)


def _debug_loop() -> None:
    """Run in the app's loop (through the portal): the slow-callback threshold."""
    loop = asyncio.get_running_loop()
    assert loop.get_debug()
    loop.slow_callback_duration = SLOW


@dataclass
class World:
    client: TestClient
    admin: dict[str, str]
    user: dict[str, str]  # a registered user (password and logout)
    user_id: int
    history_id: str  # the long ended session
    history_user_id: int
    live_id: str  # the admin's live AIBO session (learner routes, joins, policies)
    policy_id: int
    job_id: int = 0
    watch_id: int = 0
    username: str = ""
    study_id: int = 0  # an open study of the admin's
    slug: str = ""
    part: dict[str, str] = field(default_factory=dict)  # its participant's token
    participant_id: int = 0
    trial_index: int = 0  # the participant's newest trial (the practice first)
    export_id: int = 0  # a study export of the admin's study
    timings: dict[str, float] = field(default_factory=dict)

    def call(
        self,
        method: str,
        url: str,
        headers: dict[str, str],
        body: Any = None,
        ok: tuple[int, ...] = (),
    ) -> Any:
        """The response; it must be 2xx or one of ``ok`` (a state conflict of the study
        journey does the same reads as a success)."""
        r = self.client.request(method, url, json=body, headers=headers)
        assert 200 <= r.status_code < 300 or r.status_code in ok, (
            f"{method} {url}: {r.status_code} {r.text[:300]}"
        )
        return r

    def new_study(self, state: str = "open") -> dict[str, Any]:
        body = {
            "slug": f"p-{secrets.token_hex(5)}",
            "title": "Probe study",
            "platform": "virtual",
            "trials_per_participant": 2,
            "trial_seconds": 60,
            "practice": True,
            "practice_seconds": 60,
            "questionnaire": {"likert": [{"prompt": "It was fun"}]},
            "completion_codes": {"completed": "CODE1"},
            "conditions": [{"name": "a"}, {"name": "b"}],
        }
        study = self.call("POST", "/api/studies", self.admin, body).json()
        if state != "draft":
            url = f"/api/studies/{study['id']}/state"
            study = self.call("POST", url, self.admin, {"state": state}).json()
        return study

    def new_session(self) -> str:
        body = {"platform": "virtual", "learner_kind": "sogp", "seed": 1}
        return self.call("POST", "/api/sessions", self.admin, body).json()["id"]

    def new_policy(self) -> int:
        body = {"session_id": self.live_id, "name": f"p-{secrets.token_hex(3)}"}
        return self.call("POST", "/api/policies", self.admin, body).json()["id"]

    def wait_evaluations(self) -> None:
        deadline = time.monotonic() + 60
        while any(
            j["state"] == "running"
            for j in self.call("GET", "/api/admin/evaluations", self.admin).json()
        ):
            assert time.monotonic() < deadline, "the evaluation did not finish"
            time.sleep(0.05)

    def login_user(self) -> None:
        r = self.call(
            "POST", "/api/auth/login", {}, {"username": self.username, "password": PASSWORD}
        )
        self.user = {"Authorization": f"Bearer {r.json()['access_token']}"}


def _join(w: World) -> None:
    """The websocket join (its database reads), a few frames, an action acked."""
    tok = w.admin["Authorization"].removeprefix("Bearer ")
    with w.client.websocket_connect(f"/ws/sessions/{w.live_id}") as ws:
        ws.send_text(hello(tok))
        frame = None
        for _ in range(50):
            msg = parse_server_message(ws.receive_text())
            assert msg.type != "error", msg
            if msg.type == "frame":
                frame = msg
                break
        assert frame is not None
        ws.send_text(
            json.dumps({"type": "action", "frame": frame.frame, "action": [0.0] * 10, "seq": 1})
        )
        for _ in range(50):
            msg = parse_server_message(ws.receive_text())
            if msg.type == "ack":
                return
        raise AssertionError("no ack")


def _get(path: str, who: str = "admin") -> Callable[[World], Any]:
    return lambda w: w.call("GET", path.format(**vars(w)), getattr(w, who))


def _post(path: str, body: Callable[[World], Any] | None = None) -> Callable[[World], Any]:
    return lambda w: w.call(
        "POST", path.format(**vars(w)), w.admin, None if body is None else body(w)
    )


def _password(w: World) -> None:
    body = {"current_password": PASSWORD, "new_password": PASSWORD}
    w.call("POST", "/api/auth/password", w.user, body)
    w.login_user()  # the change revoked the token


def _logout(w: World) -> None:
    w.call("POST", "/api/auth/logout", w.user)
    w.login_user()


def _resume(w: World) -> None:
    w.call("POST", f"/api/sessions/{w.live_id}/resume", w.admin)
    # paused again: a session ticking with no client for the rest of the probe would only
    # add load (the probe is about the routes' own callbacks)
    w.call("POST", f"/api/sessions/{w.live_id}/pause", w.admin)


def _part(path: str, body: Any = None) -> Callable[[World], Any]:
    """A participant's call; 409 (not yet, or no longer, its step) counts as an answer."""
    return lambda w: w.call("POST", f"/api/participate/{w.slug}{path}", w.part, body, ok=(409,))


def _start_trial(w: World, path: str) -> None:
    r = w.call("POST", f"/api/participate/{w.slug}{path}", w.part, ok=(409,))
    if r.status_code == 201:
        w.trial_index = r.json()["index"]


def _delete_policy(w: World) -> None:
    w.call("DELETE", f"/api/policies/{w.new_policy()}", w.admin)


def _end(w: World) -> None:
    w.call("POST", f"/api/sessions/{w.new_session()}/end", w.admin)


def _evaluate(w: World) -> None:
    w.wait_evaluations()
    body = {"policy_id": w.policy_id, "locations": [1], "max_ticks": 2}
    w.job_id = w.call("POST", "/api/admin/evaluations", w.admin, body).json()["id"]
    w.wait_evaluations()  # its thread would compete with the next routes


def _watch(w: World) -> None:
    body = {"policy_id": w.policy_id}
    w.watch_id = w.call("POST", "/api/admin/watch", w.admin, body).json()["id"]


# (method, route template) → one hit of it, with a real answer (2xx) and real work: the
# heavy reads name the long session or its user.
CALLS: dict[tuple[str, str], Callable[[World], Any]] = {
    ("GET", "/api/health"): _get("/api/health"),
    ("GET", "/api/platforms/aibo"): _get("/api/platforms/aibo"),
    ("GET", "/api/learners"): _get("/api/learners"),
    ("GET", "/api/tasks"): _get("/api/tasks"),
    ("GET", "/openapi.json"): _get("/openapi.json"),
    ("GET", "/docs"): _get("/docs"),
    ("GET", "/docs/oauth2-redirect"): _get("/docs/oauth2-redirect"),
    ("GET", "/redoc"): _get("/redoc"),
    ("POST", "/api/auth/guest"): _post("/api/auth/guest"),
    ("POST", "/api/auth/register"): _post(
        "/api/auth/register",
        lambda w: {"username": f"u-{secrets.token_hex(4)}", "password": PASSWORD},
    ),
    ("POST", "/api/auth/login"): lambda w: w.login_user(),
    ("POST", "/api/auth/password"): _password,
    ("POST", "/api/auth/logout"): _logout,
    ("GET", "/api/users/me"): _get("/api/users/me", "user"),
    ("GET", "/api/users/me/lag"): _get("/api/users/me/lag", "user"),
    ("GET", "/api/users"): _get("/api/users?limit=1000"),
    ("GET", "/api/users/{user_id}"): _get("/api/users/{history_user_id}"),
    ("POST", "/api/sessions"): _post(
        "/api/sessions", lambda w: {"platform": "aibo", "policy_id": w.policy_id}
    ),
    ("GET", "/api/sessions"): _get("/api/sessions"),
    ("GET", "/api/sessions/{session_id}"): _get("/api/sessions/{live_id}"),
    ("POST", "/api/sessions/{session_id}/pause"): _post("/api/sessions/{live_id}/pause"),
    ("POST", "/api/sessions/{session_id}/resume"): _resume,
    ("POST", "/api/sessions/{session_id}/end"): _end,
    ("GET", "/api/sessions/{session_id}/lag"): _get("/api/sessions/{history_id}/lag"),
    ("GET", "/api/sessions/{session_id}/learner"): _get("/api/sessions/{live_id}/learner"),
    ("GET", "/api/sessions/{session_id}/learner/history"): _get(
        "/api/sessions/{live_id}/learner/history"
    ),
    ("GET", "/api/sessions/{session_id}/samples.csv"): _get(
        "/api/sessions/{history_id}/samples.csv"
    ),
    ("GET", "/api/sessions/{session_id}/samples.parquet"): _get(
        "/api/sessions/{history_id}/samples.parquet"
    ),
    ("GET", "/api/sessions/{session_id}/lerobot.zip"): _get(
        "/api/sessions/{history_id}/lerobot.zip"
    ),
    ("POST", "/api/policies"): lambda w: w.new_policy(),
    ("GET", "/api/policies"): _get("/api/policies"),
    ("GET", "/api/leaderboard"): _get("/api/leaderboard?task=score&limit=50"),
    ("GET", "/api/policies/{policy_id}"): _get("/api/policies/{policy_id}"),
    ("DELETE", "/api/policies/{policy_id}"): _delete_policy,
    ("GET", "/api/admin/users"): _get("/api/admin/users?limit=1000"),
    ("GET", "/api/admin/users/{user_id}/lag"): _get("/api/admin/users/{history_user_id}/lag"),
    ("GET", "/api/admin/sessions"): _get("/api/admin/sessions?limit=200"),
    ("GET", "/api/admin/sessions/{session_id}/live"): _get("/api/admin/sessions/{live_id}/live"),
    ("GET", "/api/admin/stats"): _get("/api/admin/stats"),
    ("GET", "/api/admin/demonstrators"): _get("/api/admin/demonstrators?limit=1000"),
    ("POST", "/api/admin/evaluations"): _evaluate,
    ("GET", "/api/admin/evaluations"): _get("/api/admin/evaluations"),
    ("GET", "/api/admin/evaluations/{job_id}"): _get("/api/admin/evaluations/{job_id}"),
    ("POST", "/api/admin/watch"): _watch,
    ("POST", "/api/admin/watch/{watch_id}/step"): _post(
        "/api/admin/watch/{watch_id}/step", lambda w: {"ticks": 5}
    ),
    ("WS", "/ws/sessions/{session_id}"): _join,
    # studies: the researcher's routes, then a participant's journey, then the researcher's
    # views of it
    ("POST", "/api/studies"): lambda w: w.new_study("draft"),
    ("GET", "/api/studies"): _get("/api/studies"),
    ("PUT", "/api/studies/researchers/{user_id}"): lambda w: w.call(
        "PUT", f"/api/studies/researchers/{w.user_id}", w.admin, {"researcher": True}
    ),
    ("GET", "/api/studies/{study_id}"): _get("/api/studies/{study_id}"),
    ("PATCH", "/api/studies/{study_id}"): lambda w: w.call(
        "PATCH", f"/api/studies/{w.study_id}", w.admin, {"description": "changed"}
    ),
    ("POST", "/api/studies/{study_id}/state"): lambda w: w.call(
        "POST", f"/api/studies/{w.new_study('draft')['id']}/state", w.admin, {"state": "open"}
    ),
    ("GET", "/api/participate/{slug}"): _get("/api/participate/{slug}", "part"),
    ("POST", "/api/participate/{slug}"): lambda w: w.call(
        "POST", f"/api/participate/{w.slug}", {}, {"params": {"PROLIFIC_PID": secrets.token_hex(4)}}
    ),
    ("GET", "/api/participate/{slug}/me"): _get("/api/participate/{slug}/me", "part"),
    ("POST", "/api/participate/{slug}/heartbeat"): _part("/heartbeat", {}),
    ("POST", "/api/participate/{slug}/consent"): _part("/consent", {"accept": True}),
    ("POST", "/api/participate/{slug}/practice"): lambda w: _start_trial(w, "/practice"),
    ("GET", "/api/participate/{slug}/trials/{index}"): lambda w: w.call(
        "GET", f"/api/participate/{w.slug}/trials/{w.trial_index}", w.part
    ),
    ("POST", "/api/participate/{slug}/trials/{index}/end"): lambda w: w.call(
        "POST", f"/api/participate/{w.slug}/trials/{w.trial_index}/end", w.part, ok=(409,)
    ),
    ("POST", "/api/participate/{slug}/trials"): lambda w: _start_trial(w, "/trials"),
    ("POST", "/api/participate/{slug}/questionnaire"): _part("/questionnaire", {"likert": [4]}),
    ("POST", "/api/participate/{slug}/complete"): _part("/complete"),
    ("GET", "/api/studies/{study_id}/counts"): _get("/api/studies/{study_id}/counts"),
    ("GET", "/api/studies/{study_id}/timeline"): _get("/api/studies/{study_id}/timeline"),
    ("GET", "/api/studies/{study_id}/participants"): _get("/api/studies/{study_id}/participants"),
    ("GET", "/api/studies/{study_id}/participants.csv"): _get(
        "/api/studies/{study_id}/participants.csv"
    ),
    ("GET", "/api/studies/{study_id}/answers.csv"): _get("/api/studies/{study_id}/answers.csv"),
    ("GET", "/api/studies/{study_id}/trial-learners"): _get(
        "/api/studies/{study_id}/trial-learners"
    ),
    ("DELETE", "/api/studies/{study_id}/trial-learners"): lambda w: w.call(
        "DELETE", f"/api/studies/{w.study_id}/trial-learners", w.admin
    ),
    ("GET", "/api/studies/{study_id}/participants/{participant_id}/live"): lambda w: w.call(
        "GET",
        f"/api/studies/{w.study_id}/participants/{w.participant_id}/live",
        w.admin,
        ok=(404, 409),
    ),
    ("GET", "/api/studies/{study_id}/participants/{participant_id}/learner"): lambda w: w.call(
        "GET",
        f"/api/studies/{w.study_id}/participants/{w.participant_id}/learner",
        w.admin,
        ok=(404, 409),
    ),
    ("POST", "/api/studies/{study_id}/participants/{participant_id}/end-session"): lambda w: w.call(
        "POST",
        f"/api/studies/{w.study_id}/participants/{w.participant_id}/end-session",
        w.admin,
        ok=(404, 409),
    ),
    ("POST", "/api/studies/{study_id}/participants/{participant_id}/exclude"): lambda w: w.call(
        "POST",
        f"/api/studies/{w.study_id}/participants/{w.participant_id}/exclude",
        w.admin,
        {"reason": "probe"},
    ),
    # shootouts: the reads, and a challenge of a scope with no crowd policy yet (409: it
    # reads the scope's versions as a start does)
    ("GET", "/api/shootouts"): _get("/api/shootouts"),
    ("GET", "/api/shootouts/opponents"): _get("/api/shootouts/opponents"),
    ("GET", "/api/shootouts/{shootout_id}"): lambda w: w.call(
        "GET", "/api/shootouts/999999", w.admin, ok=(404,)
    ),
    ("POST", "/api/shootouts"): lambda w: w.call(
        "POST", "/api/shootouts", w.admin, {"scope": "aibo/ugs"}, ok=(409,)
    ),
    ("GET", "/api/crowd/trainer"): _get("/api/crowd/trainer"),
    ("GET", "/api/crowd/scopes"): _get("/api/crowd/scopes"),
    ("GET", "/api/crowd/{platform}/{name}/current"): lambda w: w.call(
        "GET", "/api/crowd/aibo/ugs/current", w.admin, ok=(404,)
    ),
    ("GET", "/api/crowd/{platform}/{name}/versions"): _get("/api/crowd/aibo/ugs/versions"),
    ("GET", "/api/crowd/{platform}/{name}/curve"): _get("/api/crowd/study/{study_id}/curve"),
    ("POST", "/api/studies/{study_id}/exports"): lambda w: _start_export(w),
    ("GET", "/api/studies/{study_id}/exports"): _get("/api/studies/{study_id}/exports"),
    ("GET", "/api/studies/{study_id}/exports/{export_id}"): lambda w: _export_get(w, ""),
    ("GET", "/api/studies/{study_id}/exports/{export_id}/download"): lambda w: _export_get(
        w, "/download"
    ),
    ("MOUNT", ""): _get("/"),  # the built frontend, when frontend/dist exists
}


def _start_export(w: World) -> Any:
    runner = w.client.app.state.study_exports  # type: ignore[attr-defined]
    if w.export_id:
        runner.wait(w.export_id, 60)  # one at a time
    r = w.call("POST", f"/api/studies/{w.study_id}/exports", w.admin, {})
    w.export_id = r.json()["id"]
    return r


def _export_get(w: World, tail: str) -> Any:
    if not w.export_id:
        _start_export(w)
    w.client.app.state.study_exports.wait(w.export_id, 60)  # type: ignore[attr-defined]
    return w.call("GET", f"/api/studies/{w.study_id}/exports/{w.export_id}{tail}", w.admin)


@pytest.fixture(scope="module")
def probe(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[World, SlowCallbacks]]:
    db = tmp_path_factory.mktemp("blocking") / "rgame.db"
    url = migrate(f"sqlite:///{db}")
    history_id = seed_history(url, HISTORY_ROWS)
    loose = RateLimit(burst=1000, per_minute=1000)
    settings = settings_for(
        url,
        rate_limit_register_ip=loose,
        rate_limit_login_ip=loose,
        rate_limit_guest_ip=loose,
    )
    slow = SlowCallbacks()
    log = logging.getLogger("asyncio")
    log.addHandler(slow)
    old_level, old_disabled = log.level, log.disabled
    log.setLevel(logging.WARNING)
    log.disabled = False  # a logging.config call elsewhere in the run may have disabled it
    c = TestClient(create_app(settings), backend_options={"debug": True})
    c.__enter__()
    try:
        c.portal.call(_debug_loop)
        _assert_detects(c, slow)  # a blind probe would pass every route
        r = c.post("/api/auth/login", json={"username": ADMIN[0], "password": ADMIN[1]})
        admin = {"Authorization": f"Bearer {r.json()['access_token']}"}
        username = f"user-{secrets.token_hex(4)}"
        body = {"username": username, "password": PASSWORD}
        user_tok = c.post("/api/auth/register", json=body).json()["access_token"]
        user = {"Authorization": f"Bearer {user_tok}"}
        user_id = c.get("/api/users/me", headers=user).json()["id"]
        hist = c.get(f"/api/sessions/{history_id}", headers=admin).json()
        w = World(c, admin, user, user_id, history_id, hist["user_id"], "", 0, username=username)
        body = {"platform": "aibo", "task": "ugs", "learner_kind": "sogp", "seed": 2}
        w.live_id = w.call("POST", "/api/sessions", admin, body).json()["id"]
        w.policy_id = w.new_policy()
        study = w.new_study()
        w.study_id, w.slug = study["id"], study["slug"]
        body = {"params": {"PROLIFIC_PID": "probe"}, "device": "keyboard"}
        entered = w.call("POST", f"/api/participate/{w.slug}", {}, body).json()
        w.part = {"Authorization": f"Bearer {entered['token']}"}
        rows = w.call("GET", f"/api/studies/{w.study_id}/participants", admin).json()
        w.participant_id = rows["items"][0]["id"]
        yield w, slow
    finally:
        c.__exit__(None, None, None)
        log.removeHandler(slow)
        log.setLevel(old_level)
        log.disabled = old_disabled


def test_every_route_is_probed(probe: tuple[World, SlowCallbacks]):
    routes = app_routes(probe[0].client)
    missing = routes - set(CALLS)
    assert not missing, f"routes the blocking probe does not hit: {sorted(missing)}"


def test_no_route_holds_the_loop_over_20_ms(probe: tuple[World, SlowCallbacks]):
    w, slow = probe
    routes = app_routes(w.client)
    blocking: dict[str, list[str]] = {}
    for key, hit in CALLS.items():
        if key not in routes:  # the frontend mount when the frontend is not built
            continue
        tries: list[str] = []
        for _ in range(ATTEMPTS):
            n = len(slow.lines)
            t = time.monotonic()
            hit(w)
            _settle(w.client)
            w.timings[f"{key[0]} {key[1]}"] = time.monotonic() - t
            got = slow.lines[n:]
            if not got:
                break
            tries.append(got[0])
        else:
            blocking[f"{key[0]} {key[1]}"] = tries
    assert not blocking, "routes that held the event loop over 20 ms on every try:\n" + "\n".join(
        f"{route}: {tries}" for route, tries in blocking.items()
    )
    # the heavy reads really were heavy: on the loop they would have been caught
    assert w.timings["GET /api/sessions/{session_id}/samples.csv"] > SLOW


def _assert_detects(c: TestClient, slow: SlowCallbacks) -> None:
    n = len(slow.lines)
    c.portal.call(lambda: time.sleep(0.05))
    _settle(c)
    took = [float(line.rsplit(" took ", 1)[1].split()[0]) for line in slow.lines[n:]]
    assert any(t >= 0.05 for t in took), slow.lines[n:]


def test_the_probe_sees_a_blocking_callback(probe: tuple[World, SlowCallbacks]):
    """The detector itself: 50 ms of blocking work on the app's loop is logged."""
    w, slow = probe
    _assert_detects(w.client, slow)


def test_a_large_suspect_body_is_not_parsed_on_the_loop(probe: tuple[World, SlowCallbacks]):
    """A body that may hold NaN is parsed and walked by the finite-number check
    (``backend/api/finite_json.py``): for ≈ 0.5 MB that is tens of ms, so not on the loop
    (FastAPI's own parse of it, in C, stays well under 20 ms)."""
    w, slow = probe
    body = {"username": "nobody", "password": "irrelevant", "note": ["NaN"] * 70_000}
    tries: list[str] = []
    for _ in range(ATTEMPTS):
        n = len(slow.lines)
        r = w.client.post("/api/auth/login", json=body)
        _settle(w.client)
        assert r.status_code in (401, 422), r.text[:200]
        if not slow.lines[n:]:
            return
        tries.append(slow.lines[n])
    raise AssertionError(f"the body's check held the loop on every try: {tries}")
