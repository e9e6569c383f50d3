"""The promotion gate: a rebuilt crowd policy replaces the current one only if it is not
worse beyond the field test's noise.

Every version of a scope is field-tested on the same trials (the scope's evaluation seed,
locations and trials per location: :func:`~backend.sim.task.trial_seed` makes them the
same placements and noise), giving ``k`` successes in ``n`` trials. The rule:

    promote  ⇔  there is no current policy, or  U(k_c, n_c) ≥ k_0 / n_0

where ``k_c / n_c`` is the candidate's result, ``k_0 / n_0`` the current policy's, and
``U`` the upper end of the one-sided Wilson score interval at confidence ``1 − α``
(``z = 1.645`` for α = 5 %)::

    U(k, n) = (p̂ + z²/2n + z·√(p̂(1 − p̂)/n + z²/4n²)) / (1 + z²/n),   p̂ = k / n

In words: the candidate is refused when its success rate is *significantly* below the
current policy's measured rate — a candidate truly as good as the current one is refused
at most about α of the time, and one that is clearly worse (a burst of bad demonstrations)
is refused. A failed or empty evaluation (``n_c = 0``) is never promoted. With 13 trials,
0/13 is refused against a current rate above 0.17 and 5/13 against one above 0.61.

Pure functions: no database, no asyncio.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

Z_ONE_SIDED_95 = 1.6448536269514722
"""The standard normal's 95 % quantile: one-sided α = 5 %."""


def wilson_interval(k: int, n: int, z: float = Z_ONE_SIDED_95) -> tuple[float, float]:
    """The Wilson score interval ``(L, U)`` of ``k`` successes in ``n`` trials (each end at
    one-sided confidence ``Φ(z)``); ``(0, 1)`` for ``n = 0``."""
    if n < 0 or not 0 <= k <= max(n, 0):
        raise ValueError(f"need 0 <= k <= n, got k={k}, n={n}")
    if z < 0 or not math.isfinite(z):
        raise ValueError("z must be finite and >= 0")
    if n == 0:
        return 0.0, 1.0
    p = k / n
    z2 = z * z
    centre = p + z2 / (2 * n)
    half = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n))
    denom = 1 + z2 / n
    return max(0.0, (centre - half) / denom), min(1.0, (centre + half) / denom)


@dataclass(frozen=True)
class Decision:
    """The gate's verdict on one candidate, with the figures it compared."""

    promote: bool
    reason: str
    candidate_rate: float | None
    candidate_upper: float | None
    current_rate: float | None

    def to_dict(self) -> dict[str, object]:
        return {
            "promote": self.promote,
            "reason": self.reason,
            "candidate_rate": self.candidate_rate,
            "candidate_upper": self.candidate_upper,
            "current_rate": self.current_rate,
        }


def decide(
    candidate: tuple[int, int],
    current: tuple[int, int] | None,
    z: float = Z_ONE_SIDED_95,
) -> Decision:
    """The gate (module docstring) on a candidate's ``(successes, trials)`` against the
    current policy's (None: there is none)."""
    k, n = candidate
    if n <= 0:
        return Decision(False, "no field-test trials", None, None, None)
    rate = k / n
    upper = wilson_interval(k, n, z)[1]
    if current is None or current[1] <= 0:
        return Decision(True, "first version of the scope", rate, upper, None)
    ref = current[0] / current[1]
    if upper >= ref:
        why = f"upper bound {upper:.3f} of {k}/{n} >= current rate {ref:.3f}"
        return Decision(True, why, rate, upper, ref)
    why = f"worse: upper bound {upper:.3f} of {k}/{n} < current rate {ref:.3f}"
    return Decision(False, why, rate, upper, ref)


def worse_beyond_noise(a: tuple[int, int], b: tuple[int, int], z: float = Z_ONE_SIDED_95) -> bool:
    """Whether ``a``'s ``(successes, trials)`` is below ``b``'s beyond the noise of *both*
    (one-sided two-proportion z-test, pooled variance, at ``Φ(z)``): for two policies each
    measured on trials of their own, such as a check of the gate on fresh trials. Never
    for a side with no trials, or when both rates are 0 or both 1."""
    (ka, na), (kb, nb) = a, b
    if na <= 0 or nb <= 0:
        return False
    p = (ka + kb) / (na + nb)
    var = p * (1 - p) * (1 / na + 1 / nb)
    if var <= 0:
        return False
    return (kb / nb - ka / na) / math.sqrt(var) > z
