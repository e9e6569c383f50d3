"""The PostgreSQL ``samples`` table partitioned by ``wall_time`` (migration 7b1f0c2d9e3a):
rows land in their month's partition or the default one, the writer's retries stay
idempotent on every write path, a new month's partition takes over the rows the default
partition held, the migration keeps existing rows both ways, and SQLite is unchanged."""

from __future__ import annotations

from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pytest
from alembic import command
from alembic.config import Config
from service_client import REPO, migrate, pg_server
from sqlalchemy import Engine, insert, inspect, select, text
from sqlalchemy.orm import Session

from backend.core.db import make_engine
from backend.loop import Sample, Source
from backend.storage import partitions
from backend.storage.models import SampleRecord
from backend.storage.partitions import ensure_partitions, is_partition, partition_name
from backend.storage.writer import SampleWriter, sample_row

__all__ = ["pg_server"]  # fixture

INITIAL = "5ec0a7c1d2b4"  # the revision before partitioning


def _epoch(year: int, month: int, day: int = 1, hour: int = 0) -> float:
    return datetime(year, month, day, hour, tzinfo=UTC).timestamp()


def _samples(wall_times: list[float], seed: int = 0) -> list[Sample]:
    rng = np.random.default_rng(seed)
    return [
        Sample(
            tick=t,
            episode=0,
            nominal_time=t / 30,
            wall_time=w,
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
            sim_state=None,
            info={},
        )
        for t, w in enumerate(wall_times)
    ]


def _session(engine: Engine) -> int:
    # Written as plain SQL of the first schema's columns: the database may be at an old
    # revision, which the head models (with their later columns) do not fit.
    name = f"p{np.random.default_rng().integers(1 << 62)}"
    with engine.begin() as c:
        uid = c.execute(
            text("INSERT INTO users (username, kind, role) VALUES (:n, 'guest', 'demonstrator')"
                 " RETURNING id"),
            {"n": name},
        ).scalar_one()  # fmt: skip
        return c.execute(
            text(
                "INSERT INTO sessions (public_id, user_id, platform, demonstrator, learner_kind,"
                " learner_params, tau, learn_from_default, state)"
                " VALUES (:p, :u, 'virtual', 'human', 'sogp', '{}', 0.1, false, 'created')"
                " RETURNING id"
            ),
            {"p": name[:32], "u": uid},
        ).scalar_one()


def _where(engine: Engine, session_id: int) -> list[tuple[int, str]]:
    """(tick, partition holding it) of a session's rows."""
    with engine.connect() as c:
        rows = c.execute(
            text(
                "SELECT tick, tableoid::regclass::text FROM samples "
                "WHERE session_id = :s ORDER BY tick"
            ),
            {"s": session_id},
        )
        return [(int(t), p) for t, p in rows]


def _cfg(url: str) -> Config:
    cfg = Config(str(REPO / "alembic.ini"))
    cfg.attributes["configure_logger"] = False
    cfg.set_main_option("sqlalchemy.url", url.replace("%", "%%"))
    return cfg


@pytest.fixture(scope="module")
def pg(pg_server) -> Engine:
    eng = make_engine(migrate(pg_server.create_database("rgame_parts")))
    yield eng
    eng.dispose()


def test_head_is_partitioned_by_month_with_a_default(pg: Engine):
    now = datetime.now(UTC)
    names = [n for n, _ in partitions.partitions(pg)]
    expected = []
    y, m = now.year, now.month
    for _ in range(4):  # this month and the 3 after it
        expected.append(partition_name(datetime(y, m, 1)))
        y, m = (y + 1, 1) if m == 12 else (y, m + 1)
    assert names == [*expected, "samples_default"]
    insp = inspect(pg)
    assert insp.get_pk_constraint("samples")["constrained_columns"] == ["id", "wall_time"]
    uniques = {tuple(u["column_names"]) for u in insp.get_unique_constraints("samples")}
    assert uniques == {("session_id", "tick", "wall_time")}
    with pg.connect() as c:
        kind = c.execute(text("SELECT relkind FROM pg_class WHERE relname = 'samples'"))
        assert kind.scalar_one() == "p"
    assert ensure_partitions(pg, 3) == []  # idempotent


@pytest.mark.parametrize("method", ["copy", "core"])
def test_rows_land_in_their_month_and_retries_add_nothing(pg: Engine, method: str):
    sid = _session(pg)
    now = datetime.now(UTC)
    this_month = _epoch(now.year, now.month, 1, 12)
    walls = [this_month + i for i in range(5)] + [_epoch(1999, 1, 1) + i for i in range(3)]
    samples = _samples(walls, seed=1)
    w = SampleWriter(pg, method=method)
    for s in samples:
        w.add(s, session_id=sid)
    assert w.flush() == 8
    again = SampleWriter(pg, method=method)  # a batch whose commit was not acknowledged
    for s in samples[3:7]:
        again.add(s, session_id=sid)
    again.close()
    where = _where(pg, sid)
    assert [t for t, _ in where] == list(range(8))  # each tick exactly once
    here = partition_name(now)
    assert [p for _, p in where] == [here] * 5 + ["samples_default"] * 3


