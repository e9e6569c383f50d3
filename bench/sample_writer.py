"""Throughput of the batched sample writer (``backend.storage.writer``) with the durability
settings production runs.

Run ``python -m bench.sample_writer [--postgres | --url URL] [--rows N] [--json]``. Against
a database migrated to head — default a fresh SQLite file in a temp directory, opened by
``backend.core.db.make_engine`` (``journal_mode=WAL``, ``synchronous=NORMAL``); with
``--postgres`` a throw-away PostgreSQL server on loopback with its defaults (``fsync``,
``synchronous_commit`` and ``full_page_writes`` on: every commit is flushed to disk), from
``tests/db_servers.py``; ``--url`` any other — it measures, in the same run:

* ``add`` — :meth:`SampleWriter.add` alone (what a tick costs the event loop);
* ``unbatched`` — the baseline: one transaction per tick (``flush`` after every ``add``,
  SQLAlchemy Core INSERT);
* ``core batched`` — SQLAlchemy Core executemany of dicts, one transaction per
  ``--batch-size`` rows (default 1024);
* ``batched`` — the writer's path for the database (``sqlite``: the driver's executemany
  of a prepared INSERT; ``copy``: PostgreSQL binary COPY straight into ``samples``), same
  batch size, ``add`` and ``flush`` on one thread;
* ``previous`` — the same sustained run (below) by the writer and schema of commit
  ``--previous`` (default 5c43b42, before issue 21's logging work: a tuple per row, COPY
  through a staging table, per-row foreign keys and jsonb on PostgreSQL), its ``backend/``
  and migrations taken from git and run in a subprocess on a database of its own on the
  same server;
* ``sustained`` — the headline: the service's arrangement, ``add`` on this thread (``--rows``
  ticks of ``--sessions`` interleaved sessions, default 300 000 of 60, several seconds; no
  tick while the writer is :attr:`~SampleWriter.held`), flushes in a worker thread whenever
  due as the registry runs them (its poll, 0.1 s, and GIL switch interval, 1 ms; the
  service's batch size and bound), until every row is committed. Also the CPU it took per
  row in this process and, for the throw-away PostgreSQL server, in the server. On SQLite
  the service's writer runs its INSERTs in the SQLite writer process
  (``write_sqlite_process``; its CPU per row is ``writer_process_cpu_us_per_row``), and the
  same run is repeated by the writer in this process (``in_process_*``), the lever's
  baseline in the same bench run.

The ticks are those of a real AIBO + UGS loop (24-D perception, 10-D actions, its ``info``
every tick and its ``sim_state`` snapshot every 30th), a demonstration on two ticks of
three. Finally ``held``: a writer whose database never answers, filled until
:attr:`SampleWriter.held` (what makes the sessions stop ticking), says how much memory its
buffer holds then.

It prints rows per second, the ratios to unbatched, and the load; with ``--json`` one JSON
object as the last line::

    {"backend", "method", "durability", "rows", "sessions", "batch_size",
     "add_rows_per_s", "unbatched_rows_per_s", "core_batched_rows_per_s",
     "batched_rows_per_s", "batched_vs_unbatched", "previous_rev",
     "previous_rows_per_s", "previous_client_cpu_us_per_row",
     "previous_server_cpu_us_per_row", "sustained_rows_per_s", "sustained_vs_previous",
     "sustained_vs_unbatched", "sqlite_samples_per_s" | "postgres_samples_per_s",
     "client_cpu_us_per_row", "server_cpu_us_per_row", "held_waits", "writer_process",
     "writer_process_cpu_us_per_row", "in_process_rows_per_s",
     "in_process_client_cpu_us_per_row", "sessions_at_30hz",
     "held_at_rows", "held_buffer_mb", "held_bytes_per_row", "load_1min", "target_met"}
"""

from __future__ import annotations

import argparse
import contextlib
import inspect
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
import tracemalloc
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
from alembic import command
from alembic.config import Config
from sqlalchemy import Engine, func, select, text
from sqlalchemy.orm import Session

from backend.core.config import Settings
from backend.core.db import make_engine
from backend.loop import Sample, Source
from backend.sessions.factory import SessionSpec, build_loop
from backend.sessions.registry import SessionRegistry
from backend.sim.platform import TICK_HZ
from backend.storage.models import PlaySession, SampleRecord
from backend.storage.writer import SampleWriter
from bench.process_tree import descendants

