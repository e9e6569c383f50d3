"""The AIBO soccer platform: a top-down pymunk AIBO with a head camera (thesis §3.4.1).

Perception (24-D) and actuation (10-D) are exactly :mod:`backend.sim.aibo_spaces`. The robot
walks with speed and acceleration limits (a legged gait's feel), tracks its 6 motor targets
with a rate-limited position controller, and plays two pre-recorded, time-extended motions:

* **kick** (actuation ``kick`` > 0.5): the robot stands still for ``KICK_TICKS``; at tick
  ``KICK_STRIKE_TICK`` a ball whose centre lies in the *kick zone* (the chin zone, reaching
  ``KICK_X[1]`` forward) is shot along the robot's heading at ``KICK_SPEED``; a ball
  anywhere else is not touched.
* **block** (``kick`` < -0.5): for ``BLOCK_TICKS`` the robot stands and spreads its front
  legs, a ``BLOCK_WIDTH`` wide bar across its chest (a goalie's save).

A **trap** is not a motion but a pose: with the ball in the chin zone and the neck lowered to
``TRAP_NECK_MAX`` or below, a mouth opened to ``TRAP_MOUTH_OPEN`` and then closed to
``TRAP_MOUTH_MIN`` or above scoops the ball: the chin holds it against the chest (a
force-limited pin) while the robot turns or walks slowly (chassis speed ≤
``TRAP_MAX_SPEED``). A ball in the chin zone under a lowered head
also stops a closing mouth at ``MOUTH_BALL_STOP``, so the mouth angle tells the robot that
the ball is locked (thesis Table 5.2, TR).

The camera sits on the head: at the end of a ``HEAD_LENGTH`` neck pivoting at
``NECK_PIVOT`` (body frame) and looks along heading + head pan with pitch neck tilt + head
tilt. Looking straight ahead it cannot see the ground closer than ~0.6 m; looking down it
sees the ball under the chin. All randomness comes from ``self.np_random``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np
import pymunk

from backend.sim import field as fld
from backend.sim.aibo_spaces import (
    ABSENT,
    AIBO_ACTUATION,
    AIBO_PERCEPTION,
    BLOCK_THRESHOLD,
    COLOURS,
    KICK_INDEX,
    KICK_THRESHOLD,
    MOTOR_TARGET_OFFSET,
    MOTORS,
    WALK_MAX_FORWARD,
    WALK_MAX_SIDEWAYS,
    WALK_MAX_TURN,
)
from backend.sim.camera import (
    POINTS_PER_OBJECT,
    Camera,
    CameraModel,
    ball_points,
    box_points,
    cylinder_points,
    oriented_box_points,
)
from backend.sim.platform import Platform
from backend.sim.rng_state import dump_rng, load_rng
from backend.sim.spaces import all_finite
from backend.sim.world import BallHold, Collision, DrivenBody, World

_cp = pymunk.cp  # Chipmunk's C functions, as in backend.sim.world

# -- body -------------------------------------------------------------------------------
BODY_LENGTH = 0.30
BODY_WIDTH = 0.18
BODY_HEIGHT = 0.25  # for occluding the other robot's view
BODY_MASS = 2.0
GRIP_FORCE = 12.0  # N, max_force of the drive pivot (feet on carpet)
GRIP_TORQUE = 1.0  # N·m, max_force of the drive gear

# -- gait ----------------------------------------------------------------------------------
WALK_MAX = np.array([WALK_MAX_FORWARD, WALK_MAX_SIDEWAYS, WALK_MAX_TURN])
WALK_ACCEL = np.array([1.0, 0.8, 6.0])  # m/s², m/s², rad/s²

# -- head and camera ---------------------------------------------------------------------
NECK_PIVOT = (0.10, 0.0, 0.20)  # body frame, m
HEAD_LENGTH = 0.08  # m, neck pivot → camera
MOTOR_RATE = np.array([4.0, 4.0, 4.0, 6.0, 4.0, 4.0])  # rad/s per motor, MOTORS order
MOTOR_LOW = np.array([d.low for d in MOTORS])
MOTOR_HIGH = np.array([d.high for d in MOTORS])
MOTOR_REST = np.array([-0.3, 0.0, 0.0, 0.0, 0.3, 0.0])  # pose at reset

# -- chin zone, trap -------------------------------------------------------------------------
CHIN_X = (BODY_LENGTH / 2, BODY_LENGTH / 2 + 2 * fld.BALL_RADIUS + 0.04)  # ball centre, body x
CHIN_HALF_Y = 0.07
CHIN_ANCHOR = (BODY_LENGTH / 2 + fld.BALL_RADIUS + 0.005, 0.0)
# The kick lunges a little: it reaches a ball slightly farther out than the chin zone.
KICK_X = (BODY_LENGTH / 2, BODY_LENGTH / 2 + 2 * fld.BALL_RADIUS + 0.10)
KICK_HALF_Y = 0.09
TRAP_NECK_MAX = math.radians(-45)
TRAP_MOUTH_MIN = math.radians(-25)
TRAP_MOUTH_OPEN = math.radians(-35)  # the chin must have been this open over the ball
MOUTH_BALL_STOP = math.radians(-18)
TRAP_MAX_SPEED = 0.15  # m/s
TRAP_FORCE = 2.0  # N

# -- motions ----------------------------------------------------------------------------------
KICK_TICKS = 15
KICK_STRIKE_TICK = 6
KICK_SPEED = 2.5  # m/s
BLOCK_TICKS = 30
BLOCK_ACTIVE = (2, 27)  # ticks of the block motion during which the bar is out
BLOCK_WIDTH = 0.60
BLOCK_DEPTH = 0.06
MOTION_TICKS: dict[str, int] = {"kick": KICK_TICKS, "block": BLOCK_TICKS}
"""Length of each pre-recorded motion, the starting tick included."""


def motion_for(command: float) -> str | None:
    """The pre-recorded motion a kick/block command starts (``"kick"``, ``"block"``) or
    ``None``. The robot and every account of which ticks a motion swallowed (the study's
    training sets) go through this one function, so they cannot drift apart."""
    if command > KICK_THRESHOLD:
        return "kick"
    if command < BLOCK_THRESHOLD:
        return "block"
    return None


STUCK_TICKS = 90  # a slow ball this long in a corner is put back toward the centre
STUCK_CORNER = 0.40
STUCK_SPEED = 0.02
UNSTICK_DISTANCE = 0.5

_N_OBJ = len(COLOURS)
_BALL = COLOURS.index("orange")


@dataclass(frozen=True, slots=True)
class AiboConfig:
    """Noise and game options of :class:`AiboSoccer` (all noise off by default).

    Attributes
    ----------
    perception_noise : std of Gaussian noise on visible blob X and Y (image units) and of
        log-normal noise on blob size.
    miss_rate : probability that a visible blob is reported absent in a tick.
    motor_noise : std (rad) of noise on the perceived motor angles.
    placement_noise : std (m) added to the robot's and ball's start positions.
    heading_noise : std (rad) added to start headings.
    walk_noise : relative std of the executed walk velocities.
    kick_noise : std (rad) of the kick direction.
    respawn_after_goal : seconds after a goal at which the ball is put back at its start
        position (``None``: it stays in the goal).
    unstick_ball : put a ball resting in a corner for ``STUCK_TICKS`` back toward the centre.
    camera : the head camera's optics.
    """

    perception_noise: float = 0.0
    miss_rate: float = 0.0
    motor_noise: float = 0.0
    placement_noise: float = 0.0
    heading_noise: float = 0.0
    walk_noise: float = 0.0
    kick_noise: float = 0.0
    respawn_after_goal: float | None = None
    unstick_ball: bool = True
    camera: CameraModel = field(default_factory=CameraModel)

    def __post_init__(self) -> None:
        for name in (
            "perception_noise",
            "miss_rate",
            "motor_noise",
            "placement_noise",
            "heading_noise",
            "walk_noise",
            "kick_noise",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a finite number >= 0")
        if self.miss_rate > 1:
            raise ValueError("miss_rate must be <= 1")


def _static_points() -> np.ndarray:
    """Points of the static coloured objects, ``COLOURS`` order; the ball row is a stub."""
    pts = np.zeros((_N_OBJ, POINTS_PER_OBJECT, 3))
    for i, c in enumerate(COLOURS):
        if c in fld.BEACONS:
            bx, by = fld.BEACONS[c]
            pts[i] = cylinder_points(bx, by, fld.BEACON_RADIUS, fld.BEACON_HEIGHT)
        elif c == "yellow":
            pts[i] = box_points(
                fld.GOAL_LINE_X,
                -fld.GOAL_HALF_WIDTH,
                fld.GOAL_LINE_X + fld.GOAL_DEPTH,
                fld.GOAL_HALF_WIDTH,
                fld.GOAL_HEIGHT,
            )
    return pts


_FILL = np.array([math.pi / 4 if c == "orange" else 1.0 for c in COLOURS])
# The ball's 8 camera points relative to its ground contact (as ``ball_points``), 3 × 8.
_BALL_TEMPLATE = np.ascontiguousarray(ball_points(0.0, 0.0, fld.BALL_RADIUS).T)
# Per-tick limits as plain floats: the gait and motor updates run on 3 and 6 Python floats,
# which is several times cheaper than numpy on arrays this small (and gives the same IEEE
# results: each element goes through the same operations).
_WALK_ACCEL = WALK_ACCEL.tolist()
_MOTOR_RATE = MOTOR_RATE.tolist()
_MOTOR_LOW = MOTOR_LOW.tolist()
_MOTOR_HIGH = MOTOR_HIGH.tolist()
_ACT_LOW = AIBO_ACTUATION.low.tolist()
_ACT_HIGH = AIBO_ACTUATION.high.tolist()
_N_ACT = len(AIBO_ACTUATION)
_N_MOTORS = len(MOTORS)
_ABSENT = list(ABSENT)


class AiboBody:
    """One AIBO in a :class:`World`: gait, motors, motions and its head camera."""

    def __init__(self, world: World, n_occluders: int, camera: CameraModel) -> None:
        self.world = world
        h = BLOCK_DEPTH / 2
        x0 = BODY_LENGTH / 2 - BLOCK_DEPTH

        def block_shape(b: pymunk.Body) -> pymunk.Shape:
            s = pymunk.Poly(
                b,
                [
                    (x0 - h, -BLOCK_WIDTH / 2),
                    (x0 + h, -BLOCK_WIDTH / 2),
                    (x0 + h, BLOCK_WIDTH / 2),
                    (x0 - h, BLOCK_WIDTH / 2),
                ],
            )
            s.collision_type = Collision.BLOCK
            return s

        self.body: DrivenBody = world.add_robot(
            lambda b: [pymunk.Poly.create_box(b, (BODY_LENGTH, BODY_WIDTH))],
            BODY_MASS,
            pymunk.moment_for_box(BODY_MASS, (BODY_LENGTH, BODY_WIDTH)),
            GRIP_FORCE,
            GRIP_TORQUE,
            optional={"block": block_shape},
        )
        pts = np.concatenate([_static_points(), np.zeros((n_occluders, POINTS_PER_OBJECT, 3))])
        pts[_N_OBJ:, :, 2] = -10.0  # parked below ground until placed
        fill = np.concatenate([_FILL, np.ones(n_occluders)])
        self.camera = Camera(pts, fill, camera)
        # Gait velocities, motor angles and targets, and the pending action: plain floats.
        self.walk: list[float] = [0.0, 0.0, 0.0]
        self.motors: list[float] = MOTOR_REST.tolist()
        self.targets: list[float] = MOTOR_REST.tolist()
        self.motion: str | None = None
        self.motion_tick = 0
        self.action: list[float] = [0.0] * _N_ACT
        # Set while the ball is in the chin zone under a lowered head with the mouth open:
        # closing the mouth then traps it (a scoop, not an accident of a shut mouth).
        self.scoop_ready = False

    # -- geometry -----------------------------------------------------------------------
    def ball_local(self) -> tuple[float, float]:
        b = _cp.cpBodyGetPosition(self.world.ball._body)
        return self.body.to_local(b.x, b.y)

    def ball_in_chin_zone(self) -> bool:
        lx, ly = self.ball_local()
        return CHIN_X[0] <= lx <= CHIN_X[1] and abs(ly) <= CHIN_HALF_Y

    def ball_in_kick_zone(self) -> bool:
        lx, ly = self.ball_local()
        return KICK_X[0] <= lx <= KICK_X[1] and abs(ly) <= KICK_HALF_Y

    def head_down(self) -> bool:
        return self.motors[0] <= TRAP_NECK_MAX

    def camera_pose(self) -> tuple[tuple[float, float, float], float, float]:
        """Camera position (world, m), yaw and pitch (rad)."""
        x, y, a = self.body.pose
        neck, pan, tilt = self.motors[0], self.motors[1], self.motors[2]
        c, s = math.cos(a), math.sin(a)
        px = x + c * NECK_PIVOT[0] - s * NECK_PIVOT[1]
        py = y + s * NECK_PIVOT[0] + c * NECK_PIVOT[1]
        yaw = a + pan
        cn = math.cos(neck)
        cam = (
            px + HEAD_LENGTH * cn * math.cos(yaw),
            py + HEAD_LENGTH * cn * math.sin(yaw),
            NECK_PIVOT[2] + HEAD_LENGTH * math.sin(neck),
        )
        return cam, yaw, neck + tilt

    # -- per-tick control ---------------------------------------------------------------
    def control(
        self, dt: float, rng: np.random.Generator, cfg: AiboConfig, events: list[str]
    ) -> None:
        """Turn the pending action into walk command, motor motion and motion effects."""
        a = self.action
        if self.motion is None:
            motion = motion_for(a[KICK_INDEX])
            if motion is not None:
                self._start(motion, events)
        if self.motion is None:
            walk_target = a[:3]
            self.targets = a[MOTOR_TARGET_OFFSET : MOTOR_TARGET_OFFSET + _N_MOTORS]
        else:
            walk_target = [0.0, 0.0, 0.0]  # pre-recorded motions stand still; targets frozen
        # The clips below are ``clip_float`` written out (finite values; a call per value
        # would cost more than the comparisons).
        walk = self.walk
        for i in range(3):
            step = _WALK_ACCEL[i] * dt
            d = walk_target[i] - walk[i]
            walk[i] += (d if d < step else step) if d > -step else -step
        if cfg.walk_noise > 0:
            z = rng.standard_normal(3).tolist()
            wn = cfg.walk_noise
            self.body.command = (
                walk[0] * (1.0 + wn * z[0]),
                walk[1] * (1.0 + wn * z[1]),
                walk[2] * (1.0 + wn * z[2]),
            )
        else:
            self.body.command = (walk[0], walk[1], walk[2])

        m, targets = self.motors, self.targets
        for i in range(_N_MOTORS):
            rate = _MOTOR_RATE[i] * dt
            d = targets[i] - m[i]
            v = m[i] + ((d if d < rate else rate) if d > -rate else -rate)
            lo, hi = _MOTOR_LOW[i], _MOTOR_HIGH[i]
            m[i] = (v if v < hi else hi) if v > lo else lo
        in_zone = self.ball_in_chin_zone()
        over_ball = in_zone and self.head_down()
        if over_ball and self.motors[3] > MOUTH_BALL_STOP:
            self.motors[3] = MOUTH_BALL_STOP  # the ball is in the way of the closing chin
        if not over_ball:
            self.scoop_ready = False
        elif self.motors[3] <= TRAP_MOUTH_OPEN:
            self.scoop_ready = True

        if self.motion is not None:
            t = self.motion_tick
            if self.motion == "kick" and t == KICK_STRIKE_TICK:
                self._strike(self.ball_in_kick_zone(), rng, cfg, events)
            elif self.motion == "block":
                if t == BLOCK_ACTIVE[0]:
                    self.body.active.add("block")
                elif t == BLOCK_ACTIVE[1]:
                    self.body.active.discard("block")
            self.motion_tick += 1
            if self.motion_tick >= MOTION_TICKS[self.motion]:
                self.motion = None
                self.motion_tick = 0

    def _start(self, motion: str, events: list[str]) -> None:
        self.motion = motion
        self.walk = [0.0, 0.0, 0.0]  # the motion takes the legs over from the gait at once
        self.motion_tick = 0
        events.append(motion)

    def _strike(
        self, in_zone: bool, rng: np.random.Generator, cfg: AiboConfig, events: list[str]
    ) -> None:
        if not in_zone:
            return
        w = self.world
        if w.hold is not None and w.hold.robot is self.body:
            w.hold = None
            events.append("release")
        a = self.body.chassis.angle
        if cfg.kick_noise > 0:
            a += cfg.kick_noise * rng.standard_normal()
        w.ball.velocity = (KICK_SPEED * math.cos(a), KICK_SPEED * math.sin(a))
        events.append("kick_hit")

    def trapping(self) -> bool:
        """The trap pose with the ball in the chin zone and the body slow enough: the mouth
        closed over the ball after being open over it (or already holding it)."""
        hold = self.world.hold
        holding = hold is not None and hold.robot is self.body
        # A kick keeps a trapped ball pinned through its wind-up; the strike releases it.
        if self.motion is not None and not (self.motion == "kick" and holding):
            return False
        if not self.ball_in_chin_zone() or not self.head_down():
            return False
        if self.motors[3] < TRAP_MOUTH_MIN:
            return False
        if not self.scoop_ready and not holding:
            return False
        v = self.body.chassis.velocity
        return math.hypot(v.x, v.y) <= TRAP_MAX_SPEED

    # -- perception -----------------------------------------------------------------------
    def perceive(
        self, occluders: list[DrivenBody], rng: np.random.Generator, cfg: AiboConfig
    ) -> np.ndarray:
        cam = self.camera
        b = _cp.cpBodyGetPosition(self.world.ball._body)
        cam.place(_BALL, b.x, b.y, _BALL_TEMPLATE)
        for k, r in enumerate(occluders):
            x, y, a = r.pose
            oriented_box_points(
                x, y, a, BODY_LENGTH, BODY_WIDTH, BODY_HEIGHT, cam.points[_N_OBJ + k]
            )
        pos, yaw, pitch = self.camera_pose()
        cx, cy, size, seen = cam.blob_lists(pos, yaw, pitch)
        # The noise draws are those of the array version (same calls, shapes and order), so
        # a seed gives the same run; the Gaussian draws of blob X and Y (6 × 2), blob size
        # (6) and motors (6) are consecutive, and one call drawing them all returns the same
        # numbers.
        if cfg.miss_rate > 0:
            keep = (rng.random(_N_OBJ) >= cfg.miss_rate).tolist()
            seen = [s and k for s, k in zip(seen, keep, strict=False)]
        pn, mn = cfg.perception_noise, cfg.motor_noise
        n_blob = 3 * _N_OBJ if pn > 0 else 0
        if n_blob or mn > 0:
            zs = rng.standard_normal(n_blob + (_N_MOTORS if mn > 0 else 0))
            z = zs.tolist()
        if n_blob:
            # numpy's exp (its own SIMD code may differ from libm's in the last bit).
            g = np.exp(pn * zs[2 * _N_OBJ : n_blob]).tolist()
        # The clips are ``clip_float`` written out (finite values; a call per value would
        # cost more than the comparisons).
        out: list[float] = []
        for i in range(_N_OBJ):
            if not seen[i]:
                out += _ABSENT
            elif n_blob:
                x = cx[i] + pn * z[2 * i]
                y = cy[i] + pn * z[2 * i + 1]
                sz = size[i] * g[i]
                out += (
                    (x if x < 1.0 else 1.0) if x > -1.0 else -1.0,
                    (y if y < 1.0 else 1.0) if y > -1.0 else -1.0,
                    (sz if sz < 1.0 else 1.0) if sz > 1e-6 else 1e-6,
                )
            else:
                out += (cx[i], cy[i], size[i])
        if mn > 0:
            for i, (v, lo, hi) in enumerate(zip(self.motors, _MOTOR_LOW, _MOTOR_HIGH, strict=True)):
                v += mn * z[n_blob + i]
                out.append((v if v < hi else hi) if v > lo else lo)
        else:
            out += self.motors
        return np.array(out)

    # -- state --------------------------------------------------------------------------
    def state(self) -> dict[str, Any]:
        return {
            "walk": list(self.walk),
            "motors": list(self.motors),
            "targets": list(self.targets),
            "motion": self.motion,
            "motion_tick": self.motion_tick,
            "action": list(self.action),
            "scoop_ready": self.scoop_ready,
        }

    def set_state(self, d: dict[str, Any]) -> None:
        walk, motors, targets, action = (
            np.array(d[k], dtype=float).tolist() for k in ("walk", "motors", "targets", "action")
        )
        if (len(walk), len(motors), len(targets), len(action)) != (3, _N_MOTORS, _N_MOTORS, _N_ACT):
            raise ValueError("snapshot body has the wrong walk/motors/targets/action length")
        self.walk, self.motors, self.targets, self.action = walk, motors, targets, action
        self.motion = d["motion"]
        self.motion_tick = int(d["motion_tick"])
        self.scoop_ready = bool(d["scoop_ready"])


class AiboSoccer(Platform):
    """The AIBO on the soccer field (thesis §3.4.1, Table 3.3), at 30 Hz.

    Parameters
    ----------
    config : AiboConfig, optional
        Noise and game options; keyword arguments override its fields.

    Notes
    -----
    ``step(action)`` takes the 10-D actuation in physical units; a wrong shape or NaN/inf
    raises :class:`~backend.sim.spaces.SpaceError` and changes nothing, values out of range
    are clipped. The optional second robot (``Start.other_*``) is driven by the action
    given to :meth:`set_other_action` (held until changed; zeros at reset) and sees the
    world through :meth:`other_perception`.

    Examples
    --------
    >>> p = AiboSoccer()
    >>> s = p.reset(seed=0)
    >>> s.shape
    (24,)
    """

    name = "aibo_soccer"
    version = "1"
    perception_space = AIBO_PERCEPTION
    actuation_space = AIBO_ACTUATION

    def __init__(self, config: AiboConfig | None = None, **overrides: Any) -> None:
        super().__init__()
        cfg = config or AiboConfig()
        self.config = replace(cfg, **overrides) if overrides else cfg
        self.start = fld.Start()
        self.score = 0
        self.events: list[str] = []
        self._build(has_other=False)
        self._last: np.ndarray | None = None
        self.reset()

    # -- construction ---------------------------------------------------------------------
    def _build(self, has_other: bool) -> None:
        self.world = World(dt=self.dt, robot_contacts=False)
        n_occ = 1 if has_other else 0
        self.robot = AiboBody(self.world, n_occ, self.config.camera)
        self.other: AiboBody | None = (
            AiboBody(self.world, 1, self.config.camera) if has_other else None
        )
        self.ball_in_goal = False
        self.goal_tick: int | None = None
        self.stuck_ticks = 0

    @property
    def bodies(self) -> list[AiboBody]:
        return [self.robot] if self.other is None else [self.robot, self.other]

    # -- Platform API -----------------------------------------------------------------------
    def reset(self, seed: int | None = None, start: Any = None) -> np.ndarray:
        """Start a trial.

        Parameters
        ----------
        seed : int, optional
            Seeds ``np_random`` (placement noise, perception noise, ...).
        start : Start | dict | int, optional
            Start configuration; an int indexes ``backend/sim/data/start_locations.json``;
            ``None`` reuses the previous start (initially :class:`~backend.sim.field.Start`
            defaults: robot at (-0.5, 0) facing the goal, ball on the centre spot).
        """
        st = self._resolve_start(start)
        if seed is not None:
            self.np_random = np.random.default_rng(seed)
        self.start = st
        self._build(has_other=st.has_other)
        rng, cfg = self.np_random, self.config

        def noisy(x: float, y: float, margin: float) -> tuple[float, float]:
            if cfg.placement_noise > 0:
                x += cfg.placement_noise * rng.standard_normal()
                y += cfg.placement_noise * rng.standard_normal()
            lim_x, lim_y = fld.HALF_LENGTH - margin, fld.HALF_WIDTH - margin
            return (min(max(x, -lim_x), lim_x), min(max(y, -lim_y), lim_y))

        def heading(h: float) -> float:
            return h + (cfg.heading_noise * rng.standard_normal() if cfg.heading_noise > 0 else 0.0)

        rb = self.robot.body.chassis
        rb.position = noisy(st.robot_x, st.robot_y, BODY_LENGTH / 2)
        rb.angle = heading(st.robot_heading)
        self.world.ball.position = noisy(st.ball_x, st.ball_y, fld.BALL_RADIUS + 0.01)
        self.world.ball.velocity = (st.ball_vx, st.ball_vy)
        if self.other is not None:
            ob = self.other.body.chassis
            ob.position = noisy(st.other_x, st.other_y, BODY_LENGTH / 2)  # type: ignore[arg-type]
            ob.angle = heading(st.other_heading)  # type: ignore[arg-type]
        self.tick = 0
        self.score = 0
        self.events = []
        self._last = self._perceive()
        return self._last.copy()

    def _resolve_start(self, start: Any) -> fld.Start:
        if start is None:
            return self.start
        if isinstance(start, fld.Start):
            return start
        if isinstance(start, dict):
            return fld.Start.from_dict(start)
        if isinstance(start, int | np.integer) and not isinstance(start, bool):
            locs = fld.load_start_locations()
            if not 0 <= int(start) < len(locs):
                raise ValueError(f"start index {start} out of range 0..{len(locs) - 1}")
            return locs[int(start)]
        raise TypeError(f"start must be a Start, dict, int or None, not {type(start).__name__}")

    def set_other_action(self, action: np.ndarray) -> None:
        """Actuation (10-D, physical units) of the second robot from the next tick on."""
        if self.other is None:
            raise RuntimeError("this trial has no second robot (Start.other_* not set)")
        self.other.action = self._action(action)

    def _action(self, action: np.ndarray) -> list[float]:
        """``actuation_space.clip(actuation_space.check(action))`` as a list of floats."""
        a = np.asarray(action, dtype=float)
        v = a.tolist() if a.shape == (_N_ACT,) else None
        if v is None or not all_finite(v):
            self.actuation_space.check(a)  # raises the space's own error
        # ``clip_float`` of each (finite) value, written out: a call per value costs more.
        return [
            (x if x < hi else hi) if x > lo else lo
            for x, lo, hi in zip(v, _ACT_LOW, _ACT_HIGH, strict=True)  # type: ignore[arg-type]
        ]

    def step(self, action: np.ndarray) -> np.ndarray:
        self.robot.action = self._action(action)
        events: list[str] = []
        rng, cfg, w = self.np_random, self.config, self.world
        self.robot.control(self.dt, rng, cfg, events)
        if self.other is not None:
            other_events: list[str] = []
            self.other.control(self.dt, rng, cfg, other_events)
            events.extend("other_" + e for e in other_events)
        self._update_hold(events)
        w.step()
        self.tick += 1
        self._referee(events)
        self.events = events
        self._last = self._perceive()
        return self._last.copy()

    def _update_hold(self, events: list[str]) -> None:
        w = self.world
        holder = None
        for k, body in enumerate(self.bodies):
            if body.trapping():
                holder = (k, body)
                break
        if w.hold is not None and (holder is None or w.hold.robot is not holder[1].body):
            prefix = "" if w.hold.robot is self.robot.body else "other_"
            w.hold = None
            events.append(prefix + "release")
        if holder is not None and w.hold is None:
            w.hold = BallHold(holder[1].body, CHIN_ANCHOR, TRAP_FORCE)
            events.append(("" if holder[0] == 0 else "other_") + "trap")

    def _referee(self, events: list[str]) -> None:
        w, cfg = self.world, self.config
        b = w.ball
        p = _cp.cpBodyGetPosition(b._body)
        x, y = p.x, p.y
        if not self.ball_in_goal and fld.in_goal(x, y):
            self.ball_in_goal = True
            self.goal_tick = self.tick
            self.score += 1
            events.append("goal")
        elif self.ball_in_goal and not fld.in_goal(x, y):
            self.ball_in_goal = False
        if (
            self.ball_in_goal
            and cfg.respawn_after_goal is not None
            and self.goal_tick is not None
            and self.tick - self.goal_tick >= round(cfg.respawn_after_goal / self.dt)
        ):
            w.hold = None
            b.position = (self.start.ball_x, self.start.ball_y)
            b.velocity = (0.0, 0.0)
            self.ball_in_goal = False
            self.goal_tick = None
            events.append("respawn")
            return
        lim_x = (
            fld.HALF_LENGTH + fld.GOAL_DEPTH if abs(y) < fld.GOAL_HALF_WIDTH else fld.HALF_LENGTH
        )
        if abs(x) > lim_x or abs(y) > fld.HALF_WIDTH:
            # Tunnelled through a wall (should not happen at these speeds): put it back.
            b.position = (
                min(max(x, -fld.HALF_LENGTH + 0.1), fld.HALF_LENGTH - 0.1),
                min(max(y, -fld.HALF_WIDTH + 0.1), fld.HALF_WIDTH - 0.1),
            )
            b.velocity = (0.0, 0.0)
            events.append("ball_out")
            return
        corner = abs(x) > fld.HALF_LENGTH - STUCK_CORNER and abs(y) > fld.HALF_WIDTH - STUCK_CORNER
        if corner and b.velocity.length < STUCK_SPEED and w.hold is None:
            self.stuck_ticks += 1
        else:
            self.stuck_ticks = 0
        if cfg.unstick_ball and self.stuck_ticks >= STUCK_TICKS:
            k = UNSTICK_DISTANCE / math.hypot(x, y)
            b.position = (x * (1 - k), y * (1 - k))
            b.velocity = (0.0, 0.0)
            self.stuck_ticks = 0
            events.append("ball_stuck")

    def _perceive(self) -> np.ndarray:
        occ = [self.other.body] if self.other is not None else []
        return self.robot.perceive(occ, self.np_random, self.config)

    def perception(self) -> np.ndarray:
        """The latest perception (as returned by the last reset/step)."""
        assert self._last is not None
        return self._last.copy()

    def other_perception(self) -> np.ndarray:
        """What the second robot's camera sees now (noise-free, no RNG use: calling it does
        not change the run)."""
        if self.other is None:
            raise RuntimeError("this trial has no second robot")
        return self.other.perceive(
            [self.robot.body], self.np_random, AiboConfig(camera=self.config.camera)
        )

    # -- info / state ---------------------------------------------------------------------------
    def info(self) -> dict[str, Any]:
        """Game context of the last tick.

        Returns
        -------
        dict
            ``tick``; ``time`` (s); ``events`` of the last tick (``"goal"``, ``"kick"``,
            ``"kick_hit"``, ``"block"``, ``"trap"``, ``"release"``, ``"ball_stuck"``,
            ``"ball_out"``, ``"respawn"``; the second robot's own prefixed ``"other_"``);
            ``score`` (goals this trial); ``ball_in_goal``; ``ball_held`` (trapped by our
            robot); ``motion`` (``"kick"``, ``"block"`` or ``None``); ``other_role``.
        """
        w = self.world
        return {
            "tick": self.tick,
            "time": self.tick * self.dt,
            "events": list(self.events),
            "score": self.score,
            "ball_in_goal": self.ball_in_goal,
            "ball_held": w.hold is not None and w.hold.robot is self.robot.body,
            "motion": self.robot.motion,
            "other_role": self.start.other_role,
        }

    def true_state(self) -> dict[str, Any]:
        """World truth for the field test and the renderer (never shown to demonstrators).

        ``robot`` / ``other``: x, y, heading, vx, vy, w, camera yaw and pitch, motors,
        motion, blocking, ball_in_chin_zone, ball_in_kick_zone; ``ball``: x, y, vx, vy.
        """

        def robot(r: AiboBody) -> dict[str, Any]:
            x, y, a = r.body.pose
            v = r.body.chassis.velocity
            cam, yaw, pitch = r.camera_pose()
            return {
                "x": x,
                "y": y,
                "heading": a,
                "vx": v.x,
                "vy": v.y,
                "w": r.body.chassis.angular_velocity,
                "camera": list(cam),
                "yaw": yaw,
                "pitch": pitch,
                "motors": list(r.motors),
                "motion": r.motion,
                "blocking": "block" in r.body.active,
                "ball_in_chin_zone": r.ball_in_chin_zone(),
                "ball_in_kick_zone": r.ball_in_kick_zone(),
            }

        b = self.world.ball
        return {
            "tick": self.tick,
            "robot": robot(self.robot),
            "other": None if self.other is None else robot(self.other),
            "other_role": self.start.other_role,
            "ball": {"x": b.position.x, "y": b.position.y, "vx": b.velocity.x, "vy": b.velocity.y},
            "ball_held": self.world.hold is not None,
            "ball_in_goal": self.ball_in_goal,
            "score": self.score,
        }

    def snapshot(self) -> dict[str, Any]:
        return {
            "platform": self.name,
            "version": self.version,
            "tick": self.tick,
            "rng": dump_rng(self.np_random),
            "start": self.start.to_dict(),
            "world": self.world.state(),
            "bodies": [b.state() for b in self.bodies],
            "score": self.score,
            "events": list(self.events),
            "ball_in_goal": self.ball_in_goal,
            "goal_tick": self.goal_tick,
            "stuck_ticks": self.stuck_ticks,
            "perception": None if self._last is None else self._last.tolist(),
            "config": asdict(self.config),  # for reference; restore keeps its own
        }

    def restore(self, state: dict[str, Any]) -> None:
        """Return to a :meth:`snapshot`. A malformed snapshot raises ``ValueError`` (or
        ``KeyError`` / ``TypeError``) and leaves the platform unchanged; the platform keeps
        its own config (the snapshot's ``config`` is informational)."""
        tmp = self._blank()
        tmp._load(state)
        self.__dict__.update(tmp.__dict__)

    def _blank(self) -> AiboSoccer:
        new = AiboSoccer.__new__(AiboSoccer)
        Platform.__init__(new)
        new.config = self.config
        new.start = self.start
        new.score = 0
        new.events = []
        new._last = None
        return new

    def _load(self, state: dict[str, Any]) -> None:
        if state.get("platform") != self.name:
            raise ValueError(f"not a {self.name} snapshot")
        start = fld.Start.from_dict(state["start"])
        bodies = state["bodies"]
        if len(bodies) != (2 if start.has_other else 1):
            raise ValueError("snapshot bodies do not match its start")
        perception = np.array(state["perception"], dtype=float)
        if perception.shape != self.perception_space.shape:
            raise ValueError("snapshot perception has the wrong shape")
        rng = load_rng(state["rng"])
        self.start = start
        self._build(has_other=start.has_other)
        self.world.set_state(state["world"])
        for b, d in zip(self.bodies, bodies, strict=True):
            b.set_state(d)
        self.np_random = rng
        self.tick = int(state["tick"])
        self.score = int(state["score"])
        self.events = list(state["events"])
        self.ball_in_goal = bool(state["ball_in_goal"])
        self.goal_tick = state["goal_tick"]
        self.stuck_ticks = int(state["stuck_ticks"])
        self._last = perception

    def copy(self) -> AiboSoccer:
        """An independent platform in the same state (built from :meth:`snapshot`)."""
        new = self._blank()
        new._load(self.snapshot())
        return new
