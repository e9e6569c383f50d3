"""Database schema (SQLAlchemy 2, typed declarative): users, sessions, episodes, samples,
policies, evaluations, the crowd studies (studies, conditions, participants, their
trials and questionnaire answers), and the crowd trainer's versions and lease.

Vectors (perception, actions) are stored as little-endian float32 bytes (:class:`Vector`):
4 bytes per dimension, so a 24-D AIBO perception takes 96 bytes instead of ~300 characters
of JSON, and a row of the per-tick log stays small on both SQLite (BLOB) and PostgreSQL
(BYTEA). float32 keeps ~7 significant digits, well beyond the sensors' noise. The ORM reads
them back as numpy float32 arrays; :func:`encode_vector` / :func:`decode_vector` do the same
for Core queries and exports. Structured, rarely-queried data (learner parameters, simulator
state, results) is JSON (JSONB on PostgreSQL).

Enumerations are stored as short strings (no native enum types), so adding a value needs no
migration of a database type. Constraint and index names follow ``NAMING_CONVENTION`` so
Alembic migrations can refer to them by name on every backend.
"""

from __future__ import annotations

import uuid
from datetime import UTC, datetime
from enum import StrEnum
from typing import Any

import numpy as np
from sqlalchemy import (
    JSON,
    BigInteger,
    Boolean,
    DateTime,
    Enum,
    Float,
    ForeignKey,
    ForeignKeyConstraint,
    Index,
    Integer,
    LargeBinary,
    MetaData,
    String,
    Text,
    UniqueConstraint,
    func,
    true,
)
from sqlalchemy.dialects import postgresql
from sqlalchemy.engine import Dialect
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship
from sqlalchemy.types import TypeDecorator

from backend.protocol import Source
from backend.storage.vector_dtype import VECTOR_DTYPE

NAMING_CONVENTION = {
    "ix": "ix_%(column_0_label)s",
    "uq": "uq_%(table_name)s_%(column_0_N_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}


# JSONB on PostgreSQL (indexable, compact), plain JSON text elsewhere.
JSONDoc = JSON().with_variant(postgresql.JSONB(), "postgresql")
# 64-bit ids for the per-tick log; SQLite only auto-increments INTEGER PRIMARY KEY.
BigId = BigInteger().with_variant(Integer(), "sqlite")


def encode_vector(v: Any) -> bytes:
    """A 1-D finite float vector as little-endian float32 bytes.

    Raises
    ------
    ValueError
        If ``v`` is not one-dimensional or holds NaN/inf.
    """
    a = np.asarray(v, dtype=float)
    if a.ndim != 1:
        raise ValueError(f"a vector must be 1-D, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError("vector contains NaN or inf")
    return a.astype(VECTOR_DTYPE).tobytes()


def decode_vector(b: bytes) -> np.ndarray:
    """Inverse of :func:`encode_vector` (a read-only float32 array)."""
    if len(b) % VECTOR_DTYPE.itemsize:
        raise ValueError(f"{len(b)} bytes is not a whole number of float32 values")
    return np.frombuffer(b, dtype=VECTOR_DTYPE)


class Vector(TypeDecorator[np.ndarray]):
    """A float vector column stored as float32 bytes (see module docstring)."""

    impl = LargeBinary
    cache_ok = True

    def process_bind_param(self, value: Any, dialect: Dialect) -> bytes | None:
        if value is None or isinstance(value, bytes):
            return value
        return encode_vector(value)

    def process_result_value(self, value: Any, dialect: Dialect) -> np.ndarray | None:
        return None if value is None else decode_vector(bytes(value))


def utcnow() -> datetime:
    return datetime.now(UTC)


def as_utc(value: datetime) -> datetime:
    """A stored time as timezone-aware UTC: SQLite hands ``DateTime(timezone=True)``
    columns back naive, and they are UTC by construction (:func:`utcnow`)."""
    return value.replace(tzinfo=UTC) if value.tzinfo is None else value


def new_public_id(replica_id: str = "") -> str:
    """A random session id (32 characters); with ``replica_id`` it is
    ``<replica_id>-<hex>``, so a proxy can route the session's requests to its replica."""
    if not replica_id:
        return uuid.uuid4().hex
    return f"{replica_id}-{uuid.uuid4().hex[: 31 - len(replica_id)]}"


class UserKind(StrEnum):
    GUEST = "guest"
    REGISTERED = "registered"


class Role(StrEnum):
    DEMONSTRATOR = "demonstrator"
    ADMIN = "admin"
    RESEARCHER = "researcher"  # runs crowd studies (their own); an admin grants it


class SessionState(StrEnum):
    CREATED = "created"
    RUNNING = "running"
    PAUSED = "paused"
    ENDED = "ended"


class EvaluationStatus(StrEnum):
    QUEUED = "queued"
    RUNNING = "running"
    DONE = "done"
    FAILED = "failed"
    CANCELLED = "cancelled"


def _str_enum(e: type[StrEnum]) -> Enum:
    # VARCHAR of the values, no database enum type and no CHECK constraint.
    return Enum(
        e,
        native_enum=False,
        create_constraint=False,
        length=max(len(m.value) for m in e) + 4,
        values_callable=lambda cls: [m.value for m in cls],
        validate_strings=True,
    )


class Base(DeclarativeBase):
    metadata = MetaData(naming_convention=NAMING_CONVENTION)


class User(Base):
    """A demonstrator (guest or registered) or an admin. Guests have no password."""

    __tablename__ = "users"

    id: Mapped[int] = mapped_column(primary_key=True)
    username: Mapped[str] = mapped_column(String(64), unique=True)
    kind: Mapped[UserKind] = mapped_column(_str_enum(UserKind), default=UserKind.GUEST)
    role: Mapped[Role] = mapped_column(_str_enum(Role), default=Role.DEMONSTRATOR)
    password_hash: Mapped[str | None] = mapped_column(String(255), doc="argon2id PHC string")
    created_at: Mapped[datetime] = mapped_column(
        DateTime(timezone=True), default=utcnow, server_default=func.now()
    )
    last_seen_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True))
    token_version: Mapped[int] = mapped_column(
        Integer,
        default=0,
        server_default="0",
        doc="tokens carry it; logout and password change bump it, revoking older tokens",
    )

    sessions: Mapped[list[PlaySession]] = relationship(back_populates="user")


