"""Database schema (SQLAlchemy 2, typed declarative): users, sessions, episodes, samples,
policies, evaluations, and the crowd trainer's versions and lease.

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
    Index,
    Integer,
    LargeBinary,
    MetaData,
    String,
    Text,
    UniqueConstraint,
    func,
)
from sqlalchemy.dialects import postgresql
from sqlalchemy.engine import Dialect
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship
from sqlalchemy.types import TypeDecorator

from backend.protocol import Source

NAMING_CONVENTION = {
    "ix": "ix_%(column_0_label)s",
    "uq": "uq_%(table_name)s_%(column_0_N_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}

VECTOR_DTYPE = np.dtype("<f4")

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
    month and a default one), its primary key is ``(id, wall_time)`` and its unique key
    :data:`SAMPLE_KEY_POSTGRESQL`; elsewhere a plain table unique by :data:`SAMPLE_KEY`.
    """

    __tablename__ = "samples"
    __table_args__ = (
        UniqueConstraint(*SAMPLE_KEY).ddl_if(callable_=_not_postgresql),
        UniqueConstraint(*SAMPLE_KEY_POSTGRESQL).ddl_if(dialect="postgresql"),
        Index("ix_samples_episode_id", "episode_id"),
    )

    id: Mapped[int] = mapped_column(BigId, primary_key=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id", ondelete="CASCADE"))
    episode_id: Mapped[int | None] = mapped_column(ForeignKey("episodes.id", ondelete="SET NULL"))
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
    sim_state: Mapped[dict[str, Any] | None] = mapped_column(JSONDoc)
    sim_version: Mapped[str] = mapped_column(String(32))
    info: Mapped[dict[str, Any] | None] = mapped_column(JSONDoc)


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
