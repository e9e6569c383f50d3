"""Field geometry shared by every in-sim platform: walls, the goal, landmarks and colours.

A RoboCup-4-legged-like field seen from above, in metres, origin at the centre spot, +x
toward the (single, yellow) goal, +y to the left when facing it, headings counter-clockwise
from +x. Each of the six camera colours (thesis §3.4.1) belongs to exactly one object, so a
blob of a colour always means the same thing:

========  ==========================================================================
colour    object
========  ==========================================================================
black     beacon (post) outside the own-half right corner, (-3.2, -2.2)
orange    the ball (radius 4 cm)
green     beacon outside the goal-end right corner, (3.2, -2.2)
yellow    the goal: a 0.8 m wide, 0.3 m deep, 0.3 m high box behind the goal line x = 3
blue      beacon outside the goal-end left corner, (3.2, 2.2)
white     beacon outside the own-half left corner, (-3.2, 2.2)
========  ==========================================================================

Walls (grey, 10 cm high, not a camera colour) enclose the field; the four corners are
chamfered so a ball cannot come to rest in a right-angled corner.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

FIELD_LENGTH = 6.0  # m, along x
FIELD_WIDTH = 4.0  # m, along y
HALF_LENGTH = FIELD_LENGTH / 2
HALF_WIDTH = FIELD_WIDTH / 2
WALL_HEIGHT = 0.10
WALL_RADIUS = 0.02  # segment thickness for physics
CORNER_CHAMFER = 0.25  # m cut off each corner (45° wall)

GOAL_LINE_X = HALF_LENGTH
GOAL_HALF_WIDTH = 0.40
GOAL_DEPTH = 0.30
GOAL_HEIGHT = 0.30

BALL_RADIUS = 0.04
BALL_MASS = 0.05

BEACON_RADIUS = 0.10
BEACON_HEIGHT = 0.60
BEACON_OFFSET = 0.20  # beacons stand this far outside the corner, behind the walls

# RGB colours, used by the renderer and documented in docs/sim.md.
RGB: dict[str, tuple[int, int, int]] = {
    "black": (20, 20, 20),
    "orange": (255, 140, 0),
    "green": (0, 170, 60),
    "yellow": (245, 215, 0),
    "blue": (30, 90, 230),
    "white": (250, 250, 250),
}
CARPET_RGB = (70, 120, 70)
WALL_RGB = (160, 160, 160)

BEACONS: dict[str, tuple[float, float]] = {
    "black": (-HALF_LENGTH - BEACON_OFFSET, -HALF_WIDTH - BEACON_OFFSET),
    "green": (HALF_LENGTH + BEACON_OFFSET, -HALF_WIDTH - BEACON_OFFSET),
    "blue": (HALF_LENGTH + BEACON_OFFSET, HALF_WIDTH + BEACON_OFFSET),
    "white": (-HALF_LENGTH - BEACON_OFFSET, HALF_WIDTH + BEACON_OFFSET),
}


def wall_segments() -> list[tuple[tuple[float, float], tuple[float, float]]]:
    """Inner wall outline as segments: chamfered corners and a recess for the goal."""
    L, W, c = HALF_LENGTH, HALF_WIDTH, CORNER_CHAMFER
    g, d = GOAL_HALF_WIDTH, GOAL_DEPTH
    pts_goal_end = [
        ((L - c, -W), (L, -W + c)),
        ((L, -W + c), (L, -g)),
        ((L, -g), (L + d, -g)),
        ((L + d, -g), (L + d, g)),
        ((L + d, g), (L, g)),
        ((L, g), (L, W - c)),
        ((L, W - c), (L - c, W)),
    ]
    rest = [
        ((L - c, W), (-L + c, W)),
        ((-L + c, W), (-L, W - c)),
        ((-L, W - c), (-L, -W + c)),
        ((-L, -W + c), (-L + c, -W)),
        ((-L + c, -W), (L - c, -W)),
    ]
    return pts_goal_end + rest


GOAL_SEGMENTS = (2, 3, 4)  # indices in wall_segments() of the goal recess (the net)


def inside_field(x: float, y: float, margin: float = 0.0) -> bool:
    """Whether (x, y) lies on the playing surface (goal recess excluded), ``margin`` inside."""
    return abs(x) <= HALF_LENGTH - margin and abs(y) <= HALF_WIDTH - margin


def in_goal(x: float, y: float) -> bool:
    """Whether a ball centred at (x, y) has wholly crossed the goal line between the posts."""
    return x > GOAL_LINE_X + BALL_RADIUS and abs(y) < GOAL_HALF_WIDTH


OTHER_ROLES = ("goalie", "shooter", "scorer")
"""The second robot's roles: the research shootout's goalie, the goalie task's scripted
shooter, the shootout challenge's learned scorer (``backend/sim/shootout.py``)."""


@dataclass(frozen=True, slots=True)
class Start:
    """A start configuration: robot pose, ball position (and velocity, for shots at a
    goalie), and an optional second robot with its role (:data:`OTHER_ROLES`).

    Positions in metres, headings in radians (counter-clockwise from +x, the goal
    direction). Placement noise, if configured, is added by the platform at reset.
    """

    robot_x: float = -0.5
    robot_y: float = 0.0
    robot_heading: float = 0.0
    ball_x: float = 0.0
    ball_y: float = 0.0
    ball_vx: float = 0.0
    ball_vy: float = 0.0
    other_x: float | None = None
    other_y: float | None = None
    other_heading: float | None = None
    other_role: str | None = None

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "other_role":
                if v is not None and v not in OTHER_ROLES:
                    raise ValueError(f"other_role must be one of {OTHER_ROLES} or None")
                continue
            if v is not None and not (isinstance(v, int | float) and abs(v) < 1e6):
                raise ValueError(f"Start.{f.name} must be a finite number, got {v!r}")
        others = (self.other_x, self.other_y, self.other_heading)
        if any(v is None for v in others) and not all(v is None for v in others):
            raise ValueError("give all of other_x, other_y, other_heading or none")
        for px, py, what in (
            (self.robot_x, self.robot_y, "robot"),
            (self.ball_x, self.ball_y, "ball"),
        ):
            if not inside_field(px, py):
                raise ValueError(f"{what} position ({px}, {py}) is outside the field")

    @property
    def has_other(self) -> bool:
        return self.other_x is not None

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Start:
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown Start fields: {sorted(unknown)}")
        return cls(**d)


START_LOCATIONS_PATH = Path(__file__).with_name("data") / "start_locations.json"


def load_start_locations(path: Path | None = None) -> list[Start]:
    """The start configurations of a locations file, in file order: a JSON list of objects
    with :class:`Start` fields (or an object whose ``"locations"`` key holds that list).
    The field-test locations, numbered 1 … 13, are :func:`backend.sim.task.locations`."""
    p = path or START_LOCATIONS_PATH
    data = json.loads(Path(p).read_text())
    if isinstance(data, dict):
        data = data["locations"]
    return [Start.from_dict({k: v for k, v in d.items() if k in Start.__slots__}) for d in data]
