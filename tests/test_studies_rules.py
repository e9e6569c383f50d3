"""The plain rules of a study, without a database: trial plans (1-based start locations,
reproducible draws, blind-free session specs), the completion verdicts, the idle rule, the
progress towards the code, entry parsing, and the state machines."""

from __future__ import annotations

from datetime import UTC, datetime

import pytest

from backend.sim.task import n_locations
from backend.storage.models import (
    ParticipantStatus,
    ParticipantTrial,
    Study,
    StudyCondition,
    StudyState,
)
from backend.studies import completion, entry, lifecycle, trials


def _study(**kw) -> Study:
    base = {
        "platform": "aibo",
        "task": "ugs",
        "trials_per_participant": 3,
        "extra_trials": 1,
        "trial_seconds": 60.0,
        "practice_seconds": 20.0,
        "locations": {"scheme": "random", "seed": 5},
        "questionnaire": None,
    }
    return Study(**{**base, **kw})


def test_fixed_locations_cycle_and_random_ones_repeat():
    s = _study(locations={"scheme": "fixed", "indices": [4, 9]})
    starts = [trials.plan_trial(s, 7, k).start for k in range(5)]
    assert starts == [4, 4, 9, 4, 9]  # the practice at the first, then trial k cycles
    r = _study()
    a = [trials.plan_trial(r, 7, k) for k in range(20)]
    assert [p.start for p in a] == [trials.plan_trial(r, 7, k).start for k in range(20)]
    assert all(1 <= p.start <= n_locations() for p in a)  # type: ignore[operator]
    assert len({p.start for p in a}) > 3 and len({p.seed for p in a}) == 20
    other = [trials.plan_trial(r, 8, k).start for k in range(20)]
    assert other != [p.start for p in a]  # another participant, other draws
    assert a[0].practice and a[0].seconds == 20.0 and not a[1].practice and a[1].seconds == 60.0
    assert trials.plan_trial(_study(platform="virtual", task=None), 1, 1).start is None


def test_trial_spec_of_a_condition():
    s = _study(task="goalie")
    cond = StudyCondition(learner_kind="sogp", learner_params={"w": 0.2}, tau=0.3, hgc_offered=True)
    practice = trials.trial_spec(s, cond, trials.plan_trial(s, 1, 0))
    real = trials.trial_spec(s, cond, trials.plan_trial(s, 1, 1))
    assert not practice.learning and real.learning  # the practice is never learned from
    assert real.demonstrator == "hgc" and real.tau == 0.3 and real.task == "goalie"
    assert real.trial_seconds == 60.0 and real.start is not None
    real.check()


def test_trial_outcome_and_idle():
    assert completion.trial_outcome(100, 100, 50, 0.5).counted
    assert not completion.trial_outcome(100, 100, 49, 0.5).counted
    assert not completion.trial_outcome(100, 100, 100, 0.5, inactive=True).counted
    assert completion.trial_outcome(100, 30, 30, 0.5).active_share == 0.3  # ended early
    assert completion.trial_outcome(10, 12, 12, 0.5).active_share == 1.0
    v = completion.idle_verdict
    assert [v(s, 10, 30) for s in (0, 9.9, 10, 29.9, 30)] == [
        completion.Idle.ACTIVE, completion.Idle.ACTIVE, completion.Idle.NUDGE,
        completion.Idle.NUDGE, completion.Idle.INACTIVE,
    ]  # fmt: skip


def _trial(index: int, counted: bool | None, ended: bool = True) -> ParticipantTrial:
    return ParticipantTrial(
        index=index,
        practice=index == 0,
        counted=counted,
        ended_at=datetime.now(UTC) if ended else None,
        trial_ticks=1,
    )


def test_progress_towards_the_code():
    s = _study(trials_per_participant=2, extra_trials=1, questionnaire={"likert": []})
    p = completion.progress(s, [_trial(0, False), _trial(1, True)], False)
    assert (p.trials_counted, p.trials_left, p.complete) == (1, 2, False)
    p = completion.progress(s, [_trial(0, False), _trial(1, False), _trial(2, True)], False)
    assert (p.trials_counted, p.trials_left) == (1, 1)
    done = [_trial(1, True), _trial(2, True)]
    p = completion.progress(s, done, False)
    assert p.trials_left == 0 and not p.complete and "questionnaire" in p.detail
    assert completion.progress(s, done, True).complete
    out = completion.progress(s, [_trial(1, False), _trial(2, False), _trial(3, True)], True)
    assert not out.complete and out.trials_left == 0 and "no completion code" in out.detail


def test_entry_parsing():
    link = {"workerId": "W", "assignmentId": "A", "hitId": "H",
            "turkSubmitTo": "https://www.mturk.com", "extra": "x"}  # fmt: skip
    e = entry.parse_entry(link, ["extra"])
    assert (e.platform, e.pid, e.platform_session, e.submit_to) == (
        "mturk",
        "W",
        "A",
        "https://www.mturk.com",
    )
    assert e.recorded["extra"] == "x"
    assert entry.parse_entry({"other": "y"}).recorded == {}  # not asked for: not kept
    assert entry.parse_entry({"PROLIFIC_PID": ""}).platform == "direct"
    xss = "<script>alert(1)</script>"
    assert entry.parse_entry({"PROLIFIC_PID": xss}).pid == xss  # data, kept as it came
    with pytest.raises(entry.EntryError) as bad:
        entry.parse_entry({"PROLIFIC_PID": "a\tb"})
    assert bad.value.param == "PROLIFIC_PID"


def test_state_machines():
    S, P = StudyState, ParticipantStatus
    lifecycle.check_study_transition(S.DRAFT, S.OPEN)
    lifecycle.check_study_transition(S.PAUSED, S.OPEN)
    for a, b in [(S.CLOSED, S.OPEN), (S.OPEN, S.DRAFT), (S.DRAFT, S.PAUSED)]:
        with pytest.raises(lifecycle.TransitionError):
            lifecycle.check_study_transition(a, b)
    lifecycle.check_participant_transition(P.TRIAL, P.TRIAL)  # trial k -> k + 1
    for a, b in [(P.COMPLETED, P.TRIAL), (P.DECLINED, P.CONSENTED), (P.EXCLUDED, P.COMPLETED),
                 (P.ARRIVED, P.TRIAL)]:  # fmt: skip
        with pytest.raises(lifecycle.TransitionError):
            lifecycle.check_participant_transition(a, b)
    assert lifecycle.FINAL.isdisjoint(lifecycle.UNFINISHED)