REPO = Path(__file__).resolve().parents[1]
TARGET = 100_000  # samples/s (issue 21)
PREVIOUS_REV = "5c43b42"  # main before issue 21's logging work
POOL = 5_000  # distinct ticks; sessions replay them with their own session id
_SERVICE = Settings.model_fields
# The registry's flush loop: how often it asks the writer whether a flush is due, and the
# GIL switch interval it sets (backend.sessions.registry.SessionRegistry defaults).
_REGISTRY = inspect.signature(SessionRegistry).parameters
FLUSH_POLL: float = _REGISTRY["flush_poll"].default
SWITCH_INTERVAL: float = _REGISTRY["switch_interval"].default


def _samples(n: int, seed: int = 0) -> list[Sample]:
    """``n`` ticks shaped like the service's: a real AIBO + UGS loop's perception, actions,
    ``info`` and ``sim_state`` (every 30th tick), a demonstration on two ticks of three."""
    loop, _, _ = build_loop(SessionSpec(platform="aibo", task="ugs", demonstrator="hgc", seed=seed))
    real = [loop.tick() for _ in range(min(n, 90))]
    snapshot = next(r.sim_state for r in real if r.sim_state is not None)
    rng = np.random.default_rng(seed)
    t0 = time.time()
    out = []
    for t in range(n):
        r = real[t % len(real)]
        demo = t % 3 != 0
        info = {**r.info, "tick": t, "time": t / TICK_HZ}
        if demo:
            info |= {"action_seqs": [t], "demonstrator_seq": t}
        out.append(
            Sample(
                tick=t,
                episode=0,
                nominal_time=t / TICK_HZ,
                wall_time=t0 + t / TICK_HZ,
                perception=r.perception + rng.normal(0, 1e-3, r.perception.shape),
                demonstrator_action=rng.uniform(-1, 1, r.applied_action.shape) if demo else None,
                demonstrator_frame=t - 2 if demo else None,
                learner_action=r.learner_action,
                learner_confidence=float(rng.random()),
                source=Source.DEMONSTRATOR if demo else r.source,
                confidence=1.0 if demo else r.confidence,
                intervention=False,
                demonstration_requested=False,
                applied_action=r.applied_action,
                learned=demo,
                sim_version=r.sim_version,
                sim_state=snapshot if t % 30 == 0 else None,
                info=info,
            )
        )
    return out


def _new_sessions(engine: Engine, n: int) -> list[int]:
    with Session(engine) as db:
        rows = [PlaySession(platform="aibo", learner_kind="sogp") for _ in range(n)]
        db.add_all(rows)
        db.commit()
        return [s.id for s in rows]


def _rate(engine: Engine, samples: list[Sample], **writer: Any) -> float:
    """Rows/s of add + flush-when-due + close for ``samples`` into a fresh session."""
    (sid,) = _new_sessions(engine, 1)
    w = SampleWriter(engine, **writer)
    t0 = time.perf_counter()
    for s in samples:
        if w.add(s, session_id=sid):
            w.flush()
    w.close()
    return len(samples) / (time.perf_counter() - t0)


def _add_rate(engine: Engine, samples: list[Sample]) -> float:
    w = SampleWriter(engine, batch_size=len(samples) + 1, max_pending=len(samples) + 1)
    t0 = time.perf_counter()
    for s in samples:
        w.add(s, session_id=1)
    return len(samples) / (time.perf_counter() - t0)


def _cpu_seconds(server: int | None) -> dict[int, float]:
    """CPU seconds so far of the database server ``server`` (its postmaster's pid) and of
    every process it runs (the backends come and go), by pid."""
    if server is None:
        return {}
    tick = os.sysconf("SC_CLK_TCK")
    out = {}
    for pid in (server, *descendants(server)):
        with contextlib.suppress(OSError, IndexError, ValueError):
            fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
            out[pid] = (int(fields[11]) + int(fields[12])) / tick
    return out


def _server_cpu(before: dict[int, float], after: dict[int, float]) -> float:
    # A backend started meanwhile counts from 0; one that ended meanwhile is lost (the
    # writer's pooled connections live through the run).
    return sum(t - before.get(pid, 0.0) for pid, t in after.items())


