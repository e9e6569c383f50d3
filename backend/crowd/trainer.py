"""The crowd trainer: per scope, a crowd policy rebuilt as demonstrations arrive, field-tested
and promoted through the gate (thesis §3.5.1; docs/crowd.md).

One :meth:`CrowdTrainer.step` takes the lease (:func:`~backend.crowd.versions.hold_lease`:
one trainer at a time over a database) and, for every scope:

1. **Resumes** versions a stopped trainer left unjudged (stored, not evaluated or not
   decided): they are evaluated and decided now, so a kill duplicates nothing.
2. **Reads** the log rows stored since the last read (:func:`~backend.crowd.log.
   iter_log_rows`, a chunk at a time) into the scope's
   :class:`~backend.crowd.pool.PairPool`: re-aligned pairs, bounded memory. A fresh pool (a
   new process) reads the scope from the start once and counts as new only the pairs after
   the newest version's window. Excluded demonstrators are dropped.
3. **Rebuilds** when at least ``min_new_pairs`` pairs arrived since the newest version, or
   ``rebuild_seconds`` passed since it (for the first version: since the scope's first
   pair) with at least ``min_pairs`` new: reliability, weights, capped training set, a fresh
   learner (:func:`backend.crowd.build.build`). The version is stored with its lineage
   (:func:`~backend.crowd.versions.insert_version`) *before* it is evaluated.
4. **Evaluates** it on the scope's field test and, once, the task's HCC on the same trials
   (learned / HCC), then **decides** by the gate (:func:`backend.crowd.gate.decide`): it
   becomes the current crowd policy only if not worse than the current one beyond the
   field test's noise.

Time comes from the injected ``clock`` (Unix seconds), so a test runs the trainer without
sleeping; :meth:`CrowdTrainer.run` loops :meth:`step` every ``poll_seconds`` until told to
stop. Everything is synchronous: the trainer runs in its own process
(:mod:`backend.crowd.worker`), never on the web server's event loop.
"""

from __future__ import annotations

import logging
import os
import socket
import threading
import time
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields, replace

import numpy as np
from sqlalchemy import Engine
from sqlalchemy.orm import Session

from backend.core.config import Settings
from backend.crowd import versions
from backend.crowd.build import build
from backend.crowd.evaluation import FieldTestPlan, Outcome, field_test, hcc_field_test
from backend.crowd.gate import decide
from backend.crowd.learning import task_learner
from backend.crowd.log import iter_log_rows
from backend.crowd.pool import LogRows, PairPool
from backend.crowd.scope import Scope, TaskScope, parse_task_scope, study_scopes
from backend.crowd.training_set import Mode
from backend.learners.base import Learner
from backend.sessions.factory import platform_spaces
from backend.sessions.snapshot import learner_from_bytes, learner_to_bytes
from backend.storage.models import CrowdVersion, CrowdVersionStatus

log = logging.getLogger(__name__)

Evaluator = Callable[[Learner, FieldTestPlan, Callable[[int, int], None]], Outcome]
"""Scores a version: (learner, plan, progress(done, total)) -> outcome."""


@dataclass(frozen=True)
class TrainerConfig:
    """The trainer's tunables (the ``crowd_*`` settings; :meth:`from_settings`)."""

    mode: Mode = Mode.FILTERED
    threshold: float = 0.5
    min_new_pairs: int = 2000
    rebuild_seconds: float = 600.0
    min_pairs: int = 30
    memory_pairs: int = 100_000
    pairs_per_demonstrator: int = 4000
    eval_trials: int = 1
    eval_locations: tuple[int, ...] | None = None
    eval_max_ticks: int | None = None
    eval_seed: int = 0
    gate_z: float = 1.6448536269514722
    poll_seconds: float = 10.0
    lease_seconds: float = 600.0
    seed: int = 0

    @classmethod
    def from_settings(cls, s: Settings) -> TrainerConfig:
        return cls(
            mode=Mode(s.crowd_mode),
            threshold=s.crowd_threshold,
            min_new_pairs=s.crowd_min_new_pairs,
            rebuild_seconds=60.0 * s.crowd_rebuild_minutes,
            min_pairs=s.crowd_min_pairs,
            memory_pairs=s.crowd_memory_pairs,
            pairs_per_demonstrator=s.crowd_pairs_per_demonstrator,
            eval_trials=s.crowd_eval_trials,
            eval_locations=(
                None if s.crowd_eval_locations is None else tuple(s.crowd_eval_locations)
            ),
            eval_max_ticks=s.crowd_eval_max_ticks,
            eval_seed=s.crowd_eval_seed,
            gate_z=s.crowd_gate_z,
            poll_seconds=s.crowd_poll_seconds,
            lease_seconds=s.crowd_lease_seconds,
            seed=s.crowd_seed,
        )

    def plan(self, task: str) -> FieldTestPlan:
        return FieldTestPlan(
            task, self.eval_trials, self.eval_locations, self.eval_max_ticks, self.eval_seed
        )


