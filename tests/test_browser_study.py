"""Browser tests of a crowd study (frontend/dist in real Chromium against a real server):
one participant's whole journey from the study link to the completion code by keyboard
alone, never shown an internal name (learner kinds, task codes, τ, seeds, locations: in
the page text and in every answer and websocket message the page got); one trial on a
phone in mobile emulation driven by touch events on the on-screen controls, its countdown
naming the trial and its time-up banner readable on the 393 x 727 screen; resume after
closing the tab; a declined consent that a reload shows again with its code; an XSS
payload as the Prolific id shown as text on the researcher's page; a researcher creating
a study with a questionnaire and fixed start locations in the dashboard (the server's 422
messages next to the fields), editing it, and its participant answering that
questionnaire; a researcher setting the window in local time (a future one refused
kindly), then opening it and recording entry parameters in an edit; and a researcher
seeing a participant appear while they take part.

``RGAME_SCREENSHOTS=<dir>`` saves the pages docs/studies.md shows.
"""

from __future__ import annotations

import csv
import io
import json
import re
import secrets
import urllib.parse
import urllib.request
from collections.abc import Iterator
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any
from zoneinfo import ZoneInfo

import numpy as np
import pytest
from PIL import Image
from playwright.sync_api import Browser, Page, Playwright, WebSocket, expect
from service_client import ADMIN, REPO, TEST_SECRET, migrate
from sqlalchemy import create_engine
from test_browser import SHOTS, browser, pw
from test_browser_touch import DEVICE, PORTRAIT, Fingers, _box, _centre, _check_layout, _overlap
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


# What a participant must never see (the task by its title only; the condition's learner
# and its settings not at all).
INTERNAL = re.compile(r"\b(sogp|roger|lwpr|ugs|mgs|tau|seeds?|start_loc\w*|locations?)\b|τ", re.I)


class Blind:
    """Everything a participant's page was given: each answer of /api/participate and each
    websocket message other than the frames (numbers and events); :meth:`check` looks at
    those and at the page's text for :data:`INTERNAL` names."""

    def __init__(self, page: Page) -> None:
        self.texts: list[str] = []
        self.unread: list[str] = []
        page.on("response", self._response)
        page.on("websocket", self._websocket)

    def _response(self, r: Any) -> None:
        if "/api/participate/" in r.url:
            try:
                self.texts.append(r.text())
            except Exception as exc:  # a body gone with a navigation: said in check()
                self.unread.append(f"{r.url}: {exc}")

    def _websocket(self, ws: WebSocket) -> None:
        def got(payload: str | bytes) -> None:
            text = payload if isinstance(payload, str) else payload.decode(errors="replace")
            if not text.startswith('{"type":"frame"'):
                self.texts.append(text)

        ws.on("framereceived", got)

    def check(self, page: Page) -> None:
        shown = page.evaluate("document.body.innerText + ' ' + document.title")
        assert not self.unread, self.unread
        assert not INTERNAL.search(shown), (INTERNAL.search(shown), shown)
        for text in self.texts:
            # the one key of that name in the welcome, always null in a study's trial
            bare = text.replace('"tau":null', "")
            assert not INTERNAL.search(bare), (INTERNAL.search(bare), text[:400])


def _play_by_keyboard(page: Page, label: str, shot: str | None = None) -> None:
    """Hold W (walk forward) through a trial until its result shows."""
    expect(page.locator("#trial-label")).to_have_text(label)
    page.wait_for_function("window.__rgameStudy && window.__rgameStudy.framesSeen > 2")
    page.keyboard.down("w")
    expect(page.locator("#control-source")).to_have_attribute("data-source", "demonstrator")
    if shot:
        expect(page.locator("#countdown")).to_be_hidden()  # "Go!" gone: the view alone
        _shot(page, shot)
    expect(page.locator("#trial-result")).to_be_visible(timeout=30_000)
    page.keyboard.up("w")


