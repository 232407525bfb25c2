"""Plugins (docs/extending.md): what each worker has, and every plugin some worker has reported.

worker_heartbeat.plugins: plugin key (engine.plugins.plugin_key, e.g. field:kplanes) -> version of the F and G
plugins the worker has; {} for the rows already there (their next beat fills it).

worker_plugin: one row per plugin key ever reported, with its last version and report, kept when the worker
leaves: a submission naming a plugin no worker has reported is refused.

Revision ID: 0009
Revises: 0008
Create Date: 2026-12-25
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0009"
down_revision = "0008"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("worker_heartbeat") as batch:
        batch.add_column(sa.Column("plugins", sa.JSON(), nullable=False, server_default="{}"))
    with op.batch_alter_table("worker_heartbeat") as batch:
        batch.alter_column("plugins", server_default=None)
    op.create_table(
        "worker_plugin",
        sa.Column("key", sa.String(length=80), nullable=False),
        sa.Column("version", sa.String(length=80), nullable=False),
        sa.Column("last_seen", sa.DateTime(), nullable=False),
        sa.PrimaryKeyConstraint("key", name=op.f("pk_worker_plugin")),
    )


def downgrade() -> None:
    op.drop_table("worker_plugin")
    with op.batch_alter_table("worker_heartbeat") as batch:
        batch.drop_column("plugins")