class PlaySession(Base):
    """One play session: a platform + task + learner, ticked by the service."""

    __tablename__ = "sessions"

    id: Mapped[int] = mapped_column(primary_key=True)
    public_id: Mapped[str] = mapped_column(String(32), unique=True, default=new_public_id)
    user_id: Mapped[int | None] = mapped_column(ForeignKey("users.id", ondelete="SET NULL"))
    platform: Mapped[str] = mapped_column(String(32))
    task: Mapped[str | None] = mapped_column(String(64))
    demonstrator: Mapped[str] = mapped_column(String(16), default="human")
    learner_kind: Mapped[str] = mapped_column(String(32))
    learner_params: Mapped[dict[str, Any]] = mapped_column(JSONDoc, default=dict)
    tau: Mapped[float] = mapped_column(Float, default=0.1)
    learn_from_default: Mapped[bool] = mapped_column(Boolean, default=False)
    seed: Mapped[int | None] = mapped_column(BigInteger)
    start_policy_id: Mapped[int | None] = mapped_column(
        ForeignKey("policies.id", ondelete="SET NULL", use_alter=True),
        doc="the saved policy (e.g. a crowd version's) the learner started from",
    )
    state: Mapped[SessionState] = mapped_column(
        _str_enum(SessionState), default=SessionState.CREATED
    )
    created_at: Mapped[datetime] = mapped_column(
        DateTime(timezone=True), default=utcnow, server_default=func.now()
    )
    ended_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True))
    end_request: Mapped[str | None] = mapped_column(
        String(200),
        doc="set by a process that does not hold the live session and wants it ended (the "
        "reason); the session's own process ends it within about a second "
        "(backend/storage/end_requests.py)",
    )

    user: Mapped[User | None] = relationship(back_populates="sessions")
    episodes: Mapped[list[Episode]] = relationship(
        back_populates="session", cascade="all, delete-orphan", passive_deletes=True
    )


class Episode(Base):
    """A trial within a session: platform reset at ``start_tick`` to the end."""

    __tablename__ = "episodes"
    __table_args__ = (UniqueConstraint("session_id", "number"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id", ondelete="CASCADE"))
    number: Mapped[int] = mapped_column(Integer, doc="0, 1, ... within the session")
    start_tick: Mapped[int] = mapped_column(Integer)
    end_tick: Mapped[int | None] = mapped_column(Integer)
    start: Mapped[dict[str, Any] | None] = mapped_column(JSONDoc, doc="start config / seed")
    success: Mapped[bool | None] = mapped_column(Boolean)
    started_at: Mapped[datetime] = mapped_column(
        DateTime(timezone=True), default=utcnow, server_default=func.now()
    )
    ended_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True))

    session: Mapped[PlaySession] = relationship(back_populates="episodes")


