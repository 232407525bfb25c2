"""run_action: who cancelled or reran a run, and when (docs/rest.md "Submit, follow, cancel, rerun").

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-18
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0003"
down_revision = "0002"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "run_action",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("run_id", sa.Integer(), nullable=False),
        sa.Column("token_id", sa.Integer(), nullable=False),
        sa.Column("action", sa.String(length=16), nullable=False),
        sa.Column("as_admin", sa.Boolean(), nullable=False),
        sa.Column("at", sa.DateTime(), nullable=False),
        sa.ForeignKeyConstraint(["run_id"], ["run.id"], name=op.f("fk_run_action_run_id_run"), ondelete="CASCADE"),
        sa.ForeignKeyConstraint(["token_id"], ["api_token.id"], name=op.f("fk_run_action_token_id_api_token")),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_run_action")),
    )
    op.create_index(op.f("ix_run_action_run_id"), "run_action", ["run_id"])


def downgrade() -> None:
    op.drop_index(op.f("ix_run_action_run_id"), table_name="run_action")
    op.drop_table("run_action")
