"""PNG debug view of the true world state (never what a demonstrator is shown, §3.2.1).

Top-down: carpet, walls, goal, beacons, ball, robot(s) with head direction and the camera's
field of view projected on the floor, the AIBO's chin zone, and a status line (tick, score,
events). Used by the docs, the admin dashboard and for debugging controllers.
"""

from __future__ import annotations

import io
import math
from pathlib import Path
from typing import Any

from PIL import Image, ImageDraw

from backend.sim import field as fld

SCALE = 100  # pixels per metre
MARGIN = 0.45  # m around the walls (room for the beacons)
FOV_RANGE = 3.0  # m, how far the floor footprint of an upward-looking camera is drawn


def _px(x: float, y: float) -> tuple[float, float]:
    return ((x + fld.HALF_LENGTH + MARGIN) * SCALE, (fld.HALF_WIDTH + MARGIN - y) * SCALE)


def _ground_footprint(
    cam: list[float], yaw: float, pitch: float, hfov: float, vfov: float
) -> list[tuple[float, float]] | None:
    """Floor polygon seen by the camera (a trapezoid), ``None`` if it sees no floor."""
    h = cam[2]
    lower = pitch - vfov / 2  # lowest ray, rad below horizontal is negative
    upper = pitch + vfov / 2
    if lower >= 0:
        return None
    near = h / math.tan(-lower) if lower > -math.pi / 2 else 0.0
    far = h / math.tan(-upper) if upper < 0 else FOV_RANGE
    far = min(far, FOV_RANGE)
    near = max(min(near, far), 0.0)
    t = math.tan(hfov / 2)
    pts = []
    for d, sgn in ((near, 1), (far, 1), (far, -1), (near, -1)):
        # Half width at distance d grows with the slant range (≈ d for a level view).
        half = t * math.hypot(d, h)
        x = cam[0] + d * math.cos(yaw) - sgn * half * math.sin(yaw)
        y = cam[1] + d * math.sin(yaw) + sgn * half * math.cos(yaw)
        pts.append(_px(x, y))
    return pts


def _rotated_box(
    x: float, y: float, a: float, length: float, width: float
) -> list[tuple[float, float]]:
    c, s = math.cos(a), math.sin(a)
    out = []
    for lx, ly in (
        (length / 2, width / 2),
        (length / 2, -width / 2),
        (-length / 2, -width / 2),
        (-length / 2, width / 2),
    ):
        out.append(_px(x + c * lx - s * ly, y + s * lx + c * ly))
    return out


def _draw_fov(
    overlay: ImageDraw.ImageDraw,
    r: dict[str, Any],
    platform: Any,
    fov_rgba: tuple[int, int, int, int],
) -> None:
    """Translucent floor footprint of the camera's view, and the AIBO's chin zone."""
    from backend.sim import aibo
    from backend.sim.aibo import AiboSoccer

    model = platform.config.camera
    fp = _ground_footprint(r["camera"], r["yaw"], r["pitch"], model.hfov, model.vfov)
    if fp is not None:
        overlay.polygon(fp, fill=fov_rgba, outline=(*fov_rgba[:3], 170))
    if isinstance(platform, AiboSoccer):
        x, y, a = r["x"], r["y"], r["heading"]
        cz = (aibo.CHIN_X[0] + aibo.CHIN_X[1]) / 2
        zx, zy = x + cz * math.cos(a), y + cz * math.sin(a)
        zl = aibo.CHIN_X[1] - aibo.CHIN_X[0]
        overlay.polygon(
            _rotated_box(zx, zy, a, zl, 2 * aibo.CHIN_HALF_Y), outline=(255, 0, 255, 220)
        )


def _draw_robot(
    draw: ImageDraw.ImageDraw,
    r: dict[str, Any],
    platform: Any,
    colour: tuple[int, int, int],
) -> None:
    """Body (box or disc), the goalie's block bar, heading (black) and gaze (red)."""
    from backend.sim import aibo
    from backend.sim.aibo import AiboSoccer

    x, y, a = r["x"], r["y"], r["heading"]
    if isinstance(platform, AiboSoccer):
        draw.polygon(
            _rotated_box(x, y, a, aibo.BODY_LENGTH, aibo.BODY_WIDTH), fill=colour, outline=(0, 0, 0)
        )
        if r.get("blocking"):
            bx = aibo.BODY_LENGTH / 2 - aibo.BLOCK_DEPTH
            cx, cy = x + bx * math.cos(a), y + bx * math.sin(a)
            draw.polygon(
                _rotated_box(cx, cy, a, aibo.BLOCK_DEPTH, aibo.BLOCK_WIDTH),
                fill=colour,
                outline=(0, 0, 0),
            )
    else:
        rad = r.get("radius", 0.17)
        (px, py) = _px(x, y)
        draw.ellipse(
            [px - rad * SCALE, py - rad * SCALE, px + rad * SCALE, py + rad * SCALE],
            fill=colour,
            outline=(0, 0, 0),
        )
    # Heading (body) and gaze (camera yaw).
    draw.line(
        [_px(x, y), _px(x + 0.2 * math.cos(a), y + 0.2 * math.sin(a))], fill=(0, 0, 0), width=2
    )
    cam = r["camera"]
    draw.line(
        [
            _px(cam[0], cam[1]),
            _px(cam[0] + 0.35 * math.cos(r["yaw"]), cam[1] + 0.35 * math.sin(r["yaw"])),
        ],
        fill=(255, 0, 0),
        width=2,
    )


