"""The SQLite writer process (``SampleWriter(process=True)``, the service's default on a
database file; backend/storage/sqlite_process.py): the same rows as the in-process path
and SQLAlchemy Core, the same references checked, and the same acknowledgement under
faults — a locked database, the process killed mid-flush — each tick stored once, the
acknowledged count exact."""

from __future__ import annotations

import dataclasses
import sqlite3
import threading
from pathlib import Path

import pytest
from service_client import migrate
from sqlalchemy import Engine, event
from sqlalchemy.exc import IntegrityError, OperationalError
from test_writer_paths import _samples, _session, _stored

from backend.core.config import Settings
from backend.core.db import make_engine
from backend.storage import writer as writer_module
from backend.storage.writer import SampleWriter, is_transient


@pytest.fixture
def engine(tmp_path: Path):
    eng = make_engine(migrate(f"sqlite:///{tmp_path / 'p.db'}"))
    yield eng
    eng.dispose()


def _writer(engine: Engine, **kw) -> SampleWriter:
    w = SampleWriter(engine, process=True, **kw)
    assert not w.in_process and w.eager
    return w


def test_the_service_uses_it_and_it_stores_what_the_other_paths_store(
    engine: Engine, monkeypatch: pytest.MonkeyPatch
):
    assert Settings.model_fields["write_sqlite_process"].default is True
    monkeypatch.setattr(writer_module, "_BLOCK_ROWS", 64)  # a flush spans several blocks
    wide = _samples(300, seed=1)
    narrow = [  # another platform's vector lengths, interleaved in the same blocks
        dataclasses.replace(s, perception=s.perception[:6], learner_action=s.learner_action[:2])
        for s in _samples(300, seed=2)
    ]
    proc, inproc, core = _writer(engine), SampleWriter(engine), SampleWriter(engine, method="core")
    proc.wait_ready()  # started with the writer; here until it has opened the database
    sids = {w: (_session(engine), _session(engine)) for w in (proc, inproc, core)}
    for i, (a, b) in enumerate(zip(wide, narrow, strict=True)):
        for w in (proc, inproc, core):
            w.add(a, session_id=sids[w][0])
            w.add(b, session_id=sids[w][1])
        if i % 100 == 99:
            assert proc.flush() == 200
    for w in (proc, inproc, core):
        w.close()
    assert proc.written == 600 and proc._process.proc is None  # closed with the writer
    handle = proc._process  # its CPU as it reported it: start-up, then after its commits
    assert 0 < handle.ready_cpu_seconds < handle.cpu_seconds and handle.started == 1
    for k in (0, 1):
        a, b, c = (_stored(engine, sids[w][k]) for w in (proc, inproc, core))
        assert len(a) == 300 and a == b == c
    again = _writer(engine)  # rows already stored: skipped, as on the other paths
    for s in wide[100:150]:
        again.add(s, session_id=sids[proc][0])
    assert again.flush() == 50
    again.close()
    assert _stored(engine, sids[proc][0]) == _stored(engine, sids[core][0])


def test_missing_references_are_refused_and_the_rows_kept(engine: Engine):
    sid = _session(engine)
    w = _writer(engine)
    for s in _samples(3, seed=3):
        w.add(s, session_id=sid, episode_id=987_654_321)
    with pytest.raises(IntegrityError, match="episode_id"):
        w.flush()
    assert w.pending == 3 and w.written == 0
    w2 = _writer(engine)
    w2.add(_samples(1, seed=3)[0], session_id=123_456_789)
    with pytest.raises(IntegrityError, match="session_id"):
        w2.flush()
    assert _stored(engine, sid) == [] and _stored(engine, 123_456_789) == []