def _not_postgresql(ddl: Any, target: Any, bind: Any, **kw: Any) -> bool:
    return kw["dialect"].name != "postgresql"


# The key rows of the per-tick log are unique by. On PostgreSQL ``samples`` is partitioned
# by ``wall_time`` (migration 7b1f0c2d9e3a, backend/storage/partitions.py), and a unique
# constraint of a partitioned table must contain the partition key; ``wall_time`` is
# fixed when a tick is buffered, so a retried row carries the same one and the writer's
# ``ON CONFLICT … DO NOTHING`` still stores each tick once.
SAMPLE_KEY: tuple[str, ...] = ("session_id", "tick")
SAMPLE_KEY_POSTGRESQL: tuple[str, ...] = ("session_id", "tick", "wall_time")


def sample_key(dialect_name: str) -> tuple[str, ...]:
    """The columns of the ``samples`` unique constraint on this database."""
    return SAMPLE_KEY_POSTGRESQL if dialect_name == "postgresql" else SAMPLE_KEY


def created_on(item: Any, dialect: Dialect) -> bool:
    """Whether the models create ``item`` (a constraint or index) on ``dialect``: its
    ``ddl_if`` condition, as ``CREATE TABLE`` and the migrations' model comparison see it."""
    cond = getattr(item, "_ddl_if", None)
    if cond is None:
        return True
    if isinstance(cond.dialect, str) and cond.dialect != dialect.name:
        return False
    if cond.callable_ is None:
        return True
    return bool(cond.callable_(None, item, None, state=cond.state, dialect=dialect))


class SampleRecord(Base):
    """One tick of the Dogged Learning loop (SPEC §7). Unique per (session, tick).

    ``frame_answered`` is the frame id the demonstrator's action answered (null when there
    was no demonstration); ``tick - frame_answered`` is the reaction lag. ``wall_time`` is
    Unix seconds. ``sim_state`` is the platform snapshot before the step, present every
    n-th tick (replay restores the nearest one and re-applies the logged actions).

    On PostgreSQL the table is range-partitioned by ``wall_time`` (a partition per UTC
    month and a default one), its primary key is ``(id, wall_time)``, its unique key
    :data:`SAMPLE_KEY_POSTGRESQL`, and its references to ``sessions`` / ``episodes`` are
    checked per statement by triggers rather than per row by foreign keys (migration
    ``c4d8a1f3b2e6``: same errors, cascades and locks, a fraction of the cost for a batch)
    and ``sim_state`` / ``info`` are ``json``, not ``jsonb``; elsewhere a plain table unique
    by :data:`SAMPLE_KEY` with foreign keys.
    """

    __tablename__ = "samples"
    __table_args__ = (
        # PostgreSQL checks these references once per statement (triggers of migration
        # c4d8a1f3b2e6, same guarantees), not once per row as a foreign key does.
        ForeignKeyConstraint(["session_id"], ["sessions.id"], ondelete="CASCADE").ddl_if(
            callable_=_not_postgresql
        ),
        ForeignKeyConstraint(["episode_id"], ["episodes.id"], ondelete="SET NULL").ddl_if(
            callable_=_not_postgresql
        ),
        UniqueConstraint(*SAMPLE_KEY).ddl_if(callable_=_not_postgresql),
        UniqueConstraint(*SAMPLE_KEY_POSTGRESQL).ddl_if(dialect="postgresql"),
        Index("ix_samples_episode_id", "episode_id"),
    )

    id: Mapped[int] = mapped_column(BigId, primary_key=True)
    session_id: Mapped[int] = mapped_column(Integer)
    episode_id: Mapped[int | None] = mapped_column(Integer)
    tick: Mapped[int] = mapped_column(BigInteger)
    frame_answered: Mapped[int | None] = mapped_column(BigInteger)
    nominal_time: Mapped[float] = mapped_column(Float)
    wall_time: Mapped[float] = mapped_column(Float(precision=53))
    perception: Mapped[np.ndarray] = mapped_column(Vector)
    demonstrator_action: Mapped[np.ndarray | None] = mapped_column(Vector)
    learner_action: Mapped[np.ndarray] = mapped_column(Vector)
    learner_confidence: Mapped[float] = mapped_column(Float)
    source: Mapped[Source] = mapped_column(_str_enum(Source))
    confidence: Mapped[float] = mapped_column(Float)
    intervention: Mapped[bool] = mapped_column(Boolean)
    applied_action: Mapped[np.ndarray] = mapped_column(Vector)
    demonstration_requested: Mapped[bool] = mapped_column(Boolean)
    learned: Mapped[bool] = mapped_column(Boolean)
    # Plain JSON everywhere, on PostgreSQL too: written once, read whole, never queried in
    # the database, and jsonb's parse at insert was a third of the log's cost there.
    sim_state: Mapped[dict[str, Any] | None] = mapped_column(JSON)
    sim_version: Mapped[str] = mapped_column(String(32))
    info: Mapped[dict[str, Any] | None] = mapped_column(JSON)