def test_whole_journey_by_keyboard_to_the_completion_code(page: Page, server: str):
    s = _study(server)
    blind = Blind(page)
    page.goto(_link(server, s["slug"], "kbd-1"))
    expect(page.locator("#landing h2")).to_have_text("Teach the robot dog")
    blind.check(page)
    expect(page.locator("#landing strong")).to_have_text("game")  # the description's Markdown
    expect(page.locator("#device")).to_contain_text("the keyboard")
    _shot(page, "study-landing.png")
    page.keyboard.press("Enter")  # Start (focused)
    expect(page.locator("#consent h3")).to_have_text("Consent")
    expect(page.locator("#consent li")).to_have_text("It is voluntary.")
    _shot(page, "study-consent.png")
    blind.check(page)
    page.keyboard.press("Enter")  # I agree (focused)
    expect(page.locator("#controls-figure")).to_have_attribute("data-device", "keyboard")
    expect(page.locator("#colour-key")).to_contain_text("you are moving the robot")
    expect(page.locator("#goal")).to_contain_text("Score a goal")
    _shot(page, "study-instructions.png")
    blind.check(page)
    page.keyboard.press("Enter")  # Begin the practice
    expect(page.locator("#countdown-number")).to_have_text("3")
    expect(page.locator("#countdown-label")).to_have_text("Practice (not counted)")
    blind.check(page)
    _play_by_keyboard(page, "Practice (not counted)")
    expect(page.locator("#trial-result")).to_contain_text("That was the practice")
    blind.check(page)
    page.keyboard.press("Enter")  # Continue
    expect(page.locator("#countdown-label")).to_have_text("Trial 1 of 1")
    _play_by_keyboard(page, "Trial 1 of 1", shot="study-trial.png")
    expect(page.locator("#trial-result")).to_have_attribute("data-counted", "true")
    blind.check(page)
    page.keyboard.press("Enter")
    expect(page.locator("#questionnaire legend")).to_have_text("The robot learned from me")
    blind.check(page)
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
    blind.check(page)
    assert any('"type":"welcome"' in t for t in blind.texts)  # the websocket was heard
    # the server agrees: completed, and the answers are the ones typed
    tok = _admin(server)
    rows = _call(server, f"/api/studies/{s['id']}/participants", token=tok)["items"]
    assert [(r["platform_pid"], r["status"]) for r in rows] == [("kbd-1", "completed")]
    req = urllib.request.Request(f"{server}/api/studies/{s['id']}/answers.csv")
    req.add_header("Authorization", f"Bearer {tok}")
    with urllib.request.urlopen(req, timeout=30) as r:
        answers = r.read().decode()
    assert ",likert_0,The robot learned from me,3," in answers and "It walked well." in answers
    # the researcher sees the learner the trial saved, what it weighs, and deletes it
    # (a first click arms the button, the second deletes)
    res = page.context.browser.new_context(viewport={"width": 1280, "height": 1000}).new_page()
    _login_admin(res, server)
    res.goto(f"{server}/#/studies/{s['id']}")
    kept = res.locator("#trial-learners")
    expect(kept).to_have_text(re.compile(r"^Trial learners kept: 1, \d+\.\d MB$"))
    drop = res.locator("#delete-trial-learners")
    drop.click()
    expect(drop).to_contain_text("Delete 1 learners")
    drop.click()
    expect(res.locator("#study-status")).to_contain_text("deleted 1 trial learners")
    expect(kept).to_have_text("Trial learners kept: 0, 0.0 MB")
    expect(drop).to_be_disabled()
    res.context.close()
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


