import io
import math

import numpy as np
import pytest
from PIL import Image

from backend.sim import field as fld
from backend.sim.aibo import AiboSoccer
from backend.sim.field import Start
from backend.sim.render import SCALE, _px, render_png
from backend.sim.smurv import SmurvSoccer
from backend.sim.virtual import VirtualPlatform


def _img(data: bytes) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(data)).convert("RGB")).astype(int)


def test_png_shows_ball_goal_and_beacons_where_they_are(tmp_path):
    p = AiboSoccer()
    p.reset(seed=0, start=Start(robot_x=-2.0, ball_x=1.0, ball_y=-1.0))
    path = tmp_path / "w.png"
    data = render_png(p, path)
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and path.read_bytes() == data
    img = _img(data)

    def at(x, y):
        px, py = _px(x, y)
        return tuple(img[int(py), int(px)])

    assert at(1.0, -1.0) == fld.RGB["orange"]
    assert at(fld.GOAL_LINE_X + fld.GOAL_DEPTH / 2, 0.0) == fld.RGB["yellow"]
    for colour, (bx, by) in fld.BEACONS.items():
        assert at(bx, by) == fld.RGB[colour]
    # The ball moves: the rendering follows the true state.
    p.reset(seed=0, start=Start(robot_x=-2.0, ball_x=0.5, ball_y=1.0))
    img2 = _img(render_png(p))
    px, py = _px(0.5, 1.0)
    assert tuple(img2[int(py), int(px)]) == fld.RGB["orange"]
    assert img.shape == (
        int((fld.FIELD_WIDTH + 0.9) * SCALE),
        int((fld.FIELD_LENGTH + 0.9) * SCALE),
        3,
    )


def test_head_direction_drawn_and_two_robots_and_smurv():
    st = Start(robot_x=0.0, ball_x=-1.0, other_x=2.5, other_y=0.0, other_heading=math.pi)
    p = AiboSoccer()
    p.reset(seed=0, start=st)
    a = render_png(p)
    p.step(np.array([0, 0, 0, 0, 1.2, 0, 0, 0, 0, 0], dtype=float))
    for _ in range(15):
        p.step(np.array([0, 0, 0, 0, 1.2, 0, 0, 0, 0, 0], dtype=float))
    b = render_png(p)
    assert a != b  # panning the head changes the drawn gaze and field of view
    s = SmurvSoccer()
    s.reset(seed=0)
    assert render_png(s)[:4] == b"\x89PNG"
    with pytest.raises(TypeError):
        render_png(VirtualPlatform())


def test_render_snapshot_reproduces_the_live_render():
    import json

    from backend.sim.render import render_snapshot

    p = AiboSoccer()
    p.reset(seed=0, start=Start(robot_x=-1.0, ball_x=0.0, ball_y=0.5))
    for _ in range(20):
        p.step(np.array([0.2, 0, 0.5, -0.5, 0.3, 0, 0, 0, 0, 0], dtype=float))
    snap = json.loads(json.dumps(p.snapshot()))
    assert render_snapshot(snap) == render_png(p)
    with pytest.raises(ValueError):
        render_snapshot(VirtualPlatform().snapshot())
