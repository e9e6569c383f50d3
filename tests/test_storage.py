"""Storage on SQLite and PostgreSQL: migrations (Alembic, pytest-alembic's built-in tests),
the schema's constraints, and the batched sample writer (every tick stored exactly once)."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from alembic import command
from alembic.config import Config
from db_servers import PostgresServer, running_postgres
from pytest_alembic.tests import (
    test_model_definitions_match_ddl,
    test_single_head_revision,
    test_up_down_consistency,
    test_upgrade,
)
from sqlalchemy import Engine, event, func, inspect, select, text
from sqlalchemy.exc import IntegrityError, OperationalError
from sqlalchemy.orm import Session

from backend.core.config import DEFAULT_SQLITE_PATH, Settings, get_settings
from backend.core.db import make_engine
from backend.loop import Sample, Source
from backend.storage.models import (
    Episode,
    Evaluation,
    PlaySession,
    Policy,
    Role,
    SampleRecord,
    User,
    UserKind,
    decode_vector,
    encode_vector,
)
from backend.storage.writer import SampleWriter, WriterClosedError

REPO = Path(__file__).resolve().parents[1]
BACKENDS = ["sqlite", "postgresql"]

__all__ = [  # pytest-alembic's built-in tests, run here on both backends
    "test_model_definitions_match_ddl",
    "test_single_head_revision",
    "test_up_down_consistency",
    "test_upgrade",
]


# -- fixtures -----------------------------------------------------------------------------
@pytest.fixture(scope="session")
def pg_server() -> Iterator[PostgresServer]:
    with running_postgres() as server:
        yield server


def _fresh_url(backend: str, tmp: Path, request: pytest.FixtureRequest) -> str:
    if backend == "sqlite":
        return f"sqlite:///{tmp / 'rgame.db'}"
    return request.getfixturevalue("pg_server").create_database()


def _alembic_cfg(url: str) -> Config:
    cfg = Config(str(REPO / "alembic.ini"))
    cfg.attributes["configure_logger"] = False  # leave pytest's logging alone
    cfg.set_main_option("sqlalchemy.url", url.replace("%", "%%"))
    return cfg


@pytest.fixture(params=BACKENDS)
def alembic_engine(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Engine]:
    """pytest-alembic's database: an empty one per test, on each backend."""
    engine = make_engine(_fresh_url(request.param, tmp_path, request))
    yield engine
    engine.dispose()


@pytest.fixture
def alembic_config() -> dict[str, str]:
    return {"file": str(REPO / "alembic.ini")}


@pytest.fixture(scope="module", params=BACKENDS)
def engine(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory):
    """A database migrated to head with ``alembic.command.upgrade`` (once per backend)."""
    url = _fresh_url(request.param, tmp_path_factory.mktemp(request.param), request)
    command.upgrade(_alembic_cfg(url), "head")
    eng = make_engine(url)
    yield eng
    eng.dispose()


@pytest.fixture
def session_id(engine: Engine) -> int:
    """A fresh play session (tests share the migrated database, each with its own rows)."""
    with Session(engine) as db:
        user = User(username=f"u{np.random.default_rng().integers(1 << 62)}")
        play = PlaySession(platform="line", learner_kind="roger", user=user)
        db.add(play)
        db.commit()
        return play.id


