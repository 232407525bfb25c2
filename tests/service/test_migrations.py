"""Alembic migrations: upgrade, no drift from the models, downgrade, upgrade again; SQLite and PostgreSQL."""

from __future__ import annotations

import json

import pytest
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from sqlalchemy import inspect

from server.db import downgrade_database, make_engine, upgrade_database
from server.models import Base

TABLES = {
    "api_token",
    "artifact",
    "dataset",
    "progress",
    "run",
    "run_action",
    "board_epoch",
    "board",
    "board_row",
    "board_member",
    "board_dirty",
    "scenario",
    "sequence",
    "sequence_result",
    "sequence_task",
    "worker_heartbeat",
    "worker_plugin",
    "submission",
    "submission_file",
    "user_account",
    "write_request",
}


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


def test_the_latest_revision_read_from_the_file_names_is_alembics_head():
    from alembic.script import ScriptDirectory

    from server.db import alembic_config, latest_revision

    assert latest_revision() == ScriptDirectory.from_config(alembic_config("sqlite://")).get_current_head()


def test_a_reading_command_refuses_a_database_behind_the_migrations(tmp_path, monkeypatch, capsys):
    """`users list` and `tokens list` read without migrating: a database behind says so and how to fix it."""
    from engine.cli import main
    from server.db import latest_revision
    from server.settings import Settings

    monkeypatch.setenv("NERFSLAM_DATA_DIR", str(tmp_path))
    assert main(["users", "list"]) == 2
    assert f"has no migrations applied; this nerfslam needs revision {latest_revision()}" in capsys.readouterr().err
    upgrade_database(Settings(data_dir=tmp_path).resolved_database_url, "0010")
    assert main(["tokens", "list"]) == 2
    err = capsys.readouterr().err
    assert "is at revision 0010" in err and "run `nerfslam db upgrade`" in err
    upgrade_database(Settings(data_dir=tmp_path).resolved_database_url)
    assert main(["users", "list"]) == 0
    monkeypatch.setenv("NERFSLAM_DATABASE_URL", "postgresql://nobody@127.0.0.1:9/none")  # the discard port
    assert main(["users", "list"]) == 2
    assert "cannot reach the database (" in capsys.readouterr().err


def test_migrations_round_trip_on_sqlite(tmp_path):
    _round_trip(f"sqlite:///{tmp_path / 'm.sqlite'}")


@pytest.mark.services
def test_migrations_round_trip_on_postgresql(pg_url):
    _round_trip(pg_url)


def test_0002_renames_the_progress_count_and_completes_failed_summaries(tmp_path):
    """Rows written under 0001 read as engine.results.SequenceSummary after 0002; the count keeps its value."""
    from sqlalchemy import text

    from engine.results import SequenceSummary

    url = f"sqlite:///{tmp_path / 'm.sqlite'}"
    engine = make_engine(url)
    try:
        upgrade_database(url, "0001")
        with engine.begin() as conn:
            conn.execute(text("INSERT INTO scenario (id, slug, title) VALUES (1, 'tiny', 'Tiny')"))
            conn.execute(text("INSERT INTO sequence (id, scenario_id, slug, position) VALUES (1, 1, 'plane-a', 0)"))
            conn.execute(
                text(
                    "INSERT INTO api_token (id, name, prefix, token_hash, is_admin, created_at) "
                    "VALUES (1, 't', 'nsb_', 'h', 0, '2026-01-01')"
                )
            )
            conn.execute(
                text(
                    "INSERT INTO submission (id, scenario_id, token_id, kind, method_name, description, "
                    "overrides, sequence_slugs, request_sha256, created_at) VALUES (1, 1, 1, 'engine', 'm', "
                    "'', '[]', '[\"plane-a\"]', 'x', '2026-01-01')"
                )
            )
            conn.execute(
                text(
                    "INSERT INTO run (id, submission_id, number, is_current, status, cancel_requested, "
                    "claim_count, queued_at) VALUES (1, 1, 1, 1, 'failed', 0, 1, '2026-01-01')"
                )
            )
            conn.execute(
                text(
                    "INSERT INTO sequence_result (id, run_id, sequence_id, status, error, metrics, created_at) "
                    "VALUES (1, 1, 1, 'failed', 'OOM', '{}', '2026-01-01')"
                )
            )
            conn.execute(
                text(
                    "INSERT INTO progress (id, run_id, sequence_id, frame, total, stage, updated_at) "
                    "VALUES (1, 1, 1, 60, 60, 'tracking', '2026-01-01')"
                )
            )
        upgrade_database(url)
        with engine.connect() as conn:
            assert conn.execute(text("SELECT frames_done, total FROM progress")).one() == (60, 60)
            stored = conn.execute(text("SELECT metrics FROM sequence_result")).scalar_one()
        summary = SequenceSummary.model_validate_json(stored)
        assert (summary.sequence, summary.status, summary.error) == ("plane-a", "failed", "OOM")
        downgrade_database(url, "0001")
        with engine.connect() as conn:
            assert conn.execute(text("SELECT frame FROM progress")).scalar_one() == 60
    finally:
        engine.dispose()


