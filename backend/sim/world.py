"""The pymunk world: walled field, goal recess, ball, and driven robot bodies.

One :class:`World` owns one ``pymunk.Space`` stepped at the platform tick (1/30 s) in
``SUBSTEPS`` sub-steps. Robots are top-down "legged" bodies in the style of pymunk's
``examples/tank.py``: a kinematic control body carries the commanded velocity and pulls
the dynamic chassis through a ``PivotJoint`` (translation) and a ``GearJoint`` (rotation),
both with ``max_bias = 0`` and a ``max_force`` standing in for the feet's grip, so the body
pushes the ball, is stopped by walls and slides when it collides.

Exact replay. Chipmunk warm-starts contacts and joints from impulses cached in the previous
step, and carries contact position corrections into the next step as a hidden
pseudo-velocity: state that cannot be written into a JSON snapshot. So at the start of every
tick :meth:`World.begin_tick` drops the contact cache (removes and re-adds the dynamic shapes
in a fixed order), and the last substep of a tick runs without contact position correction
and with the joints' force limits at zero (which clamps their accumulated impulses to zero):
the state at a tick boundary is then exactly the bodies' positions and velocities, and a
world rebuilt from a snapshot steps identically.

Speed. The per-tick work outside Chipmunk's own step (dropping the contact cache, passing the
commands, toggling the solver limits) is a few dozen calls, so :meth:`World.step` makes them
through ``pymunk.cp`` (pymunk's cffi binding of Chipmunk) on the pointers of the pymunk
objects: the same C calls pymunk's property setters and ``Space.add``/``remove`` make, without
their Python bookkeeping (which does not change from tick to tick while the set of shapes does
not). The callbacks registered here never add or remove objects, so stepping Chipmunk
directly is safe.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import pymunk

from backend.sim import field as fld

_cp = pymunk.cp  # Chipmunk's C functions (see "Speed" above)

SUBSTEPS = 3
ITERATIONS = 10
COLLISION_SLOP = 0.001  # m


class Collision:
    """The ``collision_type`` table (pymunk 7 ``space.on_collision``)."""

    WALL = 1
    BALL = 2
    ROBOT = 3
    BLOCK = 4  # a goalie's arms while blocking


# Rolling resistance of the ball on carpet: exponential decay plus a constant deceleration,
# applied once per tick (a per-substep pymunk velocity_func would cost a Python call each).
BALL_DAMPING = 0.40  # 1/s
BALL_DECEL = 0.15  # m/s²
BALL_ELASTICITY = 0.6
WALL_ELASTICITY = 0.7
NET_ELASTICITY = 0.05
ROBOT_ELASTICITY = 0.2


@dataclass
class DrivenBody:
    """A robot chassis pulled by a kinematic control body (``examples/tank.py``).

    ``shapes`` are always present; ``optional_shapes`` are present only while named in
    ``active`` (e.g. the goalie's widened block). The commanded velocity is in the body
    frame: forward (+x), left (+y), turn (counter-clockwise).
    """

    chassis: pymunk.Body
    control: pymunk.Body
    shapes: list[pymunk.Shape]
    optional_shapes: dict[str, pymunk.Shape] = field(default_factory=dict)
    active: set[str] = field(default_factory=set)
    max_force: float = 10.0
    max_torque: float = 1.0
    command: tuple[float, float, float] = (0.0, 0.0, 0.0)
    joints: list[pymunk.Constraint] = field(default_factory=list)

    def current_shapes(self) -> list[pymunk.Shape]:
        return self.shapes + [
            s for k, s in sorted(self.optional_shapes.items()) if k in self.active
        ]

    def make_joints(self) -> list[pymunk.Constraint]:
        pivot = pymunk.PivotJoint(self.control, self.chassis, (0, 0), (0, 0))
        pivot.max_bias = 0
        pivot.max_force = self.max_force
        gear = pymunk.GearJoint(self.control, self.chassis, 0.0, 1.0)
        gear.max_bias = 0
        gear.max_force = self.max_torque
        return [pivot, gear]

    def apply_command(self) -> None:
        fwd, side, turn = self.command
        chassis, control = self.chassis._body, self.control._body
        a = _cp.cpBodyGetAngle(chassis)
        c, s = math.cos(a), math.sin(a)
        _cp.cpBodySetPosition(control, _cp.cpBodyGetPosition(chassis))
        _cp.cpBodySetAngle(control, a)
        _cp.cpBodySetVelocity(control, (c * fwd - s * side, s * fwd + c * side))
        _cp.cpBodySetAngularVelocity(control, turn)

    @property
    def pose(self) -> tuple[float, float, float]:
        b = self.chassis._body
        p = _cp.cpBodyGetPosition(b)
        return (p.x, p.y, _cp.cpBodyGetAngle(b))

    def to_local(self, x: float, y: float) -> tuple[float, float]:
        b = self.chassis._body
        p = _cp.cpBodyGetPosition(b)
        a = _cp.cpBodyGetAngle(b)
        dx, dy = x - p.x, y - p.y
        c, s = math.cos(a), math.sin(a)
        return (c * dx + s * dy, -s * dx + c * dy)

    def state(self) -> dict[str, Any]:
        b = self.chassis
        return {
            "x": b.position.x,
            "y": b.position.y,
            "angle": b.angle,
            "vx": b.velocity.x,
            "vy": b.velocity.y,
            "w": b.angular_velocity,
            "command": list(self.command),
            "active": sorted(self.active),
        }

    def set_state(self, d: dict[str, Any]) -> None:
        b = self.chassis
        b.position = (d["x"], d["y"])
        b.angle = d["angle"]
        b.velocity = (d["vx"], d["vy"])
        b.angular_velocity = d["w"]
        self.command = tuple(d["command"])  # type: ignore[assignment]
        self.active = set(d["active"])


@dataclass
class BallHold:
    """A trap: the ball pinned to a point of a chassis (body frame) with a limited force."""

    robot: DrivenBody
    anchor: tuple[float, float]
    max_force: float


class World:
    """The pymunk space with static walls, one ball and any number of driven robots.

    Parameters
    ----------
    substeps : int
        pymunk steps per tick.
    dt : float
        Tick length in seconds.
    robot_contacts : bool
        Record robot contacts in ``contacts`` and ``touches`` (a Python callback on every new
        robot contact; a platform without bumpers leaves it off). Physics is the same.
    """

    def __init__(
        self, substeps: int = SUBSTEPS, dt: float = 1.0 / 30.0, *, robot_contacts: bool = True
    ) -> None:
        self.dt = dt
        self.substeps = substeps
        self.space = pymunk.Space()
        self.space.iterations = ITERATIONS
        # pymunk's default slop (0.1) assumes pixels; in metres it would let the ball sink
        # 10 cm into a wall or a blocking goalie.
        self.space.collision_slop = COLLISION_SLOP
        self._bias = self.space.collision_bias
        self.robots: list[DrivenBody] = []
        self.hold: BallHold | None = None
        # Robot contacts seen this tick: (robot index, other robot index or -collision type),
        # and the contact points in each robot's body frame (for bumpers).
        self.contacts: set[tuple[int, int]] = set()
        self.touches: dict[int, list[tuple[float, float]]] = {}
        # Joints with their max_force, zeroed for the last substep (see step()).
        self._joints: list[tuple[pymunk.Constraint, float]] = []
        self._hold_joint: pymunk.Constraint | None = None
        self._hold_key: tuple[int, tuple[float, float], float] | None = None
        self._dynamic: list[pymunk.Shape] = []
        self._dynamic_key: tuple[frozenset[str], ...] | None = None
        self._add_walls()
        self.ball = pymunk.Body(
            fld.BALL_MASS, pymunk.moment_for_circle(fld.BALL_MASS, 0, fld.BALL_RADIUS)
        )
        self.ball_shape = pymunk.Circle(self.ball, fld.BALL_RADIUS)
        self.ball_shape.elasticity = BALL_ELASTICITY
        self.ball_shape.friction = 0.3
        self.ball_shape.collision_type = Collision.BALL
        self.space.add(self.ball)
        self.space.on_collision(Collision.BALL, Collision.WALL, begin=self._on_ball_wall)
        if robot_contacts:
            self.space.on_collision(Collision.ROBOT, None, begin=self._on_robot_contact)
        self.ball_wall_contact = False

    # -- construction -------------------------------------------------------------------
    def _add_walls(self) -> None:
        static = self.space.static_body
        for k, (a, b) in enumerate(fld.wall_segments()):
            seg = pymunk.Segment(static, a, b, fld.WALL_RADIUS)
            # The goal recess is a net: it swallows the ball instead of bouncing it out.
            seg.elasticity = NET_ELASTICITY if k in fld.GOAL_SEGMENTS else WALL_ELASTICITY
            seg.friction = 0.5
            seg.collision_type = Collision.WALL
            self.space.add(seg)

    def add_robot(
        self,
        shapes_fn: Any,
        mass: float,
        moment: float,
        max_force: float,
        max_torque: float,
        optional: dict[str, Any] | None = None,
    ) -> DrivenBody:
        """Add a driven body; ``shapes_fn(body)`` returns its permanent shapes and each value
        of ``optional`` maps a body to one optional shape."""
        chassis = pymunk.Body(mass, moment)
        control = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        shapes = list(shapes_fn(chassis))
        opt = {k: fn(chassis) for k, fn in (optional or {}).items()}
        for s in [*shapes, *opt.values()]:
            s.elasticity = ROBOT_ELASTICITY
            s.friction = 0.6
            if s.collision_type == 0:
                s.collision_type = Collision.ROBOT
            s.robot_index = len(self.robots)  # type: ignore[attr-defined]
        self.space.add(chassis, control)
        robot = DrivenBody(
            chassis, control, shapes, opt, max_force=max_force, max_torque=max_torque
        )
        robot.joints = robot.make_joints()
        self.space.add(*robot.joints)
        self._joints.extend((j, j.max_force) for j in robot.joints)
        self.robots.append(robot)
        return robot

    # -- collisions ---------------------------------------------------------------------
    def _on_ball_wall(self, arbiter: pymunk.Arbiter, space: pymunk.Space, data: Any) -> None:
        self.ball_wall_contact = True

    def _on_robot_contact(self, arbiter: pymunk.Arbiter, space: pymunk.Space, data: Any) -> None:
        a, b = arbiter.shapes
        ia = getattr(a, "robot_index", -1)
        ct = b.collision_type
        other = getattr(b, "robot_index", -1) if ct in (Collision.ROBOT, Collision.BLOCK) else -ct
        self.contacts.add((ia, other))
        pts = arbiter.contact_point_set.points
        if pts:
            local = a.body.world_to_local(pts[0].point_a)
            self.touches.setdefault(ia, []).append((local.x, local.y))

    # -- stepping -----------------------------------------------------------------------
    def begin_tick(self) -> None:
        """Drop pymunk's cached contact impulses (see module docstring), pass the robots'
        commands to their control bodies and (un)pin a trapped ball."""
        space = self.space
        key = tuple(frozenset(r.active) for r in self.robots)
        if key == self._dynamic_key:
            # The same shapes as last tick: remove and re-add them in Chipmunk only (pymunk's
            # own lists would end up as they are).
            sp = space._space
            ptrs = [s._shape for s in self._dynamic]
            for p in ptrs:
                _cp.cpSpaceRemoveShape(sp, p)
            for p in ptrs:
                _cp.cpSpaceAddShape(sp, p)
            for r in self.robots:
                r.apply_command()
        else:
            if self._dynamic:
                space.remove(*self._dynamic)
            shapes: list[pymunk.Shape] = [self.ball_shape]
            for r in self.robots:
                shapes.extend(r.current_shapes())
                r.apply_command()
            space.add(*shapes)
            self._dynamic = shapes
            self._dynamic_key = key
        h = self.hold
        key_h = None if h is None else (self.robots.index(h.robot), h.anchor, h.max_force)
        if key_h != self._hold_key:
            if self._hold_joint is not None:
                space.remove(self._hold_joint)
                self._hold_joint = None
            if h is not None:
                j = pymunk.PivotJoint(h.robot.chassis, self.ball, h.anchor, (0, 0))
                j.max_force = h.max_force
                j.max_bias = 2.0
                space.add(j)
                self._hold_joint = j
            self._hold_key = key_h

    def step(self) -> None:
        """Advance one tick: ball rolling resistance, then ``substeps`` pymunk steps."""
        self.contacts.clear()
        self.touches.clear()
        self.ball_wall_contact = False
        self.begin_tick()
        ball = self.ball._body
        if self.hold is None:
            v = _cp.cpBodyGetVelocity(ball)
            vx, vy = v.x, v.y
            speed = math.hypot(vx, vy)
            if speed > 0.0:
                new = max(0.0, speed * math.exp(-BALL_DAMPING * self.dt) - BALL_DECEL * self.dt)
                k = new / speed
                _cp.cpBodySetVelocity(ball, (vx * k, vy * k))
        _cp.cpBodySetAngularVelocity(ball, 0.0)
        h = self.dt / self.substeps
        space = self.space
        joints = self._joints
        if self._hold_joint is not None:
            joints = [*joints, (self._hold_joint, self.hold.max_force)]  # type: ignore[union-attr]
        sp = space._space
        if space._bodies_to_check:
            space.step(0.0)  # pymunk's checks of newly added bodies (a zero step moves nothing)
        last = self.substeps - 1
        for k in range(self.substeps):
            if k == last:
                # Hidden solver state must be zero at the tick boundary (module docstring):
                # contacts carry position corrections into the next step as a pseudo-velocity
                # unless the bias is off, and joints warm-start from their accumulated
                # impulse, which a zero force limit clamps to zero.
                _cp.cpSpaceSetCollisionBias(sp, 1.0)
                for j, _ in joints:
                    _cp.cpConstraintSetMaxForce(j._constraint, 0.0)
            _cp.cpSpaceStep(sp, h)
        _cp.cpSpaceSetCollisionBias(sp, self._bias)
        for j, f in joints:
            _cp.cpConstraintSetMaxForce(j._constraint, f)

    # -- state --------------------------------------------------------------------------
    def state(self) -> dict[str, Any]:
        b = self.ball
        return {
            "ball": [b.position.x, b.position.y, b.velocity.x, b.velocity.y],
            "robots": [r.state() for r in self.robots],
            "hold": None
            if self.hold is None
            else {
                "robot": self.robots.index(self.hold.robot),
                "anchor": list(self.hold.anchor),
                "max_force": self.hold.max_force,
            },
        }

    def set_state(self, d: dict[str, Any]) -> None:
        x, y, vx, vy = d["ball"]
        self.ball.position = (x, y)
        self.ball.velocity = (vx, vy)
        self.ball.angle = 0.0
        self.ball.angular_velocity = 0.0
        if len(d["robots"]) != len(self.robots):
            raise ValueError("snapshot has a different number of robots")
        for r, rd in zip(self.robots, d["robots"], strict=True):
            r.set_state(rd)
        h = d["hold"]
        self.hold = (
            None
            if h is None
            else BallHold(self.robots[h["robot"]], tuple(h["anchor"]), h["max_force"])  # type: ignore[arg-type]
        )
