"""Alembic environment: metadata from server.models, URL from the caller or from Settings."""

from __future__ import annotations

from alembic import context

from server.db import make_engine
from server.models import Base
from server.settings import Settings

config = context.config
url = config.get_main_option("sqlalchemy.url") or Settings().resolved_database_url


def run_migrations_offline() -> None:
    context.configure(
        url=url,
        target_metadata=Base.metadata,
        literal_binds=True,
        compare_type=True,
        render_as_batch=url.startswith("sqlite"),
    )
    with context.begin_transaction():
        context.run_migrations()


def run_migrations_online() -> None:
    engine = make_engine(url)
    try:
        with engine.connect() as connection:
            sqlite = url.startswith("sqlite")
            if sqlite:
                # batch mode alters a SQLite table by copy, drop and rename; with foreign keys enforced, the drop
                # would cascade to every row that refers to the table (results, progress, artifacts). SQLite
                # ignores this pragma inside a transaction, so it is set before the migrations' one.
                connection.exec_driver_sql("PRAGMA foreign_keys=OFF")
                connection.commit()
            # batch mode lets SQLite alter tables by copy-and-move, as later migrations will need
            context.configure(
                connection=connection,
                target_metadata=Base.metadata,
                compare_type=True,
                render_as_batch=url.startswith("sqlite"),
            )
            with context.begin_transaction():
                context.run_migrations()
                if sqlite:
                    broken = connection.exec_driver_sql("PRAGMA foreign_key_check").all()
                    if broken:
                        raise RuntimeError(f"the migration left rows whose foreign keys point nowhere: {broken[:5]}")
            if sqlite:
                connection.exec_driver_sql("PRAGMA foreign_keys=ON")
    finally:
        engine.dispose()  # no connections left behind by a migration


if context.is_offline_mode():
    run_migrations_offline()
else:
    run_migrations_online()
