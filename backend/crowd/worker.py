"""The crowd trainer's process: ``python -m backend.crowd`` (its own machine, or started by
the server's lifespan: :mod:`backend.crowd.process`).

It builds an engine from the settings (``DATABASE_URL`` and the ``RGAME_CROWD_*``
variables), checks that the schema is at the migrations' head (the server or ``make
migrate`` upgrades it; the trainer never does), and runs the
:class:`~backend.crowd.trainer.CrowdTrainer` until SIGTERM or SIGINT. A stop request
waits for the step in progress; a step cut short by a kill is resumed by the next trainer
(the versions it stored are evaluated and decided then; nothing is stored twice).
"""

from __future__ import annotations

import logging
import threading

from alembic.config import Config
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory
from sqlalchemy import Engine

from backend.core.config import REPO_ROOT, Settings
from backend.core.db import make_engine
from backend.crowd import versions
from backend.crowd.trainer import CrowdTrainer, TrainerConfig, service_scopes

log = logging.getLogger(__name__)


class SchemaBehindError(RuntimeError):
    """The database is not at the migrations' head."""


def check_schema(engine: Engine) -> None:
    """Raise :class:`SchemaBehindError` unless the database is at the migrations' head."""
    cfg = Config(str(REPO_ROOT / "alembic.ini"))
    head = ScriptDirectory.from_config(cfg).get_current_head()
    with engine.connect() as conn:
        current = MigrationContext.configure(conn).get_current_revision()
    if current != head:
        raise SchemaBehindError(
            f"database at revision {current}, the code needs {head}: run `make migrate` "
            "(or start the server once) first"
        )


def make_trainer(settings: Settings, engine: Engine, holder: str | None = None) -> CrowdTrainer:
    """The trainer of the settings' scopes."""
    return CrowdTrainer(
        engine, service_scopes(settings), TrainerConfig.from_settings(settings), holder=holder
    )


def run_worker(
    settings: Settings,
    stop: threading.Event,
    *,
    once: bool = False,
    holder: str | None = None,
) -> int:
    """Run the trainer until ``stop`` (or one step with ``once``); the exit status."""
    engine = make_engine(settings.database_url)
    try:
        check_schema(engine)
        trainer = make_trainer(settings, engine, holder)
        log.info(
            "crowd trainer %s on %s: scopes %s, mode %s",
            trainer.holder,
            engine.url.render_as_string(hide_password=True),
            [s.key for s in trainer.scopes()],
            trainer.config.mode.value,
        )
        if once:
            try:
                for report in trainer.step():
                    log.info("%s", report)
            finally:
                versions.release_lease(engine, trainer.holder)
            return 0
        trainer.run(stop)
        return 0
    except SchemaBehindError as exc:
        log.error("%s", exc)
        return 2
    finally:
        engine.dispose()
