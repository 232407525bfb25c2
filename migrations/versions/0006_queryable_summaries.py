"""Boards at 10,000 runs (docs/rest.md "Leaderboards and downloads"): the numbers the boards read as columns,
and a board epoch the database keeps.

sequence_result gains `protocol`, `hardware` and one float column per metric of the catalog, copied out of the
stored summary (the application keeps them in step on every write: server.models.result_scores); existing rows
are filled from their summaries here. A board then reads numbers instead of parsing a JSON document per result.
Before the fill, an SQLite summary holding a NaN or infinite metric (Python's JSON writes NaN / Infinity, which
SQLite's JSON functions refuse) gets null there, as every summary is stored from now on.

submission.config becomes JSONB on PostgreSQL: the boards read five keys of it per run, and the json type parses
the whole text again for every key.

board_epoch: one row whose counter triggers advance in the transaction of every change the boards depend on: a run
entering or leaving the set they read (current, and succeeded or partial: server.lifecycle.RANKED), inserted,
updated or deleted, and every recorded run action (cancel, rerun, publish). The boards' cache key becomes one
primary-key read, where counting the runs cost a scan of them per request.

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-18
"""

from __future__ import annotations

import json
import math

import sqlalchemy as sa
from alembic import op

revision = "0006"
down_revision = "0005"
branch_labels = None
depends_on = None

# engine.metrics.catalog's keys when this revision was written (a later metric gets its own migration)
METRICS = (
    "ate_cm", "ate_mean_cm", "ate_median_cm", "ate_max_cm", "ate_raw_cm", "ate_rot_deg", "rpe_trans_cm",
    "rpe_rot_deg", "acc_cm", "comp_cm", "comp_ratio", "precision", "recall", "fscore", "procedural_psnr",
    "procedural_depth_l1_cm", "heldout_psnr", "heldout_depth_l1_cm", "tracking_ms", "mapping_ms", "total_s",
    "model_mb", "peak_memory_mb",
)  # fmt: skip
RANKED = ("partial", "succeeded")  # server.lifecycle.RANKED when this revision was written (a test checks both)
_ranked = ", ".join(f"'{status}'" for status in RANKED)


def _on_board(row: str) -> str:
    """SQL: whether the run row `row` (NEW / OLD) is one the boards read."""
    return f"({row}.is_current AND {row}.status IN ({_ranked}))"


# (trigger name, table, event, condition): each advances the epoch when its condition holds
TRIGGERS = (
    ("board_epoch_run_insert", "run", "INSERT", _on_board("NEW")),
    ("board_epoch_run_update", "run", "UPDATE OF status, is_current", f"{_on_board('OLD')} <> {_on_board('NEW')}"),
    ("board_epoch_run_delete", "run", "DELETE", _on_board("OLD")),
    ("board_epoch_action", "run_action", "INSERT", "TRUE"),
)
BUMP = "UPDATE board_epoch SET n = n + 1 WHERE id = 1"


def _finite(value):
    return None if isinstance(value, float) and not math.isfinite(value) else value


def _fill_sql(postgresql: bool) -> str:
    """One UPDATE copying every summary's protocol, hardware label (engine.provenance.hardware_label) and metrics
    into the new columns."""

    def text(path: str) -> str:
        keys = path.split(".")
        if postgresql:
            return f"(metrics #>> '{{{','.join(keys)}}}')"
        return f"json_extract(metrics, '$.{path}')"

    number = (lambda key: f"CAST({text(key)} AS DOUBLE PRECISION)") if postgresql else text
    device, cpu, threads = text("provenance.device"), text("provenance.cpu_model"), text("provenance.threads")
    hardware = (
        f"CASE WHEN {device} IS NULL THEN NULL WHEN {device} <> 'cpu' THEN {device} "
        f"ELSE {cpu} || ' (' || {threads} || ' threads)' END"
    )
    sets = [f"protocol = {text('protocol')}", f"hardware = {hardware}"]
    sets += [f'"{key}" = {number(key)}' for key in METRICS]
    return "UPDATE sequence_result SET " + ", ".join(sets)


def upgrade() -> None:
    bind = op.get_bind()
    postgresql = bind.dialect.name == "postgresql"
    if not postgresql:
        rows = bind.execute(sa.text("SELECT id, metrics FROM sequence_result WHERE json_valid(metrics) = 0")).all()
        for row_id, text in rows:
            summary = {key: _finite(value) for key, value in json.loads(text).items()}
            bind.execute(
                sa.text("UPDATE sequence_result SET metrics = :m WHERE id = :id"),
                {"m": json.dumps(summary), "id": row_id},
            )
    with op.batch_alter_table("sequence_result") as batch:
        batch.add_column(sa.Column("protocol", sa.String(length=32), nullable=True))
        batch.add_column(sa.Column("hardware", sa.String(length=300), nullable=True))
        for key in METRICS:
            batch.add_column(sa.Column(key, sa.Float(), nullable=True))
    op.execute(_fill_sql(postgresql))

    epoch = op.create_table(
        "board_epoch",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("n", sa.Integer(), nullable=False),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_board_epoch")),
    )
    op.bulk_insert(epoch, [{"id": 1, "n": 0}])
    if postgresql:
        op.execute("ALTER TABLE submission ALTER COLUMN config TYPE jsonb USING config::jsonb")
        op.execute(
            f"CREATE FUNCTION bump_board_epoch() RETURNS trigger AS $$ BEGIN {BUMP}; RETURN NULL; END $$ "
            "LANGUAGE plpgsql"
        )
        for name, table, event, condition in TRIGGERS:
            op.execute(
                f"CREATE TRIGGER {name} AFTER {event} ON {table} FOR EACH ROW WHEN ({condition}) "
                "EXECUTE FUNCTION bump_board_epoch()"
            )
        return
    for name, table, event, condition in TRIGGERS:  # SQLite spells TRUE as 1
        op.execute(
            f"CREATE TRIGGER {name} AFTER {event} ON {table} FOR EACH ROW WHEN ({condition.replace('TRUE', '1')}) "
            f"BEGIN {BUMP}; END"
        )


def downgrade() -> None:
    postgresql = op.get_bind().dialect.name == "postgresql"
    for name, table, _, _ in TRIGGERS:
        op.execute(f"DROP TRIGGER {name}" + (f" ON {table}" if postgresql else ""))
    if postgresql:
        op.execute("DROP FUNCTION bump_board_epoch()")
        op.execute("ALTER TABLE submission ALTER COLUMN config TYPE json USING config::json")
    op.drop_table("board_epoch")
    with op.batch_alter_table("sequence_result") as batch:
        for key in ("protocol", "hardware", *METRICS):
            batch.drop_column(key)
