"""The crowd trainer's database edge: versions, their evaluations and the trainer's lease.

Everything here is a short synchronous transaction on an engine (the trainer's process
runs them; the API reads versions through :func:`current_version` and
:func:`list_versions` in its thread pool).

Versions are numbered 1, 2, … per scope, unique by ``(scope, number)``: two trainers that
raced to store the same rebuild cannot both succeed (:func:`insert_version` returns None
for the loser), and a trainer that restarts continues from the newest stored version
(its data window begins where that one's ended). The lease (:func:`hold_lease`) makes the
race rare: one holder at a time, renewed as it works, taken over once it lapses.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any

from sqlalchemy import Engine, select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from backend.storage.models import (
    CrowdLease,
    CrowdVersion,
    CrowdVersionStatus,
    Evaluation,
    EvaluationStatus,
    Policy,
)

UNDECIDED = (CrowdVersionStatus.TRAINED, CrowdVersionStatus.EVALUATING)
LEASE_NAME = "crowd-trainer"


def latest_version(db: Session, scope: str) -> CrowdVersion | None:
    """The scope's highest-numbered version, whatever its status."""
    return db.scalars(
        select(CrowdVersion)
        .where(CrowdVersion.scope == scope)
        .order_by(CrowdVersion.number.desc())
        .limit(1)
    ).first()


def current_version(db: Session, scope: str) -> CrowdVersion | None:
    """The scope's current crowd policy: its highest-numbered promoted version."""
    return db.scalars(
        select(CrowdVersion)
        .where(CrowdVersion.scope == scope, CrowdVersion.status == CrowdVersionStatus.PROMOTED)
        .order_by(CrowdVersion.number.desc())
        .limit(1)
    ).first()


def list_versions(db: Session, scope: str) -> list[CrowdVersion]:
    """Every version of the scope, oldest first."""
    return list(
        db.scalars(
            select(CrowdVersion).where(CrowdVersion.scope == scope).order_by(CrowdVersion.number)
        )
    )


def undecided_versions(db: Session, scope: str) -> list[CrowdVersion]:
    """Versions stored but not yet judged (a trainer stopped before it finished them)."""
    return list(
        db.scalars(
            select(CrowdVersion)
            .where(CrowdVersion.scope == scope, CrowdVersion.status.in_(UNDECIDED))
            .order_by(CrowdVersion.number)
        )
    )


@dataclass(frozen=True)
class NewVersion:
    """What :func:`insert_version` stores (the policy row and the lineage)."""

    scope: str
    number: int
    parent: CrowdVersion | None
    kind: str
    params: dict[str, Any]
    snapshot: bytes
    points_seen: int
    mode: str
    threshold: float
    applied_mode: str
    after_sample_id: int
    through_sample_id: int
    first_wall_time: float | None
    last_wall_time: float | None
    pairs_total: int
    pairs_new: int
    pairs_held: int
    training_points: int
    demonstrators: list[dict[str, Any]]
    train_seconds: float
    meta: dict[str, Any]


def insert_version(engine: Engine, v: NewVersion, now: float) -> int | None:
    """Store the version's policy and lineage row in one transaction (created at ``now``,
    Unix seconds on the trainer's clock); its id, or None if another trainer stored this
    scope's version ``number`` first."""
    created = datetime.fromtimestamp(now, UTC)
    with Session(engine) as db:
        policy = Policy(
            name=f"crowd {v.scope} v{v.number}",
            kind=v.kind,
            params=v.params,
            snapshot=v.snapshot,
            points_seen=v.points_seen,
            parent_id=None if v.parent is None else v.parent.policy_id,
            meta={"crowd": {"scope": v.scope, "version": v.number}, **v.meta},
            created_at=created,
        )
        row = CrowdVersion(
            scope=v.scope,
            number=v.number,
            policy=policy,
            parent_id=None if v.parent is None else v.parent.id,
            status=CrowdVersionStatus.TRAINED,
            mode=v.mode,
            threshold=v.threshold,
            applied_mode=v.applied_mode,
            learner_kind=v.kind,
            after_sample_id=v.after_sample_id,
            through_sample_id=v.through_sample_id,
            first_wall_time=v.first_wall_time,
            last_wall_time=v.last_wall_time,
            pairs_total=v.pairs_total,
            pairs_new=v.pairs_new,
            pairs_held=v.pairs_held,
            training_points=v.training_points,
            participants=sum(d["pairs"] > 0 for d in v.demonstrators),
            demonstrators=v.demonstrators,
            train_seconds=round(v.train_seconds, 3),
            created_at=created,
        )
        db.add(row)
        try:
            db.commit()
        except IntegrityError:
            db.rollback()
            return None
        return row.id


