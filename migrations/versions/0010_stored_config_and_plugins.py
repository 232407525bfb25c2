"""A submission's config is validated once, when it is submitted (docs/architecture.md, "One submission"), and a
board row names the plugin versions its results ran with (docs/extending.md, "Plugins on the boards").

submission.config_version: the engine config's format version (engine.config.CONFIG_VERSION) the stored,
validated config was written in; the worker rebuilds the config without validating it again when its engine
reads that version, and fails the run with a clear error when it does not. The rows already there were
written in version 1; external submissions have no config and no version.

sequence_result.plugins: the F and G plugins from other packages the result ran with and their versions
(engine.provenance.plugins_label of its provenance, e.g. "field:kplanes 0.1.0"), null for the built-ins alone;
filled from the stored summaries.

Revision ID: 0010
Revises: 0009
Create Date: 2026-12-25
"""

from __future__ import annotations

import json

import sqlalchemy as sa
from alembic import op

revision = "0010"
down_revision = "0009"
branch_labels = None
depends_on = None


def _label(plugins: dict) -> str | None:
    # engine.provenance.plugins_label as of this revision, spelled here so the migration never changes with it
    return ", ".join(f"{key} {plugins[key]}" for key in sorted(plugins)) or None


def upgrade() -> None:
    with op.batch_alter_table("submission") as batch:
        batch.add_column(sa.Column("config_version", sa.Integer(), nullable=True))
    op.execute("UPDATE submission SET config_version = 1 WHERE config IS NOT NULL")
    with op.batch_alter_table("sequence_result") as batch:
        batch.add_column(sa.Column("plugins", sa.String(length=300), nullable=True))
    connection = op.get_bind()
    result = sa.table("sequence_result", sa.column("id", sa.Integer), sa.column("metrics", sa.Text), sa.column("plugins"))
    updates = []
    for row in connection.execute(sa.select(result.c.id, result.c.metrics)):
        stored = row.metrics if isinstance(row.metrics, dict) else json.loads(row.metrics or "null")
        provenance = (stored or {}).get("provenance") or {}
        label = _label(provenance.get("plugins") or {})
        if label is not None:
            updates.append({"row_id": row.id, "label": label})
    if updates:
        connection.execute(
            result.update().where(result.c.id == sa.bindparam("row_id")).values(plugins=sa.bindparam("label")), updates
        )


def downgrade() -> None:
    with op.batch_alter_table("sequence_result") as batch:
        batch.drop_column("plugins")
    with op.batch_alter_table("submission") as batch:
        batch.drop_column("config_version")