def make_samples(n: int, seed: int = 0, start_tick: int = 0) -> list[Sample]:
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        t = start_tick + i
        present = bool(rng.random() < 0.6)
        out.append(
            Sample(
                tick=t,
                episode=0,
                nominal_time=t / 30,
                wall_time=1.7e9 + t / 30 + rng.random() * 1e-3,
                perception=rng.uniform(-2, 1, 24),
                demonstrator_action=rng.uniform(-1, 1, 10) if present else None,
                demonstrator_frame=t - int(rng.integers(0, 4)) if present else None,
                learner_action=rng.uniform(-1, 1, 10),
                learner_confidence=float(rng.random()),
                source=Source.DEMONSTRATOR if present else Source.LEARNER,
                confidence=1.0 if present else float(rng.random()),
                intervention=present and bool(rng.random() < 0.5),
                demonstration_requested=False,
                applied_action=rng.uniform(-1, 1, 10),
                learned=present,
                sim_version="aibo-1",
                sim_state={"tick": t, "ball": [float(rng.random()), 0.5]} if t % 10 == 0 else None,
                info={"events": ["kick"] if t % 7 == 0 else [], "score": {"goals": t // 100}},
            )
        )
    return out


def read_rows(engine: Engine, session_id: int) -> list[SampleRecord]:
    with Session(engine) as db:
        return list(
            db.scalars(
                select(SampleRecord)
                .where(SampleRecord.session_id == session_id)
                .order_by(SampleRecord.tick)
            )
        )


def assert_stored(rows: list[SampleRecord], samples: list[Sample]) -> None:
    assert [r.tick for r in rows] == [s.tick for s in samples]
    f32 = np.float32
    for r, s in zip(rows, samples, strict=True):
        np.testing.assert_array_equal(r.perception, s.perception.astype(f32))
        np.testing.assert_array_equal(r.applied_action, s.applied_action.astype(f32))
        np.testing.assert_array_equal(r.learner_action, s.learner_action.astype(f32))
        if s.demonstrator_action is None:
            assert r.demonstrator_action is None and r.frame_answered is None
        else:
            np.testing.assert_array_equal(r.demonstrator_action, s.demonstrator_action.astype(f32))
            assert r.frame_answered == s.demonstrator_frame
        assert r.source is s.source
        assert (r.intervention, r.learned) == (s.intervention, s.learned)
        assert r.wall_time == pytest.approx(s.wall_time, abs=1e-6)
        assert r.nominal_time == pytest.approx(s.nominal_time)
        assert r.learner_confidence == pytest.approx(s.learner_confidence)
        assert r.sim_state == s.sim_state and r.info == s.info
        assert r.sim_version == "aibo-1"


# -- migrations -----------------------------------------------------------------------------
def test_upgrade_to_head_and_back_on_sqlite(tmp_path: Path):
    url = f"sqlite:///{tmp_path / 'm.db'}"
    cfg = _alembic_cfg(url)
    command.upgrade(cfg, "head")
    eng = make_engine(url)
    try:
        tables = set(inspect(eng).get_table_names())
        assert {"users", "sessions", "episodes", "samples", "policies", "evaluations"} <= tables
        with eng.connect() as c:
            head = c.execute(text("select version_num from alembic_version")).scalar_one()
            assert c.execute(text("pragma journal_mode")).scalar_one() == "wal"
            assert c.execute(text("pragma foreign_keys")).scalar_one() == 1
        from alembic.script import ScriptDirectory

        assert head == ScriptDirectory.from_config(cfg).get_current_head()
        command.downgrade(cfg, "base")
        assert set(inspect(eng).get_table_names()) == {"alembic_version"}
    finally:
        eng.dispose()


# -- the writer -----------------------------------------------------------------------------
def test_writer_round_trip_exactly_once(engine: Engine, session_id: int):
    samples = make_samples(1000, seed=1)
    writer = SampleWriter(engine, batch_size=128, flush_interval=60.0)
    flushes = 0
    for s in samples:
        if writer.add(s, session_id=session_id):
            flushes += 1
            assert writer.flush() == 128
    assert flushes == 1000 // 128 and writer.pending == 1000 % 128
    writer.close()
    assert writer.pending == 0 and writer.written == 1000
    assert_stored(read_rows(engine, session_id), samples)


def test_writer_interval_and_batch_size_make_it_due(engine: Engine, session_id: int):
    now = [0.0]
    w = SampleWriter(engine, batch_size=3, flush_interval=1.0, clock=lambda: now[0])
    s0, s1, s2, s3 = make_samples(4, seed=2)
    assert not w.due()  # nothing pending: never due
    assert w.add(s0, session_id=session_id) is False
    now[0] = 0.99
    assert not w.due()
    now[0] = 1.0
    assert w.due()  # interval elapsed with a row pending
    assert w.flush() == 1
    assert not w.add(s1, session_id=session_id)
    assert not w.add(s2, session_id=session_id)
    assert w.add(s3, session_id=session_id)  # batch size reached before the interval
    w.close()
    assert [r.tick for r in read_rows(engine, session_id)] == [0, 1, 2, 3]


def test_failed_flush_keeps_rows_and_retry_writes_them_once(engine: Engine, session_id: int):
    samples = make_samples(50, seed=3)
    w = SampleWriter(engine, batch_size=1000)
    for s in samples[:30]:
        w.add(s, session_id=session_id)
    fail = [True]

    def boom(conn):
        # The batch is written (INSERT, or COPY on PostgreSQL) and its commit refused.
        if fail[0]:
            fail[0] = False
            raise OperationalError("COMMIT", None, RuntimeError("disk full"))

    event.listen(engine, "commit", boom)
    try:
        with pytest.raises(OperationalError):
            w.flush()
    finally:
        event.remove(engine, "commit", boom)
    assert w.pending == 30 and w.written == 0 and read_rows(engine, session_id) == []
    for s in samples[30:]:  # rows keep arriving after the failure, and keep their order
        w.add(s, session_id=session_id)
    assert w.flush() == 50
    # a retry of rows that did reach the database (commit acknowledged late) is harmless
    again = SampleWriter(engine)
    for s in samples[10:20]:
        again.add(s, session_id=session_id)
    again.close()
    assert_stored(read_rows(engine, session_id), samples)


def test_a_commit_whose_acknowledgement_was_lost_is_stored_once(
    engine: Engine, session_id: int, monkeypatch: pytest.MonkeyPatch
):
    # The batch reached the database but the flush failed after all (the connection broke
    # before the commit's answer came back): the retry, carrying those rows again plus the
    # ones added since, stores every tick exactly once (on PostgreSQL: not the direct COPY,
    # which would trip over the unique key, but the staging table's ON CONFLICT DO NOTHING).
    samples = make_samples(40, seed=6)
    w = SampleWriter(engine, batch_size=1000)
    for s in samples[:25]:
        w.add(s, session_id=session_id)
    attempt, lost = w._attempt, [True]

    def ack_lost(blocks, safe):
        attempt(blocks, safe)
        if lost[0]:
            lost[0] = False
            raise OperationalError("COMMIT", None, RuntimeError("connection reset"))

    monkeypatch.setattr(w, "_attempt", ack_lost)
    with pytest.raises(OperationalError):
        w.flush()
    assert w.pending == 25 and w.written == 0
    assert [r.tick for r in read_rows(engine, session_id)] == list(range(25))
    for s in samples[25:]:
        w.add(s, session_id=session_id)
    assert w.flush() == 40 and w.status()["ok"]
    assert_stored(read_rows(engine, session_id), samples)


def test_concurrent_add_and_flush_from_a_worker_thread(engine: Engine, session_id: int):
    samples = make_samples(600, seed=4)
    w = SampleWriter(engine, batch_size=40, flush_interval=0.01)
    stop = threading.Event()
    errors: list[BaseException] = []

    def worker() -> None:
        try:
            while not stop.is_set():
                if w.due():
                    w.flush()
                else:
                    stop.wait(0.001)
        except BaseException as exc:  # surfaced in the main thread below
            errors.append(exc)

    t = threading.Thread(target=worker)
    t.start()
    for s in samples:
        w.add(s, session_id=session_id)
    stop.set()
    t.join(timeout=60)
    w.close()
    assert not errors
    assert_stored(read_rows(engine, session_id), samples)


def test_bad_sample_is_refused_and_changes_nothing(engine: Engine, session_id: int):
    w = SampleWriter(engine)
    good, bad_vec, bad_json = make_samples(3, seed=5)
    w.add(good, session_id=session_id)
    bad_vec.perception[3] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        w.add(bad_vec, session_id=session_id)
    bad_json.info["obj"] = object()
    with pytest.raises(ValueError, match="tick 2"):
        w.add(bad_json, session_id=session_id)
    assert w.pending == 1
    w.close()
    with pytest.raises(WriterClosedError):
        w.add(good, session_id=session_id)
    assert [r.tick for r in read_rows(engine, session_id)] == [0]


def test_the_buffer_stays_bounded_while_the_database_is_slow(engine: Engine, session_id: int):
    # A flush stuck in its commit (the database slow, e.g. a disk that stalls): the
    # producer, stopping at held as the sessions do, fills the buffer to max_pending rows
    # counting the flush's own, and no further; the buffer holds about a row's size per
    # row; when the commit goes through every row is stored once, in order, and the
    # emptied blocks are reused.
    samples = make_samples(6000, seed=8)
    w = SampleWriter(engine, batch_size=1000, max_pending=3000)
    entered, release = threading.Event(), threading.Event()

    def stall(conn):
        if not entered.is_set():  # the first commit only
            entered.set()
            release.wait(30)

    for s in samples[:1000]:
        w.add(s, session_id=session_id)
    event.listen(engine, "commit", stall)
    flusher = threading.Thread(target=w.flush)
    flusher.start()
    try:
        assert entered.wait(30)
        i = 1000
        while not w.held:
            w.add(samples[i], session_id=session_id)
            i += 1
        assert i == 3000 and w.pending == 2000 and w.written == 0
        held_bytes = w.buffered_bytes()
        # two 1024-row blocks (a ~100-byte record and room for 64 floats a row) + JSON
        assert held_bytes / 2000 < 700
    finally:
        release.set()
        flusher.join()
        event.remove(engine, "commit", stall)
    assert w.written == 1000 and not w.held  # the flushed rows left the bound
    assert w.flush() == 2000 and not w.held
    for s in samples[3000:]:  # the next rows fill the blocks emptied by the flushes
        w.add(s, session_id=session_id)
    assert w.buffered_bytes() <= held_bytes * 2
    w.close()
    assert_stored(read_rows(engine, session_id), samples)


def test_held_does_not_lift_while_a_failing_flush_is_in_flight(
    engine: Engine, session_id: int
) -> None:
    # The disk is full and the buffer at its bound: a flush takes the rows out, fails
    # slowly and puts them back. Held must not lift meanwhile, or every held session
    # resumes for the flush's duration, adds rows past the bound and holds again.
    samples = make_samples(120, seed=9)
    w = SampleWriter(engine, batch_size=8, max_pending=40)
    for s in samples[:40]:
        w.add(s, session_id=session_id)
    assert w.held
    entered, release = threading.Event(), threading.Event()
    attempt = w._attempt

    def full(blocks, safe):  # the write itself, as the disk refuses it after a while
        entered.set()
        release.wait(30)
        raise OperationalError("INSERT", None, Exception("database or disk is full"))

    w._attempt = full
    errors: list[BaseException] = []

    def flush() -> None:
        try:
            w.flush()
        except OperationalError as exc:
            errors.append(exc)

    flusher = threading.Thread(target=flush)
    flusher.start()
    try:
        assert entered.wait(30)
        assert w.held and w.pending == 0  # the rows are in flight, and still count
    finally:
        release.set()
        flusher.join()
        w._attempt = attempt
    assert len(errors) == 1
    assert w.held and w.pending == 40 and w.written == 0
    assert w.flush() == 40 and not w.held
    w.close()
    assert_stored(read_rows(engine, session_id), samples[:40])


def test_sample_for_a_missing_session_is_an_integrity_error_and_is_kept(engine: Engine):
    w = SampleWriter(engine)
    w.add(make_samples(1)[0], session_id=987_654_321)
    with pytest.raises(IntegrityError):
        w.flush()  # foreign keys are enforced (SQLite: PRAGMA foreign_keys)
    assert w.pending == 1


# -- schema ---------------------------------------------------------------------------------
def test_schema_relations_cascades_and_lineage(engine: Engine, session_id: int):
    w = SampleWriter(engine)
    with Session(engine) as db:
        ep = Episode(session_id=session_id, number=0, start_tick=0, start={"location": 3})
        db.add(ep)
        db.commit()
        episode_id = ep.id
    for s in make_samples(5, seed=6):
        w.add(s, session_id=session_id, episode_id=episode_id)
    w.close()
    with Session(engine) as db:
        assert db.scalar(select(func.count()).where(SampleRecord.episode_id == episode_id)) == 5
        with pytest.raises(IntegrityError):  # (session, episode number) is unique
            db.add(Episode(session_id=session_id, number=0, start_tick=9))
            db.flush()
        db.rollback()
        parent = Policy(
            kind="roger", snapshot=b"\x93NUMPY", session_id=session_id, meta={"note": "first"}
        )
        child = Policy(kind="roger", snapshot=b"x", parent=parent, points_seen=42)
        db.add_all([parent, child])
        db.flush()
        db.add(Evaluation(policy_id=child.id, task="ugs-field-test"))
        db.commit()
        assert child.parent_id == parent.id and child.parent.meta == {"note": "first"}
        play = db.get(PlaySession, session_id)
        assert play.user.kind is UserKind.GUEST and play.user.role is Role.DEMONSTRATOR
        assert len(play.public_id) == 32
        db.delete(play)
        db.commit()
        # samples and episodes go with their session; policies keep existing, unlinked
        assert db.scalar(select(func.count()).where(SampleRecord.session_id == session_id)) == 0
        assert db.scalar(select(func.count()).where(Episode.session_id == session_id)) == 0
        db.refresh(parent)
        assert parent.session_id is None
        db.delete(child)
        db.commit()
        assert db.scalar(select(func.count()).where(Evaluation.task == "ugs-field-test")) == 0


def test_vector_encoding():
    v = np.array([0.5, -2.0, 1e-3])
    b = encode_vector(v)
    assert len(b) == 12
    np.testing.assert_array_equal(decode_vector(b), v.astype(np.float32))
    for bad in (np.zeros((2, 2)), [1.0, np.inf]):
        with pytest.raises(ValueError):
            encode_vector(bad)
    with pytest.raises(ValueError):
        decode_vector(b"\x00" * 5)


# -- settings and engine ------------------------------------------------------------------
def test_settings_defaults_env_and_cache(monkeypatch: pytest.MonkeyPatch, tmp_path: Path):
    for k in ("DATABASE_URL", "RGAME_DATABASE_URL", "PORT", "RGAME_TAU"):
        monkeypatch.delenv(k, raising=False)
    s = Settings()
    assert s.database_url == f"sqlite:///{DEFAULT_SQLITE_PATH}"
    assert DEFAULT_SQLITE_PATH == REPO / "var" / "rgame.db"
    assert (s.tick_hz, s.tau, s.learner_kind, s.learn_from_default) == (30, 0.1, "roger", False)
    url = f"sqlite:///{tmp_path / 'nested' / 'dir' / 'x.db'}"
    monkeypatch.setenv("DATABASE_URL", url)
    monkeypatch.setenv("PORT", "9001")
    monkeypatch.setenv("RGAME_LEARNER_PARAMS", '{"particles": 4}')
    get_settings.cache_clear()
    try:
        s = get_settings()
        assert (s.database_url, s.port, s.learner_params) == (url, 9001, {"particles": 4})
        assert get_settings() is s
        eng = make_engine()
        with eng.connect() as c:
            c.execute(text("select 1"))
        eng.dispose()
        assert (tmp_path / "nested" / "dir" / "x.db").exists()  # directory made on demand
        monkeypatch.setenv("RGAME_TAU", "1.5")
        with pytest.raises(ValueError):
            Settings()
    finally:
        get_settings.cache_clear()
