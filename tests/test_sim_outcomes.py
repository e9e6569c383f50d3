"""The simulator's behaviour is pinned: the field test's per-trial outcomes of the hand-coded
controllers under fixed seeds are those recorded before the simulator's speed work
(tests/data/field_outcomes.json, written by ``python -m tests.field_outcomes --write``).

A change that makes the simulator faster must not change a single trial's outcome or length
(``python -m tests.field_outcomes --check`` also compares every perception, bit for bit).
"""

from __future__ import annotations

import json

import pytest

from tests import field_outcomes

EXPECTED = json.loads(field_outcomes.PATH.read_text())


@pytest.mark.parametrize("controller", [c for c, _ in field_outcomes.RUNS])
def test_field_test_outcomes_unchanged(controller):
    want = EXPECTED["runs"][controller]
    got = field_outcomes.run(controller, want["task"])
    keys = ("location", "seed", "success", "outcome", "ticks")
    assert [{k: t[k] for k in keys} for t in got] == [
        {k: t[k] for k in keys} for t in want["trials"]
    ]
