"""bench.log_growth's wiring, on SQLite (the PostgreSQL run itself is ``python -m
bench.log_growth``: minutes and gigabytes): it takes its database from the durable server
as :func:`bench.sample_writer.durable_postgres` yields it and reports one step per size."""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from bench import log_growth


def test_run_measures_each_size_on_the_servers_new_database(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    url = f"sqlite:///{tmp_path / 'growth.db'}"
    made: list[str] = []

    @contextlib.contextmanager
    def server() -> Iterator[tuple[Callable[[], str], int | None]]:
        def new_database() -> str:
            made.append(url)
            return url

        yield new_database, None

    monkeypatch.setattr(log_growth, "durable_postgres", server)
    monkeypatch.setattr(log_growth, "_table_mb", lambda engine: 0.0)  # pg_inherits: PostgreSQL
    out = log_growth.run(max_rows=0, window=24, repeats=1)
    assert made == [url]
    (step,) = out["steps"]
    assert step["table_rows"] == 0 and step["samples_per_s"] > 0
    assert step["server_cpu_us_per_row"] is None and out["flat"] is False
    assert out["window_rows"] == 24 and out["max_rows"] == 0
