"""Browser tests of a crowd study (frontend/dist in real Chromium against a real server):
one participant's whole journey from the study link to the completion code by keyboard
alone; one trial on a phone in mobile emulation driven by touch events on the on-screen
controls; resume after closing the tab; a declined consent; an XSS payload as the Prolific
id shown as text on the researcher's page; and a researcher creating a study in the
dashboard and seeing a participant appear while they take part.

``RGAME_SCREENSHOTS=<dir>`` saves the pages docs/studies.md shows.
"""

from __future__ import annotations

import json
import secrets
import urllib.parse
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from playwright.sync_api import Browser, Page, Playwright, expect
from service_client import ADMIN, REPO, TEST_SECRET, migrate
from sqlalchemy import create_engine
from test_browser import SHOTS, browser, pw
from test_browser_touch import DEVICE, PORTRAIT, Fingers, _box, _centre, _check_layout
from test_shootout_api import add_crowd_version

from backend.local_server import local_server

__all__ = ["browser", "pw"]  # fixtures

XSS = '<img src=x onerror="window.__xss=1">'
DB: dict[str, str] = {}  # the server's database (a crowd policy is put in directly)


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    assert (REPO / "frontend" / "dist" / "participate.html").is_file(), "run `make frontend`"
    tmp = tmp_path_factory.mktemp("browser-study")
    url = migrate(f"sqlite:///{tmp / 'study.db'}")
    env = {
        "SECRET_KEY": TEST_SECRET,
        "RGAME_ADMIN_USERNAME": ADMIN[0],
        "RGAME_ADMIN_PASSWORD": ADMIN[1],
        "RGAME_LEARNER_KIND": "sogp",
        # every participant here is a guest account from one address
        "RGAME_RATE_LIMIT_GUEST_IP": '{"burst": 1000, "per_minute": 1000}',
        # the thanks page's shootout: one short shot
        "RGAME_SHOOTOUT_SHOTS": "1",
        "RGAME_SHOOTOUT_SHOT_SECONDS": "5",
    }
    DB["url"] = url
    with local_server(url, tmp / "server.log", env=env, lifetime_s=400) as srv:
        yield srv.base


@pytest.fixture
def page(browser: Browser) -> Iterator[Page]:
    ctx = browser.new_context(viewport={"width": 1100, "height": 900})
    p = ctx.new_page()
    p.set_default_timeout(30_000)
    try:
        yield p
    finally:
        ctx.close()


def _call(base: str, path: str, body: Any = None, token: str | None = None) -> Any:
    req = urllib.request.Request(
        base + path, data=None if body is None else json.dumps(body).encode()
    )
    req.add_header("Content-Type", "application/json")
    if token:
        req.add_header("Authorization", f"Bearer {token}")
    with urllib.request.urlopen(req, timeout=30) as r:
        return json.loads(r.read().decode())


def _admin(base: str) -> str:
    return _call(base, "/api/auth/login", {"username": ADMIN[0], "password": ADMIN[1]})[
        "access_token"
    ]


def _study(base: str, **kw: Any) -> dict[str, Any]:
    tok = _admin(base)
    body = {
        "slug": f"b-{secrets.token_hex(4)}",
        "title": "Teach the robot dog",
        "description": "A short **game**: show a robot dog how to score a goal.",
        "expected_minutes": 5,
        "platform": "aibo",
        "task": "ugs",
        "trials_per_participant": 1,
        "trial_seconds": 3,
        "practice_seconds": 2,
        "extra_trials": 0,
        "locations": {"scheme": "fixed", "indices": [4]},
        "consent_md": "# Consent\nYou will play a game, recorded.\n\n- It is voluntary.",
        "instructions_md": "Walk to the **orange** ball and kick it into the goal.",
        "questionnaire": {
            "likert": [{"prompt": "The robot learned from me", "points": 5}],
            "free_text": "Anything else?",
        },
        "completion_codes": {"completed": "KEYS2027", "declined": "NOPE2027"},
        "completion_redirect": "https://app.prolific.com/submissions/complete?cc={code}",
        "conditions": [{"name": "a", "tau": 0.1}, {"name": "b", "tau": 0.3}],
        "min_active_share": 0.5,
        **kw,
    }
    s = _call(base, "/api/studies", body, tok)
    _call(base, f"/api/studies/{s['id']}/state", {"state": "open"}, tok)
    return s


