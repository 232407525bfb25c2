"""Fixtures of the service tests (their helpers live in tests/support/service.py): the tiny dataset,
settings on a migrated database, fresh PostgreSQL and Redis databases, an app client."""

from __future__ import annotations

import logging
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest
from sqlalchemy import create_engine, text

from server.db import normalize_url
from server.settings import Settings
from tests.support.live import Live, served
from tests.support.service import PG_ADMIN_URL, Api, fresh_redis, make_settings, write_tiny_dataset


@pytest.fixture(scope="session")
def tiny_root(tmp_path_factory) -> Path:
    return write_tiny_dataset(tmp_path_factory.mktemp("tiny-dataset"))


@pytest.fixture
def settings(tmp_path) -> Settings:
    """Embedded-mode settings (SQLite database and broker) in a fresh folder, migrated."""
    from server.db import upgrade_database

    s = make_settings(tmp_path / "data")
    upgrade_database(s.resolved_database_url)
    return s


@pytest.fixture
def pg_url():
    """A fresh PostgreSQL database for one test, dropped afterwards. Fails (not skips) without PostgreSQL."""
    name = f"nerfslam_test_{uuid.uuid4().hex[:12]}"
    admin = create_engine(normalize_url(PG_ADMIN_URL), isolation_level="AUTOCOMMIT")
    with admin.connect() as conn:
        conn.execute(text(f'CREATE DATABASE "{name}"'))
    url = PG_ADMIN_URL.rsplit("/", 1)[0] + f"/{name}"
    try:
        yield url
    finally:
        with admin.connect() as conn:
            conn.execute(text("SELECT pg_terminate_backend(pid) FROM pg_stat_activity WHERE datname = :n"), {"n": name})
            conn.execute(text(f'DROP DATABASE IF EXISTS "{name}"'))
        admin.dispose()


@pytest.fixture
def redis_url() -> Iterator[str]:
    """This test process's own Redis database, emptied before and after (tests/support/service.py fresh_redis)."""
    with fresh_redis() as url:
        yield url


@pytest.fixture
def api(settings) -> Api:
    return Api(settings)


@pytest.fixture
def pg_settings(pg_url, tmp_path) -> Settings:
    """Settings on a fresh migrated PostgreSQL database, where column types and integer ranges are enforced."""
    from server.db import upgrade_database

    s = make_settings(tmp_path / "pg-data", database_url=pg_url)
    upgrade_database(s.resolved_database_url)
    return s


@pytest.fixture(params=["sqlite", "postgresql"])
def db_api(request, settings) -> Api:
    """The app on the embedded SQLite database and on a fresh PostgreSQL one (a board's queries are SQL of each)."""
    return Api(settings if request.param == "sqlite" else request.getfixturevalue("pg_settings"))


@pytest.fixture
def live_pg(pg_settings, tiny_root: Path) -> Iterator[Live]:
    """The app on PostgreSQL served over real HTTP (tests/support/live.py), the tiny dataset registered."""
    yield from served(pg_settings, tiny_root)


@pytest.fixture
def live(settings, tiny_root: Path) -> Iterator[Live]:
    """The app on embedded settings served over real HTTP, the tiny dataset registered."""
    yield from served(settings, tiny_root)


@pytest.fixture
def no_traceback(caplog):
    """Nothing logged a traceback (or an error) while the test ran: files of refusals use it for every test."""
    caplog.set_level(logging.INFO)
    yield
    bad = [r for r in caplog.records if r.exc_info or r.levelno >= logging.ERROR or "Traceback" in r.getMessage()]
    assert not bad, [r.getMessage()[:300] for r in bad]
