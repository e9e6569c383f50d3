"""What every learner ``Config`` accepts: strict, finite numbers in a safe range.

A learner's hyper-parameters come from anyone who may create a session (JSON in
``POST /api/sessions``), so each ``Config`` is strict (a JSON string or ``true`` is not a
number), finite (no NaN or ±Infinity) and holds each field to a range in which the
learner's numerics are known to stay finite: an accepted value must never fail the session
later. The ranges are far wider than any setting the thesis, the study or the benchmarks
use; ``tests/test_learner_bounds.py`` runs every learner at each bound.

Size settings (SOGP's β, ROGER's particles, LWPR's receptive fields) have a second, tighter
limit in live sessions: :data:`backend.learners.registry.LIVE_LIMITS`.
"""

from __future__ import annotations

import math
from typing import Annotated, Any

from pydantic import AfterValidator, BeforeValidator, ConfigDict

from backend.learners.kernels import Width

CONFIG = ConfigDict(frozen=True, extra="forbid", strict=True, allow_inf_nan=False)
"""``model_config`` of every learner Config."""

WIDTH_RANGE = (1e-3, 1e3)
"""Kernel length scales on unit-scaled inputs: below 1e-3 the Gram matrix is the identity to
rounding, above 1e3 it is all ones (and ``w²`` of 1e308 overflows)."""


def _list_as_tuple(v: Any) -> Any:
    # JSON has no tuples: an ARD width arrives as a list (strict mode takes only tuples).
    # A finite number out of range is told the range here, before the float-or-tuple union
    # would answer with one error per branch; the rest (types, NaN) is the union's to refuse.
    v = tuple(v) if isinstance(v, list) else v
    for x in v if isinstance(v, tuple) else (v,):
        if isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x):
            _width_in_range(float(x))
    return v


def _width_in_range(w: float | tuple[float, ...]) -> float | tuple[float, ...]:
    lo, hi = WIDTH_RANGE
    for v in w if isinstance(w, tuple) else (w,):
        if not lo <= v <= hi:  # also refuses NaN
            raise ValueError(f"kernel width must be in [{lo:g}, {hi:g}], got {v}")
    return w


BoundedWidth = Annotated[Width, BeforeValidator(_list_as_tuple), AfterValidator(_width_in_range)]
"""A kernel width (:data:`~backend.learners.kernels.Width`) within :data:`WIDTH_RANGE`."""
