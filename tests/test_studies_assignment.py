"""Balanced assignment on SQLite and PostgreSQL: 20 simultaneous arrivals never over-fill
a condition, a platform id arriving twice at once gets one participant, timed-out
assignments free their slots (injected clock), and a full study says when to come back."""

from __future__ import annotations

import threading
from collections import Counter
from collections.abc import Iterator
from datetime import UTC, datetime, timedelta

import pytest
from service_client import migrate, pg_server
from sqlalchemy import Engine, func, select
from sqlalchemy.orm import Session, sessionmaker

from backend.core.db import make_engine
from backend.storage.models import (
    Participant,
    ParticipantStatus,
    Study,
    StudyCondition,
    StudyState,
    User,
)
from backend.studies.assignment import assign, condition_counts
from backend.studies.entry import Entry, parse_entry
from backend.studies.lifecycle import StudyRefusalError

__all__ = ["pg_server"]  # fixtures

T0 = datetime(2027, 1, 4, 12, 0, tzinfo=UTC)


@pytest.fixture(scope="module", params=["sqlite", "postgresql"])
def engine(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[Engine]:
    if request.param == "sqlite":
        url = f"sqlite:///{tmp_path_factory.mktemp('assign') / 'rgame.db'}"
    else:
        url = request.getfixturevalue("pg_server").create_database()
    eng = (
        make_engine(migrate(url), pool_size=25, max_overflow=5)
        if request.param != "sqlite"
        else make_engine(migrate(url))
    )
    yield eng
    eng.dispose()


def new_study(engine: Engine, target: int, n_conditions: int = 2, **kw) -> int:
    with Session(engine) as db:
        owner = User(username=f"owner-{datetime.now().timestamp()}-{id(kw)}")
        s = Study(
            slug=f"s-{owner.username}-{target}-{n_conditions}",
            title="t",
            target_per_condition=target,
            state=StudyState.OPEN,
            abandon_after_seconds=600.0,
            conditions=[
                StudyCondition(name=f"c{i}", position=i, learner_kind="sogp")
                for i in range(n_conditions)
            ],
            **kw,
        )
        db.add_all([owner, s])
        db.commit()
        return s.id


def arrive_at_once(engine: Engine, study_id: int, entries: list[Entry], now: datetime):
    """Every entry in its own thread, released together; results and refusals."""
    make = sessionmaker(engine, expire_on_commit=False)
    barrier = threading.Barrier(len(entries))
    results: list = [None] * len(entries)

    def run(i: int) -> None:
        barrier.wait()
        try:
            results[i] = assign(make, study_id, entries[i], now)
        except StudyRefusalError as exc:
            results[i] = exc

    threads = [threading.Thread(target=run, args=(i,)) for i in range(len(entries))]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    return results


def test_twenty_concurrent_arrivals_fill_conditions_evenly(engine: Engine):
    sid = new_study(engine, target=8)  # 16 places for 20 arrivals
    entries = [parse_entry({"PROLIFIC_PID": f"pid{i:02d}"}) for i in range(20)]
    results = arrive_at_once(engine, sid, entries, T0)
    assigned = [r for r in results if not isinstance(r, StudyRefusalError)]
    refused = [r for r in results if isinstance(r, StudyRefusalError)]
    assert len(assigned) == 16 and len(refused) == 4
    assert {r.reason for r in refused} == {"full"}
    assert all(r.retry_after is not None and r.retry_after > 0 for r in refused)
    per_condition = Counter(a.condition_id for a in assigned)
    assert sorted(per_condition.values()) == [8, 8]
    with Session(engine) as db:
        assert db.scalar(select(func.count()).where(Participant.study_id == sid)) == 16
        assert len({a.user_id for a in assigned}) == 16  # a guest account each


def test_balance_within_one_while_not_full(engine: Engine):
    sid = new_study(engine, target=100, n_conditions=3)
    entries = [parse_entry({}) for _ in range(20)]  # direct entries, no platform id
    results = arrive_at_once(engine, sid, entries, T0)
    counts = Counter(r.condition_id for r in results)
    assert sum(counts.values()) == 20 and max(counts.values()) - min(counts.values()) <= 1


def test_same_platform_id_at_once_gets_one_participant(engine: Engine):
    sid = new_study(engine, target=50)
    entries = [parse_entry({"workerId": "W1", "assignmentId": "A1", "hitId": "H"})] * 6
    results = arrive_at_once(engine, sid, entries, T0)
    assert len({r.participant_id for r in results}) == 1
    assert sum(not r.resumed for r in results) == 1


def test_timed_out_assignment_frees_its_slot(engine: Engine):
    sid = new_study(engine, target=1, n_conditions=1)
    make = sessionmaker(engine, expire_on_commit=False)
    first = assign(make, sid, parse_entry({"PROLIFIC_PID": "a"}), T0)
    with pytest.raises(StudyRefusalError) as full:
        assign(make, sid, parse_entry({"PROLIFIC_PID": "b"}), T0 + timedelta(seconds=100))
    assert full.value.reason == "full" and full.value.retry_after == pytest.approx(500)
    # 600 s after a's last sign of life the slot is free again; a is abandoned
    later = T0 + timedelta(seconds=601)
    second = assign(make, sid, parse_entry({"PROLIFIC_PID": "b"}), later)
    assert second.condition_id == first.condition_id and not second.resumed
    with Session(engine) as db:
        a = db.get(Participant, first.participant_id)
        assert a is not None and a.status is ParticipantStatus.ABANDONED
        study = db.get(Study, sid)
        assert study is not None
        assert condition_counts(db, study, later) == {first.condition_id: 1}


def test_completed_slots_stay_taken_and_finish_the_study(engine: Engine):
    sid = new_study(engine, target=1, n_conditions=1)
    make = sessionmaker(engine, expire_on_commit=False)
    a = assign(make, sid, parse_entry({"PROLIFIC_PID": "a"}), T0)
    with Session(engine) as db:
        p = db.get(Participant, a.participant_id)
        assert p is not None
        p.status = ParticipantStatus.COMPLETED
        db.commit()
    with pytest.raises(StudyRefusalError) as done:
        assign(make, sid, parse_entry({"PROLIFIC_PID": "b"}), T0 + timedelta(days=1))
    assert done.value.reason == "finished" and done.value.retry_after is None


def test_closed_paused_and_not_yet_open(engine: Engine):
    make = sessionmaker(engine, expire_on_commit=False)
    sid = new_study(engine, target=5, opens_at=T0 + timedelta(hours=2))
    with pytest.raises(StudyRefusalError) as early:
        assign(make, sid, parse_entry({}), T0)
    assert early.value.reason == "not_open" and early.value.retry_after == pytest.approx(7200)
    for state, reason in [(StudyState.PAUSED, "paused"), (StudyState.CLOSED, "closed")]:
        with Session(engine) as db:
            s = db.get(Study, sid)
            assert s is not None
            s.state, s.opens_at = state, None
            db.commit()
        with pytest.raises(StudyRefusalError) as refused:
            assign(make, sid, parse_entry({}), T0)
        assert refused.value.reason == reason and refused.value.detail.endswith(".")