def _link(base: str, slug: str, pid: str) -> str:
    q = urllib.parse.urlencode({"PROLIFIC_PID": pid, "STUDY_ID": "st", "SESSION_ID": "se"})
    return f"{base}/s/{slug}?{q}"


def _shot(page: Page, name: str) -> None:
    if SHOTS:
        Path(SHOTS).mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(Path(SHOTS) / name), full_page=True)


def _play_by_keyboard(page: Page, label: str, shot: str | None = None) -> None:
    """Hold W (walk forward) through a trial until its result shows."""
    expect(page.locator("#trial-label")).to_have_text(label)
    page.wait_for_function("window.__rgameStudy && window.__rgameStudy.framesSeen > 2")
    page.keyboard.down("w")
    expect(page.locator("#control-source")).to_have_attribute("data-source", "demonstrator")
    if shot:
        _shot(page, shot)
    expect(page.locator("#trial-result")).to_be_visible(timeout=30_000)
    page.keyboard.up("w")


def test_whole_journey_by_keyboard_to_the_completion_code(page: Page, server: str):
    s = _study(server)
    page.goto(_link(server, s["slug"], "kbd-1"))
    expect(page.locator("#landing h2")).to_have_text("Teach the robot dog")
    expect(page.locator("#landing strong")).to_have_text("game")  # the description's Markdown
    expect(page.locator("#device")).to_contain_text("the keyboard")
    _shot(page, "study-landing.png")
    page.keyboard.press("Enter")  # Start (focused)
    expect(page.locator("#consent h3")).to_have_text("Consent")
    expect(page.locator("#consent li")).to_have_text("It is voluntary.")
    _shot(page, "study-consent.png")
    page.keyboard.press("Enter")  # I agree (focused)
    expect(page.locator("#controls-figure")).to_have_attribute("data-device", "keyboard")
    expect(page.locator("#colour-key")).to_contain_text("you are moving the robot")
    expect(page.locator("#goal")).to_contain_text("Score a goal")
    _shot(page, "study-instructions.png")
    page.keyboard.press("Enter")  # Begin the practice
    expect(page.locator("#countdown")).to_have_text("3")
    _play_by_keyboard(page, "Practice trial")
    expect(page.locator("#trial-result")).to_contain_text("That was the practice")
    page.keyboard.press("Enter")  # Continue
    _play_by_keyboard(page, "Trial 1 of 1", shot="study-trial.png")
    expect(page.locator("#trial-result")).to_have_attribute("data-counted", "true")
    page.keyboard.press("Enter")
    expect(page.locator("#questionnaire legend")).to_have_text("The robot learned from me")
    page.keyboard.press("ArrowRight")  # the first choice is focused: move to (and check) 2
    page.keyboard.press("ArrowRight")
    page.keyboard.press("Tab")
    page.keyboard.type("It walked well.")
    _shot(page, "study-questionnaire.png")
    page.keyboard.press("Tab")
    page.keyboard.press("Enter")  # Send answers
    expect(page.locator("#completion-code")).to_have_text("KEYS2027")
    expect(page.locator("#redirect")).to_have_attribute(
        "href", "https://app.prolific.com/submissions/complete?cc=KEYS2027"
    )
    expect(page.locator("#redirect")).to_be_focused()
    _shot(page, "study-thanks.png")
    # the server agrees: completed, and the answers are the ones typed
    tok = _admin(server)
    rows = _call(server, f"/api/studies/{s['id']}/participants", token=tok)["items"]
    assert [(r["platform_pid"], r["status"]) for r in rows] == [("kbd-1", "completed")]
    req = urllib.request.Request(f"{server}/api/studies/{s['id']}/answers.csv")
    req.add_header("Authorization", f"Bearer {tok}")
    with urllib.request.urlopen(req, timeout=30) as r:
        answers = r.read().decode()
    assert ",likert_0,The robot learned from me,3," in answers and "It walked well." in answers
    # reloading the finished study shows the code again, never a second run
    page.reload()
    expect(page.locator("#completion-code")).to_have_text("KEYS2027")
    # a study with a crowd policy: the finished participant may challenge it from the
    # thanks page (a score study's robot shoots, the participant keeps goal)
    engine = create_engine(DB["url"])
    add_crowd_version(engine, f"study/{s['id']}", "ugs")
    engine.dispose()
    page.reload()
    challenge = page.locator(f"#challenge-study-{s['id']}")
    robot = f"crowd robot (study {s['id']}, version 1)"
    expect(challenge).to_have_text(f"Keep goal against the {robot}")
    challenge.click()
    expect(page.locator("#shootout-role")).to_contain_text("You keep goal")
    expect(page.locator("#shootout-result")).to_be_visible(timeout=30_000)
    expect(page.locator("#shootout-shots li")).to_have_count(1)
    expect(page.locator("#completion-code")).to_have_text("KEYS2027")  # still there, above
    _shot(page, "study-thanks-shootout.png")


