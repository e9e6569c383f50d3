"""What the play page knows, in real Chromium against a real server: it says "offline"
when the socket is cut (Playwright's WebSocket routing stands between the page and the
server, so the link can be cut, or left open and silent as a half-open connection is) and
"connected" again once the link is back, in the same session; its Save policy button
stores a policy the REST API lists and its End session button (pressed twice) ends the
session on the server; a capacity refusal of ``POST /api/sessions`` is shown in words
with when to come back.

The admission control that refuses (429 ``session_limit`` per user, 503 ``server_full``)
is not on main yet, so that test intercepts ``POST /api/sessions`` with ``page.route`` and
answers with its documented body, ``{"detail": sentence, "code": …, "retry_after": s}``
and a ``Retry-After`` header.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterator

import pytest
from playwright.sync_api import Browser, Page, Route, WebSocketRoute, expect
from test_browser import _api, _post, _start_session, _token, browser, page, pw, server

__all__ = ["browser", "page", "pw", "server"]  # fixtures

SESSION_SOCKET = re.compile(r"/ws/sessions/")
# Every (data-state, text) the connection line shows, in order, into window.__connLog.
WATCH_CONN = """
(() => {
  const c = document.getElementById("conn-state");
  window.__connLog = [[c.dataset.state, c.textContent]];
  new MutationObserver(() => {
    const last = window.__connLog[window.__connLog.length - 1];
    if (last[0] !== c.dataset.state || last[1] !== c.textContent)
      window.__connLog.push([c.dataset.state, c.textContent]);
  }).observe(c, {attributes: true, childList: true, characterData: true, subtree: true});
})()
"""
OFFLINE_COUNTDOWN = re.compile(r"^offline · reconnecting in \d+(\.\d)? s \(attempt \d+\)$")


class Link:
    """The page's session sockets routed through the test: ``up`` False refuses new
    sockets at once (closed before any message) and ``cut()`` closes the open ones;
    ``hush()`` keeps the open ones open but drops what the server sends on them from then
    on (a half-open link; a new socket gets through)."""

    def __init__(self) -> None:
        self.up = True
        self.routed = 0
        self.open: list[tuple[WebSocketRoute, WebSocketRoute, dict[str, bool]]] = []

    def handle(self, ws: WebSocketRoute) -> None:
        self.routed += 1
        if not self.up:
            ws.close(code=1011, reason="link down")
            return
        to_server = ws.connect_to_server()
        hushed = {"on": False}
        to_server.on_message(lambda m: None if hushed["on"] else ws.send(m))
        self.open.append((ws, to_server, hushed))

    def cut(self) -> None:
        self.up = False
        for ws, to_server, _ in self.open:
            to_server.close()
            ws.close(code=1011, reason="link down")
        self.open.clear()

    def hush(self) -> None:
        for _, _, hushed in self.open:
            hushed["on"] = True
        self.open.clear()


@pytest.fixture
def linked(browser: Browser) -> Iterator[tuple[Page, Link]]:
    ctx = browser.new_context(viewport={"width": 1280, "height": 860})
    link = Link()
    ctx.route_web_socket(SESSION_SOCKET, link.handle)
    p = ctx.new_page()
    p.set_default_timeout(20_000)
    try:
        yield p, link
    finally:
        ctx.close()


def _live(server: str, page: Page, sid: str) -> dict:
    status, body = _api(server, f"/api/sessions/{sid}", _token(page))
    assert status == 200, body
    return json.loads(body)


def test_offline_when_the_socket_is_cut_or_silent_then_connected_again(
    linked: tuple[Page, Link], server: str
):
    page, link = linked
    sid = _start_session(page, server)
    conn = page.locator("#conn-state")
    expect(conn).to_have_text("connected")
    assert link.routed == 1

    # cut: the socket closes and every new attempt is refused; the page never says connected
    badge = page.locator("#link-state")  # the heads-up line's word, on screen on a phone
    expect(badge).to_be_hidden()
    link.cut()
    expect(conn).to_have_attribute("data-state", "offline")
    expect(badge).to_have_text("offline")
    expect(conn).to_have_text(OFFLINE_COUNTDOWN)
    page.wait_for_function("window.__rgame.client.attempt >= 3")  # still trying, backing off
    assert link.routed >= 3
    expect(conn).to_contain_text("offline")
    assert page.evaluate("window.__rgame.client.joins") == 1
    tick_while_down = _live(server, page, sid)["live"]["tick"]

    link.up = True  # back: the next attempt joins the same session
    expect(conn).to_have_attribute("data-state", "open")
    expect(conn).to_have_text("connected")
    assert page.evaluate("window.__rgame.client.joins") == 2
    expect(badge).to_be_hidden()
    frame = page.evaluate("window.__rgame.lastFrame.frame")
    page.wait_for_function(f"window.__rgame.lastFrame.frame > {frame + 10}")
    after = _live(server, page, sid)
    assert after["state"] == "running" and after["live"]["tick"] > tick_while_down

    # silent: the socket stays open but nothing arrives (no close event, as on a half-open
    # TCP link); the watchdog gives up after 4 s without a frame or a pong, and the new
    # socket gets through at once, so the offline spell is logged as it is drawn
    page.evaluate(WATCH_CONN)
    link.hush()
    page.wait_for_function("window.__rgame.client.joins >= 3", timeout=15_000)
    # the watchdog's verdict: the hushed socket was dropped for its silence
    drop = page.evaluate("window.__rgame.client.lastDrop")
    assert re.fullmatch(r"nothing from the server for \d+ s", drop), drop
    shown = page.evaluate("window.__connLog")
    assert any(t.startswith("offline") for _, t in shown), shown
    assert shown[0][0] == "open" and shown[-1] == ["open", "connected"], shown
    expect(conn).to_have_text("connected")
    # driving works again: the keyboard's action reaches the server
    page.keyboard.down("w")
    expect(page.locator("#control-source")).to_have_attribute("data-source", "demonstrator")
    page.keyboard.up("w")


def test_save_policy_and_end_session_buttons(page: Page, server: str):
    sid = _start_session(page, server, start="4")
    token = _token(page)
    page.keyboard.down("w")  # a few demonstrated ticks for the learner
    sent = page.evaluate("window.__rgame.actionsSent")
    page.wait_for_function(f"window.__rgame.actionsSent >= {sent + 30}")
    page.keyboard.up("w")

    status_line = page.locator("#session-status")
    page.click("#save-policy")
    expect(status_line).to_have_text(re.compile(r"^Saved as policy (\d+) \(\d+ points seen\)"))
    policy_id = int(re.search(r"policy (\d+)", status_line.inner_text()).group(1))
    code, body = _api(server, "/api/policies", token)
    assert code == 200
    mine = [p for p in json.loads(body) if p["id"] == policy_id]
    assert len(mine) == 1 and mine[0]["session_id"] == sid and mine[0]["kind"] == "sogp"
    assert mine[0]["points_seen"] > 0 and "guest-" in mine[0]["name"]
    expect(page.locator("#save-policy")).to_be_enabled()

    # one press only arms the button: a stray tap does not end the session
    end = page.locator("#end-session")
    end.click()
    expect(end).to_have_text("Press again to end")
    assert _live(server, page, sid)["state"] == "running"
    end.click()
    expect(status_line).to_contain_text("Session ended: your demonstrations are saved.")
    expect(page.locator("#conn-state")).to_have_attribute("data-state", "ended")
    expect(page.locator("#conn-state")).to_have_text("session ended")
    expect(page.locator("#link-state")).to_have_text("ended")
    assert _live(server, page, sid)["state"] == "ended"
    for b in ("#save-policy", "#end-session", "#new-trial"):
        expect(page.locator(b)).to_be_disabled()
    page.click("#new-session")
    expect(page.locator("#start-session")).to_be_enabled()


def _refuse(status: int, body: dict, retry_after: str | None):
    headers = {"Content-Type": "application/json"}
    if retry_after is not None:
        headers["Retry-After"] = retry_after

    def handler(route: Route) -> None:
        if route.request.method != "POST":
            route.continue_()
            return
        route.fulfill(status=status, headers=headers, body=json.dumps(body))

    return handler


def test_capacity_refusal_is_shown_in_words(page: Page, server: str):
    sid = _start_session(page, server)  # the session that is "already running"
    page.goto(server + "/#/")
    go = page.locator("#start-session")
    expect(go).to_be_enabled()
    refusal = page.locator("#refusal")

    # the per-user cap: the server's sentence, the wait counting down, the running session
    limit = "You already have 1 live session, the most a guest can have."
    handler = _refuse(429, {"detail": limit, "code": "session_limit", "retry_after": 2}, "2")
    page.route("**/api/sessions", handler)
    go.click()
    expect(refusal).to_have_text(limit)
    expect(refusal).to_have_attribute("data-kind", "session_limit")
    wait = page.locator("#retry-after")
    expect(wait).to_have_text(re.compile(r"^You can try again in [12] s\.$"))
    expect(go).to_be_disabled()
    back = page.locator("#my-live-sessions a")
    expect(back).to_have_text("Go back to your running session")
    expect(back).to_have_attribute("href", f"#/play/{sid}")
    expect(page.locator("#home-status")).not_to_contain_text("429")
    expect(page.locator("#retry-after")).to_have_text("You can try again now.", timeout=5_000)
    expect(go).to_be_enabled()
    page.unroute("**/api/sessions", handler)

    # the machine is full: the wait from the Retry-After header alone (the body has none)
    full = "The server is full right now"
    handler = _refuse(503, {"detail": full, "code": "server_full"}, "120")
    page.route("**/api/sessions", handler)
    go.click()
    expect(refusal).to_have_text(full + ".")
    expect(refusal).to_have_attribute("data-kind", "server_full")
    expect(page.locator("#retry-after")).to_have_text(
        re.compile(r"^You can try again in 2 min \(at \d\d:\d\d\)\.$")
    )
    expect(page.locator("#my-live-sessions")).to_be_empty()
    expect(page.locator("#home-status")).not_to_contain_text("503")
    expect(page.locator("#home-status")).not_to_contain_text("{")
    page.unroute("**/api/sessions", handler)

    # a session ending frees the slot: back on the running one, end it; Start works again
    code, _ = _post(server, f"/api/sessions/{sid}/end", _token(page), {})
    assert code == 200
    page.reload()
    page.click("#start-session")
    page.wait_for_url("**/#/play/*")
    expect(page.locator("#conn-state")).to_have_attribute("data-state", "open")
