"""The thesis' Table 5.1 pattern on a small field test (seeded, few locations and trials).

SOGP, batch-trained on one UGS demonstration per location, scores within reach of the UGS
HCC; on the multimap scorer SOGP fails (it averages the aliased subtasks), while the same
data split by subtask and run under the HCC's transitioner (the §5.3.2 protocol with pure
experts, row ``subtask_meta``) scores: the multimap is learnable once the subtasks are
separated. The other half of the thesis' pattern, ROGER itself succeeding on the multimap
scorer (its own prediction, or its experts grouped into meta-experts), does not hold yet in
this simulation: on this quick test both score 0/4, also after the split refinement of its
experts (backend/learners/roger_gibbs.py; on the full field test 10 % and 18 % against
SOGP's 8 %, within the spread over seeds; see docs/results.md), so it is not asserted here.
Nor with the holding demonstrator (``mgs_hold``, kick held while its motion plays): ROGER
0/4, meta-experts 1/4, SOGP 2/4 on this test; nor with shared experts
(``roger_meta_shared``, 0/4). On the full protocol (117 trials per row) ROGER's rows score
6-15 % against SOGP's 11 %, inside the spread over seeds. Human-Gated tutelage of the
meta-expert policy (backend/study/tutored_meta.py) lifts the pure ceiling but not ROGER's
grouping (rows ``subtask_meta_hgc`` / ``roger_meta_hgc``, docs/results.md).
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


@pytest.mark.slow
def test_sogp_fails_the_multimap_scorer() -> None:
    """Thesis §5.2: unimap regression averages the aliased subtasks of the MGS; its HCC
    scores from every one of these locations, the SOGP policy from none."""
    rows = ["hcc", "sogp", "subtask_meta"]
    res = evaluate_task("mgs", rows, [0], trials=1, locations=LOCATIONS, max_ticks=TICKS)
    assert res["hcc"].rates[0] >= 0.75
    assert res["sogp"].rates[0] <= 0.25
    # Subtask-pure experts under the HCC's transitioner (§5.3.2 ceiling) beat SOGP.
    assert res["subtask_meta"].rates[0] >= 0.5 > res["sogp"].rates[0]