def seed_0003(conn, run_status: str) -> None:
    """A scenario with one sequence, three tokens (two named alice, one admin), a submission of token 2 and
    its run in `run_status`, as revision 0003 stores them."""
    from sqlalchemy import text

    conn.execute(text("INSERT INTO scenario (id, slug, title) VALUES (1, 'tiny', 'Tiny')"))
    # the submission's sequence exists, as sync_scenarios makes it (0005 gives each run a task per sequence)
    conn.execute(text("INSERT INTO sequence (id, scenario_id, slug, position) VALUES (1, 1, 'plane-a', 0)"))
    for token_id, name, admin in ((1, "alice", False), (2, "alice", False), (3, "ops", True)):
        conn.execute(
            text(
                "INSERT INTO api_token (id, name, prefix, token_hash, is_admin, created_at) "
                "VALUES (:id, :name, 'nsb_', :hash, :admin, '2026-01-01')"
            ),
            {"id": token_id, "name": name, "hash": f"h{token_id}", "admin": admin},
        )
    conn.execute(
        text(
            "INSERT INTO submission (id, scenario_id, token_id, kind, method_name, description, "
            "overrides, sequence_slugs, request_sha256, created_at) VALUES (1, 1, 2, 'engine', 'm', "
            "'', '[]', '[\"plane-a\"]', 'x', '2026-01-01')"
        )
    )
    conn.execute(
        text(
            "INSERT INTO run (id, submission_id, number, is_current, status, cancel_requested, "
            "claim_count, queued_at) VALUES (1, 1, 1, true, :status, false, 0, '2026-01-01')"
        ),
        {"status": run_status},
    )


@pytest.mark.parametrize("backend", ["sqlite", pytest.param("postgresql", marks=pytest.mark.services)])
def test_0004_gives_every_token_a_user_so_every_run_keeps_its_owner(backend, tmp_path, request):
    """Tokens stored under 0003 (two with one name, one admin) each get a user; admin scope for the admin token;
    a recorded act gets its token's user; downgrading gives the admin flag back."""
    from sqlalchemy import text

    url = f"sqlite:///{tmp_path / 'm.sqlite'}" if backend == "sqlite" else request.getfixturevalue("pg_url")
    engine = make_engine(url)
    try:
        upgrade_database(url, "0003")
        with engine.begin() as conn:
            seed_0003(conn, "cancelled")
            conn.execute(
                text(
                    "INSERT INTO run_action (id, run_id, token_id, action, as_admin, at) "
                    "VALUES (1, 1, 3, 'cancel', true, '2026-01-01')"
                )
            )
        upgrade_database(url)
        with engine.connect() as conn:
            users = conn.execute(text("SELECT id, name, is_admin FROM user_account ORDER BY id")).all()
            assert [(name, bool(admin)) for _, name, admin in users] == [
                ("alice", False),
                ("alice-2", False),
                ("ops", True),
            ]
            ids = {name: uid for uid, name, _ in users}
            owner = conn.execute(
                text(
                    "SELECT u.name FROM submission s JOIN api_token t ON t.id = s.token_id "
                    "JOIN user_account u ON u.id = t.user_id WHERE s.id = 1"
                )
            ).scalar_one()
            assert owner == "alice-2"
            scopes = dict(conn.execute(text("SELECT id, scopes FROM api_token")).all())
            assert {k: v if isinstance(v, list) else json.loads(v) for k, v in scopes.items()} == {
                1: ["submit"],
                2: ["submit"],
                3: ["submit", "admin"],
            }
            assert conn.execute(text("SELECT user_id FROM run_action")).scalar_one() == ids["ops"]
            assert conn.execute(text("SELECT visibility FROM submission")).scalar_one() == "public"
        downgrade_database(url, "0003")
        with engine.connect() as conn:
            flags = dict(conn.execute(text("SELECT id, is_admin FROM api_token")).all())
            assert {k: bool(v) for k, v in flags.items()} == {1: False, 2: False, 3: True}
    finally:
        engine.dispose()


