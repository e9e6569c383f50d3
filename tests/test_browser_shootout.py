"""The shootout challenge in real Chromium (frontend/dist against a real server): a guest
challenges the crowd goalie from the home page, shoots with the keyboard, sees each shot
decided and the result, and finds the shootout on the leaderboard; from the leaderboard
page they keep goal against the crowd scorer. The server plays 2 shots of 5 s
(``RGAME_SHOOTOUT_SHOTS``, ``RGAME_SHOOTOUT_SHOT_SECONDS``); its crowd policies are small
SOGPs taught by the hand-coded controllers (tests/shootout_crowd.py)."""

from __future__ import annotations

import csv
import io
import json
import re
from collections.abc import Iterator
from pathlib import Path

import pytest
from playwright.sync_api import Browser, Page, expect
from service_client import ADMIN, TEST_SECRET, migrate
from sqlalchemy import create_engine
from test_browser import SHOTS, _api, _token, browser, pw
from test_shootout_api import add_crowd_version

from backend.local_server import local_server

__all__ = ["browser", "pw"]  # fixtures

SERVER_LIFETIME_S = 300


@pytest.fixture
def page(browser: Browser) -> Iterator[Page]:
    ctx = browser.new_context(viewport={"width": 1280, "height": 860})
    p = ctx.new_page()
    p.set_default_timeout(20_000)
    try:
        yield p
    finally:
        ctx.close()


def _shot(page: Page, name: str) -> None:
    if SHOTS:
        Path(SHOTS).mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(Path(SHOTS) / name), full_page=True)


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    tmp = tmp_path_factory.mktemp("browser-shootout")
    url = migrate(f"sqlite:///{tmp / 'shootout.db'}")
    engine = create_engine(url)
    add_crowd_version(engine, "aibo/goalie", "goalie")
    add_crowd_version(engine, "aibo/ugs", "ugs")
    engine.dispose()
    env = {
        "SECRET_KEY": TEST_SECRET,
        "RGAME_ADMIN_USERNAME": ADMIN[0],
        "RGAME_ADMIN_PASSWORD": ADMIN[1],
        "RGAME_LEARNER_KIND": "sogp",
        "RGAME_SHOOTOUT_SHOTS": "2",
        "RGAME_SHOOTOUT_SHOT_SECONDS": "5",
    }
    with local_server(url, tmp / "server.log", env=env, lifetime_s=SERVER_LIFETIME_S) as srv:
        yield srv.base


def _result(page: Page, base: str) -> dict:
    sid = int(page.url.rsplit("/", 1)[1])
    expect(page.locator("#shootout-result")).to_be_visible(timeout=40_000)
    status, body = _api(base, f"/api/shootouts/{sid}", _token(page))
    assert status == 200, body
    return json.loads(body)


def test_a_guest_challenges_the_crowd_goalie_and_sees_the_result(page: Page, server: str):
    page.goto(server + "/")
    page.click("#guest")
    challenge = page.locator("#challenge-aibo-goalie")
    expect(challenge).to_have_text("Shoot past the crowd robot (goalie, version 1)")
    expect(page.locator("#challenge-aibo-ugs")).to_have_text(
        "Keep goal against the crowd robot (ugs, version 1)"
    )
    challenge.click()
    page.wait_for_url(re.compile(r".*#/shootout/\d+$"))
    expect(page.locator("#shootout-role")).to_contain_text("You shoot")
    expect(page.locator("#shootout-shot")).to_have_text("Shot 1 of 2")
    expect(page.locator("#shootout-score")).to_have_text("You 0 – 0 Robot")
    page.wait_for_function("window.__rgameShootout && window.__rgameShootout.framesSeen > 5")
    page.keyboard.down("w")  # walk at the ball and the goal
    page.wait_for_function("window.__rgameShootout.actionsSent > 20")
    _shot(page, "shootout.png")
    page.wait_for_function("window.__rgameShootout.shotsOver >= 1", timeout=20_000)
    page.keyboard.up("w")
    so = _result(page, server)
    assert so["state"] == "finished" and so["played"] == 2 and so["human_role"] == "scorer"
    text = page.locator("#shootout-result-text").inner_text()
    assert f"{so['human_points']} – {so['robot_points']}" in text
    expect(page.locator("#shootout-shots li")).to_have_count(2)
    # the person's held actions drove their robot (the session's logged ticks)
    status, body = _api(server, f"/api/sessions/{so['session_id']}/lag", _token(page))
    assert status == 200
    status, body = _api(server, f"/api/sessions/{so['session_id']}/samples.csv", _token(page))
    rows = list(csv.DictReader(io.StringIO(body.decode())))
    assert sum(r["source"] == "demonstrator" for r in rows) > 20
    # and the shootout is on the leaderboard, under the result: person against robot
    mine = page.locator("#shootout-table tr.you")
    expect(mine).to_have_count(1)
    expect(mine).to_contain_text("crowd robot (goalie, version 1)")
    expect(mine).to_contain_text(f"{so['human_points']} – {so['robot_points']}")
    _shot(page, "shootout-result.png")


def test_keeping_goal_from_the_leaderboard_page(page: Page, server: str):
    page.goto(server + "/")
    page.click("#guest")
    page.click("#nav-leaderboard")
    page.wait_for_url("**/#/leaderboard")
    # the board's shootouts (the other guest's is there, not marked as this one's)
    expect(page.locator("#shootout-table tbody tr").first).to_be_visible()
    expect(page.locator("#shootout-table tr.you")).to_have_count(0)
    page.click("#challenge-aibo-ugs")
    page.wait_for_url(re.compile(r".*#/shootout/\d+$"))
    expect(page.locator("#shootout-role")).to_contain_text("You keep goal")
    so = _result(page, server)
    assert so["human_role"] == "goalie" and so["played"] == 2
    # the keeper's points are the saves
    assert so["human_points"] == sum(not s["goal"] for s in so["shots"])
    expect(page.locator("#shootout-result")).to_have_attribute("data-winner", so["winner"])
    page.click("#to-leaderboard")
    expect(page.locator("#shootout-table tr.you")).to_have_count(1)
    expect(page.locator("#shootout-table caption")).to_contain_text("people won")
