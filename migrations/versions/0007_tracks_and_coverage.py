"""Tracks and official runs (docs/protocol.md, "Method and protocol keys"; docs/rest.md, "Tracks").

submission gains `track` (the preset whose protocol it is ranked under) and `protocol_changes` (the protocol keys
its config changes against that track; a submission with any is unofficial: stored and shown, never ranked).
Existing engine submissions get their preset as track ("paper" where they named none: the engine's defaults are
the paper preset) and external ones "paper"; their protocol changes are recomputed by the application when it
next writes them, so existing rows start with none.

sequence_result gains `frames` (the frames a result covers: processed, or the poses a trajectory file gives) and
`frames_total` (the sequence's frames), copied out of the summary like the score columns; a result whose
`frames` falls short of `frames_total` makes its run unofficial. Existing rows get `frames` from their
summaries and no total (unknown: not held against them).

Revision ID: 0007
Revises: 0006
Create Date: 2026-12-25
"""

from __future__ import annotations

import json

import sqlalchemy as sa
from alembic import op

revision = "0007"
down_revision = "0006"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("submission") as batch:
        batch.add_column(sa.Column("track", sa.String(length=16), nullable=True))
        batch.add_column(sa.Column("protocol_changes", sa.JSON(), nullable=True))
    with op.batch_alter_table("sequence_result") as batch:
        batch.add_column(sa.Column("frames", sa.Integer(), nullable=True))
        batch.add_column(sa.Column("frames_total", sa.Integer(), nullable=True))

    bind = op.get_bind()
    submission = sa.table(
        "submission",
        sa.column("id", sa.Integer),
        sa.column("preset", sa.String),
        sa.column("track", sa.String),
        sa.column("protocol_changes", sa.JSON),
    )
    for row in bind.execute(sa.select(submission.c.id, submission.c.preset)).all():
        track = row.preset if row.preset in ("paper", "quick") else "paper"
        bind.execute(
            submission.update().where(submission.c.id == row.id).values(track=track, protocol_changes=[])
        )
    result = sa.table(
        "sequence_result", sa.column("id", sa.Integer), sa.column("metrics", sa.JSON), sa.column("frames", sa.Integer)
    )
    for row in bind.execute(sa.select(result.c.id, result.c.metrics)).all():
        summary = row.metrics if isinstance(row.metrics, dict) else json.loads(row.metrics or "null")
        frames = summary.get("frames") if isinstance(summary, dict) else None
        if isinstance(frames, int):
            bind.execute(result.update().where(result.c.id == row.id).values(frames=frames))
    with op.batch_alter_table("submission") as batch:
        batch.alter_column("track", existing_type=sa.String(length=16), nullable=False)


def downgrade() -> None:
    with op.batch_alter_table("sequence_result") as batch:
        batch.drop_column("frames_total")
        batch.drop_column("frames")
    with op.batch_alter_table("submission") as batch:
        batch.drop_column("protocol_changes")
        batch.drop_column("track")