def start_evaluation(engine: Engine, version_id: int, task: str) -> tuple[int, bytes]:
    """Mark the version as being evaluated and give it a running evaluation row (its
    earlier one again, if a stopped trainer left it); (evaluation id, policy snapshot)."""
    with Session(engine) as db, db.begin():
        v = db.get(CrowdVersion, version_id)
        assert v is not None
        ev = None if v.evaluation_id is None else db.get(Evaluation, v.evaluation_id)
        if ev is None:
            ev = Evaluation(policy_id=v.policy_id, task=task)
            db.add(ev)
        ev.status, ev.progress, ev.result, ev.error = EvaluationStatus.RUNNING, 0.0, None, None
        db.flush()
        v.evaluation_id = ev.id
        v.status = CrowdVersionStatus.EVALUATING
        return ev.id, bytes(v.policy.snapshot)


def evaluation_progress(engine: Engine, evaluation_id: int, progress: float) -> None:
    with Session(engine) as db, db.begin():
        db.execute(
            update(Evaluation).where(Evaluation.id == evaluation_id).values(progress=progress)
        )


def finish_evaluation(
    engine: Engine,
    version_id: int,
    *,
    successes: int | None,
    trials: int | None,
    result: dict[str, Any] | None,
    hcc_rate: float | None,
    error: str | None,
) -> None:
    """Store the version's field test (or its failure: the version is then ``failed``)."""
    now = datetime.now(UTC)
    with Session(engine) as db, db.begin():
        v = db.get(CrowdVersion, version_id)
        assert v is not None and v.evaluation_id is not None
        ev = db.get(Evaluation, v.evaluation_id)
        assert ev is not None
        ev.finished_at = now
        if error is not None:
            ev.status, ev.error = EvaluationStatus.FAILED, error
            v.status, v.decided_at = CrowdVersionStatus.FAILED, now
            v.decision = {"promote": False, "reason": f"evaluation failed: {error}"}
            return
        ev.status, ev.progress, ev.result = EvaluationStatus.DONE, 1.0, result
        v.successes, v.trials = successes, trials
        v.success_rate = None if not trials else successes / trials  # type: ignore[operator]
        v.hcc_rate = hcc_rate


def decide_version(engine: Engine, version_id: int, promote: bool, decision: dict) -> None:
    """Promote or reject an evaluated version."""
    with Session(engine) as db, db.begin():
        v = db.get(CrowdVersion, version_id)
        assert v is not None
        v.status = CrowdVersionStatus.PROMOTED if promote else CrowdVersionStatus.REJECTED
        v.decision = decision
        v.decided_at = datetime.now(UTC)


def hold_lease(engine: Engine, holder: str, now: float, seconds: float) -> bool:
    """Take or renew the trainer's lease until ``now + seconds``; False while another
    holder's lease runs."""
    with Session(engine) as db:
        res = db.execute(
            update(CrowdLease)
            .where(
                CrowdLease.name == LEASE_NAME,
                (CrowdLease.holder == holder) | (CrowdLease.expires_at < now),
            )
            .values(holder=holder, expires_at=now + seconds)
        )
        if res.rowcount:
            db.commit()
            return True
        db.rollback()
        if db.get(CrowdLease, LEASE_NAME) is not None:
            return False
        db.add(CrowdLease(name=LEASE_NAME, holder=holder, expires_at=now + seconds))
        try:
            db.commit()
        except IntegrityError:  # another one inserted it first
            db.rollback()
            return False
        return True


def release_lease(engine: Engine, holder: str) -> None:
    """Give the lease up (a clean stop: the next trainer need not wait for it to lapse)."""
    with Session(engine) as db, db.begin():
        db.execute(
            update(CrowdLease)
            .where(CrowdLease.name == LEASE_NAME, CrowdLease.holder == holder)
            .values(expires_at=0.0)
        )