class Policy(Base):
    """A saved learner: the ``Learner.save`` bytes (.npz, no pickle) and its lineage."""

    __tablename__ = "policies"

    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str | None] = mapped_column(String(128))
    kind: Mapped[str] = mapped_column(String(32))
    params: Mapped[dict[str, Any]] = mapped_column(JSONDoc, default=dict)
    snapshot: Mapped[bytes] = mapped_column(LargeBinary)
    meta: Mapped[dict[str, Any]] = mapped_column("metadata", JSONDoc, default=dict)
    points_seen: Mapped[int] = mapped_column(BigInteger, default=0)
    parent_id: Mapped[int | None] = mapped_column(ForeignKey("policies.id", ondelete="SET NULL"))
    session_id: Mapped[int | None] = mapped_column(
        ForeignKey("sessions.id", ondelete="SET NULL"), doc="session it was learned in"
    )
    created_at: Mapped[datetime] = mapped_column(
        DateTime(timezone=True), default=utcnow, server_default=func.now()
    )

    parent: Mapped[Policy | None] = relationship(remote_side=[id])
    evaluations: Mapped[list[Evaluation]] = relationship(
        back_populates="policy", cascade="all, delete-orphan", passive_deletes=True
    )


class Evaluation(Base):
    """A run of the field test (or another task) on a policy."""

    __tablename__ = "evaluations"

    id: Mapped[int] = mapped_column(primary_key=True)
    policy_id: Mapped[int] = mapped_column(ForeignKey("policies.id", ondelete="CASCADE"))
    task: Mapped[str] = mapped_column(String(64))
    status: Mapped[EvaluationStatus] = mapped_column(
        _str_enum(EvaluationStatus), default=EvaluationStatus.QUEUED
    )
    progress: Mapped[float] = mapped_column(Float, default=0.0, doc="0 .. 1")
    result: Mapped[dict[str, Any] | None] = mapped_column(JSONDoc)
    error: Mapped[str | None] = mapped_column(Text)
    created_at: Mapped[datetime] = mapped_column(
        DateTime(timezone=True), default=utcnow, server_default=func.now()
    )
    finished_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True))

    policy: Mapped[Policy] = relationship(back_populates="evaluations")


# -- crowd studies (backend/studies/, docs/studies.md) ------------------------------------
class StudyState(StrEnum):
    DRAFT = "draft"
    OPEN = "open"
    PAUSED = "paused"
    CLOSED = "closed"


class StartPolicy(StrEnum):
    """What a condition's learner starts from: nothing, a saved policy, or the study's crowd
    policy (a placeholder until the crowd-policy trainer lands; refused at creation)."""

    FRESH = "fresh"
    POLICY = "policy"
    CROWD = "crowd"


class ParticipantStatus(StrEnum):
    ARRIVED = "arrived"
    CONSENTED = "consented"
    DECLINED = "declined"
    PRACTISING = "practising"
    TRIAL = "trial"  # with ``Participant.current_trial`` = k of N
    COMPLETED = "completed"
    ABANDONED = "abandoned"
    EXCLUDED = "excluded"