def _check_banner(page: Page, size: dict[str, int]) -> None:
    """The time-up banner as shown on a phone: on screen over the camera view (not under
    the thumbs' controls), its text whole on one or two lines in a large bold type, and in
    the screenshot light text on the banner's dark blue (the pixels say it is legible)."""
    # one read of everything, then the screenshot: the banner shows for 1.5 s
    m = page.evaluate(
        """() => {
        const b = document.getElementById('trial-banner');
        const box = (s) => { const r = document.querySelector(s).getBoundingClientRect();
            return {x: r.x, y: r.y, width: r.width, height: r.height}; };
        const cs = getComputedStyle(b);
        return {box: box('#trial-banner'), camera: box('#camera'), stick: box('#touch-stick .base'),
            pad: box('#touch-pad'), font: parseFloat(cs.fontSize), weight: Number(cs.fontWeight),
            line: parseFloat(cs.lineHeight) || 1.2 * parseFloat(cs.fontSize),
            overflow: b.scrollWidth - b.clientWidth, hidden: b.hidden, text: b.textContent};
        }"""
    )
    png = page.screenshot()
    assert not page.locator("#trial-result").is_visible(), "the banner went before it was seen"
    _shot(page, "study-trial-phone-time-up.png")
    box, cam = m["box"], m["camera"]
    assert not m["hidden"] and m["text"] == "Time is up"
    assert box["x"] >= 0 and box["y"] >= 0, box
    assert box["x"] + box["width"] <= size["width"] and box["y"] + box["height"] <= size["height"]
    assert _inside(box, cam), (box, cam)  # over the view: the layout did not move
    assert not _overlap(box, m["stick"]) and not _overlap(box, m["pad"])
    assert m["font"] >= 22 and m["weight"] >= 700, m
    assert m["overflow"] <= 0 and box["height"] <= 3 * m["line"], m  # whole, at most 2 lines
    shot = Image.open(io.BytesIO(png)).convert("RGB")
    k = shot.width / size["width"]  # device pixels per CSS pixel
    inner = shot.crop(
        (
            round((box["x"] + 6) * k),
            round((box["y"] + 6) * k),
            round((box["x"] + box["width"] - 6) * k),
            round((box["y"] + box["height"] - 6) * k),
        )
    )
    px = np.asarray(inner, dtype=int).reshape(-1, 3)
    blue = float(np.mean(np.abs(px - [0x01, 0x57, 0x9B]).sum(axis=1) < 40))
    light = float(np.mean(px.min(axis=1) > 200))
    assert blue > 0.5, f"{blue:.2f} of the banner is its background"
    assert light > 0.02, f"{light:.3f} of the banner is light text"


def _inside(a: dict[str, float], b: dict[str, float]) -> bool:
    return (
        a["x"] >= b["x"] - 0.5
        and a["y"] >= b["y"] - 0.5
        and a["x"] + a["width"] <= b["x"] + b["width"] + 0.5
        and a["y"] + a["height"] <= b["y"] + b["height"] + 0.5
    )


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
    expect(phone.locator("#countdown-label")).to_have_text("Trial 1 of 1")
    expect(phone.locator("#trial-label")).to_have_text("Trial 1 of 1")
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
    # time up: the banner over the view, readable on the phone's screen
    expect(phone.locator("#trial-banner")).to_have_text("Time is up", timeout=30_000)
    _check_banner(phone, PORTRAIT)
    expect(phone.locator("#trial-result")).to_be_visible(timeout=30_000)
    assert phone.evaluate("window.__rgameStudy.banners").count("Time is up") == 1
    fingers.lift(1)
    expect(phone.locator("#trial-result")).to_have_attribute("data-counted", "true")
    ctx.close()


SCREEN = """() => { const d = document.documentElement;
    const box = (s) => { const e = document.querySelector(s); if (!e) return null;
        const r = e.getBoundingClientRect();
        return {x: r.x, y: r.y, width: r.width, height: r.height}; };
    return {scroll: [d.scrollWidth - d.clientWidth, d.scrollHeight - innerHeight, scrollX, scrollY],
        stick: box('#touch-stick .base'), helper: box('#helper'), camera: box('#camera'),
        banner: parseFloat(getComputedStyle(document.getElementById('trial-banner')).fontSize)};
    }"""


