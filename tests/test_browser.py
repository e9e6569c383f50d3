"""Browser tests: the built frontend (frontend/dist) in real Chromium (Debian's
/usr/bin/chromium driven by Playwright, no browser download) against a real uvicorn server
on a free loopback port. A guest logs in, starts a session, drives the robot with keyboard
events and with a fake gamepad, sees the control indicator change on release, and the
samples read back through the API hold the actions sent; a non-admin cannot open the
dashboard, an admin can; a socket the server drops is reconnected and the session resumes.

``RGAME_SCREENSHOTS=<dir>`` (``make screenshots``) saves play.png and dashboard.png there.
"""

from __future__ import annotations

import csv
import io
import json
import os
import re
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from playwright.sync_api import Browser, Page, Playwright, expect, sync_playwright
from service_client import ADMIN, REPO, TEST_SECRET, migrate

from backend.local_server import local_server

CHROMIUM = os.environ.get("RGAME_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
SERVER_LIFETIME_S = 300  # the server stops by itself even if the test run is killed
SHOTS = os.environ.get("RGAME_SCREENSHOTS")

# A standard-mapping pad whose state the test sets through window.__fakePad; installed
# before any page script runs, so the app only ever sees this navigator.getGamepads.
FAKE_GAMEPAD = """
(() => {
  const pad = {
    id: "Fake standard gamepad", index: 0, connected: true, mapping: "standard",
    timestamp: 0, axes: [0, 0, 0, 0],
    buttons: Array.from({length: 17}, () => ({pressed: false, touched: false, value: 0})),
  };
  window.__fakePad = {
    set(axes, pressed) {
      pad.axes = axes.slice();
      pad.buttons = pad.buttons.map((_, i) => {
        const on = pressed.includes(i);
        return {pressed: on, touched: on, value: on ? 1 : 0};
      });
      pad.timestamp += 1;
    },
  };
  Object.defineProperty(navigator, "getGamepads", {value: () => [pad, null, null, null]});
})();
"""


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    dist = REPO / "frontend" / "dist" / "index.html"
    assert dist.is_file(), "frontend not built: run `make frontend` (make test does)"
    tmp = tmp_path_factory.mktemp("browser")
    url = migrate(f"sqlite:///{tmp / 'browser.db'}")
    env = {
        "SECRET_KEY": TEST_SECRET,
        "RGAME_ADMIN_USERNAME": ADMIN[0],
        "RGAME_ADMIN_PASSWORD": ADMIN[1],
        "RGAME_LEARNER_KIND": "sogp",
    }
    with local_server(url, tmp / "server.log", env=env, lifetime_s=SERVER_LIFETIME_S) as srv:
        yield srv.base


@pytest.fixture(scope="module")
def pw() -> Iterator[Playwright]:
    """The Playwright driver (its ``devices`` hold the phone descriptors)."""
    with sync_playwright() as p:
        yield p


@pytest.fixture(scope="module")
def browser(pw: Playwright) -> Iterator[Browser]:
    # launch() gives the browser a fresh temporary user-data-dir of its own
    b = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
    try:
        yield b
    finally:
        b.close()


@pytest.fixture
def page(browser: Browser) -> Iterator[Page]:
    ctx = browser.new_context(viewport={"width": 1280, "height": 860})
    ctx.add_init_script(FAKE_GAMEPAD)
    p = ctx.new_page()
    p.set_default_timeout(20_000)
    try:
        yield p
    finally:
        ctx.close()


def _api(base: str, path: str, token: str) -> tuple[int, bytes]:
    req = urllib.request.Request(base + path, headers={"Authorization": f"Bearer {token}"})
    try:
        with urllib.request.urlopen(req, timeout=30) as r:
            return r.status, r.read()
    except urllib.error.HTTPError as e:
        return e.code, e.read()


def _token(page: Page) -> str:
    return json.loads(page.evaluate("localStorage.getItem('rgame.auth')"))["token"]


def _start_session(
    page: Page, base: str, task: str = "ugs", start: str = "", demonstrator: str = "human"
) -> str:
    page.goto(base + "/")
    page.click("#guest")
    page.select_option("#task", task)
    # the task's goal and the named 1-based locations come from GET /api/tasks
    expect(page.locator("#task-goal")).to_contain_text("goal")
    expect(page.locator("#start option[value='1']")).to_have_text("1: own half, left")
    page.select_option("#learner", "sogp")
    page.select_option("#start", start)
    page.select_option("#demonstrator", demonstrator)
    page.click("#start-session")
    page.wait_for_url("**/#/play/*")
    expect(page.locator("#conn-state")).to_have_attribute("data-state", "open")
    page.wait_for_function("window.__rgame && window.__rgame.framesSeen > 5")
    return page.url.rsplit("/", 1)[1]


def _sent_after(page: Page, n: int) -> None:
    page.wait_for_function(f"window.__rgame.actionsSent >= {n}")


def _samples(base: str, token: str, sid: str) -> list[dict[str, Any]]:
    # the CSV route flushes nothing itself; the lag route flushes the writer first
    assert _api(base, f"/api/sessions/{sid}/lag", token)[0] == 200
    status, body = _api(base, f"/api/sessions/{sid}/samples.csv", token)
    assert status == 200, body
    return list(csv.DictReader(io.StringIO(body.decode())))


def test_keyboard_drives_the_robot_and_release_hands_control_back(page: Page, server: str):
    sid = _start_session(page, server)
    # Nobody has demonstrated yet: the untrained learner is not confident, so the default
    # controller holds the robot and a demonstration is requested.
    expect(page.locator("#control-source")).to_have_attribute("data-source", "default")
    expect(page.locator("#demo-request")).to_be_visible()
    expect(page.locator("#bindings")).to_contain_text("Walk forward")
    # the server's trial clock (150 s trials) counts down on the page
    expect(page.locator("#time-left")).to_have_text(re.compile(r"^1[34]\ds$"))

    page.keyboard.down("w")
    page.keyboard.down("a")
    expect(page.locator("#control-source")).to_have_attribute("data-source", "demonstrator")
    expect(page.locator("#mode")).to_have_attribute("data-mode", "hold")
    start = page.evaluate("window.__rgame.actionsSent")
    _sent_after(page, start + 30)
    page.keyboard.up("a")
    page.keyboard.up("w")
    expect(page.locator("#mode")).to_have_attribute("data-mode", "release")
    expect(page.locator("#control-source")).not_to_have_attribute("data-source", "demonstrator")

    rows = _samples(server, _token(page), sid)
    demo = [r for r in rows if r["source"] == "demonstrator"]
    driven = [
        r
        for r in demo
        if abs(float(r["demonstrator_action.walk_forward"]) - 0.3) < 1e-6
        and abs(float(r["demonstrator_action.walk_turn"]) - 1.5) < 1e-6
    ]
    assert len(driven) >= 25, f"{len(driven)} of {len(rows)} ticks hold the W+A action"
    for r in driven:
        assert float(r["action.walk_forward"]) == pytest.approx(0.3)
        assert float(r["action.walk_sideways"]) == 0.0
        assert int(r["frame_answered"]) <= int(r["tick"])
    # after the release the robot is driven by the learner or the default controller again
    last_demo = max(int(r["tick"]) for r in demo)
    after = [r for r in rows if int(r["tick"]) > last_demo]
    assert after and {r["source"] for r in after} <= {"learner", "default"}


def test_fake_gamepad_drives_the_robot(page: Page, server: str):
    sid = _start_session(page, server, start="4")  # location 4: ball and goal in view
    expect(page.locator("#gamepad-state")).to_have_text("Fake standard gamepad")
    expect(page.locator("#start-location")).to_have_text("location 4")
    # left stick fully up (forward), A held (kick), right bumper (step right)
    page.evaluate("window.__fakePad.set([0, -1, 0, 0], [0, 5])")
    expect(page.locator("#control-source")).to_have_attribute("data-source", "demonstrator")
    start = page.evaluate("window.__rgame.actionsSent")
    _sent_after(page, start + 20)
    if SHOTS:
        Path(SHOTS).mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(Path(SHOTS) / "play.png"), full_page=True)
    page.evaluate("window.__fakePad.set([0.05, 0.05, 0, 0], [])")  # inside the dead-zone
    expect(page.locator("#mode")).to_have_attribute("data-mode", "release")
    expect(page.locator("#control-source")).not_to_have_attribute("data-source", "demonstrator")
    rows = _samples(server, _token(page), sid)
    padded = [
        r
        for r in rows
        if r["source"] == "demonstrator"
        and float(r["demonstrator_action.walk_forward"]) == pytest.approx(0.3)
        and float(r["demonstrator_action.walk_sideways"]) == pytest.approx(-0.2)
        and float(r["demonstrator_action.kick"]) == 1.0
    ]
    assert len(padded) >= 15, f"{len(padded)} of {len(rows)} ticks hold the gamepad action"
    assert all(float(r["demonstrator_action.walk_turn"]) == 0.0 for r in padded)


