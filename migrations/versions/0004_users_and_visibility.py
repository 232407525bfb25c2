"""Users own tokens; token scopes and expiry; per-user limits; submission visibility and method metadata;
who acted on a run; the write log of the per-minute limit (docs/rest.md "Users, tokens, limits").

Existing tokens: each gets a user of its own, named after the token (a name already taken gets `-<token id>`),
an admin user for an admin token; its scopes are `submit` (+ `admin` for an admin token). So every stored run
keeps its owner: the user of the token that submitted it. Existing submissions are public (today's boards).

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-19
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0004"
down_revision = "0003"
branch_labels = None
depends_on = None

# the tables as this revision sees them (not the application's models, which move on)
_user = sa.table(
    "user_account",
    sa.column("id", sa.Integer),
    sa.column("name", sa.String),
    sa.column("is_admin", sa.Boolean),
    sa.column("created_at", sa.DateTime),
)
_token = sa.table(
    "api_token",
    sa.column("id", sa.Integer),
    sa.column("name", sa.String),
    sa.column("is_admin", sa.Boolean),
    sa.column("created_at", sa.DateTime),
    sa.column("user_id", sa.Integer),
    sa.column("scopes", sa.JSON),
)
_action = sa.table("run_action", sa.column("id", sa.Integer), sa.column("token_id", sa.Integer),
                   sa.column("user_id", sa.Integer))


def upgrade() -> None:
    op.create_table(
        "user_account",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("name", sa.String(length=100), nullable=False),
        sa.Column("email", sa.String(length=254), nullable=True),
        sa.Column("is_admin", sa.Boolean(), nullable=False),
        sa.Column("created_at", sa.DateTime(), nullable=False),
        sa.Column("max_active_runs", sa.Integer(), nullable=True),
        sa.Column("max_runs_per_day", sa.Integer(), nullable=True),
        sa.Column("max_writes_per_minute", sa.Integer(), nullable=True),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_user_account")),
        sa.UniqueConstraint("name", name=op.f("uq_user_account_name")),
    )
    with op.batch_alter_table("api_token") as batch:
        batch.add_column(sa.Column("user_id", sa.Integer(), nullable=True))
        batch.add_column(sa.Column("scopes", sa.JSON(), nullable=True))
        batch.add_column(sa.Column("expires_at", sa.DateTime(), nullable=True))

    conn = op.get_bind()
    taken: set[str] = set()
    for token in conn.execute(sa.select(_token).order_by(_token.c.id)).all():
        name = token.name if token.name not in taken else f"{token.name}-{token.id}"
        taken.add(name)
        user_id = conn.execute(
            sa.insert(_user)
            .values(name=name, is_admin=bool(token.is_admin), created_at=token.created_at)
            .returning(_user.c.id)
        ).scalar_one()
        scopes = ["submit", "admin"] if token.is_admin else ["submit"]
        conn.execute(sa.update(_token).where(_token.c.id == token.id).values(user_id=user_id, scopes=scopes))

    with op.batch_alter_table("api_token") as batch:
        batch.alter_column("user_id", existing_type=sa.Integer(), nullable=False)
        batch.alter_column("scopes", existing_type=sa.JSON(), nullable=False)
        batch.create_foreign_key(op.f("fk_api_token_user_id_user_account"), "user_account", ["user_id"], ["id"])
        batch.create_index(op.f("ix_api_token_user_id"), ["user_id"])
        batch.drop_column("is_admin")

    with op.batch_alter_table("submission") as batch:
        batch.add_column(sa.Column("visibility", sa.String(length=16), nullable=False, server_default="public"))
        batch.add_column(sa.Column("authors", sa.String(length=500), nullable=False, server_default=""))
        batch.add_column(sa.Column("paper_url", sa.String(length=500), nullable=True))
        batch.add_column(sa.Column("code_url", sa.String(length=500), nullable=True))

    with op.batch_alter_table("run_action") as batch:
        batch.add_column(sa.Column("user_id", sa.Integer(), nullable=True))
        batch.add_column(sa.Column("detail", sa.String(length=100), nullable=True))
    conn.execute(
        sa.update(_action).values(
            user_id=sa.select(_token.c.user_id).where(_token.c.id == _action.c.token_id).scalar_subquery()
        )
    )
    with op.batch_alter_table("run_action") as batch:
        batch.alter_column("user_id", existing_type=sa.Integer(), nullable=False)
        batch.create_foreign_key(op.f("fk_run_action_user_id_user_account"), "user_account", ["user_id"], ["id"])

    op.create_table(
        "write_request",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("user_id", sa.Integer(), nullable=False),
        sa.Column("at", sa.DateTime(), nullable=False),
        sa.ForeignKeyConstraint(
            ["user_id"], ["user_account.id"], name=op.f("fk_write_request_user_id_user_account"), ondelete="CASCADE"
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_write_request")),
    )
    op.create_index("ix_write_request_user_at", "write_request", ["user_id", "at"])


def downgrade() -> None:
    # tokens keep working as before: an admin token is one with the admin scope of an admin user
    op.drop_index("ix_write_request_user_at", table_name="write_request")
    op.drop_table("write_request")
    with op.batch_alter_table("run_action") as batch:
        batch.drop_constraint(op.f("fk_run_action_user_id_user_account"), type_="foreignkey")
        batch.drop_column("detail")
        batch.drop_column("user_id")
    with op.batch_alter_table("submission") as batch:
        for column in ("code_url", "paper_url", "authors", "visibility"):
            batch.drop_column(column)
    with op.batch_alter_table("api_token") as batch:
        batch.add_column(sa.Column("is_admin", sa.Boolean(), nullable=False, server_default=sa.false()))
    conn = op.get_bind()
    rows = conn.execute(
        sa.select(_token.c.id, _token.c.scopes, _user.c.is_admin).join(_user, _user.c.id == _token.c.user_id)
    ).all()
    for row in rows:
        admin = bool(row.is_admin) and "admin" in (row.scopes or [])
        conn.execute(sa.update(_token).where(_token.c.id == row.id).values(is_admin=admin))
    with op.batch_alter_table("api_token") as batch:
        batch.drop_constraint(op.f("fk_api_token_user_id_user_account"), type_="foreignkey")
        batch.drop_index(op.f("ix_api_token_user_id"))
        batch.drop_column("expires_at")
        batch.drop_column("scopes")
        batch.drop_column("user_id")
    op.drop_table("user_account")
