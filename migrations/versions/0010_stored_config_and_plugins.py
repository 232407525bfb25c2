"""A submission's config is validated once, when it is submitted (docs/architecture.md, "One submission").

submission.config_version: the engine config's format version (engine.config.CONFIG_VERSION) the stored,
validated config was written in; the worker rebuilds the config without validating it again when its engine
reads that version, and fails the run with a clear error when it does not. The rows already there were
written in version 1; external submissions have no config and no version.

Revision ID: 0010
Revises: 0009
Create Date: 2026-12-25
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0010"
down_revision = "0009"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("submission") as batch:
        batch.add_column(sa.Column("config_version", sa.Integer(), nullable=True))
    op.execute("UPDATE submission SET config_version = 1 WHERE config IS NOT NULL")


def downgrade() -> None:
    with op.batch_alter_table("submission") as batch:
        batch.drop_column("config_version")
