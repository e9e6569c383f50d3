"""Named, bounded perception and actuation spaces.

A platform is defined by its spaces, not by its physics (thesis §3.3): the Dogged Learning
loop and the learners only ever see the dimension names, bounds and kinds declared here, and
the affine maps between physical units and the [-1, 1] cube the learners work in.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from enum import StrEnum

import numpy as np


class Kind(StrEnum):
    """Whether a dimension takes any value in its range or a few levels only."""

    CONTINUOUS = "continuous"
    DISCRETE = "discrete"


@dataclass(frozen=True, slots=True)
class Dim:
    """One named dimension: physical bounds, kind, unit and a one-line meaning."""

    name: str
    low: float
    high: float
    kind: Kind = Kind.CONTINUOUS
    unit: str = ""
    doc: str = ""

    def __post_init__(self) -> None:
        if not (np.isfinite(self.low) and np.isfinite(self.high) and self.low < self.high):
            raise ValueError(f"dimension {self.name!r}: need finite low < high")


def clip_float(v: float, lo: float, hi: float) -> float:
    """``np.clip(v, lo, hi)`` of one float, bit for bit, for ``lo < hi``: NaN stays NaN, and
    numpy's ``max(a, b)`` is ``a if a > b else b`` (which fixes the sign of a zero result).
    A Python float pays no numpy per-call overhead, which dominates on a handful of values."""
    if v > lo:
        return v if v < hi else hi
    return v if v != v else lo


def all_finite(values: list[float]) -> bool:
    """Whether no value is NaN or ±inf (a finite sum implies it; else each is checked)."""
    return math.isfinite(sum(values)) or all(map(math.isfinite, values))


class SpaceError(ValueError):
    """A vector does not belong to a space (shape, NaN/inf or bounds)."""


class Space:
    """An ordered tuple of :class:`Dim` with vectorised checks and [-1, 1] maps.

    Examples
    --------
    >>> s = Space([Dim("turn", -2.0, 2.0, unit="rad/s")])
    >>> s.to_unit(np.array([1.0]))
    array([0.5])
    >>> s.from_unit(np.array([-1.0]))
    array([-2.])
    """

    def __init__(self, dims: Iterable[Dim]) -> None:
        self.dims: tuple[Dim, ...] = tuple(dims)
        names = [d.name for d in self.dims]
        if len(set(names)) != len(names):
            raise ValueError("dimension names must be unique")
        self.names: tuple[str, ...] = tuple(names)
        self.low = np.array([d.low for d in self.dims], dtype=float)
        self.high = np.array([d.high for d in self.dims], dtype=float)
        self._mid = 0.5 * (self.high + self.low)
        self._half = 0.5 * (self.high - self.low)
        self.low.setflags(write=False)
        self.high.setflags(write=False)

    @property
    def shape(self) -> tuple[int]:
        return (len(self.dims),)

    def __len__(self) -> int:
        return len(self.dims)

    def index(self, name: str) -> int:
        """Position of the dimension called ``name``."""
        return self.names.index(name)

    def check(self, x: Sequence[float] | np.ndarray, *, bounds: bool = False) -> np.ndarray:
        """Return ``x`` as a float vector, raising :class:`SpaceError` on a wrong shape or
        NaN/inf, and (with ``bounds``) on values outside the declared range."""
        a = np.asarray(x, dtype=float)
        if a.shape != self.shape:
            raise SpaceError(f"expected shape {self.shape}, got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise SpaceError("vector contains NaN or inf")
        if bounds and not self.contains(a):
            bad = [self.names[i] for i in np.flatnonzero((a < self.low) | (a > self.high))]
            raise SpaceError(f"values out of bounds for {bad}")
        return a

    def contains(self, x: np.ndarray, tol: float = 1e-9) -> bool:
        a = np.asarray(x, dtype=float)
        return bool(
            a.shape == self.shape
            and np.all(np.isfinite(a))
            and np.all(a >= self.low - tol)
            and np.all(a <= self.high + tol)
        )

    def clip(self, x: np.ndarray) -> np.ndarray:
        return np.clip(np.asarray(x, dtype=float), self.low, self.high)

    def to_unit(self, x: np.ndarray) -> np.ndarray:
        """Physical units → [-1, 1] (works on a vector or a batch of rows)."""
        return (np.asarray(x, dtype=float) - self._mid) / self._half

    def from_unit(self, u: np.ndarray) -> np.ndarray:
        """[-1, 1] → physical units (works on a vector or a batch of rows)."""
        return np.asarray(u, dtype=float) * self._half + self._mid

    def sample(self, rng: np.random.Generator) -> np.ndarray:
        return rng.uniform(self.low, self.high)

    def describe(self) -> list[dict[str, object]]:
        """JSON-ready list of the dimensions (sent to clients on join, shown in docs)."""
        return [
            {
                "name": d.name,
                "low": d.low,
                "high": d.high,
                "kind": d.kind.value,
                "unit": d.unit,
                "doc": d.doc,
            }
            for d in self.dims
        ]
