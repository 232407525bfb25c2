"""Database engine and sessions. Tables are created by Alembic only (see migrations/)."""

from __future__ import annotations

import os
import time
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from datetime import datetime, UTC
from pathlib import Path

from sqlalchemy import CursorResult, Engine, Executable, create_engine, event
from sqlalchemy.exc import DisconnectionError
from sqlalchemy.orm import Session, sessionmaker
from sqlalchemy.pool import NullPool


def utcnow() -> datetime:
    """Timezone-naive UTC now: SQLite drops tz info, so every stored time is naive UTC."""
    return datetime.now(UTC).replace(tzinfo=None)


def normalize_url(url: str) -> str:
    """postgresql:// means the installed psycopg2 driver (SQLAlchemy 2.1 would pick psycopg 3)."""
    for prefix in ("postgresql://", "postgres://"):
        if url.startswith(prefix):
            return "postgresql+psycopg2://" + url[len(prefix) :]
    return url


def private_file(path: Path) -> None:
    """Create `path` (and its folder) readable by this user only, or make it so: an embedded SQLite database
    or broker holds token hashes and every submission. SQLite gives its -wal and -shm files the same mode."""
    path.parent.mkdir(parents=True, exist_ok=True)
    # Open the file only to create it: closing any descriptor of a file drops every POSIX lock this process
    # holds on it, so reopening a database that another engine of this process uses would release its locks.
    with suppress(FileExistsError):
        os.close(os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o600))
    os.chmod(path, 0o600)


def make_engine(url: str, pooled: bool = True) -> Engine:
    """An engine for `url`; SQLite gets WAL and a busy timeout so the API and the worker share it. `pooled=False`
    keeps no connection open between uses (a worker's main process, whose pool children fork from it)."""
    url = normalize_url(url)
    if url.startswith("sqlite"):
        path = url.split("///", 1)[-1]
        if path and path != ":memory:":
            private_file(Path(path))
        pool = {} if pooled else {"poolclass": NullPool}
        engine = create_engine(url, connect_args={"timeout": 30, "check_same_thread": False}, **pool)

        @event.listens_for(engine, "connect")
        def _sqlite_pragmas(dbapi_conn, _record) -> None:
            cur = dbapi_conn.cursor()
            cur.execute("PRAGMA journal_mode=WAL")
            cur.execute("PRAGMA foreign_keys=ON")
            cur.execute("PRAGMA busy_timeout=30000")
            cur.close()

        return engine
    if not pooled:
        return create_engine(url, poolclass=NullPool)
    engine = create_engine(url)
    _ping_when_idle(engine)
    return engine


PING_IDLE_S = 1.0  # a pooled connection unused for longer is pinged before it is handed out


def _ping_when_idle(engine: Engine) -> None:
    """Hand out no pooled connection the server has closed (a restart, an idle timeout), as pool_pre_ping does,
    but ping only a connection idle for PING_IDLE_S: a busy process reuses its connections many times a second,
    and a ping on every checkout would be a round trip of its own in every request. A connection the server
    closes within that second fails its request's first statement, which invalidates the pool."""

    @event.listens_for(engine, "checkin")
    def _idle_from(_dbapi_connection, record) -> None:
        record.info["idle_since"] = time.monotonic()  # record.info: cleared when the connection is replaced

    @event.listens_for(engine, "checkout")
    def _ping(dbapi_connection, record, _proxy) -> None:
        since = record.info.get("idle_since")
        if since is None or time.monotonic() - since < PING_IDLE_S:  # a new connection, or one just used
            return
        try:
            with dbapi_connection.cursor() as cursor:
                cursor.execute("SELECT 1")
        except Exception as error:  # the pool opens a new connection in its place (up to three tries)
            raise DisconnectionError(f"a pooled connection was closed: {error}") from error


def make_session_factory(engine: Engine) -> sessionmaker[Session]:
    """Sessions that keep loaded attributes after commit (responses are built after the commit)."""
    return sessionmaker(engine, expire_on_commit=False)


@contextmanager
def session_scope(factory: sessionmaker[Session]) -> Iterator[Session]:
    """One transaction: commit on success, roll back on any error."""
    session = factory()
    try:
        yield session
        session.commit()
    except BaseException:
        session.rollback()
        raise
    finally:
        session.close()


def changed(session: Session, statement: Executable) -> int:
    """Execute an UPDATE (or DELETE) and return how many rows it changed: a compare-and-set's outcome."""
    result = session.execute(statement)
    assert isinstance(result, CursorResult)
    return result.rowcount


MIGRATIONS_DIR = Path(__file__).resolve().parent.parent / "migrations"


def alembic_config(url: str):
    """An Alembic config for `url` that works without alembic.ini (installed package, tests)."""
    from alembic.config import Config

    cfg = Config()
    cfg.set_main_option("script_location", str(MIGRATIONS_DIR))
    cfg.set_main_option("sqlalchemy.url", url.replace("%", "%%"))
    return cfg


def latest_revision() -> str:
    """The newest migration's revision, read from the file names (each migration's revision is its file name's
    number, NNNN_what.py; tests/service/test_migrations.py checks that against Alembic's head), so a command that
    only reads can check the database without loading Alembic."""
    return max(path.name.split("_", 1)[0] for path in (MIGRATIONS_DIR / "versions").glob("[0-9]*_*.py"))


def check_revision(engine: Engine) -> None:
    """Refuse a database that is not at the latest revision, naming both and the fix, before anything reads it."""
    from sqlalchemy import text
    from sqlalchemy.exc import DBAPIError

    wanted = latest_revision()
    try:
        conn = engine.connect()
    except DBAPIError as exc:
        reason = str(exc.orig).strip().splitlines()[0] if exc.orig is not None else type(exc).__name__
        raise ValueError(f"cannot reach the database ({reason}): start it, or name another one") from None
    with conn:
        try:
            found = conn.scalar(text("SELECT version_num FROM alembic_version"))
        except DBAPIError:  # no such table: never migrated
            found = None
    if found != wanted:
        at = "has no migrations applied" if found is None else f"is at revision {found}"
        raise ValueError(f"the database {at}; this nerfslam needs revision {wanted}: run `nerfslam db upgrade`")


def upgrade_database(url: str, revision: str = "head") -> None:
    """Apply the Alembic migrations up to `revision`."""
    from alembic import command

    command.upgrade(alembic_config(url), revision)


def downgrade_database(url: str, revision: str = "base") -> None:
    """Revert the Alembic migrations down to `revision`."""
    from alembic import command

    command.downgrade(alembic_config(url), revision)