def test_0006_names_the_statuses_the_boards_rank_and_the_catalog():
    """The board epoch's triggers hold the ranked statuses as SQL, and the revision adds a column per metric it
    knows: they must be server.lifecycle.RANKED and engine.metrics.catalog (a new metric needs a new revision)."""
    import importlib.util

    from engine.metrics.catalog import METRICS
    from server.db import MIGRATIONS_DIR
    from server.lifecycle import RANKED

    spec = importlib.util.spec_from_file_location("m0006", MIGRATIONS_DIR / "versions" / "0006_queryable_summaries.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert set(module.RANKED) == {str(status) for status in RANKED}
    assert list(module.METRICS) == list(METRICS)


@pytest.mark.parametrize("backend", ["sqlite", pytest.param("postgresql", marks=pytest.mark.services)])
def test_0006_fills_the_board_columns_from_the_stored_summaries_and_keeps_the_epoch(backend, tmp_path, request):
    """A result stored before 0006 gets its protocol, hardware label and metric columns from its summary, as the
    application writes them (server.models.result_scores); a NaN SQLite took in reads null; the epoch starts at
    0 and advances when the run leaves the boards' set, not when an unrelated column changes."""
    from sqlalchemy import text

    from engine.results import SequenceSummary
    from server.models import result_scores

    url = f"sqlite:///{tmp_path / 'm.sqlite'}" if backend == "sqlite" else request.getfixturevalue("pg_url")
    provenance = {
        "engine_version": "0.1.0", "git_commit": "unknown", "python": "3.11.7", "torch": "2.13.0", "open3d": "0.19",
        "numpy": "2.2", "device": "cpu", "cpu_model": "AMD EPYC", "threads": 2, "host": "box",
    }  # fmt: skip
    summary = {"sequence": "plane-a", "status": "succeeded", "ate_cm": 1.25, "acc_cm": 2.5, "protocol": "paper",
               "provenance": provenance}  # fmt: skip
    stored = json.dumps(summary)
    if backend == "sqlite":
        stored = stored.replace('"acc_cm": 2.5', '"acc_cm": NaN')  # as Python's json wrote a NaN before 0006
    engine = make_engine(url)
    try:
        upgrade_database(url, "0003")
        with engine.begin() as conn:
            seed_0003(conn, "succeeded")
        upgrade_database(url, "0005")
        with engine.begin() as conn:
            conn.execute(
                text(
                    "INSERT INTO sequence_result (id, run_id, sequence_id, status, metrics, created_at) "
                    "VALUES (1, 1, 1, 'succeeded', :m, '2026-01-01')"
                ),
                {"m": stored},
            )
        upgrade_database(url, "0010")  # from 0011 on the application advances the epoch (server.boards.state)
        expected = result_scores(SequenceSummary.model_validate(summary))
        if backend == "sqlite":
            expected["acc_cm"] = None
        assert expected["hardware"] == "AMD EPYC (2 threads)" and expected["ate_cm"] == 1.25
        columns = ", ".join(f'"{key}"' for key in expected)
        with engine.begin() as conn:
            row = conn.execute(text(f"SELECT {columns} FROM sequence_result")).one()
            assert dict(zip(expected, row)) == expected
            assert conn.execute(text("SELECT n FROM board_epoch")).scalar_one() == 0
            conn.execute(text("UPDATE run SET claim_count = 2"))
            assert conn.execute(text("SELECT n FROM board_epoch")).scalar_one() == 0
            conn.execute(text("UPDATE run SET is_current = false"))
            assert conn.execute(text("SELECT n FROM board_epoch")).scalar_one() == 1
    finally:
        engine.dispose()
