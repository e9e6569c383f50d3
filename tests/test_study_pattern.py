"""The thesis' Table 5.1 pattern on a small field test (seeded, few locations and trials).

SOGP, batch-trained on one UGS demonstration per location, scores within reach of the UGS
HCC; on the multimap scorer ROGER beats SOGP (which averages the aliased subtasks).
"""

from __future__ import annotations

import pytest

from backend.study.evaluate_policy import evaluate_task

LOCATIONS = [2, 5, 7, 10]
TICKS = 1800


@pytest.mark.slow
def test_sogp_within_reach_of_hcc_on_unimap_scorer() -> None:
    res = evaluate_task("ugs", ["hcc", "sogp"], [0], trials=1, locations=LOCATIONS, max_ticks=TICKS)
    hcc, sogp = res["hcc"].rates[0], res["sogp"].rates[0]
    assert hcc >= 0.5
    assert sogp >= hcc - 0.25
    assert res["sogp"].mse[0] < 0.02
