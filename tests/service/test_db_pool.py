"""The API's pooled PostgreSQL connections: one the server closed is replaced before use once it has been idle
(server.db._ping_when_idle), and one just used is handed out without a round trip of its own."""

from __future__ import annotations

import pytest
from sqlalchemy import text
from sqlalchemy.exc import OperationalError

from server import db


def _backend(engine) -> int:
    with engine.connect() as conn:
        return conn.scalar(text("SELECT pg_backend_pid()"))


def _terminate(url: str, pid: int) -> None:
    """End the server process of a connection, from a connection outside the pool under test."""
    other = db.make_engine(url, pooled=False)
    with other.connect() as conn:
        assert conn.scalar(text("SELECT pg_terminate_backend(:p)"), {"p": pid}) is True
    other.dispose()


def test_an_idle_connection_the_server_closed_is_replaced_before_use(pg_url, monkeypatch):
    monkeypatch.setattr(db, "PING_IDLE_S", 0.0)  # every checked-in connection counts as idle
    engine = db.make_engine(pg_url)
    try:
        first = _backend(engine)
        _terminate(pg_url, first)
        # the pool holds one connection, the terminated one: pinged and replaced
        with engine.connect() as conn:
            assert conn.scalar(text("SELECT 1")) == 1
            assert conn.scalar(text("SELECT pg_backend_pid()")) != first
    finally:
        engine.dispose()


def test_a_connection_used_just_now_is_not_pinged(pg_url, monkeypatch):
    monkeypatch.setattr(db, "PING_IDLE_S", 3600.0)
    engine = db.make_engine(pg_url)
    try:
        first = _backend(engine)
        _terminate(pg_url, first)
        # no ping found it closed: its first statement does
        with pytest.raises(OperationalError), engine.connect() as conn:
            conn.execute(text("SELECT 1"))
        # that failure invalidated the pool: the next request gets a new connection
        assert _backend(engine) != first
    finally:
        engine.dispose()
