"""The shootout challenge as a service: start a person's live shootout against a crowd
policy, and store its result when it is over.

:func:`start_shootout` builds the session through the registry like any play session (the
same admission control, ticking, logging, websocket and reconnects): its spec carries the
plan and the crowd policy's snapshot (:class:`~backend.sessions.factory.ShootoutSetup`), so
the platform is the two-robot :class:`~backend.sim.shootout.ShootoutSoccer`; the person's
own learner is a fresh one that never learns (``learning`` off: when the person lets go,
the default controller stops the robot; nothing is learned from a challenge). The
``shootouts`` row is written before the first tick; a task then waits for the session's
end and writes the score (:class:`~backend.loop.shootout.ShootoutMatch`): ``finished``
once every shot was played, ``abandoned`` if the session ended before (its shots so far
are kept).
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Awaitable, Callable
from datetime import UTC, datetime
from typing import Any

from sqlalchemy import update
from sqlalchemy.orm import Session, sessionmaker

from backend.loop.shootout import ShootoutMatch
from backend.sessions.factory import SessionSpec, ShootoutSetup
from backend.sessions.live import SHOOTOUT_OVER, LiveSession
from backend.sessions.registry import SessionRegistry
from backend.sim.shootout import ShootoutPlan, ShootoutScore
from backend.storage.models import Shootout, ShootoutState

log = logging.getLogger(__name__)

PERSON_LEARNER = "sogp"
"""The person's robot's learner kind: it only predicts (never updated, so never confident:
the default controller acts when the person lets go); the cheapest kind."""

_recorders: set[asyncio.Task[None]] = set()  # kept referenced until they finish


def shootout_spec(plan: ShootoutPlan, opponent: bytes, *, hold_max_age: int | None) -> SessionSpec:
    """The live session of a shootout: the person's game, human demonstrator, shot 0's
    seed, the shot as the trial, nothing learned."""
    setup = ShootoutSetup(plan, opponent)
    return SessionSpec(
        platform="aibo",
        task=setup.task,
        demonstrator="human",
        learner_kind=PERSON_LEARNER,
        learner_params={},
        tau=1.0,  # the never-trained learner never acts
        seed=plan.shot_seed(0),
        hold_max_age=hold_max_age,
        trial_seconds=plan.shot_seconds,
        learning=False,
        shootout=setup,
    )


def write_result(
    make: sessionmaker[Session], shootout_id: int, score: ShootoutScore, now: datetime
) -> None:
    """Store the score of shootout ``shootout_id`` (finished when every shot was played)."""
    state = ShootoutState.FINISHED if score.over else ShootoutState.ABANDONED
    with make() as db, db.begin():
        db.execute(
            update(Shootout)
            .where(Shootout.id == shootout_id)
            .values(
                state=state,
                shots=[o.to_dict() for o in score.outcomes],
                human_points=score.human_points,
                robot_points=score.robot_points,
                finished_at=now,
            )
        )


async def start_shootout(
    registry: SessionRegistry,
    plan: ShootoutPlan,
    opponent: bytes,
    *,
    user_id: int,
    account: str | None,
    row: Callable[[int], Shootout],
    run_db: Callable[..., Awaitable[Any]],
    make: sessionmaker[Session],
    hold_max_age: int | None,
    policy_id: int | None,
) -> tuple[LiveSession, int]:
    """Create the session and the ``shootouts`` row (``row(session_db_id)`` makes it);
    returns the live session and the row's id. Refusals are the registry's (admission:
    ``SessionLimitError`` / ``ServerFullError``; ``ValueError``; ``RuntimeError``)."""
    spec = shootout_spec(plan, opponent, hold_max_age=hold_max_age)
    live = await registry.create(spec, user_id, None, None, account=account)
    live.match = ShootoutMatch(plan)  # before the first join: the first tick is a shot's
    try:
        shootout_id = await run_db(_insert, make, row(live.db_id))
    except BaseException:
        await registry.end(live.public_id, reason="refused: the shootout was not stored")
        raise
    recording = _record_when_over(live, shootout_id, run_db, make)
    task = asyncio.get_running_loop().create_task(recording)
    _recorders.add(task)
    task.add_done_callback(_recorders.discard)
    log.info("shootout %d: session %s vs %s", shootout_id, live.public_id, policy_id)
    return live, shootout_id


def _insert(make: sessionmaker[Session], row: Shootout) -> int:
    with make() as db, db.begin():
        db.add(row)
        db.flush()
        return row.id


async def _record_when_over(
    live: LiveSession,
    shootout_id: int,
    run_db: Callable[..., Awaitable[Any]],
    make: sessionmaker[Session],
) -> None:
    await live.wait_ended()
    assert live.match is not None
    score = live.match.score
    try:
        await run_db(write_result, make, shootout_id, score, datetime.now(UTC))
    except Exception:  # the row stays "playing"; the API reads it as abandoned
        log.exception("shootout %d: storing the result failed", shootout_id)
        return
    log.info(
        "shootout %d %s: person %d, robot %d (%s)",
        shootout_id,
        "over" if live.end_reason == SHOOTOUT_OVER else f"ended ({live.end_reason})",
        score.human_points,
        score.robot_points,
        score.winner,
    )
