"""An in-sim SMURV (thesis §3.4.1, Table 3.3): a wheeled robot with a webcam and bumpers.

Same pymunk field, ball, goal and landmarks as the AIBO platform, different spaces:

* perception, 26-D: for each colour in ``COLOURS`` order the blob's bounding box
  (x_min, y_min, x_max, y_max) in the same normalised image coordinates as the AIBO camera,
  ``SMURV_ABSENT`` = (-2, -2, -2, -2) when not seen; then the left and right front bumpers
  (1 when pressed during the tick, else 0);
* actuation, 2-D: drive (m/s, forward +) and rotate (rad/s, counter-clockwise +), with
  acceleration limits; the differential drive cannot move sideways.

The webcam is fixed: ``CAMERA_HEIGHT`` above the floor at the front of the base, pitched
``CAMERA_PITCH`` down. Adding this platform changed nothing outside ``backend/sim``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import pymunk

from backend.sim import field as fld
from backend.sim.aibo import _FILL, _static_points
from backend.sim.aibo_spaces import COLOURS
from backend.sim.camera import Camera, CameraModel, ball_points
from backend.sim.platform import Platform
from backend.sim.rng_state import dump_rng, load_rng
from backend.sim.spaces import Dim, Kind, Space
from backend.sim.world import DrivenBody, World

ABSENT_BOX = -2.0
SMURV_ABSENT: tuple[float, float, float, float] = (ABSENT_BOX,) * 4

RADIUS = 0.17  # m, an iRobot Create base
MASS = 3.5
GRIP_FORCE = 20.0
GRIP_TORQUE = 2.0
MAX_DRIVE = 0.5  # m/s
MAX_ROTATE = 2.0  # rad/s
ACCEL = np.array([1.0, 4.0])  # m/s², rad/s²
CAMERA_FORWARD = 0.12
CAMERA_HEIGHT = 0.35
CAMERA_PITCH = math.radians(-20)
BUMPER_HALF_ANGLE = math.radians(90)  # each bumper covers 0..90° to its side of the nose


def _box_dims(colour: str) -> list[Dim]:
    return [
        Dim(f"{colour}_{k}", ABSENT_BOX, 1.0, unit="image", doc=f"{colour} box {k}; -2 = not seen")
        for k in ("x_min", "y_min", "x_max", "y_max")
    ]


SMURV_PERCEPTION = Space(
    [d for c in COLOURS for d in _box_dims(c)]
    + [
        Dim("bumper_left", 0.0, 1.0, kind=Kind.DISCRETE, doc="1 = left front bumper pressed"),
        Dim("bumper_right", 0.0, 1.0, kind=Kind.DISCRETE, doc="1 = right front bumper pressed"),
    ]
)
SMURV_ACTUATION = Space(
    [
        Dim("drive", -MAX_DRIVE, MAX_DRIVE, unit="m/s", doc="forward +"),
        Dim("rotate", -MAX_ROTATE, MAX_ROTATE, unit="rad/s", doc="counter-clockwise +"),
    ]
)
assert len(SMURV_PERCEPTION) == 26 and len(SMURV_ACTUATION) == 2


@dataclass(frozen=True, slots=True)
class SmurvConfig:
    """Noise options: std of box-coordinate noise (image units), start position (m) and
    heading (rad) noise."""

    perception_noise: float = 0.0
    placement_noise: float = 0.0
    heading_noise: float = 0.0
    camera: CameraModel = field(
        default_factory=lambda: CameraModel(hfov=math.radians(60), vfov=math.radians(45))
    )

    def __post_init__(self) -> None:
        for name in ("perception_noise", "placement_noise", "heading_noise"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a finite number >= 0")


class SmurvSoccer(Platform):
    """The SMURV on the AIBO's field (26-D perception, 2-D actuation), at 30 Hz.

    ``step`` raises :class:`~backend.sim.spaces.SpaceError` on a wrong shape or NaN/inf
    (changing nothing) and clips out-of-range values. ``reset(seed, start)`` takes a
    :class:`~backend.sim.field.Start` (the second-robot fields are ignored) or a dict.
    """

    name = "smurv_soccer"
    version = "1"
    perception_space = SMURV_PERCEPTION
    actuation_space = SMURV_ACTUATION

    def __init__(self, config: SmurvConfig | None = None, **overrides: Any) -> None:
        super().__init__()
        cfg = config or SmurvConfig()
        self.config = SmurvConfig(**{**asdict(cfg), **overrides}) if overrides else cfg
        self.start = fld.Start()
        self.camera = Camera(_static_points(), _FILL, self.config.camera)
        self.events: list[str] = []
        self._last: np.ndarray | None = None
        self.reset()

    def _build(self) -> None:
        self.world = World(dt=self.dt)
        self.robot: DrivenBody = self.world.add_robot(
            lambda b: [pymunk.Circle(b, RADIUS)],
            MASS,
            pymunk.moment_for_circle(MASS, 0, RADIUS),
            GRIP_FORCE,
            GRIP_TORQUE,
        )
        self.drive = np.zeros(2)
        self.bumpers = np.zeros(2)

    def reset(self, seed: int | None = None, start: Any = None) -> np.ndarray:
        if start is None:
            st = self.start
        elif isinstance(start, fld.Start):
            st = start
        elif isinstance(start, dict):
            st = fld.Start.from_dict(start)
        else:
            raise TypeError(f"start must be a Start, dict or None, not {type(start).__name__}")
        if seed is not None:
            self.np_random = np.random.default_rng(seed)
        self.start = st
        self._build()
        rng, cfg = self.np_random, self.config

        def place(x: float, y: float, margin: float) -> tuple[float, float]:
            if cfg.placement_noise > 0:
                x += cfg.placement_noise * rng.standard_normal()
                y += cfg.placement_noise * rng.standard_normal()
            lx, ly = fld.HALF_LENGTH - margin, fld.HALF_WIDTH - margin
            return (min(max(x, -lx), lx), min(max(y, -ly), ly))

        self.robot.chassis.position = place(st.robot_x, st.robot_y, RADIUS)
        h = st.robot_heading
        self.robot.chassis.angle = h + (
            cfg.heading_noise * rng.standard_normal() if cfg.heading_noise > 0 else 0.0
        )
        self.world.ball.position = place(st.ball_x, st.ball_y, fld.BALL_RADIUS + 0.01)
        self.world.ball.velocity = (st.ball_vx, st.ball_vy)
        self.tick = 0
        self.events = []
        self._last = self._perceive()
        return self._last.copy()

    def step(self, action: np.ndarray) -> np.ndarray:
        a = self.actuation_space.clip(self.actuation_space.check(action))
        lim = ACCEL * self.dt
        self.drive += np.clip(a - self.drive, -lim, lim)
        self.robot.command = (float(self.drive[0]), 0.0, float(self.drive[1]))
        self.world.step()
        self.tick += 1
        left = right = 0.0
        for lx, ly in self.world.touches.get(0, []):
            ang = math.atan2(ly, lx)
            if 0.0 <= ang <= BUMPER_HALF_ANGLE:
                left = 1.0
            if -BUMPER_HALF_ANGLE <= ang <= 0.0:
                right = 1.0
        self.bumpers[:] = (left, right)
        b = self.world.ball.position
        self.events = ["goal"] if fld.in_goal(b.x, b.y) else []
        self._last = self._perceive()
        return self._last.copy()

    def camera_pose(self) -> tuple[tuple[float, float, float], float, float]:
        x, y, a = self.robot.pose
        cam = (x + CAMERA_FORWARD * math.cos(a), y + CAMERA_FORWARD * math.sin(a), CAMERA_HEIGHT)
        return cam, a, CAMERA_PITCH

    def _perceive(self) -> np.ndarray:
        b = self.world.ball.position
        ball_points(b.x, b.y, fld.BALL_RADIUS, out=self.camera.points[COLOURS.index("orange")])
        _, _, boxes, seen = self.camera.blobs(*self.camera_pose())
        if self.config.perception_noise > 0:
            noise = self.config.perception_noise * self.np_random.standard_normal(boxes.shape)
            boxes = np.clip(boxes + noise, -1.0, 1.0)
            boxes = np.column_stack(
                [
                    np.minimum(boxes[:, 0], boxes[:, 2]),
                    np.minimum(boxes[:, 1], boxes[:, 3]),
                    np.maximum(boxes[:, 0], boxes[:, 2]),
                    np.maximum(boxes[:, 1], boxes[:, 3]),
                ]
            )
        boxes = np.where(seen[:, None], boxes, ABSENT_BOX)
        return np.concatenate([boxes.ravel(), self.bumpers])

    def info(self) -> dict[str, Any]:
        """``tick`` and ``events`` (``"goal"`` while the ball is in the goal)."""
        return {"tick": self.tick, "events": list(self.events)}

    def true_state(self) -> dict[str, Any]:
        x, y, a = self.robot.pose
        cam, yaw, pitch = self.camera_pose()
        b = self.world.ball
        return {
            "tick": self.tick,
            "robot": {
                "x": x,
                "y": y,
                "heading": a,
                "camera": list(cam),
                "yaw": yaw,
                "pitch": pitch,
                "radius": RADIUS,
            },
            "other": None,
            "ball": {"x": b.position.x, "y": b.position.y, "vx": b.velocity.x, "vy": b.velocity.y},
        }

    def snapshot(self) -> dict[str, Any]:
        return {
            "platform": self.name,
            "version": self.version,
            "tick": self.tick,
            "rng": dump_rng(self.np_random),
            "start": self.start.to_dict(),
            "world": self.world.state(),
            "drive": self.drive.tolist(),
            "bumpers": self.bumpers.tolist(),
            "events": list(self.events),
            "perception": None if self._last is None else self._last.tolist(),
        }

    def restore(self, state: dict[str, Any]) -> None:
        """Return to a :meth:`snapshot`; a malformed one raises and changes nothing."""
        if state.get("platform") != self.name:
            raise ValueError(f"not a {self.name} snapshot")
        start = fld.Start.from_dict(state["start"])
        rng = load_rng(state["rng"])
        drive = np.array(state["drive"], dtype=float)
        bumpers = np.array(state["bumpers"], dtype=float)
        perception = np.array(state["perception"], dtype=float)
        if drive.shape != (2,) or bumpers.shape != (2,) or perception.shape != (26,):
            raise ValueError("malformed smurv snapshot")
        tick = int(state["tick"])
        events = list(state["events"])
        saved = self.world, self.robot, self.drive, self.bumpers, self.start
        try:
            self._build()
            self.world.set_state(state["world"])
        except Exception:
            self.world, self.robot, self.drive, self.bumpers, self.start = saved
            raise
        self.start = start
        self.drive = drive
        self.bumpers = bumpers
        self.np_random = rng
        self.tick = tick
        self.events = events
        self._last = perception