def test_one_trial_on_a_phone_by_touch(browser: Browser, pw: Playwright, server: str):
    s = _study(server, practice=False, trial_seconds=6)
    device = {k: v for k, v in pw.devices[DEVICE].items() if k != "default_browser_type"}
    ctx = browser.new_context(**device)
    phone = ctx.new_page()
    phone.set_default_timeout(30_000)
    phone.goto(_link(server, s["slug"], "phone-1"))
    expect(phone.locator("#device")).to_contain_text("the touch screen")
    phone.tap("#start")
    phone.tap("#consent-yes")
    expect(phone.locator("#controls-figure")).to_have_attribute("data-device", "touch")
    phone.tap("#begin")
    expect(phone.locator("#touch-stick")).to_be_visible()
    # the thumb goes down during the countdown, as a player's would: the trial's clock
    # starts when the page joins after it
    fingers = Fingers(phone)
    x, y = _centre(_box(phone, "#touch-stick .base"))
    fingers.press(1, x, y)
    fingers.move(1, x, y - 60)  # the stick pushed up: walk forward
    assert phone.evaluate("window.__rgameStudy.touch.control().forward") > 0.5
    expect(phone.locator("#control-source")).to_have_attribute("data-source", "demonstrator")
    _check_layout(phone, PORTRAIT)
    _shot(phone, "study-trial-phone.png")
    expect(phone.locator("#trial-result")).to_be_visible(timeout=30_000)
    fingers.lift(1)
    expect(phone.locator("#trial-result")).to_have_attribute("data-counted", "true")
    ctx.close()


def test_resume_after_closing_the_tab(browser: Browser, server: str):
    s = _study(server, practice_seconds=30)
    ctx = browser.new_context()
    page = ctx.new_page()
    page.set_default_timeout(30_000)
    link = _link(server, s["slug"], "resumer")
    page.goto(link)
    page.click("#start")
    page.click("#consent-yes")
    page.click("#begin")
    page.wait_for_function("window.__rgameStudy && window.__rgameStudy.framesSeen > 2")
    first = page.evaluate("window.__rgameStudy.sessionId")
    page.close()  # the tab, mid-practice
    again = ctx.new_page()
    again.set_default_timeout(30_000)
    again.goto(link)
    again.click("#begin")  # the instructions once more, then the same practice
    again.wait_for_function("window.__rgameStudy && window.__rgameStudy.framesSeen > 2")
    assert again.evaluate("window.__rgameStudy.sessionId") == first
    expect(again.locator("#trial-label")).to_have_text("Practice trial")
    ctx.close()
    # another browser with the same Prolific id is the same participant, not a new one
    other = browser.new_context()
    p2 = other.new_page()
    p2.goto(link)
    p2.click("#start")
    expect(p2.locator("#begin")).to_be_visible()  # past the consent already given
    other.close()
    rows = _call(server, f"/api/studies/{s['id']}/participants", token=_admin(server))["items"]
    assert [r["platform_pid"] for r in rows] == ["resumer"]


def test_declined_consent(page: Page, server: str):
    s = _study(server)
    page.goto(_link(server, s["slug"], "decliner"))
    expect(page.locator("#start")).to_be_focused()
    page.keyboard.press("Enter")
    page.focus("#consent-no")
    page.keyboard.press("Enter")
    expect(page.locator("#declined")).to_contain_text("You declined to take part")
    expect(page.locator("#completion-code")).to_have_text("NOPE2027")
    _shot(page, "study-declined.png")
    page.reload()
    expect(page.locator("#declined")).to_be_visible()  # recorded: no second chance to play
    counts = _call(server, f"/api/studies/{s['id']}/counts", token=_admin(server))
    assert counts["totals"]["declined"] == 1