@pytest.mark.parametrize(
    ("device", "landscape", "helper"),
    [
        (DEVICE, False, True),
        ("iPhone SE", False, True),
        (DEVICE, True, True),
        (DEVICE, True, False),
        ("iPhone SE", True, True),
    ],
)
def test_every_trial_fits_the_phone_screen_and_the_stick_stays_put(
    browser: Browser, pw: Playwright, server: str, device: str, landscape: bool, helper: bool
):
    """With the helper's row (the tallest trial page) and without, the practice and the
    trial each fit the screen without scrolling either way, start scrolled to the top even
    after a scrolled page, and put the stick in the same place, where it stays at the time
    up (whose bar says 0 s, nobody in control); the camera keeps 4:3 and a size worth
    playing on."""
    s = _study(server, practice=True, trial_seconds=2, questionnaire=None,
               conditions=[{"name": "a", "tau": 0.1, "hgc_offered": helper}])  # fmt: skip
    desc = {k: v for k, v in pw.devices[device].items() if k != "default_browser_type"}
    if landscape:
        w, h = desc["viewport"]["width"], desc["viewport"]["height"]
        desc["viewport"] = {"width": h, "height": w}
    ctx = browser.new_context(**desc)
    phone = ctx.new_page()
    phone.set_default_timeout(30_000)
    phone.goto(_link(server, s["slug"], f"fits-{device}-{landscape}".replace(" ", "-")))
    phone.tap("#start")
    phone.tap("#consent-yes")
    phone.evaluate("window.scrollTo(0, document.documentElement.scrollHeight)")
    phone.tap("#begin")
    seen = []
    for k in range(2):
        expect(phone.locator("#countdown-label")).to_have_text(
            "Practice (not counted)" if k == 0 else "Trial 1 of 1"
        )
        if helper:
            expect(phone.locator("#helper")).to_be_visible()
        m = phone.evaluate(SCREEN)
        seen.append(m)
        assert m["scroll"] == [0, 0, 0, 0], (device, landscape, k, m)
        vw, vh = desc["viewport"]["width"], desc["viewport"]["height"]
        for name in ("stick", "helper", "camera") if helper else ("stick", "camera"):
            b = m[name]
            assert b["y"] >= 0 and b["y"] + b["height"] <= vh + 0.5, (name, b)
            assert b["x"] >= 0 and b["x"] + b["width"] <= vw + 0.5, (name, b)
        cam = m["camera"]
        assert cam["width"] / cam["height"] == pytest.approx(4 / 3, abs=0.02), cam
        assert cam["height"] >= 150, cam
        expect(phone.locator("#trial-banner")).to_have_text("Time is up", timeout=30_000)
        up = phone.evaluate(SCREEN)
        assert up["stick"] == m["stick"] and up["camera"] == cam, (m, up)  # nothing moved
        assert up["banner"] >= 22, up  # large type, on its side too
        expect(phone.locator("#time-left")).to_have_text("0s")
        expect(phone.locator("#control-source")).to_have_attribute("data-source", "default")
        expect(phone.locator("#trial-result")).to_be_visible(timeout=30_000)
        phone.evaluate("window.scrollTo(0, document.documentElement.scrollHeight)")
        phone.tap("#continue")
    assert seen[0]["stick"] == seen[1]["stick"]
    ctx.close()


