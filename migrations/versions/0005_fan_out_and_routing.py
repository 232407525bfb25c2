"""Fan-out and routing (docs/deploy.md "Per-sequence fan-out", "Routing by dataset"): sequence_task,
submission.hardware, worker_heartbeat.

sequence_task: a run fans out into one task per sequence, each with its own claim, lease and message. The run
row loses the claim columns (claim_token, worker, lease_expires_at, enqueued_at): they move to its
tasks. Existing runs get one task per selected sequence: done where a result is stored, queued where the run
is still active (the sweeper sends them), cancelled otherwise.

submission.hardware: the worker kind (cpu, cuda) its runs go to; null (every earlier submission): the
deployment's NERFSLAM_DEFAULT_HARDWARE.

worker_heartbeat: each running worker's name, kind, device, readable datasets and last report.

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-18
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0005"
down_revision = "0004"
branch_labels = None
depends_on = None

# the tables as this revision sees them (not the application's models, which move on)
_run = sa.table(
    "run",
    sa.column("id", sa.Integer),
    sa.column("submission_id", sa.Integer),
    sa.column("status", sa.String),
    sa.column("claim_count", sa.Integer),
)
_submission = sa.table(
    "submission",
    sa.column("id", sa.Integer),
    sa.column("scenario_id", sa.Integer),
    sa.column("sequence_slugs", sa.JSON),
)
_sequence = sa.table(
    "sequence", sa.column("id", sa.Integer), sa.column("scenario_id", sa.Integer), sa.column("slug", sa.String)
)
_result = sa.table("sequence_result", sa.column("run_id", sa.Integer), sa.column("sequence_id", sa.Integer))
_task = sa.table(
    "sequence_task",
    sa.column("run_id", sa.Integer),
    sa.column("sequence_id", sa.Integer),
    sa.column("status", sa.String),
    sa.column("claim_count", sa.Integer),
)
ACTIVE = ("queued", "running")


def upgrade() -> None:
    op.create_table(
        "sequence_task",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("run_id", sa.Integer(), nullable=False),
        sa.Column("sequence_id", sa.Integer(), nullable=False),
        sa.Column("status", sa.String(length=16), nullable=False),
        sa.Column("claim_count", sa.Integer(), nullable=False),
        sa.Column("claim_token", sa.String(length=64), nullable=True),
        sa.Column("worker", sa.String(length=200), nullable=True),
        sa.Column("lease_expires_at", sa.DateTime(), nullable=True),
        sa.Column("enqueued_at", sa.DateTime(), nullable=True),
        sa.Column("started_at", sa.DateTime(), nullable=True),
        sa.Column("finished_at", sa.DateTime(), nullable=True),
        sa.ForeignKeyConstraint(["run_id"], ["run.id"], name=op.f("fk_sequence_task_run_id_run"), ondelete="CASCADE"),
        sa.ForeignKeyConstraint(["sequence_id"], ["sequence.id"], name=op.f("fk_sequence_task_sequence_id_sequence")),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_sequence_task")),
        sa.UniqueConstraint("run_id", "sequence_id", name=op.f("uq_sequence_task_run_id_sequence_id")),
    )
    op.create_index("ix_sequence_task_status_lease", "sequence_task", ["status", "lease_expires_at"])
    conn = op.get_bind()
    stored = {(r.run_id, r.sequence_id) for r in conn.execute(sa.select(_result.c.run_id, _result.c.sequence_id))}
    runs = conn.execute(
        sa.select(_run.c.id, _run.c.status, _submission.c.scenario_id, _submission.c.sequence_slugs).join(
            _submission, _submission.c.id == _run.c.submission_id
        )
    ).all()
    ids = {(r.scenario_id, r.slug): r.id for r in conn.execute(sa.select(_sequence))}
    tasks = []
    for run in runs:
        for slug in run.sequence_slugs or []:
            sequence_id = ids[(run.scenario_id, slug)]
            done = (run.id, sequence_id) in stored
            status = "done" if done else "queued" if run.status in ACTIVE else "cancelled"
            tasks.append({"run_id": run.id, "sequence_id": sequence_id, "status": status, "claim_count": int(done)})
    if tasks:
        op.bulk_insert(_task, tasks)
    with op.batch_alter_table("run") as batch:
        batch.drop_index("ix_run_status_lease")
        for column in ("claim_token", "worker", "lease_expires_at", "enqueued_at"):
            batch.drop_column(column)
    with op.batch_alter_table("submission") as batch:
        batch.add_column(sa.Column("hardware", sa.String(length=8), nullable=True))
    op.create_table(
        "worker_heartbeat",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("name", sa.String(length=200), nullable=False),
        sa.Column("kind", sa.String(length=8), nullable=True),
        sa.Column("device", sa.String(length=200), nullable=False),
        sa.Column("datasets", sa.JSON(), nullable=False),
        sa.Column("started_at", sa.DateTime(), nullable=False),
        sa.Column("last_seen", sa.DateTime(), nullable=False),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_worker_heartbeat")),
        sa.UniqueConstraint("name", name=op.f("uq_worker_heartbeat_name")),
    )


def downgrade() -> None:
    op.drop_table("worker_heartbeat")
    with op.batch_alter_table("submission") as batch:
        batch.drop_column("hardware")
    with op.batch_alter_table("run") as batch:
        batch.add_column(sa.Column("claim_token", sa.String(length=64), nullable=True))
        batch.add_column(sa.Column("worker", sa.String(length=200), nullable=True))
        batch.add_column(sa.Column("lease_expires_at", sa.DateTime(), nullable=True))
        batch.add_column(sa.Column("enqueued_at", sa.DateTime(), nullable=True))
        batch.create_index("ix_run_status_lease", ["status", "lease_expires_at"])
    # a running run loses its claim with the task rows: the old sweeper finds no lease and leaves it running
    op.execute("UPDATE run SET status = 'queued' WHERE status = 'running'")
    op.drop_index("ix_sequence_task_status_lease", table_name="sequence_task")
    op.drop_table("sequence_task")
