"""Alembic environment: the URL comes from the service settings unless the caller passes
a connection (``config.attributes["connection"]``, as pytest-alembic and the tests do) or
sets ``sqlalchemy.url`` on the config."""

from __future__ import annotations

from logging.config import fileConfig

from alembic import context
from sqlalchemy import Connection, Engine

from backend.core.db import make_engine
from backend.storage.models import Base, created_on
from backend.storage.partitions import is_partition

config = context.config
# Logging comes from alembic.ini on the command line only: a caller that hands over its own
# connection (the app, pytest-alembic) or sets configure_logger=False keeps its logging.
if (
    config.config_file_name is not None
    and config.attributes.get("connection") is None
    and config.attributes.get("configure_logger", True)
):
    fileConfig(config.config_file_name, disable_existing_loggers=False)

target_metadata = Base.metadata


def _url() -> str:
    from backend.core.config import get_settings

    return config.get_main_option("sqlalchemy.url") or get_settings().database_url


def _include_name(name: str | None, type_: str, parent_names: object) -> bool:
    # The partitions of samples (PostgreSQL) are storage, not tables of the models.
    return not (type_ == "table" and name is not None and is_partition(name))


def _include_object(
    obj: object, name: str | None, type_: str, reflected: bool, compare_to: object
) -> bool:
    # A constraint the models create on some databases only (ddl_if) is compared there only.
    if reflected or type_ not in ("unique_constraint", "index", "foreign_key_constraint"):
        return True
    return created_on(obj, context.get_context().dialect)


def _configure(connection: Connection) -> None:
    context.configure(
        connection=connection,
        target_metadata=target_metadata,
        include_name=_include_name,
        include_object=_include_object,
        # SQLite cannot ALTER most things; batch mode recreates the table instead.
        render_as_batch=True,
        compare_type=True,
    )


def run_migrations_offline() -> None:
    context.configure(
        url=_url(),
        target_metadata=target_metadata,
        literal_binds=True,
        render_as_batch=True,
        dialect_opts={"paramstyle": "named"},
    )
    with context.begin_transaction():
        context.run_migrations()


def run_migrations_online() -> None:
    given = config.attributes.get("connection")
    if isinstance(given, Connection):
        _configure(given)
        with context.begin_transaction():
            context.run_migrations()
        return
    # pytest-alembic hands over an Engine; otherwise build one from the settings.
    engine = given if isinstance(given, Engine) else make_engine(_url())
    try:
        with engine.connect() as connection:
            _configure(connection)
            with context.begin_transaction():
                context.run_migrations()
    finally:
        if engine is not given:
            engine.dispose()


if context.is_offline_mode():
    run_migrations_offline()
else:
    run_migrations_online()
