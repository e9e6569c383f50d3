"""The virtual 1-D platform of thesis §3.4.1 ("Virtual"): one number in, one number out.

Semantics. The platform *presents* a value x ∈ [-1, 1] as its perception; the actuation is
the demonstrator's (or learner's) *answer* y ∈ [-1, 1] to it. Nothing physical happens: the
answer is recorded (``info()["answer"]`` and ``info()["answered_x"]``) and the next tick
presents the next x. The x values come from a seeded sequence, so a teacher who answers
y = f(x) (e.g. ±√x for the square-root multimap, §4.3.1) produces a function-learning data
set through the ordinary Dogged Learning loop.

Sequences (``mode``):

* ``"uniform"``: a fresh x ~ U[low, high] every ``hold_ticks`` ticks;
* ``"sweep"``: a triangle wave from low to high and back, ``period_ticks`` long.

:data:`TARGETS` holds named teacher functions ``f(x, rng) -> y`` for scripted demonstrators
and tests.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from backend.sim.platform import Platform
from backend.sim.rng_state import dump_rng, load_rng
from backend.sim.spaces import Dim, Space

VIRTUAL_PERCEPTION = Space([Dim("x", -1.0, 1.0, doc="the value presented by the platform")])
VIRTUAL_ACTUATION = Space([Dim("y", -1.0, 1.0, doc="the answer to the presented value")])


def _sqrt_multimap(x: float, rng: np.random.Generator) -> float:
    return float(math.copysign(math.sqrt(max(x, 0.0)), rng.random() - 0.5))


TARGETS: dict[str, Callable[[float, np.random.Generator], float]] = {
    "identity": lambda x, rng: float(x),
    "sine": lambda x, rng: float(math.sin(math.pi * x)),
    "sqrt_multimap": _sqrt_multimap,  # y = ±√x, random sign; present x in [0, 1]
}


@dataclass(frozen=True, slots=True)
class VirtualConfig:
    """How the presented values are drawn (see module docstring)."""

    mode: str = "uniform"
    low: float = -1.0
    high: float = 1.0
    hold_ticks: int = 1
    period_ticks: int = 300

    def __post_init__(self) -> None:
        if self.mode not in ("uniform", "sweep"):
            raise ValueError("mode must be 'uniform' or 'sweep'")
        if not (-1.0 <= self.low < self.high <= 1.0):
            raise ValueError("need -1 <= low < high <= 1")
        if self.hold_ticks < 1 or self.period_ticks < 2:
            raise ValueError("hold_ticks must be >= 1 and period_ticks >= 2")


class VirtualPlatform(Platform):
    """One presented number in [-1, 1], one answer in [-1, 1], at 30 Hz.

    Examples
    --------
    >>> p = VirtualPlatform(low=0.0)
    >>> x = p.reset(seed=0)
    >>> bool(0.0 <= x[0] <= 1.0)
    True
    """

    name = "virtual_1d"
    version = "1"
    perception_space = VIRTUAL_PERCEPTION
    actuation_space = VIRTUAL_ACTUATION

    def __init__(self, config: VirtualConfig | None = None, **overrides: Any) -> None:
        super().__init__()
        cfg = config or VirtualConfig()
        self.config = VirtualConfig(**{**asdict(cfg), **overrides}) if overrides else cfg
        self.x = 0.0
        self.answer: float | None = None
        self.answered_x: float | None = None
        self.reset()

    def _next_x(self) -> float:
        c = self.config
        if c.mode == "sweep":
            phase = (self.tick % c.period_ticks) / c.period_ticks
            tri = 1.0 - abs(2.0 * phase - 1.0)
            return c.low + (c.high - c.low) * tri
        if self.tick % c.hold_ticks == 0:
            return float(self.np_random.uniform(c.low, c.high))
        return self.x

    def reset(self, seed: int | None = None, start: Any = None) -> np.ndarray:
        """``start`` may be a float: the first value to present (otherwise drawn)."""
        if seed is not None:
            self.np_random = np.random.default_rng(seed)
        self.tick = 0
        self.answer = None
        self.answered_x = None
        if start is None:
            self.x = self._next_x()
        else:
            x = float(start)
            if not -1.0 <= x <= 1.0:
                raise ValueError("start value must lie in [-1, 1]")
            self.x = x
        return np.array([self.x])

    def step(self, action: np.ndarray) -> np.ndarray:
        a = self.actuation_space.clip(self.actuation_space.check(action))
        self.answered_x = self.x
        self.answer = float(a[0])
        self.tick += 1
        self.x = self._next_x()
        return np.array([self.x])

    def info(self) -> dict[str, Any]:
        """``tick``, ``events`` (always empty), the current ``x``, and the last ``answer``
        with the ``answered_x`` it answered."""
        return {
            "tick": self.tick,
            "events": [],
            "x": self.x,
            "answer": self.answer,
            "answered_x": self.answered_x,
        }

    def snapshot(self) -> dict[str, Any]:
        return {
            "platform": self.name,
            "version": self.version,
            "tick": self.tick,
            "x": self.x,
            "answer": self.answer,
            "answered_x": self.answered_x,
            "rng": dump_rng(self.np_random),
            "config": asdict(self.config),
        }

    def restore(self, state: dict[str, Any]) -> None:
        if state.get("platform") != self.name:
            raise ValueError(f"not a {self.name} snapshot")
        rng = load_rng(state["rng"])
        tick, x = int(state["tick"]), float(state["x"])
        answer, answered_x = state["answer"], state["answered_x"]
        if not -1.0 <= x <= 1.0:
            raise ValueError("snapshot x outside [-1, 1]")
        self.np_random, self.tick, self.x = rng, tick, x
        self.answer, self.answered_x = answer, answered_x