def _sustained(
    engine: Engine,
    samples: list[Sample],
    sessions: int,
    server: int | None,
    process: bool | None = None,
) -> dict[str, Any]:
    """The service's arrangement: ``add`` here for ``sessions`` interleaved sessions, a
    worker thread flushing whenever due at the registry's poll and with its GIL switch
    interval, until every row is committed. ``process``: the SQLite writer process
    (None: the service's ``write_sqlite_process``; an older commit's writer has none)."""
    sids = _new_sessions(engine, sessions)
    if process is None:
        process = bool(getattr(_SERVICE.get("write_sqlite_process"), "default", False))
    kw = {"process": process} if "process" in inspect.signature(SampleWriter).parameters else {}
    w = SampleWriter(engine, **kw)  # the service's batch size, interval and bound
    child = getattr(w, "_process", None)
    if child is not None:
        w.wait_ready()  # as in the service, started long before the sessions log
    done = threading.Event()
    errors: list[BaseException] = []

    def flusher() -> None:
        try:
            while not done.wait(FLUSH_POLL):
                if w.due():
                    w.flush()
                    while hasattr(w, "due_again") and w.due_again():  # as the registry does
                        w.flush()
            w.close()
        except BaseException as exc:  # reported below
            errors.append(exc)

    t = threading.Thread(target=flusher)
    held = 0
    switch = sys.getswitchinterval()
    sys.setswitchinterval(SWITCH_INTERVAL)
    try:
        c0, s0 = time.process_time(), _cpu_seconds(server)
        t0 = time.perf_counter()
        t.start()
        for s in samples:
            for sid in sids:
                while w.held:  # as the sessions do: no tick while the buffer is at its bound
                    held += 1
                    time.sleep(0.001)
                w.add(s, session_id=sid)
        done.set()
        t.join()
        wall = time.perf_counter() - t0
        cpu, server_cpu = time.process_time() - c0, _server_cpu(s0, _cpu_seconds(server))
        # the writer process's, as it reported after its last commit, start-up excluded
        writer_cpu = 0.0 if child is None else child.cpu_seconds - child.ready_cpu_seconds

    finally:
        sys.setswitchinterval(switch)
    if errors:
        raise errors[0]
    rows = len(samples) * sessions
    with Session(engine) as db:
        stored = db.scalar(
            select(func.count()).select_from(SampleRecord).where(SampleRecord.session_id.in_(sids))
        )
    if stored != rows:
        raise RuntimeError(f"{stored} rows stored of {rows}")
    return {
        "rate": rows / wall,
        "client_cpu_us": cpu / rows * 1e6,
        "server_cpu_us": None if server is None else server_cpu / rows * 1e6,
        "held_waits": held,
        "writer_process_cpu_us": None
        if child is None or child.started == 0
        else writer_cpu / rows * 1e6,
    }


def _held_memory(engine: Engine, samples: list[Sample]) -> dict[str, Any]:
    """Fill a writer whose flushes never run (the database not answering) until it is
    held, as the sessions would; the memory its buffer then holds (every allocation still
    alive, by tracemalloc)."""
    w = SampleWriter(engine)
    n = 0
    tracemalloc.start()
    try:
        base = tracemalloc.get_traced_memory()[0]
        while not w.held:
            w.add(samples[n % len(samples)], session_id=1)
            n += 1
        size = tracemalloc.get_traced_memory()[0] - base
    finally:
        tracemalloc.stop()
    return {"held_at_rows": n, "bytes": size}


def previous_child(
    root: str, url: str, per: int, sessions: int, server: int | None
) -> dict[str, Any]:
    """In the subprocess of :func:`_previous` (``backend`` imported from ``root``, an older
    commit's): migrate ``url`` with that commit's migrations and run :func:`_sustained`."""
    import backend

    assert Path(backend.__file__).resolve().is_relative_to(Path(root).resolve()), backend.__file__
    cfg = Config(str(Path(root) / "alembic.ini"))
    cfg.set_main_option("sqlalchemy.url", url.replace("%", "%%"))
    cfg.attributes["configure_logger"] = False
    command.upgrade(cfg, "head")
    engine = make_engine(url)
    try:
        return _sustained(engine, _samples(per), sessions, server)
    finally:
        engine.dispose()


def _previous(rev: str, url: str, per: int, sessions: int, server: int | None) -> dict[str, Any]:
    """:func:`_sustained` by commit ``rev``'s writer and schema (its ``backend/``,
    ``migrations/`` and ``alembic.ini`` from git, in a subprocess) into ``url``."""
    with tempfile.TemporaryDirectory() as tmp:
        tar = subprocess.run(
            ["git", "-C", str(REPO), "archive", "--format=tar", rev, "backend", "migrations",
             "alembic.ini"],
            capture_output=True,
            check=True,
        ).stdout  # fmt: skip
        subprocess.run(["tar", "-x", "-C", tmp], input=tar, check=True)
        code = (
            "import json, sys\n"
            "from bench.sample_writer import previous_child\n"
            "print(json.dumps(previous_child(*json.loads(sys.argv[1]))))"
        )
        # cwd first on sys.path: that commit's backend; this checkout's bench after it.
        out = subprocess.run(
            [sys.executable, "-c", code, json.dumps([tmp, url, per, sessions, server])],
            cwd=tmp,
            env={**os.environ, "PYTHONPATH": str(REPO)},
            capture_output=True,
            text=True,
            check=True,
        )
    return json.loads(out.stdout.strip().splitlines()[-1])