def test_a_laptop_trial_fits_its_screen_with_the_helper(browser: Browser, server: str):
    """On a 1366 x 768 laptop the trial page (the helper's row included) does not scroll,
    and the instructions say how to switch the helper on."""
    s = _study(server, practice=True, trial_seconds=2, questionnaire=None,
               conditions=[{"name": "a", "tau": 0.1, "hgc_offered": True}])  # fmt: skip
    ctx = browser.new_context(viewport={"width": 1366, "height": 768})
    page = ctx.new_page()
    page.set_default_timeout(30_000)
    page.goto(_link(server, s["slug"], "laptop-1"))
    page.click("#start")
    page.click("#consent-yes")
    expect(page.locator("#helper-note")).to_contain_text("press H")
    page.click("#begin")
    expect(page.locator("#helper")).to_be_visible()
    m = page.evaluate(SCREEN)
    assert m["scroll"] == [0, 0, 0, 0], m
    b, cam = m["helper"], m["camera"]
    assert b["y"] >= 0 and b["y"] + b["height"] <= 768, b
    assert cam["width"] / cam["height"] == pytest.approx(4 / 3, abs=0.02) and cam["height"] >= 300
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
    # straight back into the same practice, still being played (not the instructions
    # while its clock runs, and no countdown)
    again.wait_for_function("window.__rgameStudy && window.__rgameStudy.framesSeen > 2")
    assert again.evaluate("window.__rgameStudy.sessionId") == first
    expect(again.locator("#trial-label")).to_have_text("Practice (not counted)")
    assert again.locator("#begin").count() == 0
    expect(again.locator("#countdown")).to_be_hidden()
    ctx.close()
    # another browser with the same Prolific id is the same participant, not a new one
    other = browser.new_context()
    p2 = other.new_page()
    p2.set_default_timeout(30_000)
    p2.goto(link)
    p2.click("#start")  # past the consent already given: into the practice
    p2.wait_for_function("window.__rgameStudy && window.__rgameStudy.framesSeen > 2")
    assert p2.evaluate("window.__rgameStudy.sessionId") == first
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
    page.reload()  # recorded on the server: the same page, sentence and code, no replay
    expect(page.locator("#declined")).to_be_visible()
    expect(page.locator("#ended-detail")).to_contain_text("You declined to take part")
    expect(page.locator("#completion-code")).to_have_text("NOPE2027")
    expect(page.locator("#redirect")).to_have_attribute(
        "href", "https://app.prolific.com/submissions/complete?cc=NOPE2027"
    )
    expect(page.locator("#consent-yes")).to_have_count(0)
    # a new tab of the same link (the same Prolific id, no token) is the same decline
    fresh = page.context.browser.new_context().new_page()
    fresh.goto(_link(server, s["slug"], "decliner"))
    fresh.click("#start")
    expect(fresh.locator("#declined #completion-code")).to_have_text("NOPE2027")
    fresh.context.close()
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
    expect(res.locator("#state-paused")).to_be_disabled()  # a draft opens or closes
    res.click("#state-open")
    expect(res.locator("#study-state")).to_have_text("open")
    expect(res.locator("#state-open")).to_be_disabled()
    expect(res.locator("#state-paused")).to_be_enabled()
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
    # the practice trial's learner: it predicts, never learns
    expect(res.locator("#live-learner")).to_have_text(
        re.compile(
            r"^learner: SOGP · trial 0, live · 0 points learned · 0 / \d+ basis vectors · \d+ kB$"
        )
    )
    _shot(res, "study-dashboard.png")
    row.locator(".act-end").click()  # end the participant's session
    expect(part.locator("#trial-result")).to_be_visible(timeout=30_000)
    # a practice saves nothing
    expect(res.locator("#live-learner")).to_have_text("learner: none yet (no trial being played)")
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


TEMPORAL = {"w": 0.2, "consolidation": {"max_experts": 80}}


