"""Tokens minted by tokens: api_token.parent_id names the token that created a token through the API.

A child never outlives its parent's expiry, holds no scope its parent lacks, and is revoked with it
(server.security.create_token and revoke_token; docs/rest.md, "Users and tokens"). Tokens made before this
revision, by the operator's CLI or by an admin, have none.

Revision ID: 0008
Revises: 0007
Create Date: 2026-12-25
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0008"
down_revision = "0007"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("api_token") as batch:
        batch.add_column(sa.Column("parent_id", sa.Integer(), nullable=True))
        batch.create_foreign_key("fk_api_token_parent_id_api_token", "api_token", ["parent_id"], ["id"])
        batch.create_index("ix_api_token_parent_id", ["parent_id"])


def downgrade() -> None:
    with op.batch_alter_table("api_token") as batch:
        batch.drop_index("ix_api_token_parent_id")
        batch.drop_constraint("fk_api_token_parent_id_api_token", type_="foreignkey")
        batch.drop_column("parent_id")
