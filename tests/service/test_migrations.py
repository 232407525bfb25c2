"""Alembic migrations: upgrade, no drift from the models, downgrade, upgrade again; SQLite and PostgreSQL."""
from __future__ import annotations

import pytest
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from sqlalchemy import inspect

from server.db import downgrade_database, make_engine, upgrade_database
from server.models import Base

TABLES = {"api_token", "artifact", "dataset", "progress", "run", "scenario", "sequence", "sequence_result",
          "submission", "submission_file"}


def _round_trip(url: str) -> None:
    engine = make_engine(url)
    try:
        upgrade_database(url)
        assert set(inspect(engine).get_table_names()) == TABLES | {"alembic_version"}
        with engine.connect() as conn:
            diff = compare_metadata(MigrationContext.configure(conn, opts={"compare_type": True}), Base.metadata)
        assert diff == [], f"the models and the migrations disagree: {diff}"
        downgrade_database(url)
        assert set(inspect(engine).get_table_names()) == {"alembic_version"}
        upgrade_database(url)
        assert set(inspect(engine).get_table_names()) == TABLES | {"alembic_version"}
    finally:
        engine.dispose()


def test_migrations_round_trip_on_sqlite(tmp_path):
    _round_trip(f"sqlite:///{tmp_path / 'm.sqlite'}")


@pytest.mark.services
def test_migrations_round_trip_on_postgresql(pg_url):
    _round_trip(pg_url)