def task_scopes(s: Settings) -> list[Scope]:
    """The task scopes the settings name, with their learner."""
    out: list[Scope] = []
    for key in s.crowd_scopes:
        platform, task = parse_task_scope(key)
        spec = task_learner(task, s.crowd_learner_kind, s.crowd_learner_params, s.crowd_max_points)
        out.append(TaskScope(platform, task, spec))
    return out


def service_scopes(s: Settings) -> Callable[[Session], list[Scope]]:
    """What the service trains: the settings' task scopes and, with ``crowd_studies``, a
    scope per study (:func:`~backend.crowd.scope.study_scopes`, listed anew each step)."""
    fixed = task_scopes(s)

    def scopes(db: Session) -> list[Scope]:
        return [*fixed, *(study_scopes(db) if s.crowd_studies else [])]

    return scopes


def _default_evaluator(
    learner: Learner, plan: FieldTestPlan, progress: Callable[[int, int], None]
) -> Outcome:
    return field_test(learner, plan, progress)


@dataclass
class ScopeReport:
    """What one step did for one scope (for logs and tests)."""

    scope: str
    read_rows: int = 0
    new_pairs: int = 0
    built: int | None = None  # version number stored
    decided: list[tuple[int, str]] = field(default_factory=list)  # (number, status)