class Study(Base):
    """A crowd study: what participants are told, what they play (``conditions``), how
    many, and what they get at the end (docs/studies.md).

    ``locations`` is the start-location scheme, ``{"scheme": "fixed", "indices": [...]}``
    (trial k starts at ``indices[(k-1) % len]``, 1-based as ``SessionSpec.start``) or
    ``{"scheme": "random", "seed": s}`` (seeded draws per participant and trial).
    ``questionnaire`` is ``{"likert": [{"prompt", "points", "low", "high"}], "free_text":
    prompt or null}`` or null. ``completion_codes`` maps an outcome (``completed``,
    optionally ``declined``) to the code shown for it; ``completion_redirect`` is a template
    with ``{code}``. ``entry_params`` names the URL parameters recorded at entry.
    """

    __tablename__ = "studies"

    id: Mapped[int] = mapped_column(primary_key=True)
    slug: Mapped[str] = mapped_column(String(64), unique=True)
    title: Mapped[str] = mapped_column(String(200))
    description: Mapped[str] = mapped_column(Text, default="")
    expected_minutes: Mapped[int] = mapped_column(Integer, default=10)
    platform: Mapped[str] = mapped_column(String(32), default="aibo")
    task: Mapped[str | None] = mapped_column(String(64))
    trials_per_participant: Mapped[int] = mapped_column(Integer, default=3)
    trial_seconds: Mapped[float] = mapped_column(Float, default=60.0)
    extra_trials: Mapped[int] = mapped_column(
        Integer, default=1, doc="trials offered beyond N to make up for ones that did not count"
    )
    locations: Mapped[dict[str, Any]] = mapped_column(JSONDoc, default=dict)
    practice: Mapped[bool] = mapped_column(Boolean, default=True)
    practice_seconds: Mapped[float] = mapped_column(Float, default=30.0)
    consent_md: Mapped[str] = mapped_column(Text, default="")
    instructions_md: Mapped[str] = mapped_column(Text, default="")
    questionnaire: Mapped[dict[str, Any] | None] = mapped_column(JSONDoc)
    target_per_condition: Mapped[int] = mapped_column(Integer, default=10)
    opens_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True))
    closes_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True))
    completion_codes: Mapped[dict[str, Any]] = mapped_column(JSONDoc, default=dict)
    completion_redirect: Mapped[str | None] = mapped_column(String(500))
    entry_params: Mapped[list[Any]] = mapped_column(JSONDoc, default=list)
    min_active_share: Mapped[float] = mapped_column(Float, default=0.5)
    abandon_after_seconds: Mapped[float] = mapped_column(Float, default=1800.0)
    keep_trial_learners: Mapped[bool] = mapped_column(
        Boolean,
        default=True,
        server_default=true(),
        doc="save each real trial's learner as a policy at its end",
    )
    state: Mapped[StudyState] = mapped_column(_str_enum(StudyState), default=StudyState.DRAFT)
    owner_id: Mapped[int | None] = mapped_column(ForeignKey("users.id", ondelete="SET NULL"))
    created_at: Mapped[datetime] = mapped_column(
        DateTime(timezone=True), default=utcnow, server_default=func.now()
    )
    updated_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True))

    conditions: Mapped[list[StudyCondition]] = relationship(
        back_populates="study",
        cascade="all, delete-orphan",
        passive_deletes=True,
        order_by="StudyCondition.position",
    )


