"""The play page in real Chromium through a storage fault: a real server on a throw-away
PostgreSQL that is stopped for longer than the write bound (1 s here) shows the hold
("storage" state, a message saying it resumes by itself) and goes back to "connected"
with frames flowing once the database is back."""

from __future__ import annotations

from pathlib import Path

from db_servers import running_postgres
from playwright.sync_api import Page, expect
from service_client import ADMIN, TEST_SECRET, migrate
from test_browser import _start_session, browser, page, pw

from backend.local_server import local_server

__all__ = ["browser", "page", "pw"]  # fixtures


def test_the_play_page_shows_the_storage_hold_and_resumes(page: Page, tmp_path: Path):
    with running_postgres() as pg:
        url = migrate(pg.create_database("rgame_browser_fault"))
        env = {
            "SECRET_KEY": TEST_SECRET,
            "RGAME_ADMIN_USERNAME": ADMIN[0],
            "RGAME_ADMIN_PASSWORD": ADMIN[1],
            "RGAME_LEARNER_KIND": "sogp",
            "RGAME_WRITE_MAX_BACKLOG_SECONDS": "1",
        }
        with local_server(url, tmp_path / "server.log", env=env, lifetime_s=120) as srv:
            _start_session(page, srv.base)
            conn = page.locator("#conn-state")
            pg.halt("fast")
            expect(conn).to_have_attribute("data-state", "storage")
            expect(conn).to_contain_text("resuming by itself")
            held = page.evaluate("window.__rgame.framesSeen")
            pg.restart()
            expect(conn).to_have_attribute("data-state", "open")
            expect(conn).to_have_text("connected")
            page.wait_for_function(f"window.__rgame.framesSeen > {held + 10}")