def test_unknown_study_and_a_closed_one(page: Page, server: str):
    page.goto(f"{server}/s/no-such-study?PROLIFIC_PID=x")
    expect(page.locator("#not-found")).to_contain_text("no study at this address")
    s = _study(server)
    _call(server, f"/api/studies/{s['id']}/state", {"state": "paused"}, _admin(server))
    page.goto(_link(server, s["slug"], "late"))
    # a paused study says so at once: no landing page and Start button first
    expect(page.locator("#refusal")).to_contain_text("paused")
    expect(page.locator("#start")).to_have_count(0)
    expect(page.locator("#come-back")).to_contain_text("come back")


def _login_admin(page: Page, server: str) -> None:
    page.goto(server + "/")
    page.fill("#username", ADMIN[0])
    page.fill("#password", ADMIN[1])
    page.click("#login")
    expect(page.locator("#nav-studies")).to_be_visible()


def test_xss_payload_as_the_prolific_id_is_text(browser: Browser, server: str):
    s = _study(server)
    part = browser.new_context().new_page()
    part.goto(_link(server, s["slug"], XSS))
    part.click("#start")
    expect(part.locator("#consent")).to_be_visible()
    res = browser.new_context().new_page()
    _login_admin(res, server)
    res.goto(f"{server}/#/studies/{s['id']}")
    cell = res.locator("#participant-table td.pid")
    expect(cell).to_have_text(XSS)
    assert res.locator("#participant-table img").count() == 0
    assert part.evaluate("window.__xss") is None and res.evaluate("window.__xss") is None
    part.context.close()
    res.context.close()


def test_researcher_creates_a_study_and_sees_a_participant_live(browser: Browser, server: str):
    res = browser.new_context(viewport={"width": 1280, "height": 1000}).new_page()
    res.set_default_timeout(30_000)
    _login_admin(res, server)
    res.click("#nav-studies")
    slug = f"ui-{secrets.token_hex(3)}"
    res.fill("#study-title", "Dashboard study")
    res.fill("#study-slug", slug)
    res.fill("#study-description", "Made in the dashboard.")
    res.fill("#study-trials", "1")
    res.fill("#study-seconds", "30")
    res.fill("#study-code", "DASH2027")
    _shot(res, "study-new.png")
    res.click("#create-study")
    expect(res.locator("#study-page h2")).to_contain_text("Dashboard study")
    expect(res.locator("#study-state")).to_have_text("draft")
    res.click("#state-open")
    expect(res.locator("#study-state")).to_have_text("open")
    expect(res.locator("#study-link")).to_have_text(f"{server}/s/{slug}")
    expect(res.locator("#participant-table tbody tr")).to_have_count(0)
    # a participant arrives and plays; the page shows them without a reload
    part = browser.new_context().new_page()
    part.set_default_timeout(30_000)
    part.goto(_link(server, slug, "live-1"))
    part.click("#start")
    row = res.locator('#participant-table tr:has(td.pid:text-is("live-1"))')
    expect(row.locator("td.status")).to_have_text("arrived")
    part.click("#consent-yes")
    expect(row.locator("td.status")).to_have_text("consented")
    part.click("#begin")
    part.wait_for_function("window.__rgameStudy && window.__rgameStudy.framesSeen > 2")
    part.keyboard.down("w")
    expect(row.locator("td.status")).to_have_text("practising")
    expect(res.locator('#counts-table tr[data-condition="A"] td').nth(1)).to_have_text("1 / 10")
    row.locator(".act-watch").click()
    expect(res.locator("#live-info")).to_contain_text("trial 0 · running")
    _shot(res, "study-dashboard.png")
    row.locator(".act-end").click()  # end the participant's session
    expect(part.locator("#trial-result")).to_be_visible(timeout=30_000)
    part.keyboard.up("w")
    part.context.close()
    # the crowd policy's curve (none yet) and the LeRobot export: progress, then a download
    expect(res.locator("#crowd-info")).to_contain_text("no crowd policy yet")
    res.click("#export-lerobot")
    expect(res.locator("#export-download")).to_be_visible(timeout=60_000)
    with res.expect_download() as got:
        res.click("#export-download")
    assert got.value.suggested_filename == f"{slug}-lerobot.zip"
    # and the same frames as one CSV file
    res.click("#export-csv")
    expect(res.locator("#export-status")).to_contain_text("(csv) done", timeout=60_000)
    with res.expect_download() as got:
        res.click("#export-download")
    assert got.value.suggested_filename == f"{slug}-frames.csv"
    assert "rgame/participant_index" in Path(got.value.path()).read_text().splitlines()[0]
    res.context.close()