class StudyCondition(Base):
    """One arm of a study: the session settings its participants play with."""

    __tablename__ = "study_conditions"
    __table_args__ = (UniqueConstraint("study_id", "name"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    study_id: Mapped[int] = mapped_column(ForeignKey("studies.id", ondelete="CASCADE"))
    position: Mapped[int] = mapped_column(Integer, default=0)
    name: Mapped[str] = mapped_column(String(64))
    learner_kind: Mapped[str] = mapped_column(String(32))
    learner_params: Mapped[dict[str, Any]] = mapped_column(JSONDoc, default=dict)
    tau: Mapped[float] = mapped_column(Float, default=0.1)
    hgc_offered: Mapped[bool] = mapped_column(Boolean, default=False)
    start_policy: Mapped[StartPolicy] = mapped_column(
        _str_enum(StartPolicy), default=StartPolicy.FRESH
    )
    start_policy_id: Mapped[int | None] = mapped_column(
        ForeignKey("policies.id", ondelete="SET NULL")
    )

    study: Mapped[Study] = relationship(back_populates="conditions")


class Participant(Base):
    """One person in one study, behind a guest account (``user_id``).

    Platform ids are data: ``platform_pid`` is Prolific's ``PROLIFIC_PID`` or MTurk's
    ``workerId``, ``platform_study`` ``STUDY_ID`` / ``hitId``, ``platform_session``
    ``SESSION_ID`` / ``assignmentId``, ``submit_to`` MTurk's ``turkSubmitTo``; stored as
    received (bounded), never rendered as HTML. ``current_trial`` is k of "trial k of N".
    """

    __tablename__ = "participants"
    __table_args__ = (
        UniqueConstraint("study_id", "platform", "platform_pid"),
        Index("ix_participants_study_id_status", "study_id", "status"),
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    study_id: Mapped[int] = mapped_column(ForeignKey("studies.id", ondelete="CASCADE"))
    condition_id: Mapped[int] = mapped_column(ForeignKey("study_conditions.id", ondelete="CASCADE"))
    user_id: Mapped[int] = mapped_column(ForeignKey("users.id", ondelete="CASCADE"), unique=True)
    platform: Mapped[str] = mapped_column(String(16), default="direct")
    platform_pid: Mapped[str | None] = mapped_column(String(128))
    platform_study: Mapped[str | None] = mapped_column(String(128))
    platform_session: Mapped[str | None] = mapped_column(String(128))
    submit_to: Mapped[str | None] = mapped_column(String(256))
    entry_params: Mapped[dict[str, Any]] = mapped_column(JSONDoc, default=dict)
    device: Mapped[str | None] = mapped_column(String(16))
    status: Mapped[ParticipantStatus] = mapped_column(
        _str_enum(ParticipantStatus), default=ParticipantStatus.ARRIVED
    )
    current_trial: Mapped[int] = mapped_column(Integer, default=0)
    trials_counted: Mapped[int] = mapped_column(Integer, default=0)
    arrived_at: Mapped[datetime] = mapped_column(
        DateTime(timezone=True), default=utcnow, server_default=func.now()
    )
    consented_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True))
    declined_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True))
    started_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True))
    completed_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True))
    abandoned_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True))
    excluded_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True))
    exclude_reason: Mapped[str | None] = mapped_column(String(500))
    last_seen_at: Mapped[datetime] = mapped_column(
        DateTime(timezone=True), default=utcnow, server_default=func.now()
    )
    completion_code: Mapped[str | None] = mapped_column(String(64))

    trials: Mapped[list[ParticipantTrial]] = relationship(
        back_populates="participant",
        cascade="all, delete-orphan",
        passive_deletes=True,
        order_by="ParticipantTrial.index",
    )


class ParticipantTrial(Base):
    """One trial of a participant (index 0 is the practice trial, 1.. the real ones): its
    live session and, once ended, how much of it the participant played."""

    __tablename__ = "participant_trials"
    __table_args__ = (UniqueConstraint("participant_id", "index"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    participant_id: Mapped[int] = mapped_column(ForeignKey("participants.id", ondelete="CASCADE"))
    index: Mapped[int] = mapped_column(Integer)
    practice: Mapped[bool] = mapped_column(Boolean, default=False)
    session_id: Mapped[int | None] = mapped_column(ForeignKey("sessions.id", ondelete="SET NULL"))
    start_location: Mapped[int | None] = mapped_column(Integer)
    seed: Mapped[int] = mapped_column(BigInteger, default=0)
    trial_ticks: Mapped[int] = mapped_column(Integer, doc="the trial's length in ticks")
    ticks: Mapped[int | None] = mapped_column(Integer, doc="ticks logged in the trial")
    active_ticks: Mapped[int | None] = mapped_column(Integer, doc="ticks the participant drove")
    active_share: Mapped[float | None] = mapped_column(Float)
    counted: Mapped[bool | None] = mapped_column(Boolean)
    inactive: Mapped[bool] = mapped_column(Boolean, default=False)
    score: Mapped[int | None] = mapped_column(Integer)
    success: Mapped[bool | None] = mapped_column(Boolean)
    started_at: Mapped[datetime] = mapped_column(
        DateTime(timezone=True), default=utcnow, server_default=func.now()
    )
    ended_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True))

    participant: Mapped[Participant] = relationship(back_populates="trials")


