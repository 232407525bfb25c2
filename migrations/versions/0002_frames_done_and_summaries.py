"""progress.frame -> progress.frames_done; every sequence_result.metrics a complete sequence summary.

The progress column always held a count (the worker stored the engine's 0-based index + 1), so the values
stay; only the name says it now. Failed sequences used to store `{}` as their metrics: they get the
summary's own fields (sequence, status, error) from their row, so every stored value reads as an
engine.results.SequenceSummary.

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-18
"""
from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0002"
down_revision = "0001"
branch_labels = None
depends_on = None

# the tables as this revision sees them (not the application's models, which move on)
_sequence = sa.table("sequence", sa.column("id", sa.Integer), sa.column("slug", sa.String))
_result = sa.table("sequence_result", sa.column("id", sa.Integer), sa.column("sequence_id", sa.Integer),
                   sa.column("status", sa.String), sa.column("error", sa.Text), sa.column("metrics", sa.JSON))


def upgrade() -> None:
    with op.batch_alter_table("progress") as batch:
        batch.alter_column("frame", new_column_name="frames_done", existing_type=sa.Integer(), existing_nullable=False)
    conn = op.get_bind()
    rows = conn.execute(sa.select(_result.c.id, _result.c.status, _result.c.error, _result.c.metrics, _sequence.c.slug)
                        .join(_sequence, _sequence.c.id == _result.c.sequence_id)).all()
    for row in rows:
        metrics = dict(row.metrics or {})
        if {"sequence", "status"} <= metrics.keys():
            continue
        filled = {"sequence": row.slug, "status": row.status, "error": row.error, **metrics}
        conn.execute(sa.update(_result).where(_result.c.id == row.id).values(metrics=filled))


def downgrade() -> None:
    # the filled-in summaries stay: the older code reads the metric keys and ignores the rest
    with op.batch_alter_table("progress") as batch:
        batch.alter_column("frames_done", new_column_name="frame", existing_type=sa.Integer(), existing_nullable=False)