def render_image(platform: Any) -> Image.Image:
    """The true state of an in-sim platform (anything with ``true_state()``) as an image."""
    if not hasattr(platform, "true_state"):
        raise TypeError(f"{type(platform).__name__} has no world to render")
    ts = platform.true_state()
    w = int((fld.FIELD_LENGTH + 2 * MARGIN) * SCALE)
    h = int((fld.FIELD_WIDTH + 2 * MARGIN) * SCALE)
    img = Image.new("RGB", (w, h), (40, 40, 40))
    draw = ImageDraw.Draw(img)
    draw.rectangle(
        [_px(-fld.HALF_LENGTH, fld.HALF_WIDTH), _px(fld.HALF_LENGTH, -fld.HALF_WIDTH)],
        fill=fld.CARPET_RGB,
    )
    draw.rectangle(
        [
            _px(fld.GOAL_LINE_X, fld.GOAL_HALF_WIDTH),
            _px(fld.GOAL_LINE_X + fld.GOAL_DEPTH, -fld.GOAL_HALF_WIDTH),
        ],
        fill=fld.RGB["yellow"],
    )
    draw.line([_px(0, fld.HALF_WIDTH), _px(0, -fld.HALF_WIDTH)], fill=(220, 220, 220), width=1)
    for a, b in fld.wall_segments():
        draw.line([_px(*a), _px(*b)], fill=fld.WALL_RGB, width=4)
    rb = fld.BEACON_RADIUS * SCALE
    for colour, (bx, by) in fld.BEACONS.items():
        px, py = _px(bx, by)
        draw.ellipse(
            [px - rb, py - rb, px + rb, py + rb], fill=fld.RGB[colour], outline=(128, 128, 128)
        )

    overlay_img = Image.new("RGBA", img.size, (0, 0, 0, 0))
    overlay = ImageDraw.Draw(overlay_img)
    if ts.get("other") is not None:
        _draw_fov(overlay, ts["other"], platform, (120, 160, 255, 60))
    _draw_fov(overlay, ts["robot"], platform, (255, 255, 255, 70))
    img = Image.alpha_composite(img.convert("RGBA"), overlay_img).convert("RGB")
    draw = ImageDraw.Draw(img)
    if ts.get("other") is not None:
        _draw_robot(draw, ts["other"], platform, (90, 90, 110))
    _draw_robot(draw, ts["robot"], platform, (200, 200, 210))
    b = ts["ball"]
    px, py = _px(b["x"], b["y"])
    r = fld.BALL_RADIUS * SCALE
    draw.ellipse([px - r, py - r, px + r, py + r], fill=fld.RGB["orange"], outline=(0, 0, 0))
    info = platform.info()
    status = (
        f"tick {info['tick']}  score {info.get('score', 0)}  {' '.join(info.get('events', []))}"
    )
    draw.text((6, 4), status, fill=(255, 255, 255))
    return img


def render_png(platform: Any, path: str | Path | None = None) -> bytes:
    """PNG bytes of :func:`render_image`; also written to ``path`` when given."""
    buf = io.BytesIO()
    render_image(platform).save(buf, format="PNG")
    data = buf.getvalue()
    if path is not None:
        Path(path).write_bytes(data)
    return data


def render_snapshot(state: dict[str, Any], path: str | Path | None = None) -> bytes:
    """Re-render a logged tick: restore ``state`` (a platform :meth:`snapshot`) into a fresh
    platform of the kind it names and draw it."""
    from backend.sim.aibo import AiboSoccer
    from backend.sim.smurv import SmurvSoccer

    kinds: dict[str, type] = {AiboSoccer.name: AiboSoccer, SmurvSoccer.name: SmurvSoccer}
    kind = kinds.get(state.get("platform", ""))
    if kind is None:
        raise ValueError(f"cannot render a {state.get('platform')!r} snapshot")
    platform = kind()
    platform.restore(state)
    return render_png(platform, path)