def test_a_new_partition_takes_over_the_default_partitions_rows(pg: Engine):
    sid = _session(pg)
    # Far ahead: no partition yet, so these go to the default partition.
    walls = [_epoch(2040, 2, 3) + i for i in range(4)] + [_epoch(2040, 3, 1) + 1]
    samples = _samples(walls, seed=2)
    with SampleWriter(pg) as w:
        for s in samples:
            w.add(s, session_id=sid)
    assert {p for _, p in _where(pg, sid)} == {"samples_default"}
    created = ensure_partitions(pg, 0, around=datetime(2040, 2, 15, tzinfo=UTC))
    assert created == ["samples_y2040m02"]
    assert [p for _, p in _where(pg, sid)] == ["samples_y2040m02"] * 4 + ["samples_default"]
    with SampleWriter(pg) as w:  # retried after the move: still stored once
        for s in samples:
            w.add(s, session_id=sid)
    assert [t for t, _ in _where(pg, sid)] == list(range(5))
    with Session(pg) as db:  # the ORM reads across partitions
        rows = db.scalars(select(SampleRecord).where(SampleRecord.session_id == sid)).all()
        assert sorted(r.tick for r in rows) == list(range(5))
    with pytest.raises(ValueError):
        ensure_partitions(pg, -1)


def test_migration_keeps_rows_up_and_down(pg_server, tmp_path: Path):
    url = pg_server.create_database("rgame_parts_mig")
    cfg = _cfg(url)
    command.upgrade(cfg, INITIAL)
    eng = make_engine(url)
    try:
        sid = _session(eng)
        walls = [_epoch(2025, 6, 30, 23) + i for i in range(3)] + [_epoch(2025, 7, 1, 1)]
        with eng.begin() as c:  # the old schema (the writer wants head's key)
            rows = [sample_row(s, sid) for s in _samples(walls, seed=3)]
            c.execute(insert(SampleRecord.__table__), rows)
        eng.dispose()
        command.upgrade(cfg, "head")
        where = _where(eng, sid)
        assert where == [(t, "samples_y2025m06") for t in range(3)] + [(3, "samples_y2025m07")]
        eng.dispose()
        with SampleWriter(eng) as w:  # ids continue from the old sequence
            for s in _samples([_epoch(2025, 7, 2) + i for i in range(6)], seed=4)[4:]:
                w.add(s, session_id=sid)
        with eng.connect() as c:
            ids = c.execute(text("SELECT id FROM samples ORDER BY tick")).scalars().all()
        assert ids == sorted(ids) and len(set(ids)) == 6
        eng.dispose()
        command.downgrade(cfg, INITIAL)
        insp = inspect(eng)
        assert not any(is_partition(t) for t in insp.get_table_names())
        assert insp.get_pk_constraint("samples")["constrained_columns"] == ["id"]
        uniques = {tuple(u["column_names"]) for u in insp.get_unique_constraints("samples")}
        assert uniques == {("session_id", "tick")}
        assert [t for t, _ in _where(eng, sid)] == list(range(6))
        with eng.connect() as c:
            fns = c.execute(text("SELECT count(*) FROM pg_proc WHERE proname LIKE 'rgame_%'"))
            assert fns.scalar_one() == 0
        eng.dispose()
        command.upgrade(cfg, "head")
        assert [t for t, _ in _where(eng, sid)] == list(range(6))
    finally:
        eng.dispose()


def test_sqlite_keeps_one_plain_table(tmp_path: Path, capsys, monkeypatch):
    url = migrate(f"sqlite:///{tmp_path / 'p.db'}")
    eng = make_engine(url)
    try:
        assert ensure_partitions(eng, 3) == [] and partitions.partitions(eng) == []
        insp = inspect(eng)
        uniques = {tuple(u["column_names"]) for u in insp.get_unique_constraints("samples")}
        assert uniques == {("session_id", "tick")}
    finally:
        eng.dispose()
    assert is_partition("samples_y2026m12") and is_partition("samples_default")
    assert not is_partition("samples") and not is_partition("samples_old")


def test_the_command_creates_and_lists_partitions(pg_server, monkeypatch, capsys):
    from backend.core.config import get_settings

    url = pg_server.create_database("rgame_parts_cli")
    command.upgrade(_cfg(url), "head")
    monkeypatch.setenv("DATABASE_URL", url)
    get_settings.cache_clear()
    try:
        assert partitions.main(["--months-ahead", "5", "--list"]) == 0
    finally:
        get_settings.cache_clear()
    out = capsys.readouterr().out.splitlines()
    created = [line for line in out if line.startswith("created ")]
    assert len(created) == 2  # months 4 and 5 ahead; the migration made 0..3
    listed = [line.split("\t") for line in out if "\t" in line]
    assert len(listed) == 7 and listed[-1] == ["samples_default", "0"]
    with pytest.raises(SystemExit):
        partitions.main(["--months-ahead", "-1"])
