"""The on-screen controls in real Chromium in mobile emulation (Playwright's 'Pixel 5'
descriptor: is_mobile, has_touch, 393×727 portrait with the browser's bars, then the
whole 393×851 screen, then 851×393 landscape; touch events through the browser's input
pipeline with CDP ``Input.dispatchTouchEvent``): the controls appear by themselves on a
touch device, a thumb on the stick and another on Kick at once drive the robot, and the
server logs those ticks as the demonstrator's with the stick's and the button's actions;
lifting both hands control back. The layout keeps the camera, the control badge, the
stick and the buttons on screen without overlapping in each size.

``RGAME_SCREENSHOTS=<dir>`` saves play_touch_portrait.png, play_touch_portrait_tall.png
and play_touch_landscape.png.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from playwright.sync_api import Browser, CDPSession, Page, Playwright, expect
from test_browser import SHOTS, _samples, _token, browser, pw, server

__all__ = ["browser", "pw", "server"]  # fixtures

DEVICE = "Pixel 5"
PORTRAIT = {"width": 393, "height": 727}  # the descriptor's viewport (the screen less bars)
TALL = {"width": 393, "height": 851}  # the whole screen (bars hidden while scrolling)
LANDSCAPE = {"width": 851, "height": 393}


@pytest.fixture
def phone(browser: Browser, pw: Playwright) -> Iterator[Page]:
    device = {k: v for k, v in pw.devices[DEVICE].items() if k != "default_browser_type"}
    assert device["viewport"] == PORTRAIT and device["is_mobile"] and device["has_touch"]
    ctx = browser.new_context(**device)
    p = ctx.new_page()
    p.set_default_timeout(20_000)
    try:
        yield p
    finally:
        ctx.close()


class Fingers:
    """Touch points held on the screen, sent as CDP touch events: a start or a move lists
    every finger down, so the others stay pressed; an end lists only the lifted one
    (Chromium releases the points a touchEnd names)."""

    def __init__(self, page: Page) -> None:
        self.cdp: CDPSession = page.context.new_cdp_session(page)
        self.down: dict[int, tuple[float, float]] = {}

    def _send(self, kind: str, points: dict[int, tuple[float, float]]) -> None:
        touch_points = [{"x": x, "y": y, "id": i} for i, (x, y) in points.items()]
        self.cdp.send("Input.dispatchTouchEvent", {"type": kind, "touchPoints": touch_points})

    def press(self, finger: int, x: float, y: float) -> None:
        self.down[finger] = (x, y)
        self._send("touchStart", self.down)

    def move(self, finger: int, x: float, y: float) -> None:
        self.down[finger] = (x, y)
        self._send("touchMove", self.down)

    def lift(self, finger: int) -> None:
        self._send("touchEnd", {finger: self.down.pop(finger)})


def _box(page: Page, selector: str) -> dict[str, float]:
    box = page.locator(selector).bounding_box()
    assert box is not None, f"{selector} is not rendered"
    return box


def _centre(box: dict[str, float]) -> tuple[float, float]:
    return box["x"] + box["width"] / 2, box["y"] + box["height"] / 2


def _overlap(a: dict[str, float], b: dict[str, float]) -> bool:
    return not (
        a["x"] + a["width"] <= b["x"]
        or b["x"] + b["width"] <= a["x"]
        or a["y"] + a["height"] <= b["y"]
        or b["y"] + b["height"] <= a["y"]
    )


def _check_layout(page: Page, size: dict[str, int]) -> None:
    """The essentials on screen (no scrolling needed), nothing overlapping the camera, no
    sideways scrolling, and the controls big enough for a thumb."""
    page.evaluate("window.scrollTo(0, 0)")
    overflow = page.evaluate(
        "document.documentElement.scrollWidth - document.documentElement.clientWidth"
    )
    assert overflow <= 0, f"{overflow}px sideways scrolling at {size}"
    boxes = {
        s: _box(page, s)
        for s in ("#camera", "#control-source", "#touch-stick .base", "#touch-pad", "#time-left")
    }
    for s, b in boxes.items():
        assert b["x"] >= 0 and b["y"] >= 0, (s, b)
        assert b["x"] + b["width"] <= size["width"] + 0.5, (s, b, size)
        assert b["y"] + b["height"] <= size["height"] + 0.5, (s, b, size)
    cam = boxes["#camera"]
    assert cam["width"] >= 0.4 * size["width"] or cam["height"] >= 0.6 * size["height"], cam
    for s in ("#touch-stick .base", "#touch-pad", "#control-source"):
        assert not _overlap(cam, boxes[s]), f"{s} covers the camera at {size}"
    assert not _overlap(boxes["#touch-stick .base"], boxes["#touch-pad"])
    for sel in ("[data-touch]",):
        for i in range(page.locator(sel).count()):
            b = page.locator(sel).nth(i).bounding_box()
            assert b is not None and min(b["width"], b["height"]) >= 44, (sel, i, b)


def _relayout(page: Page, size: dict[str, int]) -> None:
    """Resize and wait two animation frames (the layout and paint after the resize)."""
    page.set_viewport_size(size)
    page.evaluate("new Promise(r => requestAnimationFrame(() => requestAnimationFrame(r)))")


def _start_on_phone(page: Page, base: str) -> str:
    page.goto(base + "/")
    page.tap("#guest")
    page.select_option("#task", "ugs")
    page.select_option("#learner", "sogp")
    page.select_option("#start", "4")  # location 4: ball and goal in view
    page.tap("#start-session")
    page.wait_for_url("**/#/play/*")
    expect(page.locator("#conn-state")).to_have_attribute("data-state", "open")
    page.wait_for_function("window.__rgame && window.__rgame.framesSeen > 5")
    return page.url.rsplit("/", 1)[1]


def _control(page: Page) -> dict[str, Any]:
    return page.evaluate("window.__rgame.touch.control()")


def test_thumbs_on_the_stick_and_kick_drive_the_robot_in_both_orientations(
    phone: Page, server: str
):
    page = phone
    sid = _start_on_phone(page, server)
    # a touch device: the controls are there without asking, the key table folded away
    expect(page.locator("#touch-stick")).to_be_visible()
    expect(page.locator("#touch-toggle")).to_have_attribute("aria-pressed", "true")
    expect(page.locator("#control-source")).to_have_attribute("data-source", "default")
    _check_layout(page, PORTRAIT)

    fingers = Fingers(page)
    base = _box(page, "#touch-stick .base")
    cx, cy = _centre(base)
    radius = base["width"] / 2
    fingers.press(0, cx, cy)  # thumb on the stick's centre: inside the dead-zone
    page.wait_for_function("window.__rgame.touch.stickHeld()")
    assert _control(page)["forward"] == 0
    expect(page.locator("#mode")).to_have_attribute("data-mode", "release")
    fingers.move(0, cx, cy - 1.5 * radius)  # pushed up beyond the rim: full forward, clamped
    expect(page.locator("#mode")).to_have_attribute("data-mode", "hold")
    c = _control(page)
    assert c["forward"] == pytest.approx(1.0) and c["turn"] == pytest.approx(0.0, abs=1e-9)
    fingers.press(1, *_centre(_box(page, "[data-touch='kick']")))  # second thumb: kick
    page.wait_for_function("window.__rgame.touch.control().kick")
    expect(page.locator("[data-touch='kick']")).to_have_class("touch-btn kick pressed")
    expect(page.locator("#control-source")).to_have_attribute("data-source", "demonstrator")
    sent = page.evaluate("window.__rgame.actionsSent")
    page.wait_for_function(f"window.__rgame.actionsSent >= {sent + 20}")
    if SHOTS:
        Path(SHOTS).mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(Path(SHOTS) / "play_touch_portrait.png"))
    fingers.lift(1)  # kick let go, the stick still held
    page.wait_for_function("!window.__rgame.touch.control().kick")
    assert _control(page)["forward"] == pytest.approx(1.0)
    sent = page.evaluate("window.__rgame.actionsSent")
    page.wait_for_function(f"window.__rgame.actionsSent >= {sent + 15}")
    fingers.lift(0)
    expect(page.locator("#mode")).to_have_attribute("data-mode", "release")
    expect(page.locator("#control-source")).not_to_have_attribute("data-source", "demonstrator")

    rows = _samples(server, _token(page), sid)
    demo = [r for r in rows if r["source"] == "demonstrator"]
    forward = [r for r in demo if float(r["demonstrator_action.walk_forward"]) == 0.3]
    kicking = [r for r in forward if float(r["demonstrator_action.kick"]) == 1.0]
    walking = [r for r in forward if float(r["demonstrator_action.kick"]) == 0.0]
    assert len(kicking) >= 15, f"{len(kicking)} of {len(rows)} ticks hold stick + kick"
    assert len(walking) >= 10, f"{len(walking)} of {len(rows)} ticks hold the stick alone"
    assert all(float(r["demonstrator_action.walk_turn"]) == 0.0 for r in forward)

    # the whole screen (the browser's bars scrolled away): the same layout, more room
    _relayout(page, TALL)
    _check_layout(page, TALL)
    if SHOTS:
        page.screenshot(path=str(Path(SHOTS) / "play_touch_portrait_tall.png"))

    # on its side: the same controls, re-laid out, still driving the robot
    _relayout(page, LANDSCAPE)
    _check_layout(page, LANDSCAPE)
    base = _box(page, "#touch-stick .base")
    cx, cy = _centre(base)
    fingers.press(0, cx, cy)
    fingers.move(0, cx + base["width"], cy)  # far right beyond the rim: turn right, clamped
    expect(page.locator("#mode")).to_have_attribute("data-mode", "hold")
    c = _control(page)
    assert c["turn"] == pytest.approx(-1.0) and c["forward"] == pytest.approx(0.0, abs=1e-9)
    fingers.press(1, *_centre(_box(page, "[data-touch='headUp']")))
    page.wait_for_function("window.__rgame.touch.control().headTilt === 1")
    sent = page.evaluate("window.__rgame.actionsSent")
    page.wait_for_function(f"window.__rgame.actionsSent >= {sent + 15}")
    if SHOTS:
        page.screenshot(path=str(Path(SHOTS) / "play_touch_landscape.png"))
    fingers.lift(0)
    fingers.lift(1)
    expect(page.locator("#mode")).to_have_attribute("data-mode", "release")
    rows = _samples(server, _token(page), sid)
    turning = [
        r
        for r in rows
        if r["source"] == "demonstrator" and float(r["demonstrator_action.walk_turn"]) == -1.5
    ]
    assert len(turning) >= 10, f"{len(turning)} ticks hold the right turn"
    tilts = [float(r["demonstrator_action.head_tilt_target"]) for r in turning]
    assert tilts[-1] > tilts[0], "holding Head up raised the head target"