class QuestionnaireAnswer(Base):
    """One answer of the end questionnaire: ``item`` is ``likert_<i>`` (``value_int``) or
    ``free_text`` (``value_text``)."""

    __tablename__ = "questionnaire_answers"
    __table_args__ = (UniqueConstraint("participant_id", "item"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    participant_id: Mapped[int] = mapped_column(ForeignKey("participants.id", ondelete="CASCADE"))
    item: Mapped[str] = mapped_column(String(32))
    value_int: Mapped[int | None] = mapped_column(Integer)
    value_text: Mapped[str | None] = mapped_column(Text)
    answered_at: Mapped[datetime] = mapped_column(
        DateTime(timezone=True), default=utcnow, server_default=func.now()
    )


# -- the crowd trainer (backend/crowd/, docs/crowd.md) ----------------------------------------
class CrowdVersionStatus(StrEnum):
    TRAINED = "trained"  # saved, its field test not yet run
    EVALUATING = "evaluating"
    PROMOTED = "promoted"  # became the scope's current crowd policy (the newest one is)
    REJECTED = "rejected"  # the gate refused it
    FAILED = "failed"  # its field test failed


class CrowdVersion(Base):
    """One rebuild of a scope's crowd policy (backend/crowd/trainer.py): the saved policy,
    its lineage and what it was trained on.

    ``scope`` names what it learns from (``aibo/ugs``: the sessions of a platform and task
    outside studies; ``study/<id>``: a study's participants). ``parent_id`` is the scope's
    current version when it was built (the one it would replace). The data window is the
    log rows with ``after_sample_id < samples.id <= through_sample_id`` (new since the
    previous version; the version learns from everything up to ``through_sample_id``).
    ``demonstrators`` is a list of ``{"user_id", "pairs", "held", "used", "weight",
    "reliability", "noise_var"}`` (reliability and noise null when not judged).
    ``successes`` of ``trials`` is its field test (``evaluation_id``), ``hcc_rate`` the
    task's hand-coded controller on the same trials; ``decision`` the gate's verdict.
    The scope's current crowd policy is its highest-numbered promoted version.
    """

    __tablename__ = "crowd_versions"
    __table_args__ = (
        UniqueConstraint("scope", "number"),
        Index("ix_crowd_versions_scope_status", "scope", "status"),
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    scope: Mapped[str] = mapped_column(String(64))
    number: Mapped[int] = mapped_column(Integer, doc="1, 2, ... within the scope")
    policy_id: Mapped[int] = mapped_column(ForeignKey("policies.id", ondelete="CASCADE"))
    parent_id: Mapped[int | None] = mapped_column(
        ForeignKey("crowd_versions.id", ondelete="SET NULL")
    )
    status: Mapped[CrowdVersionStatus] = mapped_column(
        _str_enum(CrowdVersionStatus), default=CrowdVersionStatus.TRAINED
    )
    mode: Mapped[str] = mapped_column(String(16), doc="pooled, weighted or filtered")
    threshold: Mapped[float] = mapped_column(Float)
    applied_mode: Mapped[str] = mapped_column(
        String(16), doc="the mode applied: pooled when fewer than two could be judged"
    )
    learner_kind: Mapped[str] = mapped_column(String(32))
    after_sample_id: Mapped[int] = mapped_column(BigInteger, default=0)
    through_sample_id: Mapped[int] = mapped_column(BigInteger)
    first_wall_time: Mapped[float | None] = mapped_column(Float(precision=53))
    last_wall_time: Mapped[float | None] = mapped_column(Float(precision=53))
    pairs_total: Mapped[int] = mapped_column(BigInteger, doc="demonstrated pairs in the scope")
    pairs_new: Mapped[int] = mapped_column(BigInteger, doc="of them in this version's window")
    pairs_held: Mapped[int] = mapped_column(BigInteger, doc="held in memory, drawn from")
    training_points: Mapped[int] = mapped_column(Integer)
    participants: Mapped[int] = mapped_column(Integer, doc="demonstrators with pairs")
    demonstrators: Mapped[list[Any]] = mapped_column(JSONDoc, default=list)
    evaluation_id: Mapped[int | None] = mapped_column(
        ForeignKey("evaluations.id", ondelete="SET NULL")
    )
    successes: Mapped[int | None] = mapped_column(Integer)
    trials: Mapped[int | None] = mapped_column(Integer)
    success_rate: Mapped[float | None] = mapped_column(Float)
    hcc_rate: Mapped[float | None] = mapped_column(Float)
    decision: Mapped[dict[str, Any] | None] = mapped_column(JSONDoc)
    train_seconds: Mapped[float | None] = mapped_column(Float)
    created_at: Mapped[datetime] = mapped_column(
        DateTime(timezone=True), default=utcnow, server_default=func.now()
    )
    decided_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True))

    policy: Mapped[Policy] = relationship()


class CrowdLease(Base):
    """Who runs the crowd trainer: one holder at a time (several app replicas or a separate
    ``python -m backend.crowd`` may try), until ``expires_at`` (Unix seconds) unless
    renewed. A killed trainer's lease runs out and another takes over."""

    __tablename__ = "crowd_leases"

    name: Mapped[str] = mapped_column(String(64), primary_key=True)
    holder: Mapped[str] = mapped_column(String(128))
    expires_at: Mapped[float] = mapped_column(Float(precision=53))


class ShootoutState(StrEnum):
    PLAYING = "playing"
    FINISHED = "finished"  # every shot played
    ABANDONED = "abandoned"  # its session ended before the last shot


class Shootout(Base):
    """A person's shootout challenge against a scope's current crowd policy
    (``backend/sim/shootout.py``, docs/crowd.md): the crowd policy plays the role it
    learned (``human_role`` is the other one), ``locations`` the 1-based start location of
    each shot, its session the live play (its episodes are the shots). ``shots`` lists
    ``{"location", "seed", "goal", "ticks"}`` per shot played; the points are the scorer's
    goals against the goalie's saves, counted for the person and the robot. The session's
    demonstrations are the challenge's, not a task's: the crowd trainer and the score
    leaderboard leave shootout sessions out."""

    __tablename__ = "shootouts"
    __table_args__ = (Index("ix_shootouts_state_finished_at", "state", "finished_at"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    user_id: Mapped[int] = mapped_column(ForeignKey("users.id", ondelete="CASCADE"), index=True)
    session_id: Mapped[int | None] = mapped_column(
        ForeignKey("sessions.id", ondelete="SET NULL"), unique=True
    )
    scope: Mapped[str] = mapped_column(String(64))
    version_number: Mapped[int] = mapped_column(Integer, doc="the crowd version played")
    policy_id: Mapped[int | None] = mapped_column(ForeignKey("policies.id", ondelete="SET NULL"))
    human_role: Mapped[str] = mapped_column(String(16), doc="scorer or goalie")
    locations: Mapped[list[Any]] = mapped_column(JSONDoc, default=list)
    seed: Mapped[int] = mapped_column(BigInteger)
    shot_seconds: Mapped[float] = mapped_column(Float)
    state: Mapped[ShootoutState] = mapped_column(
        _str_enum(ShootoutState), default=ShootoutState.PLAYING
    )
    shots: Mapped[list[Any]] = mapped_column(JSONDoc, default=list)
    human_points: Mapped[int] = mapped_column(Integer, default=0)
    robot_points: Mapped[int] = mapped_column(Integer, default=0)
    created_at: Mapped[datetime] = mapped_column(
        DateTime(timezone=True), default=utcnow, server_default=func.now()
    )
    finished_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True))


class LiveSnapshot(Base):
    """A live session's latest figures (its ``status()``, reaction lag and learner
    internals), published about once a second by the process that ticks it when other
    processes serve the dashboard (``RGAME_REPLICA_ID`` set: shards, replicas), so that an
    API process answers the dashboard from the database instead of reaching into the
    session's process. Deleted when the session ends."""

    __tablename__ = "live_snapshots"

    session_id: Mapped[int] = mapped_column(
        ForeignKey("sessions.id", ondelete="CASCADE"), primary_key=True
    )
    replica: Mapped[str] = mapped_column(String(8))
    published_at: Mapped[datetime] = mapped_column(DateTime(timezone=True))
    status: Mapped[dict[str, Any]] = mapped_column(JSONDoc)
    lag: Mapped[dict[str, Any]] = mapped_column(JSONDoc)
    learner: Mapped[dict[str, Any]] = mapped_column(JSONDoc)
    frame: Mapped[str | None] = mapped_column(
        Text, doc="the newest frame the session sent, as the websocket sent it (JSON)"
    )


class LearnerHistoryEntry(Base):
    """One entry of a session's learner history (``LiveSession.learner_history``: one a
    second), published with the snapshots; kept after the session ends."""

    __tablename__ = "learner_history"

    session_id: Mapped[int] = mapped_column(
        ForeignKey("sessions.id", ondelete="CASCADE"), primary_key=True
    )
    tick: Mapped[int] = mapped_column(BigInteger, primary_key=True)
    entry: Mapped[dict[str, Any]] = mapped_column(JSONDoc)