def test_play_page_shows_the_leaderboard_rank(page: Page, server: str):
    _start_session(page, server, start="4")
    rank = page.locator("#my-rank")
    expect(rank).to_contain_text("no rank yet")  # the first trial is still on
    page.click("#new-trial")  # ends it (from location 4): one attempt on the board
    expect(page.locator("#trial")).to_have_text("2")
    expect(rank).to_have_text(re.compile(r"^\d+ of \d+ · [01] goals? in 1 attempt$"))
    status, body = _api(server, "/api/leaderboard?task=score", _token(page))
    assert status == 200
    me = json.loads(body)["me"]
    assert me["attempts_per_location"][3] == 1 and me["name"] == "guest"
    assert rank.text_content().startswith(f"{me['rank']} of ")


def test_human_gated_controller_toggle(page: Page, server: str):
    sid = _start_session(page, server, task="goalie", demonstrator="hgc")
    hgc = page.locator("#hgc")
    expect(hgc).to_have_attribute("aria-pressed", "false")
    expect(page.locator("#control-source")).to_have_attribute("data-source", "default")
    page.keyboard.press("h")  # the hand-coded goalie becomes the demonstrator
    expect(hgc).to_have_attribute("aria-pressed", "true")
    expect(page.locator("#control-source")).to_have_attribute("data-source", "demonstrator")
    page.wait_for_function("window.__rgame.framesSeen > 40")
    hgc.click()  # and off again, with the mouse this time
    expect(hgc).to_have_attribute("aria-pressed", "false")
    expect(page.locator("#control-source")).not_to_have_attribute("data-source", "demonstrator")
    assert page.evaluate("window.__rgame.actionsSent") == 0  # no driving input was sent
    rows = _samples(server, _token(page), sid)
    assert sum(r["source"] == "demonstrator" for r in rows) >= 10


