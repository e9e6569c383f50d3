"""The AIBO's perception (24-D) and actuation (10-D) spaces, exactly thesis Table 3.3.

Perception, per colour in ``COLOURS`` order: image X, image Y, blob size; then the 4 head and
2 tail motor angles. Image coordinates are normalised to the camera frame: X in [-1, 1] from
left to right edge, Y in [-1, 1] from bottom to top edge; size is the blob's share of the
image area in (0, 1]. A colour that is not in view reads ``ABSENT`` = (-2, -2, 0): outside
the visible coordinate range and with zero size, so no visible blob can be mistaken for it,
and far enough (in the [-1, 1] learner scaling) from every visible reading that an RBF kernel
tells "no ball" from "a ball in the corner".

Actuation: walk forward / sideways / turn velocities, the same 6 motor targets as perceived,
and one discrete kick/block dimension read with thresholds ``KICK_THRESHOLD`` and
``BLOCK_THRESHOLD``: > 0.5 kicks, < -0.5 blocks, anything between does nothing.
"""

from __future__ import annotations

import math

from backend.sim.spaces import Dim, Kind, Space

COLOURS: tuple[str, ...] = ("black", "orange", "green", "yellow", "blue", "white")
ABSENT_XY = -2.0
ABSENT: tuple[float, float, float] = (ABSENT_XY, ABSENT_XY, 0.0)


def _deg(a: float) -> float:
    return math.radians(a)


# Joint ranges follow the ERS-7 (degrees → radians). Order is the perception/actuation order.
HEAD_MOTORS: tuple[Dim, ...] = (
    Dim("neck_tilt", _deg(-75), _deg(0), unit="rad", doc="lower neck tilt; negative looks down"),
    Dim("head_pan", _deg(-90), _deg(90), unit="rad", doc="head pan; positive looks left"),
    Dim("head_tilt", _deg(-15), _deg(45), unit="rad", doc="upper (nod) tilt; positive looks up"),
    Dim("mouth", _deg(-55), _deg(0), unit="rad", doc="chin / mouth; negative opens"),
)
TAIL_MOTORS: tuple[Dim, ...] = (
    Dim("tail_tilt", _deg(0), _deg(60), unit="rad", doc="tail tilt; positive raises"),
    Dim("tail_pan", _deg(-60), _deg(60), unit="rad", doc="tail pan; positive wags left"),
)
MOTORS: tuple[Dim, ...] = HEAD_MOTORS + TAIL_MOTORS

WALK_MAX_FORWARD = 0.30  # m/s, a brisk AIBO trot
WALK_MAX_SIDEWAYS = 0.20  # m/s
WALK_MAX_TURN = 1.5  # rad/s

KICK_THRESHOLD = 0.5
BLOCK_THRESHOLD = -0.5


def _blob_dims(colour: str) -> tuple[Dim, Dim, Dim]:
    return (
        Dim(f"{colour}_x", ABSENT_XY, 1.0, unit="image", doc=f"{colour} blob X; -2 = not seen"),
        Dim(f"{colour}_y", ABSENT_XY, 1.0, unit="image", doc=f"{colour} blob Y; -2 = not seen"),
        Dim(f"{colour}_size", 0.0, 1.0, unit="image area", doc=f"{colour} blob size; 0 = not seen"),
    )


AIBO_PERCEPTION = Space([d for c in COLOURS for d in _blob_dims(c)] + list(MOTORS))

AIBO_ACTUATION = Space(
    [
        Dim("walk_forward", -WALK_MAX_FORWARD, WALK_MAX_FORWARD, unit="m/s", doc="forward +"),
        Dim("walk_sideways", -WALK_MAX_SIDEWAYS, WALK_MAX_SIDEWAYS, unit="m/s", doc="left +"),
        Dim("walk_turn", -WALK_MAX_TURN, WALK_MAX_TURN, unit="rad/s", doc="counter-clockwise +"),
        *(
            Dim(d.name + "_target", d.low, d.high, unit=d.unit, doc="target: " + d.doc)
            for d in MOTORS
        ),
        Dim(
            "kick",
            -1.0,
            1.0,
            kind=Kind.DISCRETE,
            doc="> 0.5 kick, < -0.5 block, otherwise nothing",
        ),
    ]
)

assert len(AIBO_PERCEPTION) == 24 and len(AIBO_ACTUATION) == 10


def blob_slice(colour: str) -> slice:
    """Indices of (x, y, size) of ``colour`` in the perception vector."""
    i = 3 * COLOURS.index(colour)
    return slice(i, i + 3)


MOTOR_OFFSET = 3 * len(COLOURS)  # perception index of the first motor angle (18)
MOTOR_TARGET_OFFSET = 3  # actuation index of the first motor target
KICK_INDEX = 9