def test_researcher_makes_a_study_with_a_questionnaire_and_locations_in_the_dashboard(
    browser: Browser, server: str
):
    res = browser.new_context(viewport={"width": 1280, "height": 1000}).new_page()
    res.set_default_timeout(30_000)
    _login_admin(res, server)
    res.click("#nav-studies")
    slug = f"q-{secrets.token_hex(3)}"
    res.fill("#study-title", "Questions after play")
    res.fill("#study-slug", slug)
    res.fill("#study-expected-minutes", "4")
    res.select_option("#study-task", label="Unimap goal scorer")  # tasks by their titles
    res.fill("#study-trials", "1")
    res.fill("#study-seconds", "3")
    res.fill("#study-practice-seconds", "2")
    res.select_option("#study-loc-scheme", "fixed")
    expect(res.locator("#study-loc-seed")).to_be_hidden()
    res.fill("#study-loc-indices", "4, 0")  # 0: locations are numbered from 1
    res.click("#add-likert")
    expect(res.locator(".likert-item .q-prompt")).to_be_focused()  # left empty
    res.fill("#study-free-text", "What would you change?")
    res.fill("#study-code", "QUEST2027")
    # condition A: the temporal ROGER with a setting of its consolidation; settings that
    # are not JSON are named next to their condition and nothing is sent
    cond = res.locator("#conditions tr[data-condition='0']")
    cond.locator(".cond-learner").select_option("roger_temporal")
    cond.locator(".cond-params").fill('{"w": 0.2,')
    res.click("#create-study")
    expect(res.locator("#err-conditions-0")).to_contain_text("not JSON")
    expect(cond.locator(".cond-params")).to_have_attribute("aria-invalid", "true")
    assert res.locator("#err-locations").inner_text() == ""  # the server was not asked
    cond.locator(".cond-params").fill(json.dumps(TEMPORAL))
    res.click("#create-study")
    # the server's 422, each message next to its field, the first one focused
    expect(res.locator("#err-locations")).to_contain_text("numbered from 1")
    expect(res.locator("#err-questionnaire-likert-0")).to_contain_text("at least 1 character")
    expect(res.locator("#study-loc-scheme")).to_have_attribute("aria-invalid", "true")
    assert res.locator("#err-title").inner_text() == ""
    _shot(res, "study-new-errors.png")
    res.fill("#study-loc-indices", "4, 99")  # past the last location: the route's own check
    res.fill(".likert-item .q-prompt", "The robot understood me")
    res.fill(".likert-item .q-points", "7")
    res.fill(".likert-item .q-low", "Not at all")
    res.fill(".likert-item .q-high", "Completely")
    res.click("#create-study")
    expect(res.locator("#err-locations")).to_contain_text("1..13")
    expect(res.locator("#err-questionnaire-likert-0")).to_have_text("")
    # what a condition's learner starts from: a saved policy needs its id
    second = res.locator("#conditions tr[data-condition='1']")
    expect(second.locator(".cond-policy-id")).to_be_hidden()
    second.locator(".cond-start").select_option("policy")
    expect(second.locator(".cond-policy-id")).to_be_visible()
    res.fill("#study-loc-indices", "4, 7")
    res.click("#create-study")
    expect(res.locator("#err-conditions-1")).not_to_have_text("")
    second.locator(".cond-start").select_option("crowd")
    expect(res.locator("#study-keep-learners")).to_be_checked()  # kept unless told
    res.uncheck("#study-keep-learners")
    res.click("#create-study")
    expect(res.locator("#study-page h2")).to_contain_text("Questions after play")
    sid = int(res.locator("#study-page").get_attribute("data-study") or 0)
    tok = _admin(server)
    made = _call(server, f"/api/studies/{sid}", token=tok)
    assert made["expected_minutes"] == 4 and made["practice_seconds"] == 2
    assert made["locations"]["scheme"] == "fixed" and made["locations"]["indices"] == [4, 7]
    assert made["conditions"][0]["learner_kind"] == "roger_temporal"
    assert made["conditions"][0]["learner_params"] == TEMPORAL
    assert [c["start_policy"] for c in made["conditions"]] == ["fresh", "crowd"]
    assert made["keep_trial_learners"] is False
    assert made["questionnaire"] == {
        "likert": [
            {
                "prompt": "The robot understood me",
                "points": 7,
                "low": "Not at all",
                "high": "Completely",
            }
        ],
        "free_text": "What would you change?",
    }
    # the edit form shows what was saved; a draft's questionnaire can still change
    res.click("#edit-study summary")
    expect(res.locator("#study-edit-form #study-loc-indices")).to_have_value("4, 7")
    expect(res.locator("#study-edit-form #study-keep-learners")).not_to_be_checked()
    shown = res.locator("#study-edit-form .cond-params").first.input_value()
    assert json.loads(shown) == TEMPORAL
    expect(res.locator("#study-edit-form .q-prompt")).to_have_value("The robot understood me")
    res.fill("#study-edit-form #study-expected-minutes", "0")
    res.click("#save-study")
    expect(res.locator("#study-edit-form #err-expected-minutes")).to_contain_text(
        "greater than or equal to 1"
    )
    res.fill("#study-edit-form #study-expected-minutes", "6")
    res.click("#study-edit-form #add-likert")
    res.fill("#study-edit-form .likert-item[data-item='1'] .q-prompt", "It was fun")
    res.click("#save-study")
    expect(res.locator("#study-edit-form .form-status")).to_have_text("Saved.")
    edited = _call(server, f"/api/studies/{sid}", token=tok)
    assert edited["expected_minutes"] == 6
    assert [i["prompt"] for i in edited["questionnaire"]["likert"]] == [
        "The robot understood me",
        "It was fun",
    ]
    res.click("#state-open")
    expect(res.locator("#study-state")).to_have_text("open")
    # once open, what shapes a trial is fixed: shown disabled, and not sent
    res.click("#edit-study summary")
    res.click("#edit-study summary")
    expect(res.locator("#study-edit-form #study-loc-indices")).to_be_disabled()
    res.fill("#study-edit-form #study-title", "Questions after play (open)")
    res.click("#save-study")
    expect(res.locator("#study-edit-form .form-status")).to_have_text("Saved.")
    expect(res.locator("#study-title-text")).to_have_text("Questions after play (open)")
    res.context.close()

    # the participant is told the length, plays, and gets that questionnaire
    part = browser.new_context().new_page()
    part.set_default_timeout(30_000)
    part.goto(_link(server, slug, "q-1"))
    expect(part.locator("#landing")).to_contain_text("about 6 minutes")
    expect(part.locator("#landing")).to_contain_text("a few questions at the end")
    part.click("#start")
    part.click("#consent-yes")
    part.click("#begin")
    _play_by_keyboard(part, "Practice (not counted)")
    part.click("#continue")
    _play_by_keyboard(part, "Trial 1 of 1")
    part.click("#continue")
    legends = part.locator("#questionnaire legend")
    expect(legends).to_have_text(["The robot understood me", "It was fun"])
    first = part.locator("fieldset.likert[data-item='0']")
    expect(first.locator("input[type=radio]")).to_have_count(7)
    expect(first).to_contain_text("Not at all")
    expect(first).to_contain_text("Completely")
    expect(part.locator("label[for=free-text]")).to_have_text("What would you change?")
    part.check("#q0-6")
    part.check("#q1-2")
    part.fill("#free-text", "Nothing.")
    part.click("#send-answers")
    expect(part.locator("#completion-code")).to_have_text("QUEST2027")
    part.context.close()
    # a study that keeps no trial learners kept none, and says so
    res = browser.new_context(viewport={"width": 1280, "height": 1000}).new_page()
    _login_admin(res, server)
    res.goto(f"{server}/#/studies/{sid}")
    expect(res.locator("#trial-learners")).to_have_text(
        "Trial learners kept: 0, 0.0 MB · the study keeps no more"
    )
    expect(res.locator("#delete-trial-learners")).to_be_disabled()
    res.context.close()


