"""Synthetic crowd logs for the crowd trainer's tests: AIBO sessions of demonstrators who
show one smooth policy (with their own noise) or answer at random, written straight into
``samples`` as the service logs them (lagged and held actions, one row per tick)."""

from __future__ import annotations

import itertools

import numpy as np
from sqlalchemy import Engine, insert
from sqlalchemy.orm import Session

from backend.protocol import Source
from backend.sim.aibo_spaces import AIBO_ACTUATION, AIBO_PERCEPTION
from backend.storage.models import Episode, PlaySession, SampleRecord, User

D_IN, D_OUT = len(AIBO_PERCEPTION), len(AIBO_ACTUATION)
_rng = np.random.default_rng(1234)
_W = _rng.normal(size=(D_IN, D_OUT)) / np.sqrt(D_IN)
_B = _rng.normal(size=(2, D_IN))
_C = _rng.uniform(0, np.pi, D_IN)
_names = itertools.count()


def perceptions_unit(rng: np.random.Generator, n: int) -> np.ndarray:
    """``n`` unit-scaled perceptions on a smooth 2-D surface in the 24-D space (a robot's
    perceptions are far from filling their space)."""
    z = rng.uniform(-1, 1, (n, 2))
    return 0.9 * np.sin(z @ _B + _C)


def true_policy(U: np.ndarray) -> np.ndarray:
    """The policy every reliable demonstrator shows, unit-scaled in and out."""
    return np.tanh(1.5 * np.asarray(U) @ _W)


def add_user(engine: Engine, name: str | None = None) -> int:
    with Session(engine) as db, db.begin():
        u = User(username=name or f"crowd-{next(_names)}-{np.random.randint(1 << 30)}")
        db.add(u)
        db.flush()
        return u.id


def add_session(
    engine: Engine,
    user_id: int,
    ticks: int,
    *,
    task: str = "ugs",
    noise: float = 0.02,
    random_actions: bool = False,
    demonstrator: str = "human",
    seed: int = 0,
    wall0: float = 1.0e9,
    lag: int = 2,
    episodes: int = 0,
    goal_at: int | None = None,
) -> int:
    """One session of ``ticks`` logged ticks; returns its database id. Every third tick
    holds the previous action (the same frame answered again); actions answer the frame
    ``lag`` ticks back. With ``episodes`` the ticks are split evenly into that many
    episode rows (else they belong to none); every seventh demonstrated tick the learner's
    action is applied instead (source ``learner``); ``goal_at`` logs a goal at that tick."""
    rng = np.random.default_rng(seed)
    with Session(engine) as db, db.begin():
        s = PlaySession(
            user_id=user_id,
            platform="aibo",
            task=task,
            demonstrator=demonstrator,
            learner_kind="sogp",
        )
        db.add(s)
        db.flush()
        sid = s.id
        bounds = np.linspace(0, ticks, episodes + 1).round().astype(int) if episodes else []
        ep_ids = []
        for n in range(episodes):
            ep = Episode(session_id=sid, number=n, start_tick=int(bounds[n]),
                         end_tick=int(bounds[n + 1]) - 1, success=n % 2 == 0)  # fmt: skip
            db.add(ep)
            db.flush()
            ep_ids.append(ep.id)
    U = perceptions_unit(rng, ticks)
    perceptions = AIBO_PERCEPTION.from_unit(U)
    rows = []
    frame = None
    for t in range(ticks):
        if t >= lag and t % 3 != 2:
            frame = t - lag
        if frame is None:
            demo = None
        else:
            answer = (
                rng.uniform(-1, 1, D_OUT)
                if random_actions
                else true_policy(U[frame][None])[0] + noise * rng.standard_normal(D_OUT)
            )
            demo = AIBO_ACTUATION.from_unit(np.clip(answer, -1, 1))
        zero = np.zeros(D_OUT)
        proposal = AIBO_ACTUATION.from_unit(np.full(D_OUT, 0.01 * (t % 50)))
        source = Source.DEMONSTRATOR if demo is not None else Source.DEFAULT
        if demo is not None and t % 7 == 0:
            source = Source.LEARNER
        applied = proposal if source is Source.LEARNER else demo if demo is not None else zero
        episode_id = None
        if episodes:
            episode_id = ep_ids[int(np.searchsorted(bounds, t, side="right")) - 1]
        rows.append(
            {
                "session_id": sid,
                "episode_id": episode_id,
                "tick": t,
                "frame_answered": frame,
                "nominal_time": t / 30,
                "wall_time": wall0 + t / 30,
                "perception": perceptions[t],
                "demonstrator_action": demo,
                "learner_action": proposal,
                "learner_confidence": 0.001 * (t % 100),
                "source": source,
                "confidence": 1.0,
                "intervention": False,
                "applied_action": applied,
                "demonstration_requested": t % 2 == 0,
                "learned": demo is not None,
                "sim_version": "test",
                "info": {"events": ["goal"] if t == goal_at else [], "ball_in_goal": False},
            }
        )
    with engine.begin() as conn:
        conn.execute(insert(SampleRecord), rows)
    return sid


def pairs_of(ticks: int, lag: int = 2) -> int:
    """Demonstrated pairs :func:`add_session` makes (distinct frames answered)."""
    frames = set()
    frame = None
    for t in range(ticks):
        if t >= lag and t % 3 != 2:
            frame = t - lag
        if frame is not None:
            frames.add(frame)
    return len(frames)