class CrowdTrainer:
    """Rebuilds, evaluates and promotes the crowd policies of ``scopes`` (module docstring).

    Parameters
    ----------
    engine
        The service's database.
    scopes
        What to train (:class:`~backend.crowd.scope.Scope`): a fixed list, or a function
        of a database session that lists them anew at every step (scopes that appear
        while the trainer runs, such as a study opened since).
    config
        Tunables.
    clock
        Unix seconds (injected in tests).
    evaluator
        Scores a version (default: the field test of :mod:`backend.crowd.evaluation`).
    hcc_evaluator
        Scores the HCC on a plan (default: :func:`~backend.crowd.evaluation.hcc_field_test`).
    holder
        This trainer's name on the lease (default: host, pid and a random suffix).
    """

    def __init__(
        self,
        engine: Engine,
        scopes: Sequence[Scope] | Callable[[Session], Sequence[Scope]],
        config: TrainerConfig | None = None,
        *,
        clock: Callable[[], float] = time.time,
        evaluator: Evaluator | None = None,
        hcc_evaluator: Callable[[FieldTestPlan], Outcome] | None = None,
        holder: str | None = None,
    ) -> None:
        self.engine = engine
        self._scopes = scopes if callable(scopes) else list(scopes)
        self.config = config or TrainerConfig()
        self.clock = clock
        self.evaluator = evaluator or _default_evaluator
        self.hcc_evaluator = hcc_evaluator or hcc_field_test
        self.holder = holder or f"{socket.gethostname()}:{os.getpid()}:{uuid.uuid4().hex[:6]}"
        self._pools: dict[str, PairPool] = {}
        self._first_wall: dict[str, float] = {}
        self._hcc: dict[FieldTestPlan, Outcome] = {}

    # -- the loop ----------------------------------------------------------------------------
    def run(self, stop: threading.Event) -> None:
        """:meth:`step` every ``poll_seconds`` until ``stop`` is set (errors are logged and
        the next step tries again: a database outage does not end the trainer)."""
        try:
            while not stop.is_set():
                try:
                    self.step()
                except Exception:
                    log.exception("crowd trainer step failed; retrying")
                stop.wait(self.config.poll_seconds)
        finally:
            try:
                versions.release_lease(self.engine, self.holder)
            except Exception:
                log.warning("could not release the crowd trainer's lease", exc_info=True)

    def step(self) -> list[ScopeReport]:
        """One pass over every scope (module docstring); [] while another holds the lease."""
        if not self._renew():
            return []
        return [self.step_scope(scope) for scope in self.scopes()]

    def scopes(self) -> list[Scope]:
        """The scopes to train now."""
        if callable(self._scopes):
            with Session(self.engine) as db:
                return list(self._scopes(db))
        return list(self._scopes)

    def _renew(self) -> bool:
        return versions.hold_lease(
            self.engine, self.holder, self.clock(), self.config.lease_seconds
        )

    # -- one scope ---------------------------------------------------------------------------
    def step_scope(self, scope: Scope) -> ScopeReport:
        report = ScopeReport(scope.key)
        with Session(self.engine) as db:
            pending = [v.id for v in versions.undecided_versions(db, scope.key)]
        for vid in pending:
            report.decided.append(self._evaluate_and_decide(scope, vid))
        pool = self._pool(scope)
        report.read_rows = self._read(scope, pool)
        report.new_pairs = pool.new_pairs
        with Session(self.engine) as db:
            latest = versions.latest_version(db, scope.key)
            since = (
                latest.created_at.timestamp()
                if latest is not None
                else self._first_wall.get(scope.key)
            )
        if not self._due(pool, since):
            return report
        stored = self._build(scope, pool, latest)
        if stored is None:
            return report
        report.built, vid = stored
        report.decided.append(self._evaluate_and_decide(scope, vid))
        return report

    def _pool(self, scope: Scope) -> PairPool:
        pool = self._pools.get(scope.key)
        if pool is None:
            perception, actuation = platform_spaces(scope.platform)
            pool = PairPool(
                len(perception),
                len(actuation),
                budget=self.config.memory_pairs,
                max_per_demonstrator=self.config.pairs_per_demonstrator,
                min_per_demonstrator=min(64, self.config.pairs_per_demonstrator),
            )
            with Session(self.engine) as db:
                latest = versions.latest_version(db, scope.key)
            pool.set_mark(0 if latest is None else latest.through_sample_id)
            self._pools[scope.key] = pool
        return pool

    def _read(self, scope: Scope, pool: PairPool) -> int:
        with Session(self.engine) as db:
            excluded = scope.excluded_users(db)
        if excluded:
            pool.drop(excluded)
        perception, actuation = platform_spaces(scope.platform)
        n = 0
        for rows in iter_log_rows(
            self.engine,
            scope.sessions(),
            after_id=pool.read_through,
            d_in=len(perception),
            d_out=len(actuation),
        ):
            n += len(rows)
            if scope.key not in self._first_wall and len(rows):
                self._first_wall[scope.key] = float(rows.wall.min())
            if excluded:
                keep = ~np.isin(rows.users, list(excluded))
                pool.read_through = max(pool.read_through, int(rows.ids.max()))
                rows = _subset(rows, keep)
            pool.feed(rows)
        return n

    def _due(self, pool: PairPool, since: float | None) -> bool:
        cfg = self.config
        if pool.new_pairs >= cfg.min_new_pairs:
            return True
        if since is None or pool.new_pairs < cfg.min_pairs:
            return False
        return self.clock() - since >= cfg.rebuild_seconds

    def _build(
        self, scope: Scope, pool: PairPool, latest: CrowdVersion | None
    ) -> tuple[int, int] | None:
        """Train and store the next version; (number, id), or None if nothing was stored."""
        cfg = self.config
        perception, actuation = platform_spaces(scope.platform)
        with Session(self.engine) as db:
            spec = scope.learner(db)
            current = versions.current_version(db, scope.key)
            if current is not None:
                db.expunge(current)
        pairs = pool.pairs()
        built = build(
            pairs,
            pool.counts(),
            spec,
            perception,
            actuation,
            mode=cfg.mode,
            threshold=cfg.threshold,
            min_pairs=cfg.min_pairs,
            seed=cfg.seed,
            max_per_demonstrator=cfg.pairs_per_demonstrator,
        )
        if built.training_points == 0:
            log.info("crowd %s: nobody to learn from (mode %s)", scope.key, cfg.mode)
            pool.set_mark(pool.read_through)
            return None
        number = 1 if latest is None else latest.number + 1
        wall = pairs.wall
        new = versions.NewVersion(
            scope=scope.key,
            number=number,
            parent=current,
            kind=built.learner.kind,
            params=built.learner.config.model_dump(mode="json"),
            snapshot=learner_to_bytes(built.learner),
            points_seen=built.learner.n_seen_,
            mode=cfg.mode.value,
            threshold=cfg.threshold,
            applied_mode=built.applied_mode.value,
            after_sample_id=0 if latest is None else latest.through_sample_id,
            through_sample_id=pool.read_through,
            first_wall_time=float(wall.min()) if len(wall) else None,
            last_wall_time=float(wall.max()) if len(wall) else None,
            pairs_total=sum(pool.counts().values()),
            pairs_new=pool.new_pairs,
            pairs_held=len(pairs),
            training_points=built.training_points,
            demonstrators=built.demonstrators,
            train_seconds=built.train_seconds,
            meta={"platform": scope.platform, "task": scope.task, "scope": scope.key},
        )
        vid = versions.insert_version(self.engine, new, self.clock())
        pool.set_mark(pool.read_through)
        if vid is None:
            log.warning("crowd %s: version %d was stored by another trainer", scope.key, number)
            return None
        log.info(
            "crowd %s: version %d from %d pairs of %d demonstrators (%s, %d points)",
            scope.key,
            number,
            new.pairs_total,
            len(built.demonstrators),
            built.applied_mode.value,
            built.training_points,
        )
        return number, vid

    def _evaluate_and_decide(self, scope: Scope, version_id: int) -> tuple[int, str]:
        with Session(self.engine) as db:
            v = db.get(CrowdVersion, version_id)
            assert v is not None
            number, evaluated = v.number, v.trials is not None
        if scope.task is not None and not evaluated:
            self._evaluate(scope, version_id)
        elif scope.task is None:  # no field test on this platform: nothing to judge it by
            versions.finish_evaluation(
                self.engine, version_id, successes=None, trials=None, result=None,
                hcc_rate=None, error="the scope has no task to field-test",
            )  # fmt: skip
        with Session(self.engine) as db:
            v = db.get(CrowdVersion, version_id)
            assert v is not None
            if v.status is CrowdVersionStatus.FAILED:
                return number, v.status.value
            current = versions.current_version(db, scope.key)
            ref = None
            if current is not None and current.id != v.id and current.trials:
                ref = (int(current.successes or 0), int(current.trials))
            candidate = (int(v.successes or 0), int(v.trials or 0))
        verdict = decide(candidate, ref, self.config.gate_z)
        versions.decide_version(self.engine, version_id, verdict.promote, verdict.to_dict())
        status_now = "promoted" if verdict.promote else "rejected"
        log.info("crowd %s: version %d %s (%s)", scope.key, number, status_now, verdict.reason)
        return number, status_now

    def _evaluate(self, scope: Scope, version_id: int) -> None:
        assert scope.task is not None
        plan = self.config.plan(scope.task)
        eval_id, snapshot = versions.start_evaluation(self.engine, version_id, scope.task)
        last = [self.clock()]

        def progress(done: int, total: int) -> None:
            # the field test takes minutes: keep the lease and show the progress
            if self.clock() - last[0] >= min(30.0, self.config.lease_seconds / 4):
                last[0] = self.clock()
                self._renew()
                versions.evaluation_progress(self.engine, eval_id, done / max(total, 1))

        try:
            learner = learner_from_bytes(snapshot)
            outcome = self.evaluator(learner, plan, progress)
            hcc = self._hcc.get(plan)
            if hcc is None:
                hcc = self._hcc[plan] = self.hcc_evaluator(plan)
        except Exception as exc:
            log.exception("crowd %s: evaluating version %d failed", scope.key, version_id)
            versions.finish_evaluation(
                self.engine, version_id, successes=None, trials=None, result=None,
                hcc_rate=None, error=f"{type(exc).__name__}: {exc}",
            )  # fmt: skip
            return
        versions.finish_evaluation(
            self.engine,
            version_id,
            successes=outcome.successes,
            trials=outcome.trials,
            result={**outcome.result, "plan": plan.to_dict(), "hcc_successes": hcc.successes},
            hcc_rate=hcc.rate,
            error=None,
        )


def _subset(rows: LogRows, keep: np.ndarray) -> LogRows:
    return replace(rows, **{f.name: getattr(rows, f.name)[keep] for f in fields(rows)})