def test_researcher_sets_the_window_and_entry_params_in_the_dashboard(
    browser: Browser, server: str
):
    """The window in the researcher's local time (a zone 5 h 30 ahead of UTC, so the hour
    and the minute both move), the completion rule and timeout (a 422 in the form's own
    minutes), a window opening tomorrow refusing a participant kindly; then an edit opening
    it now, clearing the close and recording Prolific's parameters plus one of the
    researcher's, and a participant's link parameters in the participants CSV."""
    zone = ZoneInfo("Asia/Kolkata")
    res = browser.new_context(
        viewport={"width": 1280, "height": 1000}, timezone_id="Asia/Kolkata"
    ).new_page()
    res.set_default_timeout(30_000)
    _login_admin(res, server)
    res.click("#nav-studies")
    slug = f"w-{secrets.token_hex(3)}"
    now = datetime.now(zone).replace(second=0, microsecond=0)
    opens, closes = now + timedelta(days=1), now + timedelta(days=2)
    local = "%Y-%m-%dT%H:%M"
    res.fill("#study-title", "Opens tomorrow")
    res.fill("#study-slug", slug)
    res.fill("#study-trials", "1")
    res.fill("#study-seconds", "3")
    res.fill("#study-code", "WIND2027")
    res.fill("#study-opens-at", opens.strftime(local))
    res.fill("#study-closes-at", now.strftime(local))  # before it opens: the route's check
    res.fill("#study-extra-trials", "2")
    res.fill("#study-min-active-share", "0.25")
    res.fill("#study-abandon-minutes", "0.5")  # 30 s: under the server's 60 s
    res.click("#create-study")
    expect(res.locator("#err-abandon-after-seconds")).to_have_text(
        "Input should be greater than or equal to 1 minute"
    )
    expect(res.locator("#study-abandon-minutes")).to_have_attribute("aria-invalid", "true")
    res.fill("#study-abandon-minutes", "45")
    res.click("#create-study")
    expect(res.locator("#err-closes-at")).to_have_text("closes_at must be after opens_at")
    expect(res.locator("#err-abandon-after-seconds")).to_have_text("")
    res.fill("#study-closes-at", closes.strftime(local))
    res.click("#create-study")
    expect(res.locator("#study-page h2")).to_contain_text("Opens tomorrow")
    sid = int(res.locator("#study-page").get_attribute("data-study") or 0)
    tok = _admin(server)
    made = _call(server, f"/api/studies/{sid}", token=tok)
    assert datetime.fromisoformat(made["opens_at"]) == opens.astimezone(UTC)
    assert datetime.fromisoformat(made["closes_at"]) == closes.astimezone(UTC)
    assert (made["extra_trials"], made["min_active_share"]) == (2, 0.25)
    assert made["abandon_after_seconds"] == 45 * 60 and made["entry_params"] == []
    res.click("#state-open")
    expect(res.locator("#study-state")).to_have_text("open")

    # before the window: a friendly page with when to come back, no Start button
    part = browser.new_context().new_page()
    part.set_default_timeout(30_000)
    link = f"{server}/s/{slug}?PROLIFIC_PID=x&STUDY_ID=y&ref=ad&utm=z"
    part.goto(link)
    expect(part.locator("#refusal")).to_contain_text(
        f"opens at {opens.astimezone(UTC):%Y-%m-%d %H:%M} UTC"
    )
    expect(part.locator("#come-back")).to_contain_text("come back in about 24 hours")
    expect(part.locator("#start")).to_have_count(0)
    _shot(part, "study-not-open.png")

    # the edit shows the saved window in local time; open it now, no end, and record
    # Prolific's names and the researcher's own ``ref``
    res.click("#edit-study summary")
    form = res.locator("#study-edit-form")
    expect(form.locator("#study-opens-at")).to_have_value(opens.strftime(local))
    expect(form.locator("#study-abandon-minutes")).to_have_value("45")
    expect(form.locator("#study-opens-at")).to_be_enabled()  # not draft-only
    form.locator("#study-opens-at").fill(now.strftime(local))
    form.locator("#study-closes-at").fill("")
    form.locator("#preset-prolific").click()
    params = form.locator("#study-entry-params")
    expect(params).to_have_value("PROLIFIC_PID, STUDY_ID, SESSION_ID")
    expect(params).to_be_focused()
    params.press("End")
    params.type(", ref")
    if SHOTS:  # the window and the entry parameters, as docs/studies.md shows them
        Path(SHOTS).mkdir(parents=True, exist_ok=True)
        res.evaluate("document.querySelector('#study-edit-form #study-rules').scrollIntoView()")
        top, bottom = (
            _box(res, "#study-edit-form #study-rules"),
            _box(res, "#study-edit-form #study-entry"),
        )
        clip = {"x": top["x"] - 8, "y": top["y"] - 8, "width": top["width"] + 16}
        clip["height"] = bottom["y"] + bottom["height"] + 8 - clip["y"]
        res.screenshot(path=str(Path(SHOTS) / "study-edit-window.png"), clip=clip)
    res.click("#save-study")
    expect(form.locator(".form-status")).to_have_text("Saved.")
    edited = _call(server, f"/api/studies/{sid}", token=tok)
    assert datetime.fromisoformat(edited["opens_at"]) == now.astimezone(UTC)
    assert edited["closes_at"] is None
    assert edited["entry_params"] == ["PROLIFIC_PID", "STUDY_ID", "SESSION_ID", "ref"]
    assert edited["min_active_share"] == 0.25  # sent as shown, unchanged

    # the participant tries again: in, and recorded with the link's named parameters
    part.click("#retry")
    expect(part.locator("#consent")).to_be_visible()
    row = res.locator('#participant-table tr:has(td.pid:text-is("x"))')
    expect(row.locator("td.status")).to_have_text("arrived")
    with res.expect_download() as got:
        res.click("#download-participants")
    rows = list(csv.DictReader(io.StringIO(Path(got.value.path()).read_text())))
    assert [r["platform_pid"] for r in rows] == ["x"]
    assert json.loads(rows[0]["entry_params"]) == {
        "PROLIFIC_PID": "x",
        "STUDY_ID": "y",
        "ref": "ad",
    }
    part.context.close()
    res.context.close()
