"""Service settings: one :class:`Settings` object read from the environment.

Every field can be set by an environment variable named ``RGAME_<FIELD>`` (case-insensitive,
e.g. ``RGAME_TICK_HZ=30``); the four deployment-level ones also answer to the bare names
used by ``docker-compose.yml`` and the Makefile: ``DATABASE_URL``, ``SECRET_KEY``, ``HOST``
and ``PORT``. Structured fields (``learner_params``) take JSON.

Use :func:`get_settings` everywhere (it is cached); tests that change the environment call
``get_settings.cache_clear()``.
"""

from __future__ import annotations

import os
import secrets
from functools import lru_cache
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import AliasChoices, BaseModel, ConfigDict, Field, SecretStr, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from backend.core.origins import normalize_origin

REPO_ROOT = Path(__file__).resolve().parents[2]
DEFAULT_SQLITE_PATH = REPO_ROOT / "var" / "rgame.db"
LOCAL_SECRET_PATH = REPO_ROOT / "var" / "secret_key"


def _local_secret() -> SecretStr:
    """The secret of a local install: made once and kept in ``var/secret_key`` (mode 0600)
    so that tokens, and with them guests' sessions, survive a restart of ``make run``."""
    try:
        return SecretStr(LOCAL_SECRET_PATH.read_text().strip())
    except FileNotFoundError:
        pass
    LOCAL_SECRET_PATH.parent.mkdir(parents=True, exist_ok=True)
    key = secrets.token_urlsafe(32)
    try:
        fd = os.open(LOCAL_SECRET_PATH, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:  # another process made it first: use theirs
        return SecretStr(LOCAL_SECRET_PATH.read_text().strip())
    with os.fdopen(fd, "w") as f:
        f.write(key)
    return SecretStr(key)


class RateLimit(BaseModel):
    """A token bucket: ``burst`` attempts at once, refilled at ``per_minute``
    (env: JSON, e.g. ``RGAME_RATE_LIMIT_GUEST_IP='{"burst": 1000, "per_minute": 600}'``)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    burst: int = Field(ge=1)
    per_minute: float = Field(gt=0)


def _alias(name: str) -> AliasChoices:
    return AliasChoices(name, f"RGAME_{name}")


class Settings(BaseSettings):
    """All tunables of the service.

    Attributes
    ----------
    database_url
        SQLAlchemy URL. Default: embedded SQLite at ``<repo>/var/rgame.db`` (the directory is
        created when the engine is made). PostgreSQL: ``postgresql+psycopg://user:pw@host/db``.
    secret_key
        Signs session tokens. The default is a random key made once per install and kept in
        ``var/secret_key``, so tokens survive a restart; set it in any real deployment.
    tick_hz, tau
        Loop rate and the default controller's fixed confidence (thesis Table 3.1, τ = 0.1).
    ws_deflate
        Offer websocket permessage-deflate (``RGAME_WS_DEFLATE``; every launcher passes it
        to uvicorn: ``uvicorn_ws_args``). Off: a frame is ≈ 400 B of JSON, 12 KB/s at
        30 Hz, which any phone link carries, while compressing every frame and action costs
        the server CPU on the tick's path and a compression window per connection;
        ``bench.service`` measured the round trip's p99 over 5 ms on 1.2 % of round trips
        with it and 0.1 % without, at 48 sessions on two cores.
    learner_kind, learner_params
        Default learner for new sessions and its hyper-parameters as the learner's ``Config``
        fields; empty means the learner's own defaults, which are the thesis settings.
    learn_from_default
        Default of the per-session option to learn from the default controller (§3.3.2).
    learner_process_kinds
        Learner kinds whose sessions run the learner in a worker process of its own (heavy
        learners then use other cores instead of sharing the GIL); JSON list, ``[]`` = none.
    consolidate_every_pairs, consolidate_idle_seconds, max_consolidations
        A learner with a consolidation step (the temporal ROGER with ``consolidation`` set)
        that runs in a worker process runs it in the background after every
        ``consolidate_every_pairs`` demonstrated pairs (0: never), and when nobody has
        demonstrated for ``consolidate_idle_seconds`` after at least 30 new pairs (0: not
        then), at most ``max_consolidations`` at once over the server (each takes a core
        for seconds); :mod:`backend.sessions.consolidation`.
    hold_max_age_ticks
        A held human action older than this many ticks stops being applied (a stalled
        client must not steer the robot); None holds it indefinitely
        (``HumanDemonstrator(max_age=...)``).
    max_message_bytes, max_messages_per_second, reconnect_grace_seconds
        Per-connection limits of the websocket protocol.
    write_batch_size, write_interval_seconds
        The sample writer flushes when this many rows are pending or this much time passed.
        They also bound what a killed server (SIGKILL, power loss) loses: the rows of at
        most the last batch (docs/storage.md).
    write_max_pending_rows, write_max_backlog_seconds
        The write buffer's bound while the database refuses writes: once this many rows are
        waiting, or flushes have been failing for this long, every live session is held
        (stops ticking, clients get a ``storage_unavailable`` error) until a flush succeeds
        and the backlog is below half the row bound; nothing taken in is dropped and the
        buffer's memory stays bounded (≈ 0.6 kB a row).
    write_sqlite_process
        On an SQLite database file, the sample writer's INSERTs run in a dedicated writer
        process fed whole column blocks (``backend.storage.sqlite_process``): the row
        binding and B-tree work use the other core instead of the sessions' GIL. Same
        durability, rows and acknowledgement; False keeps them in the server's process.
    idle_end_seconds
        A session with no client for this long (paused by the grace period or over REST,
        never joined, or running without one) is ended (its learner worker process, if
        any, exits); its learner is saved as a policy and its rows stay. Five minutes: long
        enough to reload a page or change networks, short enough that abandoned tabs do not
        hold the server's capacity.
    sessions_per_guest, sessions_per_registered, sessions_per_admin
        Live sessions one user may hold at once, by account (None: no limit; in the
        environment ``none``, ``null`` or empty); with replicas or shards sharing the
        database their live sessions count too (``docs/scaling.md``). Beyond it
        ``POST /api/sessions`` answers 429 ``session_limit`` (``docs/service.md``,
        Admission control).
    session_capacity
        Live sessions of each learner kind this process holds at 30 Hz when they are all of
        that kind; a mix shares the machine: each live session of kind ``k`` takes
        ``1/session_capacity[k]`` of it, and a new session is refused (503 ``server_full``)
        if the sum would exceed 1. A kind not listed is not counted. Defaults from
        ``python -m bench.service`` on the 2-core reference machine (docs/benchmarks.md at
        fe7f5d8, the lab notebook in git, "service (bench.service)"): on the quiet machine
        20–24 SOGP sessions (in the event loop) and 8 ROGER sessions (a learner process
        each, as ``learner_process_kinds`` runs them; the top of the bench's ramp) hold
        30 Hz with pooled tick lateness p99 ≤ 5 ms, on the machine loaded by other work 16
        and 5; the defaults take the quiet figures at their lower end (20, 8), so a full
        server is at the edge of 30 Hz, not past it. LWPR is not ramped by the bench: its
        tick (in the server's threads) costs ≈ 4–6 ms at 450–1 000 receptive fields (its
        ``max_rfs`` bound) against SOGP's ≈ 1 ms, so it gets a fifth of SOGP's figure (4).
        Measure the deployment's own machine and set this (JSON object).
    admission_retry_seconds
        The ``Retry-After`` of a ``server_full`` refusal. A ``session_limit`` refusal's is
        when the user's first live session could be ended idle (``idle_end_seconds`` after
        it lost its client, or from now if it has one or is being built).
    max_body_bytes
        Largest request body accepted (413 beyond it, checked on ``Content-Length`` first
        and counted as a streamed body arrives, before anything parses it;
        ``backend/api/body_limit.py``). The API's JSON bodies are a few kB.
    shutdown_drain_seconds
        Bound on the graceful drain at SIGTERM/SIGINT (and lifespan shutdown): ending the
        sessions and saving their learners as policies. The final flush of buffered ticks
        comes after it and is not cut short. Keep it below the supervisor's kill timeout
        (``docker stop`` waits 10 s).
    gc_freeze
        Move every object alive once the app has started (≈ 150 k: FastAPI, pydantic,
        SQLAlchemy, numpy) into the garbage collector's permanent generation. They are never
        garbage; without this each full collection walks them all (tens to hundreds of ms,
        a stall of every session's tick) and, by CPython's 25 % rule, full collections are
        so rare that ended sessions' cyclic garbage — pymunk spaces (a collision handler
        holds its space) with their Chipmunk memory, learners' buffers — piles up for
        minutes. Off only to measure that (``bench.gc_pause``).
    malloc_trim_seconds
        Every this many seconds, hand the heap's free pages back to the operating system
        (glibc ``malloc_trim``, in a worker thread; ``backend/core/heap_trim.py``), after a
        full garbage collection when ``gc_freeze`` is on: without both the resident size
        creeps up while sessions come and go (``bench.soak``); 0 turns it off.
    admin_username, admin_password
        If both are set, an admin account with these credentials is created at start-up when
        no admin exists yet.
    allowed_origins
        Origins (``scheme://host[:port]``) whose pages may open the session websocket besides
        the service's own (the ``Host`` the request came to); ``["*"]`` allows any. A
        request with no ``Origin`` header (bots, CLI clients: only browsers send one) is
        allowed. JSON list.
    rate_limit_login_ip, rate_limit_login_account, rate_limit_register_ip, rate_limit_guest_ip
        Per-process token buckets of the account routes (``backend/api/rate_limits.py``):
        failed logins per client address, failed logins per username from addresses not
        trusted for it, registrations and guest accounts per client address. Guests: 10 at
        once, then 2 a minute — a person opening tabs or clearing cookies, not a script (a
        school behind one NAT address raises it).
    login_trust_seconds
        How long an address that logged in to an account stays exempt from that account's
        failed-login limit.
    replica_id
        This process's name among several app replicas sharing one database (``""``: the
        only one). Session ids then start with ``<replica_id>-``, which the proxy routes
        by (``deploy/nginx.conf``), and at start-up only this replica's stale sessions are
        ended. Lower-case letters and digits, at most 8; distinct per replica.
    gil_switch_ms
        The interpreter's GIL switch interval on a process that hosts sessions
        (``sys.setswitchinterval``; Python's own default is 5 ms). When a tick releases the
        GIL inside a numpy call while a request thread runs Python, it waits up to this
        long to get it back, once per such call: the bound on how far a database flush or a
        dashboard request in a thread can delay a tick.
    role
        What this process serves. ``all`` (the default: one process serves everything, as
        ``make run`` and the tests run it); ``sessions`` (a session shard: hosts live
        sessions; behind the proxy only requests about its sessions reach it, and it
        never starts the crowd trainer); ``api`` (REST only: the dashboard, exports,
        studies, crowd, accounts; it refuses to host a live session — 503
        ``no_live_sessions`` — so that no request it serves shares a process, and its
        GIL, with ticking sessions). ``python -m backend.cluster`` runs one ``api`` and a
        ``sessions`` process per core behind nginx (``docs/scaling.md``).
    live_snapshots
        On a process with a ``replica_id`` that hosts sessions: publish each live
        session's figures to the database once a second
        (``backend/sessions/publisher.py``), from which any process answers the dashboard's
        watch view (``GET /api/admin/sessions/{id}/live``) without reaching this one.
    crowd_trainer
        Start the crowd trainer (``backend/crowd/``, ``docs/crowd.md``) as a worker process
        with the server (restarted if it dies); off by default (and in tests). Several
        replicas may all start one: a lease in the database lets one train at a time.
        ``python -m backend.crowd`` runs it on a machine of its own instead.
    crowd_scopes
        The task scopes it trains a crowd policy for (``aibo/<task>``; JSON list).
    crowd_studies
        Also train a crowd policy per study (its participants' trials, the study's
        learner): every study on the AIBO with a task that is not a draft.
    crowd_mode, crowd_threshold
        How demonstrators are combined: ``pooled``, ``weighted`` by their data-based
        reliability, or ``filtered`` (reliability ≥ ``crowd_threshold``).
    crowd_min_new_pairs, crowd_rebuild_minutes
        A scope is rebuilt when this many demonstrated pairs arrived since its last version,
        or this many minutes passed since it with at least ``crowd_min_pairs`` new ones.
    crowd_min_pairs
        Fewest pairs for a demonstrator to be judged (weighted / filtered); also the fewest
        new pairs a timed rebuild needs.
    crowd_learner_kind, crowd_learner_params, crowd_max_points
        The task scopes' learner, its settings over the per-task defaults
        (``backend/crowd/learning.py``) and the training-set cap (None: the task's).
    crowd_memory_pairs, crowd_pairs_per_demonstrator
        The trainer's memory bound: pairs held per scope in all, and at most per
        demonstrator (each ≈ 150 bytes on the AIBO).
    crowd_eval_trials, crowd_eval_locations, crowd_eval_max_ticks, crowd_eval_seed
        The field test every version is scored on: trials per location, 1-based locations
        (None: all 13), trial length in ticks (None: the task's 4500), seed.
    shootout_shots, shootout_shot_seconds
        A shootout challenge's shots and a shot's time limit when its request gives none
        (``backend/sim/shootout.py``: 1–13 shots, 5–60 s).
    crowd_gate_z
        The promotion gate's one-sided z (``backend/crowd/gate.py``; 1.645: α = 5 %).
    crowd_poll_seconds, crowd_lease_seconds
        How often the trainer looks for new data; how long its lease lasts unrenewed.
    crowd_seed
        Seed of the learner and of the reliability estimate's kernel centres.
    """

    model_config = SettingsConfigDict(
        env_prefix="RGAME_",
        case_sensitive=False,
        populate_by_name=True,
        extra="ignore",
    )

    database_url: str = Field(
        default=f"sqlite:///{DEFAULT_SQLITE_PATH}", validation_alias=_alias("DATABASE_URL")
    )
    secret_key: SecretStr = Field(
        default_factory=_local_secret,
        validation_alias=_alias("SECRET_KEY"),
    )
    host: str = Field(default="127.0.0.1", validation_alias=_alias("HOST"))
    port: int = Field(default=8000, ge=1, le=65535, validation_alias=_alias("PORT"))

    tick_hz: int = Field(default=30, ge=1, le=240)
    ws_deflate: bool = False
    tau: float = Field(default=0.1, ge=0.0, le=1.0)
    learner_kind: str = "roger"
    learner_params: dict[str, Any] = Field(default_factory=dict)
    learn_from_default: bool = False
    learner_process_kinds: list[str] = Field(default_factory=lambda: ["roger", "roger_temporal"])
    consolidate_every_pairs: int = Field(default=900, ge=0, le=10_000_000)
    consolidate_idle_seconds: float = Field(default=3.0, ge=0, le=3600)
    max_consolidations: int = Field(default=1, ge=1, le=64)

    hold_max_age_ticks: int | None = Field(default=30, ge=0)
    max_message_bytes: int = Field(default=16_384, ge=256)
    max_messages_per_second: float = Field(default=120.0, gt=0)
    reconnect_grace_seconds: float = Field(default=30.0, ge=0)
    write_batch_size: int = Field(default=256, ge=1)
    write_interval_seconds: float = Field(default=1.0, gt=0)
    write_max_pending_rows: int = Field(default=50_000, ge=1)
    write_max_backlog_seconds: float = Field(default=30.0, gt=0)
    write_sqlite_process: bool = True
    idle_end_seconds: float = Field(default=300.0, gt=0)
    shutdown_drain_seconds: float = Field(default=8.0, gt=0)
    gc_freeze: bool = True
    malloc_trim_seconds: float = Field(default=30.0, ge=0)

    admin_username: str | None = None
    admin_password: SecretStr | None = None

    allowed_origins: list[str] = Field(default_factory=list)
    rate_limit_login_ip: RateLimit = RateLimit(burst=10, per_minute=10)
    rate_limit_login_account: RateLimit = RateLimit(burst=10, per_minute=2)
    rate_limit_register_ip: RateLimit = RateLimit(burst=10, per_minute=5)
    rate_limit_guest_ip: RateLimit = RateLimit(burst=10, per_minute=2)
    login_trust_seconds: float = Field(default=30 * 24 * 3600, ge=0)

    sessions_per_guest: int | None = Field(default=1, ge=0)
    sessions_per_registered: int | None = Field(default=3, ge=0)
    sessions_per_admin: int | None = Field(default=None, ge=0)
    session_capacity: dict[str, Annotated[int, Field(ge=1)]] = Field(
        default_factory=lambda: {"sogp": 20, "roger": 8, "lwpr": 4}
    )
    admission_retry_seconds: int = Field(default=30, ge=1)
    max_body_bytes: int = Field(default=1 << 20, ge=1024)

    @field_validator(
        "sessions_per_guest", "sessions_per_registered", "sessions_per_admin", mode="before"
    )
    @classmethod
    def _no_limit_words(cls, v: Any) -> Any:
        # the environment cannot say None: these words do
        if isinstance(v, str) and v.strip().lower() in ("", "none", "null"):
            return None
        return v

    @field_validator("allowed_origins")
    @classmethod
    def _origins_well_formed(cls, v: list[str]) -> list[str]:
        for origin in v:
            if origin != "*" and normalize_origin(origin) is None:
                raise ValueError(f"not an origin (scheme://host[:port]): {origin!r}")
        return v

    replica_id: str = Field(default="", pattern=r"^[a-z0-9]{0,8}$")
    role: Literal["all", "api", "sessions"] = "all"
    gil_switch_ms: float = Field(default=1.0, ge=0.05, le=50)
    live_snapshots: bool = True

    # Crowd studies (backend/studies/, docs/studies.md): the defaults a new study takes
    # (an unfinished participant unseen this long is abandoned and frees the slot; the share
    # of a trial's ticks the participant must drive for it to count), the idle rules of a
    # trial (nudge, then end it as inactive) and the wait a paused study suggests.
    study_abandon_after_seconds: float = Field(default=1800.0, ge=60, le=7 * 86400)
    study_min_active_share: float = Field(default=0.5, ge=0.0, le=1.0)
    study_idle_nudge_seconds: float = Field(default=10.0, gt=0)
    study_idle_inactive_seconds: float = Field(default=30.0, gt=0)
    study_paused_retry_seconds: float = Field(default=600.0, gt=0)

    crowd_trainer: bool = False
    crowd_scopes: list[Annotated[str, Field(pattern=r"^aibo/(ugs|mgs|goalie)$")]] = Field(
        default_factory=lambda: ["aibo/ugs", "aibo/mgs", "aibo/goalie"]
    )
    crowd_studies: bool = True
    crowd_mode: Literal["pooled", "weighted", "filtered"] = "filtered"
    crowd_threshold: float = Field(default=0.5, gt=0, le=1)
    crowd_min_new_pairs: int = Field(default=2000, ge=1)
    crowd_rebuild_minutes: float = Field(default=10.0, gt=0)
    crowd_min_pairs: int = Field(default=30, ge=2)
    crowd_learner_kind: str = "sogp"
    crowd_learner_params: dict[str, Any] = Field(default_factory=dict)
    crowd_max_points: int | None = Field(default=None, ge=1, le=20_000)
    crowd_memory_pairs: int = Field(default=100_000, ge=1000)
    crowd_pairs_per_demonstrator: int = Field(default=4000, ge=100)
    crowd_eval_trials: int = Field(default=1, ge=1, le=5)
    crowd_eval_locations: list[Annotated[int, Field(ge=1, le=13)]] | None = None
    crowd_eval_max_ticks: int | None = Field(default=None, ge=1, le=4500)
    crowd_eval_seed: int = Field(default=0, ge=0, lt=2**31)
    crowd_gate_z: float = Field(default=1.6448536269514722, ge=0, le=5)
    shootout_shots: int = Field(default=5, ge=1, le=13)
    shootout_shot_seconds: float = Field(default=30.0, ge=5.0, le=60.0)
    crowd_poll_seconds: float = Field(default=10.0, gt=0)
    crowd_lease_seconds: float = Field(default=600.0, gt=0)
    crowd_seed: int = Field(default=0, ge=0, lt=2**31)

    @field_validator("database_url")
    @classmethod
    def _url_not_empty(cls, v: str) -> str:
        if not v.strip():
            raise ValueError("DATABASE_URL must not be empty")
        return v.strip()


@lru_cache
def get_settings() -> Settings:
    """The process-wide settings (cached; ``get_settings.cache_clear()`` re-reads the env)."""
    return Settings()


def uvicorn_ws_args(cfg: Settings | None = None) -> list[str]:
    """uvicorn's command-line options that the settings decide (``ws_deflate``), for the
    launchers that start ``uvicorn backend.main:app`` as a command."""
    cfg = cfg or get_settings()
    return ["--ws-per-message-deflate", "true" if cfg.ws_deflate else "false"]
