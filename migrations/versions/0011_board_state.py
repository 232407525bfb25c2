"""Boards kept incrementally (server/boards/state.py): a board's rows as rows of the database, changed in the
transaction that changes their runs, where every finished run used to rebuild the whole board.

board: a scenario's board (sequence "") or a sequence's, on one track. board_row: one row of a board as the
boards group runs (a config's repeats, or one run), with its order key and its mean per catalog metric; a row
that left keeps n = 0 and the board epoch it left at, so every API process learns it left. board_member: which
row holds a run. board_dirty: the runs a transaction changed, noted by the triggers below and drained by the
application (server.boards.state.drain) before that transaction commits.

The triggers note a run when it enters or leaves the set the boards read (current, and succeeded or partial),
when a result of such a run is written or removed, when its submission's visibility changes and when its
owner's name changes. The new tables are filled by the full rebuild (server.boards.state.rebuild_boards), so an
upgraded deployment's boards hold its runs. run.status gets an index of its own (the board page lists the
runs in progress beside the board), and so does submission.config_sha256 (a change to one of a config's
repeats reads them all).

Revision ID: 0011
Revises: 0010
Create Date: 2026-12-25
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0011"
down_revision = "0010"
branch_labels = None
depends_on = None

# engine.metrics.catalog's keys when this revision was written (a later metric gets its own migration)
METRICS = (
    "ate_cm", "ate_mean_cm", "ate_median_cm", "ate_max_cm", "ate_raw_cm", "ate_rot_deg", "rpe_trans_cm",
    "rpe_rot_deg", "acc_cm", "comp_cm", "comp_ratio", "precision", "recall", "fscore", "procedural_psnr",
    "procedural_depth_l1_cm", "heldout_psnr", "heldout_depth_l1_cm", "tracking_ms", "mapping_ms", "total_s",
    "model_mb", "peak_memory_mb",
)  # fmt: skip
RANKED = ("partial", "succeeded")  # server.lifecycle.RANKED when this revision was written
_ranked = ", ".join(f"'{status}'" for status in RANKED)


def _on_board(row: str) -> str:
    return f"({row}.is_current AND {row}.status IN ({_ranked}))"


def _runs_on_board(where: str) -> str:
    return f"SELECT run.id FROM run WHERE {where} AND {_on_board('run')}"


_owned = (
    "SELECT run.id FROM run JOIN submission ON submission.id = run.submission_id "
    "JOIN api_token ON api_token.id = submission.token_id WHERE api_token.user_id = NEW.id AND " + _on_board("run")
)
# (trigger name, table, event, condition, the run ids to note)
TRIGGERS = (
    ("board_dirty_run_insert", "run", "INSERT", _on_board("NEW"), "SELECT NEW.id"),
    (
        "board_dirty_run_update",
        "run",
        "UPDATE OF status, is_current",
        f"{_on_board('OLD')} <> {_on_board('NEW')}",
        "SELECT NEW.id",
    ),
    ("board_dirty_run_delete", "run", "DELETE", _on_board("OLD"), "SELECT OLD.id"),
    ("board_dirty_result_insert", "sequence_result", "INSERT", "TRUE", _runs_on_board("run.id = NEW.run_id")),
    ("board_dirty_result_update", "sequence_result", "UPDATE", "TRUE", _runs_on_board("run.id = NEW.run_id")),
    ("board_dirty_result_delete", "sequence_result", "DELETE", "TRUE", _runs_on_board("run.id = OLD.run_id")),
    (
        "board_dirty_visibility",
        "submission",
        "UPDATE OF visibility",
        "OLD.visibility <> NEW.visibility",
        _runs_on_board("run.submission_id = NEW.id"),
    ),
    ("board_dirty_user_name", "user_account", "UPDATE OF name", "OLD.name <> NEW.name", _owned),
)


# migration 0006's triggers advancing the board epoch: server.boards.state advances it instead, once per
# transaction that changes a board, after the rows it changed (dropped here, made again by the downgrade)
EPOCH_TRIGGERS = (
    ("board_epoch_run_insert", "run", "INSERT", _on_board("NEW")),
    ("board_epoch_run_update", "run", "UPDATE OF status, is_current", f"{_on_board('OLD')} <> {_on_board('NEW')}"),
    ("board_epoch_run_delete", "run", "DELETE", _on_board("OLD")),
    ("board_epoch_action", "run_action", "INSERT", "TRUE"),
)
BUMP = "UPDATE board_epoch SET n = n + 1 WHERE id = 1"


def upgrade() -> None:
    postgresql = op.get_bind().dialect.name == "postgresql"
    for name, table, *_ in EPOCH_TRIGGERS:
        op.execute(f"DROP TRIGGER {name}" + (f" ON {table}" if postgresql else ""))
    if postgresql:
        op.execute("DROP FUNCTION bump_board_epoch()")
    # the board page lists a scenario's runs in progress beside its board: by status, not a scan of every run
    op.create_index("ix_run_status", "run", ["status"])
    # a change to one of a config's repeats reads them all (server.boards.state._members): by their digest
    op.create_index("ix_submission_config_sha256", "submission", ["config_sha256"])
    op.create_table(
        "board",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("scenario_id", sa.Integer(), nullable=False),
        sa.Column("sequence", sa.String(length=64), nullable=False),
        sa.Column("track", sa.String(length=16), nullable=False),
        sa.Column("rebuilt", sa.Integer(), nullable=False),
        sa.ForeignKeyConstraint(
            ["scenario_id"], ["scenario.id"], name=op.f("fk_board_scenario_id_scenario"), ondelete="CASCADE"
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_board")),
        sa.UniqueConstraint("scenario_id", "sequence", "track", name=op.f("uq_board_scenario_id_sequence_track")),
    )
    op.create_table(
        "board_row",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("board_id", sa.Integer(), nullable=False),
        sa.Column("key", sa.Text(), nullable=False),
        sa.Column("version", sa.Integer(), nullable=False),
        sa.Column("n", sa.Integer(), nullable=False),
        sa.Column("run_ids", sa.JSON(), nullable=False),
        sa.Column("official", sa.Boolean(), nullable=False),
        sa.Column("complete", sa.Boolean(), nullable=False),
        sa.Column("hardware", sa.String(length=300), nullable=False),
        sa.Column("kind", sa.String(length=16), nullable=False),
        sa.Column("renderer", sa.String(length=100), nullable=True),
        sa.Column("field", sa.String(length=100), nullable=True),
        sa.Column("structure", sa.String(length=100), nullable=True),
        sa.Column("order_key", sa.LargeBinary(), nullable=False),
        *(sa.Column(key, sa.Float(), nullable=True) for key in METRICS),
        sa.ForeignKeyConstraint(["board_id"], ["board.id"], name=op.f("fk_board_row_board_id_board"), ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_board_row")),
        sa.UniqueConstraint("board_id", "key", name=op.f("uq_board_row_board_id_key")),
    )
    op.create_index("ix_board_row_board_version", "board_row", ["board_id", "version"])
    op.create_index("ix_board_row_board_order", "board_row", ["board_id", "order_key"])
    op.create_table(
        "board_member",
        sa.Column("run_id", sa.Integer(), nullable=False),
        sa.Column("board_id", sa.Integer(), nullable=False),
        sa.Column("row_id", sa.Integer(), nullable=False),
        sa.ForeignKeyConstraint(
            ["board_id"], ["board.id"], name=op.f("fk_board_member_board_id_board"), ondelete="CASCADE"
        ),
        sa.ForeignKeyConstraint(
            ["row_id"], ["board_row.id"], name=op.f("fk_board_member_row_id_board_row"), ondelete="CASCADE"
        ),
        sa.PrimaryKeyConstraint("run_id", "board_id", name=op.f("pk_board_member")),
    )
    op.create_index(op.f("ix_board_member_row_id"), "board_member", ["row_id"])
    op.create_table(
        "board_dirty",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("run_id", sa.Integer(), nullable=False),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_board_dirty")),
    )

    for name, table, event, condition, runs in TRIGGERS:
        note = f"INSERT INTO board_dirty (run_id) {runs}"
        if postgresql:
            op.execute(
                f"CREATE FUNCTION {name}() RETURNS trigger AS $$ BEGIN {note}; RETURN NULL; END $$ LANGUAGE plpgsql"
            )
            op.execute(
                f"CREATE TRIGGER {name} AFTER {event} ON {table} FOR EACH ROW WHEN ({condition}) "
                f"EXECUTE FUNCTION {name}()"
            )
        else:  # SQLite spells TRUE as 1
            op.execute(
                f"CREATE TRIGGER {name} AFTER {event} ON {table} FOR EACH ROW "
                f"WHEN ({condition.replace('TRUE', '1')}) BEGIN {note}; END"
            )

    # the full rebuild, by the application's code: the boards as they read the rows stored now
    from sqlalchemy.orm import Session

    from server.boards.state import rebuild_boards

    session = Session(bind=op.get_bind())
    rebuild_boards(session)
    session.flush()


def downgrade() -> None:
    postgresql = op.get_bind().dialect.name == "postgresql"
    for name, table, *_ in TRIGGERS:
        op.execute(f"DROP TRIGGER {name}" + (f" ON {table}" if postgresql else ""))
        if postgresql:
            op.execute(f"DROP FUNCTION {name}()")
    op.drop_table("board_dirty")
    op.drop_index(op.f("ix_board_member_row_id"), table_name="board_member")
    op.drop_table("board_member")
    op.drop_index("ix_board_row_board_order", table_name="board_row")
    op.drop_index("ix_board_row_board_version", table_name="board_row")
    op.drop_table("board_row")
    op.drop_table("board")
    op.drop_index("ix_submission_config_sha256", table_name="submission")
    op.drop_index("ix_run_status", table_name="run")
    if postgresql:
        op.execute(
            f"CREATE FUNCTION bump_board_epoch() RETURNS trigger AS $$ BEGIN {BUMP}; RETURN NULL; END $$ "
            "LANGUAGE plpgsql"
        )
    for name, table, event, condition in EPOCH_TRIGGERS:
        if postgresql:
            op.execute(
                f"CREATE TRIGGER {name} AFTER {event} ON {table} FOR EACH ROW WHEN ({condition}) "
                "EXECUTE FUNCTION bump_board_epoch()"
            )
        else:
            op.execute(
                f"CREATE TRIGGER {name} AFTER {event} ON {table} FOR EACH ROW "
                f"WHEN ({condition.replace('TRUE', '1')}) BEGIN {BUMP}; END"
            )