def test_server_dropping_the_socket_is_reconnected_and_the_session_resumes(page: Page, server: str):
    sid = _start_session(page, server)
    before = page.evaluate("window.__rgame.lastFrame.frame")
    # Flood the socket: the server answers with a fatal rate_limited and closes it.
    page.evaluate(
        "for (let i = 0; i < 1500; i++) window.__rgame.client.sendRaw("
        "JSON.stringify({type: 'ping', t: 0, seq: i}))"
    )
    page.wait_for_function("window.__rgame.client.joins >= 2", timeout=30_000)
    expect(page.locator("#conn-state")).to_have_attribute("data-state", "open")
    page.wait_for_function(f"window.__rgame.lastFrame.frame > {before + 10}")
    assert page.evaluate("window.__rgame.welcomes") >= 2
    # same session, same tick counter: driving still works after the reconnect
    page.keyboard.down("w")
    expect(page.locator("#control-source")).to_have_attribute("data-source", "demonstrator")
    page.keyboard.up("w")
    status, body = _api(server, f"/api/sessions/{sid}", _token(page))
    assert status == 200
    live = json.loads(body)["live"]
    assert json.loads(body)["state"] == "running" and live["tick"] > before


def _post(base: str, path: str, token: str, body: dict[str, Any]) -> tuple[int, Any]:
    req = urllib.request.Request(
        base + path,
        data=json.dumps(body).encode(),
        headers={"Authorization": f"Bearer {token}", "Content-Type": "application/json"},
    )
    try:
        with urllib.request.urlopen(req, timeout=30) as r:
            return r.status, json.loads(r.read())
    except urllib.error.HTTPError as e:
        return e.code, e.read()


