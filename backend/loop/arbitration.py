"""Winner-take-all arbitration by confidence, thesis §3.3.3 and Table 3.1.

Confidences are on the human scale [0, 1]. The demonstrator is 100 % confident when it gives
an action this tick and 0 % when it gives none (ς_D ∈ {0, 1}); the learner reports ς_L. The
more confident of the two wins, the demonstrator on a tie ("the user, if providing control
output, has command"). If the winner's confidence is below τ the default controller acts
with confidence τ and a demonstration is requested (Algorithm 3.1: "if ς < τ ... ς ← τ").
A learner exactly at τ keeps control.

The four cells of Table 3.1:

=================  ======================  ===================================
                   demonstrator present    demonstrator absent
=================  ======================  ===================================
ς_L ≥ τ            demonstrator            learner
ς_L < τ            demonstrator            default, demonstration requested
=================  ======================  ===================================

Intervention: the demonstrator took control from a learner that was confident enough to act
on its own (top-left cell, ς_L ≥ τ). It marks the ticks where the user corrected, rather
than merely taught, the autonomy (§2.4.3 mixed initiative, §6.1.2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from backend.protocol import Source

DEFAULT_TAU = 0.1


@dataclass(frozen=True, slots=True)
class Arbitration:
    """Result of arbitrating one tick.

    Attributes
    ----------
    source
        Who controls the platform this tick.
    confidence
        The winner's confidence (τ when the default controller acts).
    learner_confidence
        ς_L as used (non-finite values count as 0, the rest are clipped to [0, 1]).
    demonstration_requested
        Nobody was confident enough: the default acts and the UI asks for a demonstration.
    intervention
        The demonstrator overrode a learner with ς_L ≥ τ.
    """

    source: Source
    confidence: float
    learner_confidence: float
    demonstration_requested: bool
    intervention: bool


def demonstrator_confidence(present: bool) -> float:
    """ς_D: 1 if the demonstrator gave an action this tick, 0 if it gave none."""
    return 1.0 if present else 0.0


def arbitrate(
    demonstrator_present: bool, learner_confidence: float, tau: float = DEFAULT_TAU
) -> Arbitration:
    """Arbitrate between demonstrator, learner and default controller (Table 3.1).

    Parameters
    ----------
    demonstrator_present
        Whether the demonstrator gave an action this tick.
    learner_confidence
        ς_L. A NaN or infinite value (a broken learner) never wins control: it counts as 0.
    tau
        The default controller's fixed confidence, in [0, 1].

    Examples
    --------
    >>> arbitrate(False, 0.05).source
    <Source.DEFAULT: 'default'>
    >>> arbitrate(True, 0.9).intervention
    True
    """
    if not (0.0 <= tau <= 1.0):
        raise ValueError(f"tau must be in [0, 1], got {tau}")
    c_l = float(learner_confidence)
    c_l = min(max(c_l, 0.0), 1.0) if math.isfinite(c_l) else 0.0
    # Winner-take-all over the controllers that offer an action; an absent demonstrator
    # (ς_D = 0) is no candidate at all, so it cannot "win" a tie at τ = 0. Listing the
    # demonstrator first gives it ties.
    candidates = [(Source.LEARNER, c_l)]
    if demonstrator_present:
        candidates.insert(0, (Source.DEMONSTRATOR, demonstrator_confidence(True)))
    source, conf = max(candidates, key=lambda p: p[1])
    if conf < tau:
        return Arbitration(Source.DEFAULT, tau, c_l, True, False)
    return Arbitration(
        source=source,
        confidence=conf,
        learner_confidence=c_l,
        demonstration_requested=False,
        intervention=source is Source.DEMONSTRATOR and c_l >= tau,
    )
