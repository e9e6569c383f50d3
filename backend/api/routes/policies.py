"""Saved policies (learners): save one from a live session, list, inspect its internals
(``learner.introspect()``), delete. Demonstrators see the policies of their own sessions
(another user's is 404, as a missing one); admins see all.

Database work stays off the event loop: plain ``def`` routes run in the thread pool, and
:func:`save_policy` (it awaits the live session's snapshot) hands its reads and its write
to the pool."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, HTTPException, Response, status
from pydantic import BaseModel, Field
from sqlalchemy import select
from sqlalchemy.orm import Session
from starlette.concurrency import run_in_threadpool

from backend.api.deps import (
    CurrentUser,
    RegistryDep,
    SessionDep,
    owned_session,
    policies_visible_to,
    visible_policy,
)
from backend.api.ids import PathRowId
from backend.api.timestamps import UtcDateTime
from backend.sessions.snapshot import learner_from_bytes
from backend.storage.models import (
    CrowdVersion,
    PlaySession,
    Policy,
    SessionState,
    Study,
    StudyCondition,
)

router = APIRouter(prefix="/api/policies", tags=["policies"])


class PolicySave(BaseModel):
    session_id: str = Field(max_length=64)
    name: str | None = Field(None, max_length=128)


class PolicyOut(BaseModel):
    id: int
    name: str | None
    kind: str
    params: dict[str, Any]
    points_seen: int
    session_id: str | None
    parent_id: int | None
    created_at: UtcDateTime | None
    meta: dict[str, Any]
    size_bytes: int


class PolicyDetail(PolicyOut):
    internals: dict[str, Any] = Field(description="the learner's ``introspect()`` figures")


def _out(p: Policy, db: Session) -> PolicyOut:
    sess = None if p.session_id is None else db.get(PlaySession, p.session_id)
    return PolicyOut(
        id=p.id,
        name=p.name,
        kind=p.kind,
        params=p.params or {},
        points_seen=p.points_seen,
        session_id=None if sess is None else sess.public_id,
        parent_id=p.parent_id,
        created_at=p.created_at,
        meta=p.meta or {},
        size_bytes=len(p.snapshot),
    )


@router.post("", status_code=status.HTTP_201_CREATED)
async def save_policy(
    body: PolicySave, user: CurrentUser, db: SessionDep, registry: RegistryDep
) -> PolicyOut:
    """Snapshot the learner of a live session (taken between two updates)."""
    await run_in_threadpool(owned_session, db, user, body.session_id)
    live = registry.get(body.session_id)
    if live is None or live.state is SessionState.ENDED:
        raise HTTPException(status.HTTP_409_CONFLICT, "the session is not live")
    data = await live.learner_snapshot()
    p = live.policy_row(data, name=body.name)
    return await run_in_threadpool(_store, db, p)


def _store(db: Session, p: Policy) -> PolicyOut:
    db.add(p)
    db.commit()
    return _out(p, db)


@router.get("")
def list_policies(user: CurrentUser, db: SessionDep) -> list[PolicyOut]:
    """The policies the caller may see (:func:`~backend.api.deps.policies_visible_to`),
    newest first."""
    q = select(Policy).where(policies_visible_to(user)).order_by(Policy.id.desc())
    return [_out(p, db) for p in db.scalars(q)]


@router.get("/{policy_id}")
def get_policy(policy_id: PathRowId, user: CurrentUser, db: SessionDep) -> PolicyDetail:
    """The policy and its learner's internals (``introspect()``)."""
    p = visible_policy(db, user, policy_id)
    learner = learner_from_bytes(p.snapshot)
    return PolicyDetail(**_out(p, db).model_dump(), internals=learner.introspect())


@router.delete("/{policy_id}", status_code=status.HTTP_204_NO_CONTENT)
def delete_policy(policy_id: PathRowId, user: CurrentUser, db: SessionDep) -> Response:
    """Delete a saved policy; 409 while a study condition starts from it (its trials would
    silently start fresh instead) or it is a crowd version's."""
    p = visible_policy(db, user, policy_id)
    starts = db.scalars(
        select(Study.slug)
        .join(StudyCondition, StudyCondition.study_id == Study.id)
        .where(StudyCondition.start_policy_id == p.id)
        .distinct()
    ).all()
    if starts:
        raise HTTPException(
            status.HTTP_409_CONFLICT,
            f"a condition of the studies {', '.join(sorted(starts))[:300]} starts from this "
            "policy: change it first",
        )
    if db.scalar(select(CrowdVersion.id).where(CrowdVersion.policy_id == p.id).limit(1)):
        raise HTTPException(status.HTTP_409_CONFLICT, "this policy is a crowd version's")
    db.delete(p)
    db.commit()
    return Response(status_code=status.HTTP_204_NO_CONTENT)
