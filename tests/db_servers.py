"""Test database servers: a throw-away PostgreSQL server (SQLite needs none).

The PostgreSQL server is Debian's ``postgresql`` package run from a temp directory on
loopback (``initdb`` + ``pg_ctl`` from ``/usr/lib/postgresql/*/bin``), started once per test
run and removed afterwards. Nothing is installed here: ``scripts/ensure_postgres.sh`` (run by
``make test``) installs the package when the binaries are missing. Set
``RGAME_TEST_POSTGRES_URL`` to use an existing server instead.
"""

from __future__ import annotations

import atexit
import contextlib
import glob
import itertools
import os
import shutil
import socket
import subprocess
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from sqlalchemy import create_engine, text
from sqlalchemy.engine import make_url

PG_GLOB = "/usr/lib/postgresql/*/bin"
_counter = itertools.count()


def postgres_bindir() -> Path | None:
    """The newest installed PostgreSQL's bin directory (with initdb and pg_ctl), or None."""
    found = [Path(p) for p in glob.glob(PG_GLOB) if (Path(p) / "initdb").exists()]
    if not found:
        return None
    return max(found, key=lambda p: int(p.parent.name) if p.parent.name.isdigit() else 0)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class PostgresServer:
    """A running throw-away server; ``url`` points at its ``postgres`` database."""

    url: str
    bindir: Path | None = None
    root: Path | None = None
    opts: str = ""  # the postgres options it was started with (port, socket dir, ...)

    def _pg_ctl(self, *args: str) -> None:
        if self.bindir is None or self.root is None:
            raise RuntimeError("not a server started here (RGAME_TEST_POSTGRES_URL?)")
        cmd = [*_as_postgres(), str(self.bindir / "pg_ctl"), "-D", str(self.root / "data")]
        r = subprocess.run([*cmd, *args], capture_output=True, text=True, timeout=120)
        if r.returncode:
            raise RuntimeError(f"pg_ctl {' '.join(args)} failed: {r.stdout}{r.stderr}")

    def halt(self, mode: str = "fast") -> None:
        """Stop the server but keep its data (``pg_ctl stop -m mode``), for fault tests;
        :meth:`restart` brings it back on the same port."""
        self._pg_ctl("-m", mode, "-w", "-t", "60", "stop")

    def restart(self) -> None:
        """Start a server stopped by :meth:`halt` again, same data, same port."""
        assert self.root is not None
        self._pg_ctl(
            "-l", str(self.root / "server.log"), "-o", self.opts, "-w", "-t", "60", "start"
        )

    def create_database(self, prefix: str = "rgame_test") -> str:
        """A new, empty database; returns its URL."""
        name = f"{prefix}_{os.getpid()}_{next(_counter)}"
        engine = create_engine(self.url, isolation_level="AUTOCOMMIT")
        try:
            with engine.connect() as conn:
                conn.execute(text(f'CREATE DATABASE "{name}"'))
        finally:
            engine.dispose()
        return make_url(self.url).set(database=name).render_as_string(hide_password=False)

    def stop(self) -> None:
        if self.bindir is None or self.root is None or not self.root.exists():
            return
        with contextlib.suppress(subprocess.SubprocessError, OSError):
            subprocess.run(
                [
                    *_as_postgres(),
                    str(self.bindir / "pg_ctl"),
                    "-D",
                    str(self.root / "data"),
                    "-m",
                    "immediate",
                    "-w",
                    "stop",
                ],
                check=False,
                capture_output=True,
                timeout=60,
            )
        shutil.rmtree(self.root, ignore_errors=True)


def _as_postgres() -> list[str]:
    # PostgreSQL refuses to run as root; Debian's package provides the postgres user.
    if hasattr(os, "geteuid") and os.geteuid() == 0:
        return ["runuser", "-u", "postgres", "--"]
    return []


def start_postgres(durable: bool = False) -> PostgresServer:
    """Start a server (or use ``RGAME_TEST_POSTGRES_URL``). Raises RuntimeError when no
    PostgreSQL is installed, with the command that installs it.

    By default durability is off (``fsync``, ``synchronous_commit`` and
    ``full_page_writes``): tests want speed, not crash safety. ``durable=True`` keeps
    PostgreSQL's defaults (every commit flushed to disk), which is what production runs and
    what the logging benchmarks measure."""
    external = os.environ.get("RGAME_TEST_POSTGRES_URL")
    if external:
        return PostgresServer(url=external)
    bindir = postgres_bindir()
    if bindir is None:
        raise RuntimeError(
            f"no PostgreSQL binaries under {PG_GLOB}: run scripts/ensure_postgres.sh "
            "(make test does) or set RGAME_TEST_POSTGRES_URL"
        )
    root = Path(tempfile.mkdtemp(prefix="rgame-pg-"))
    if _as_postgres():
        shutil.chown(root, "postgres", "postgres")
    data, log = root / "data", root / "server.log"
    run = [*_as_postgres()]

    def sh(*args: str) -> None:
        r = subprocess.run([*run, *args], capture_output=True, text=True, timeout=180)
        if r.returncode:
            detail = log.read_text() if log.exists() else ""
            raise RuntimeError(f"{args[0]} failed: {r.stdout}{r.stderr}{detail}")

    sh(
        str(bindir / "initdb"),
        "-D",
        str(data),
        "-U",
        "postgres",
        "--auth=trust",
        "-E",
        "UTF8",
        *(() if durable else ("--no-sync",)),
    )
    port = _free_port()
    opts = f"-p {port} -k {root} -c listen_addresses=127.0.0.1"
    if not durable:
        opts += " -c fsync=off -c synchronous_commit=off -c full_page_writes=off"
    try:
        sh(
            str(bindir / "pg_ctl"),
            "-D",
            str(data),
            "-l",
            str(log),
            "-o",
            opts,
            "-w",
            "-t",
            "60",
            "start",
        )
    except Exception:
        shutil.rmtree(root, ignore_errors=True)
        raise
    server = PostgresServer(
        url=f"postgresql+psycopg://postgres@127.0.0.1:{port}/postgres",
        bindir=bindir,
        root=root,
        opts=opts,
    )
    # Backstop for an interrupted run that skips fixture teardown; stop() is idempotent.
    atexit.register(server.stop)
    return server


@contextlib.contextmanager
def running_postgres(durable: bool = False) -> Iterator[PostgresServer]:
    server = start_postgres(durable)
    try:
        yield server
    finally:
        server.stop()