def _durability(engine: Engine) -> str:
    with engine.connect() as conn:
        if engine.dialect.name == "sqlite":
            mode = conn.exec_driver_sql("PRAGMA journal_mode").scalar()
            sync = {0: "OFF", 1: "NORMAL", 2: "FULL", 3: "EXTRA"}.get(
                conn.exec_driver_sql("PRAGMA synchronous").scalar(), "?"
            )
            return f"journal_mode={mode}, synchronous={sync}"
        if engine.dialect.name == "postgresql":
            names = ("fsync", "synchronous_commit", "full_page_writes", "wal_level")
            return ", ".join(f"{n}={conn.execute(text(f'SHOW {n}')).scalar()}" for n in names)
    return "?"


def measure(
    url: str,
    rows: int = 300_000,
    sessions: int = 60,
    batch_size: int = 1024,
    server: int | None = None,
    previous_url: str | None = None,
    previous_rev: str = PREVIOUS_REV,
) -> dict[str, Any]:
    """Every figure of the module docstring for the database at ``url`` (migrated here);
    ``server``: the pid of the database server's postmaster, for its CPU per row;
    ``previous_url``: an empty database on the same server for commit ``previous_rev``'s
    writer (None: not measured)."""
    cfg = Config(str(REPO / "alembic.ini"))
    cfg.set_main_option("sqlalchemy.url", url.replace("%", "%%"))
    cfg.attributes["configure_logger"] = False
    command.upgrade(cfg, "head")
    engine = make_engine(url)
    try:
        per = max(1, min(POOL, rows // sessions))
        pool = _samples(max(per, 20_000))
        head = pool[:20_000]
        add = max(_add_rate(engine, head) for _ in range(3))
        n_base = 1_000
        unbatched = _rate(engine, head[:n_base], batch_size=1, method="core")
        core = _rate(engine, head, batch_size=batch_size, method="core")
        fast = _rate(engine, head, batch_size=batch_size)
        prev = (
            None
            if previous_url is None
            else _previous(previous_rev, previous_url, per, sessions, server)
        )
        sus = _sustained(engine, pool[:per], sessions, server)
        # The same run by the in-process writer (the lever's baseline), when the service
        # uses the SQLite writer process.
        inproc = (
            _sustained(engine, pool[:per], sessions, server, process=False)
            if sus["writer_process_cpu_us"] is not None
            else None
        )
        held = _held_memory(engine, head)
        method = SampleWriter(engine).method
        durability = _durability(engine)
    finally:
        engine.dispose()
    backend = engine.dialect.name
    rate = sus["rate"]
    return {
        "backend": backend,
        "method": method,
        "durability": durability,
        "rows": per * sessions,
        "sessions": sessions,
        "batch_size": batch_size,
        "service_batch_size": _SERVICE["write_batch_size"].default,
        "add_rows_per_s": round(add),
        "unbatched_rows_per_s": round(unbatched),
        "core_batched_rows_per_s": round(core),
        "batched_rows_per_s": round(fast),
        "batched_vs_unbatched": round(fast / unbatched, 1),
        "previous_rev": None if prev is None else previous_rev,
        "previous_rows_per_s": None if prev is None else round(prev["rate"]),
        "previous_client_cpu_us_per_row": None if prev is None else round(prev["client_cpu_us"], 2),
        "previous_server_cpu_us_per_row": None
        if prev is None or prev["server_cpu_us"] is None
        else round(prev["server_cpu_us"], 2),
        "sustained_rows_per_s": round(rate),
        "sustained_vs_previous": None if prev is None else round(rate / prev["rate"], 2),
        "sustained_vs_unbatched": round(rate / unbatched, 1),
        f"{'postgres' if backend == 'postgresql' else backend}_samples_per_s": round(rate),
        "client_cpu_us_per_row": round(sus["client_cpu_us"], 2),
        "server_cpu_us_per_row": None
        if sus["server_cpu_us"] is None
        else round(sus["server_cpu_us"], 2),
        "held_waits": sus["held_waits"],
        "writer_process": sus["writer_process_cpu_us"] is not None,
        "writer_process_cpu_us_per_row": None
        if sus["writer_process_cpu_us"] is None
        else round(sus["writer_process_cpu_us"], 2),
        "in_process_rows_per_s": None if inproc is None else round(inproc["rate"]),
        "in_process_client_cpu_us_per_row": None
        if inproc is None
        else round(inproc["client_cpu_us"], 2),
        "sessions_at_30hz": round(rate / TICK_HZ),
        "held_at_rows": held["held_at_rows"],
        "held_buffer_mb": round(held["bytes"] / 2**20, 1),
        "held_bytes_per_row": round(held["bytes"] / held["held_at_rows"]),
        "load_1min": round(os.getloadavg()[0], 2),
        "target_met": rate >= TARGET,
    }


@contextlib.contextmanager
def durable_postgres() -> Iterator[tuple[Callable[[], str], int | None]]:
    """A throw-away PostgreSQL server with production durability (``tests/db_servers.py``,
    ``durable=True``): a function making a fresh database (its URL) and the server's
    postmaster pid."""
    from bench.session_ramp import db_servers, postgres_pids

    with db_servers().running_postgres(durable=True) as server:
        pids = postgres_pids(server)
        yield (lambda: server.create_database("rgame_bench")), pids[0] if pids else None


def _print(r: dict[str, Any]) -> None:
    b = r["batch_size"]
    print(f"backend: {r['backend']} ({r['method']}; {r['durability']}), load {r['load_1min']}")
    print(f"add only                 {r['add_rows_per_s']:>9} rows/s")
    print(f"unbatched (core)         {r['unbatched_rows_per_s']:>9} rows/s   1.0x")
    print(f"batched core ({b:>4})      {r['core_batched_rows_per_s']:>9} rows/s")
    print(
        f"batched {r['method']:<6} ({b:>4})    {r['batched_rows_per_s']:>9} rows/s   "
        f"{r['batched_vs_unbatched']}x"
    )
    server = r["server_cpu_us_per_row"]
    if r["previous_rows_per_s"] is not None:
        server_prev = r["previous_server_cpu_us_per_row"]
        print(
            f"previous ({r['previous_rev']})       {r['previous_rows_per_s']:>9} rows/s   "
            f"{r['previous_rows_per_s'] / r['unbatched_rows_per_s']:.1f}x   CPU "
            f"{r['previous_client_cpu_us_per_row']} us/row here"
            + ("" if server_prev is None else f", {server_prev} us/row in the server")
        )
    print(
        f"sustained ({r['sessions']} sessions) {r['sustained_rows_per_s']:>9} rows/s   "
        f"{r['sustained_vs_unbatched']}x   = {r['sessions_at_30hz']} sessions at 30 Hz; CPU "
        f"{r['client_cpu_us_per_row']} us/row here"
        + ("" if server is None else f", {server} us/row in the server")
    )
    if r["writer_process"]:
        print(
            f"  of which in the SQLite writer process {r['writer_process_cpu_us_per_row']} "
            f"us/row; in-process writer (same run) {r['in_process_rows_per_s']:>9} rows/s, "
            f"CPU {r['in_process_client_cpu_us_per_row']} us/row"
        )
    print(
        f"held at {r['held_at_rows']} rows: buffer {r['held_buffer_mb']} MB "
        f"({r['held_bytes_per_row']} B/row)"
    )


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m bench.sample_writer", description=__doc__)
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--url", help="database URL (default: a temp SQLite file)")
    where.add_argument(
        "--postgres", action="store_true", help="a throw-away durable PostgreSQL server"
    )
    parser.add_argument("--rows", type=int, default=300_000, help="rows of the sustained run")
    parser.add_argument("--sessions", type=int, default=60)
    parser.add_argument("--batch-size", type=int, default=1024)
    parser.add_argument(
        "--previous",
        default=PREVIOUS_REV,
        help=f"git revision whose writer is measured beside (default {PREVIOUS_REV}), or "
        "'none' (with --url: never)",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object last")
    args = parser.parse_args()
    if args.rows < 1 or args.batch_size < 1 or args.sessions < 1:
        parser.error("--rows, --sessions and --batch-size must be >= 1")
    kw: dict[str, Any] = {
        "rows": args.rows,
        "sessions": args.sessions,
        "batch_size": args.batch_size,
        "previous_rev": args.previous,
    }
    prev = args.previous if args.previous != "none" else None
    if args.postgres:
        with durable_postgres() as (new_database, pid):
            url = new_database()
            r = measure(url, server=pid, previous_url=prev and new_database(), **kw)
    elif args.url:
        r = measure(args.url, **kw)
    else:
        with tempfile.TemporaryDirectory() as tmp:
            r = measure(
                f"sqlite:///{Path(tmp) / 'bench.db'}",
                previous_url=prev and f"sqlite:///{Path(tmp) / 'previous.db'}",
                **kw,
            )
    _print(r)
    if args.json:
        print(json.dumps(r))


if __name__ == "__main__":
    main()