def test_dashboard_is_admin_only_and_runs_an_evaluation(page: Page, server: str):
    sid = _start_session(page, server)
    page.keyboard.down("w")
    _sent_after(page, page.evaluate("window.__rgame.actionsSent") + 20)
    page.keyboard.up("w")
    guest_token = _token(page)
    status, pol = _post(server, "/api/policies", guest_token, {"session_id": sid, "name": "walker"})
    assert status == 201, pol

    page.goto(server + "/#/admin")
    expect(page.locator("#forbidden")).to_be_visible()
    assert page.locator("#sessions-table").count() == 0
    assert _api(server, "/api/admin/stats", guest_token)[0] == 403
    assert _post(server, "/api/admin/evaluations", guest_token, {"policy_id": pol["id"]})[0] == 403

    page.evaluate("localStorage.clear()")
    page.goto(server + "/#/")
    page.fill("#username", ADMIN[0])
    page.fill("#password", ADMIN[1])
    page.click("#login")
    expect(page.locator("#nav-admin")).to_be_visible()
    page.click("#nav-admin")
    expect(page.locator("#sessions-table tbody tr").first).to_be_visible()
    expect(page.locator("#demonstrators-table")).to_contain_text("guest-")
    # both reliabilities: of the link (on time) and of the play (from the logged data)
    heads = page.locator("#demonstrators-table thead th")
    expect(heads).to_contain_text(["reliability (on time)", "reliability (data)"])
    assert page.locator("#demonstrators-table tbody tr").first.locator("td").count() == (
        heads.count()
    )
    page.click(f"[data-session='{sid}']")
    expect(page.locator("#session-learner-table")).to_contain_text("points_seen")
    page.click("#replay-open")
    expect(page.locator("#replay-tick")).to_contain_text("tick 0")
    page.locator("#replay-slider").fill("20")
    expect(page.locator("#replay-tick")).to_contain_text("tick 20")
    page.click(f"[data-policy='{pol['id']}']")
    expect(page.locator("#internals-table")).to_contain_text("points_seen")

    page.click(f"[data-watch='{pol['id']}']")
    page.click("#watch-play")
    page.wait_for_function("Number(document.querySelector('#watch-info').dataset.tick) >= 9")
    assert page.locator("#watch-world").get_attribute("src").startswith("data:image/png;base64,")
    page.click("#watch-play")  # pause

    page.select_option("#eval-policy", str(pol["id"]))
    page.fill("#eval-locations", "1, 7")
    page.fill("#eval-ticks", "30")
    page.click("#eval-start")
    expect(page.locator("#eval-state")).to_have_attribute("data-state", "done", timeout=60_000)
    assert page.locator("#eval-progress").evaluate("p => p.value") == 1
    rows = page.locator("#eval-table tbody tr")
    expect(rows).to_have_count(2)
    expect(rows.nth(0).locator("td").first).to_have_text("1")
    expect(rows.nth(1).locator("td").first).to_have_text("7")
    expect(rows.nth(1).locator("td").nth(2)).to_have_text("0/1")  # 30 ticks: no goal
    # The finished score evaluation puts the policy on the leaderboard panel (refreshed
    # with the rest of the dashboard), with its two attempts at locations 1 and 7.
    entry = page.locator("#leaderboard-table tbody tr[data-kind='policy']")
    expect(entry).to_contain_text(f"policy {pol['id']} (sogp)", timeout=15_000)
    cells = entry.locator("td")
    expect(cells.nth(4)).to_have_text("2")
    expect(cells.nth(6)).to_have_text("0/1")
    expect(cells.nth(12)).to_have_text("0/1")
    expect(cells.nth(7)).to_have_text("·")
    if SHOTS:
        page.screenshot(path=str(Path(SHOTS) / "dashboard.png"), full_page=True)


def _tab_to(page: Page, element_id: str, limit: int = 25) -> None:
    for _ in range(limit):
        page.keyboard.press("Tab")
        if page.evaluate("document.activeElement && document.activeElement.id") == element_id:
            return
    raise AssertionError(f"#{element_id} is not reachable with Tab")


def test_keyboard_alone_at_phone_width(browser: Browser, server: str):
    ctx = browser.new_context(viewport={"width": 390, "height": 844})
    try:
        page = ctx.new_page()
        page.set_default_timeout(20_000)
        page.goto(server + "/")
        _tab_to(page, "guest")
        page.keyboard.press("Enter")
        expect(page.locator("#start-session")).to_be_enabled()
        _tab_to(page, "start-session")
        page.keyboard.press("Enter")
        page.wait_for_url("**/#/play/*")
        page.wait_for_function("window.__rgame && window.__rgame.framesSeen > 5")
        page.keyboard.down("w")
        expect(page.locator("#control-source")).to_have_attribute("data-source", "demonstrator")
        page.keyboard.up("w")
        # nothing wider than the phone's screen: no sideways scrolling
        overflow = page.evaluate(
            "document.documentElement.scrollWidth - document.documentElement.clientWidth"
        )
        assert overflow <= 0
        assert page.locator("#camera").bounding_box()["width"] <= 390
        if SHOTS:
            page.screenshot(path=str(Path(SHOTS) / "play_phone.png"))
        # remapping with the keyboard: Enter on a key button, then press the new key
        page.focus("[data-action='kick']")
        page.keyboard.press("Enter")
        expect(page.locator("[data-action='kick']")).to_have_text("press a key…")
        page.keyboard.press("k")
        expect(page.locator("[data-action='kick']")).to_have_text("K")
        page.reload()
        page.wait_for_function("window.__rgame && window.__rgame.framesSeen > 0")
        expect(page.locator("[data-action='kick']")).to_have_text("K")  # saved per user
    finally:
        ctx.close()


def test_logout_revokes_the_token_on_the_server(page: Page, server: str):
    page.goto(server + "/")
    page.fill("#username", "browser-logout")
    page.fill("#password", "browser-logout-pw")
    page.click("#register")
    expect(page.locator("#whoami")).to_contain_text("browser-logout")
    token = _token(page)
    assert _api(server, "/api/users/me", token)[0] == 200
    page.click("#logout")
    expect(page.locator("#guest")).to_be_visible()
    assert page.evaluate("localStorage.getItem('rgame.auth')") is None
    status, body = _api(server, "/api/users/me", token)  # a copy left behind is refused
    assert status == 401 and b"revoked" in body
    page.fill("#username", "browser-logout")
    page.fill("#password", "browser-logout-pw")
    page.click("#login")
    expect(page.locator("#whoami")).to_contain_text("browser-logout")