def test_a_locked_database_is_transient_and_the_retry_stores_each_tick_once(tmp_path: Path):
    url = migrate(f"sqlite:///{tmp_path / 'l.db'}")
    engine = make_engine(url)
    # The writer process waits for the lock as the engine's connections do: 50 ms here.
    event.listen(engine, "connect", lambda c, _r: c.execute("PRAGMA busy_timeout=50"))
    sid = _session(engine)
    w = _writer(engine)
    samples = _samples(40, seed=5)
    for s in samples[:20]:
        w.add(s, session_id=sid)
    assert w.flush() == 20
    lock = sqlite3.connect(tmp_path / "l.db", isolation_level=None)
    lock.execute("BEGIN IMMEDIATE")  # another writer holds the database
    for s in samples[20:]:
        w.add(s, session_id=sid)
    with pytest.raises(OperationalError, match="locked") as err:
        w.flush()
    assert is_transient(err.value) and w.pending == 20 and w.written == 20 and w.failing
    lock.execute("ROLLBACK")
    assert w.flush() == 20 and w.written == 40 and not w.failing
    w.close()
    assert [r[1] for r in _stored(engine, sid)] == list(range(40))
    lock.close()
    engine.dispose()


def test_the_process_killed_mid_flush_is_transient_and_a_new_one_takes_the_rows(
    tmp_path: Path,
):
    url = migrate(f"sqlite:///{tmp_path / 'k.db'}")
    engine = make_engine(url)
    sid = _session(engine)
    w = _writer(engine)
    samples = _samples(60, seed=6)
    for s in samples[:20]:
        w.add(s, session_id=sid)
    assert w.flush() == 20
    lock = sqlite3.connect(tmp_path / "k.db", isolation_level=None)
    lock.execute("BEGIN IMMEDIATE")  # the flush below waits in the process (busy timeout)
    for s in samples[20:40]:
        w.add(s, session_id=sid)
    errors: list[BaseException] = []

    def flush() -> None:
        try:
            w.flush()
        except BaseException as exc:
            errors.append(exc)

    t = threading.Thread(target=flush)
    t.start()
    handle = w._process
    while t.is_alive():  # kill whichever process the flush is talking to
        if (p := handle.proc) is not None and w.pending == 0:
            p.kill()
        t.join(0.05)
    lock.execute("ROLLBACK")
    lock.close()
    (exc,) = errors
    assert isinstance(exc, OperationalError) and is_transient(exc) and "gone" in str(exc)
    assert w.pending == 20 and w.written == 20  # the rows back in the buffer, in order
    for s in samples[40:]:
        w.add(s, session_id=sid)
    assert w.flush() == 40 and w.written == 60 and handle.started >= 2
    w.close()
    assert [r[1] for r in _stored(engine, sid)] == list(range(60))  # each tick once
    engine.dispose()


def test_in_memory_databases_and_other_methods_stay_in_process(tmp_path: Path):
    mem = make_engine("sqlite://")
    assert SampleWriter(mem, process=True).in_process
    file = make_engine(migrate(f"sqlite:///{tmp_path / 'c.db'}"))
    assert SampleWriter(file, process=True, method="core").in_process
    assert SampleWriter(file).in_process and not SampleWriter(file).eager
    mem.dispose()
    file.dispose()


def test_a_new_database_file_gets_16_kib_pages_an_old_one_keeps_its_own(tmp_path: Path):
    old = tmp_path / "old.db"
    c = sqlite3.connect(old)
    c.execute("CREATE TABLE t (x)")  # created with SQLite's default 4 KiB pages
    c.close()
    for path, size in ((tmp_path / "new.db", 16384), (old, 4096)):
        eng = make_engine(f"sqlite:///{path}")
        with eng.connect() as conn:
            assert conn.exec_driver_sql("PRAGMA page_size").scalar() == size
            assert conn.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
        eng.dispose()


def test_references_of_many_sessions_in_one_batch(engine: Engine):
    # More distinct ids than one reference query takes (sqlite_process._IDS_PER_QUERY).
    sids = [_session(engine) for _ in range(620)]
    sample = _samples(1, seed=8)[0]
    w = _writer(engine)
    for sid in [*sids, 987_654_321]:
        w.add(sample, session_id=sid)
    with pytest.raises(IntegrityError, match=r"session_id \[987654321\]"):
        w.flush()
    ok = _writer(engine)
    for sid in sids:
        ok.add(sample, session_id=sid)
    assert ok.flush() == 620 and all(len(_stored(engine, sid)) == 1 for sid in sids[::97])
