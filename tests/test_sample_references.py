"""The references of ``samples`` to ``sessions`` and ``episodes``: foreign keys on SQLite,
statement-level triggers on PostgreSQL (migration c4d8a1f3b2e6), with the same behaviour —
a missing session or episode is an IntegrityError, deleting a session deletes its samples,
deleting an episode unlinks its samples, and a session being written to cannot be deleted
under the writer (its delete waits for the writer's commit and then takes those rows)."""

from __future__ import annotations

import numpy as np
import pytest
from service_client import migrate, pg_server
from sqlalchemy import Engine, func, select, text
from sqlalchemy.exc import IntegrityError, OperationalError
from sqlalchemy.orm import Session

from backend.core.db import make_engine
from backend.loop import Sample, Source
from backend.storage.models import Episode, PlaySession, SampleRecord
from backend.storage.writer import SampleWriter, sample_row

__all__ = ["pg_server"]  # fixture


@pytest.fixture(scope="module", params=["sqlite", "postgresql"])
def engine(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory):
    if request.param == "sqlite":
        url = f"sqlite:///{tmp_path_factory.mktemp('r') / 'r.db'}"
    else:
        url = request.getfixturevalue("pg_server").create_database("rgame_refs")
    eng = make_engine(migrate(url))
    yield eng
    eng.dispose()


def _samples(n: int) -> list[Sample]:
    rng = np.random.default_rng(0)
    return [
        Sample(
            tick=t,
            episode=0,
            nominal_time=t / 30,
            wall_time=1.7e9 + t,
            perception=rng.uniform(-1, 1, 4),
            demonstrator_action=None,
            demonstrator_frame=None,
            learner_action=rng.uniform(-1, 1, 2),
            learner_confidence=0.5,
            source=Source.LEARNER,
            confidence=0.5,
            intervention=False,
            demonstration_requested=False,
            applied_action=rng.uniform(-1, 1, 2),
            learned=False,
            sim_version="virtual-1",
            info={},
        )
        for t in range(n)
    ]


def _session_and_episode(engine: Engine) -> tuple[int, int]:
    with Session(engine) as db:
        s = PlaySession(platform="virtual", learner_kind="sogp")
        db.add(s)
        db.flush()
        e = Episode(session_id=s.id, number=0, start_tick=0)
        db.add(e)
        db.commit()
        return s.id, e.id


def _count(engine: Engine, *where) -> int:
    with Session(engine) as db:
        return db.scalar(select(func.count()).select_from(SampleRecord).where(*where))


def test_a_missing_episode_is_refused_and_kept(engine: Engine):
    sid, _ = _session_and_episode(engine)
    w = SampleWriter(engine)
    for s in _samples(3):
        w.add(s, session_id=sid, episode_id=987_654_321)
    with pytest.raises(IntegrityError, match="episode_id"):
        w.flush()
    assert w.pending == 3 and _count(engine, SampleRecord.session_id == sid) == 0


def test_deleting_an_episode_unlinks_its_samples_and_a_session_deletes_them(engine: Engine):
    sid, eid = _session_and_episode(engine)
    w = SampleWriter(engine)
    for s in _samples(20):
        w.add(s, session_id=sid, episode_id=eid if s.tick < 12 else None)
    w.close()
    assert _count(engine, SampleRecord.episode_id == eid) == 12
    with Session(engine) as db:
        db.delete(db.get(Episode, eid))
        db.commit()
    assert _count(engine, SampleRecord.session_id == sid) == 20
    assert _count(engine, SampleRecord.session_id == sid, SampleRecord.episode_id.is_(None)) == 20
    with Session(engine) as db:
        db.delete(db.get(PlaySession, sid))
        db.commit()
    assert _count(engine, SampleRecord.session_id == sid) == 0


@pytest.fixture(scope="module")
def pg_engine(pg_server):
    eng = make_engine(migrate(pg_server.create_database("rgame_refs_lock")))
    yield eng
    eng.dispose()


def test_a_session_delete_waits_for_the_writers_commit_then_takes_its_rows(pg_engine: Engine):
    # PostgreSQL only: SQLite has one writer at a time, there is no concurrent delete.
    engine = pg_engine
    sid, eid = _session_and_episode(engine)
    rows = [sample_row(s, sid, eid) for s in _samples(5)]
    with engine.connect() as writer, engine.connect() as deleter:
        writer.begin()
        writer.execute(SampleRecord.__table__.insert(), rows)  # not committed yet
        deleter.execute(text("SET lock_timeout = '300ms'"))
        with pytest.raises(OperationalError, match="lock timeout"):
            deleter.execute(text("DELETE FROM sessions WHERE id = :i"), {"i": sid})
        deleter.rollback()
        writer.commit()
        deleter.execute(text("DELETE FROM sessions WHERE id = :i"), {"i": sid})
        deleter.commit()
    assert _count(engine, SampleRecord.session_id == sid) == 0
