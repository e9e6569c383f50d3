"""A short soak (``bench.soak``): a real server with a 1 s reconnect grace period, bots that
join, drop the connection (abruptly or cleanly), stay away within or past the grace period,
rejoin and now and then end their session and start another. Afterwards every action the
server acknowledged is in the log exactly once (its seq in one row's ``info.action_seqs``),
applied actions name their frame, no session's ticks have gaps, and the server's memory
stayed bounded. The checker itself is shown to catch a missing and a duplicated action."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

import pytest
from service_client import migrate, pg_server
from sqlalchemy import create_engine, select, update

from backend.storage.models import PlaySession, SampleRecord
from bench.session_ramp import serve
from bench.soak import SoakRun, check_log, memory_trend, soak

__all__ = ["pg_server"]  # fixture

GRACE_S = 1.0
CASES = [
    pytest.param("sqlite", 3, 18.0, id="sqlite"),
    pytest.param("postgresql", 2, 10.0, id="postgresql"),
]


def _database(backend: str, tmp: Path, request: pytest.FixtureRequest) -> str:
    if backend == "sqlite":
        return migrate(f"sqlite:///{tmp / 'soak.db'}")
    return migrate(request.getfixturevalue("pg_server").create_database("rgame_soak"))


def _run(url: str, tmp: Path, bots: int, seconds: float) -> SoakRun:
    env = {"RGAME_RECONNECT_GRACE_SECONDS": str(GRACE_S)}
    # Leaving the block stops the server: its shutdown flushes every buffered tick.
    with serve(tmp, url, env=env, lifetime_s=seconds + 90) as server:
        return asyncio.run(
            soak(
                server.base,
                server.pid,
                sessions=bots,
                seconds=seconds,
                grace=GRACE_S,
                seed=11,
                sample_every=1.0,
                connected_s=(0.3, 2.5),
            )
        )


@pytest.mark.parametrize(("backend", "bots", "seconds"), CASES)
def test_every_acknowledged_action_is_logged_exactly_once(
    backend: str, bots: int, seconds: float, tmp_path: Path, request: pytest.FixtureRequest
) -> None:
    url = _database(backend, tmp_path, request)
    run = _run(url, tmp_path, bots, seconds)

    # The run exercised what it is about: drops of both kinds, rejoins within and past the
    # grace period, more than one session per bot.
    assert not run.errors, run.errors
    assert run.aborts >= 1 and run.closes >= bots
    assert run.rejoins_within_grace >= 1 and run.rejoins_after_grace >= 1
    assert run.connects >= 3 * bots
    assert len(run.sessions) == run.sessions_ended >= bots

    counts = check_log(url, run)
    assert counts["acked"] >= 2 * bots * seconds  # traffic, with a wide margin for load
    assert counts["missing"] == 0 and counts["duplicated"] == 0, counts
    assert counts["found_once"] == counts["acked"]
    assert counts["logged_before_ack_tick"] == 0
    # Each found action was either applied or superseded (how many of each depends on the
    # machine's load: late answers come in two to a tick).
    assert counts["applied"] > 0 and counts["applied"] + counts["superseded"] == counts["acked"]
    assert counts["applied_with_other_frame"] == 0
    assert counts["duplicate_acks"] == 0 and counts["sessions_with_tick_gaps"] == 0

    # Memory stayed bounded while sessions came and went.
    mem = memory_trend(run.memory, warmup_s=seconds / 5)
    assert mem["samples"] >= 5
    assert mem["rss_mb_max"] < mem["rss_mb_after_warmup"] + 100, mem

    # The checker is not blind: an acked action the log lacks, and one it holds twice.
    log = run.sessions[0]
    some_seq = next(iter(log.acks))
    log.acks[10**9] = (0, 0)
    engine = create_engine(url)
    try:
        with engine.begin() as conn:
            sid = conn.scalar(select(PlaySession.id).where(PlaySession.public_id == log.public_id))
            row = conn.execute(
                select(SampleRecord.id, SampleRecord.info)
                .where(SampleRecord.session_id == sid)
                .order_by(SampleRecord.tick.desc())
                .limit(1)
            ).one()
            info = dict(row.info or {})
            info["action_seqs"] = [*info.get("action_seqs", []), some_seq]
            conn.execute(update(SampleRecord).where(SampleRecord.id == row.id).values(info=info))
    finally:
        engine.dispose()
    tampered = check_log(url, run)
    assert tampered["missing"] == 1 and tampered["duplicated"] == 1
    assert tampered["found_once"] == counts["found_once"] - 1


def test_memory_trend_tells_a_leak_from_noise() -> None:
    # A deterministic zig-zag around 200 MB (sessions coming and going) is flat; the same
    # with 1 MB/min added is not, and its slope is recovered.
    noise = [(10.0 * i, 200.0 + (3.0 if i % 2 else -3.0), None, 1) for i in range(60)]
    flat = memory_trend(noise, warmup_s=0)
    assert flat["flat"] is True and abs(flat["rss_slope_mb_per_min"]) < 0.5
    leak = [(t, mb + t / 60.0, None, 1) for t, mb, _, _ in noise]
    grown = memory_trend(leak, warmup_s=0)
    assert grown["flat"] is False
    assert grown["rss_slope_mb_per_min"] == pytest.approx(1.0, abs=0.1)
    assert grown["second_half_flat"] is False
    # A server that warms up slowly, then plateaus, is flat over the second half only.
    plateau = [(t, mb + min(t, 300.0) / 10.0, None, 1) for t, mb, _, _ in noise]
    warm = memory_trend(plateau, warmup_s=0)
    assert warm["flat"] is False and warm["second_half_flat"] is True
    # the warm-up is left out of the fit
    assert memory_trend(leak, warmup_s=300)["samples"] == 30
    assert json.dumps(grown)  # JSON-able as the benchmark prints it
