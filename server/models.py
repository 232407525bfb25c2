"""SQLAlchemy 2 models. A submission is immutable; its runs are attempts (rerun = a new run row).

A run's status and its transitions belong to server/lifecycle.py (the status columns hold its enums'
values). A run fans out into one task per sequence (sequence_task: its claim, lease and claims); results,
progress and artifacts are keyed (run, sequence[, kind]) so a redelivered task can neither duplicate nor
half-write them.
"""

from __future__ import annotations

import math
from datetime import datetime
from typing import Any

from sqlalchemy import JSON, Boolean, DateTime, Float, ForeignKey, Index, Integer, LargeBinary, MetaData, String, Text
from sqlalchemy import UniqueConstraint, event
from sqlalchemy.dialects.postgresql import JSONB
from sqlalchemy.engine import Dialect
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship
from sqlalchemy.types import TypeDecorator

from engine.metrics.catalog import METRICS
from engine.results import SequenceSummary, Stage, finite_or_none
from server.db import utcnow

# stable constraint names so Alembic diffs are the same on SQLite and PostgreSQL
NAMING = {
    "ix": "ix_%(column_0_label)s",
    "uq": "uq_%(table_name)s_%(column_0_N_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}


# a JSON document the boards read keys of inside the database (server.boards.build): JSONB on PostgreSQL,
# whose json type would parse the whole text again for every key read
QueryableJSON = JSON().with_variant(JSONB(), "postgresql")


class SummaryJSON(TypeDecorator):
    """A JSON column that holds an engine.results.SequenceSummary: validated on the way in and out; a metric that
    is not finite is stored as null (JSON has no NaN: PostgreSQL refuses it, SQLite's JSON functions fail on it)."""

    impl = JSON
    cache_ok = True

    def process_bind_param(self, value: Any, dialect: Dialect) -> dict[str, Any] | None:
        if value is None:
            return None
        if not isinstance(value, SequenceSummary):
            raise TypeError(
                f"sequence_result.metrics takes an engine.results.SequenceSummary, not {type(value).__name__}"
            )
        stored = value.model_dump(mode="json", exclude_unset=True)  # what metrics.json holds, key for key
        return {k: None if isinstance(v, float) and not math.isfinite(v) else v for k, v in stored.items()}

    def process_result_value(self, value: Any, dialect: Dialect) -> SequenceSummary | None:
        return None if value is None else SequenceSummary.model_validate(value)


class Base(DeclarativeBase):
    metadata = MetaData(naming_convention=NAMING)


class Dataset(Base):
    """A dataset root registered by path (`nerfslam datasets register` or the admin API)."""

    __tablename__ = "dataset"
    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(64), unique=True)  # manifest dataset name: replica, tum, ...
    root: Mapped[str] = mapped_column(Text)
    sequences_found: Mapped[list[str]] = mapped_column(JSON, default=list)  # sequence paths verified
    registered_at: Mapped[datetime] = mapped_column(DateTime, default=utcnow)
    verified_at: Mapped[datetime] = mapped_column(DateTime, default=utcnow)


class Scenario(Base):
    """Mirror of a manifest scenario (server/scenarios.json) so results can reference it."""

    __tablename__ = "scenario"
    id: Mapped[int] = mapped_column(primary_key=True)
    slug: Mapped[str] = mapped_column(String(64), unique=True)
    title: Mapped[str] = mapped_column(String(200))
    sequences: Mapped[list[Sequence]] = relationship(back_populates="scenario", order_by="Sequence.position")


class Sequence(Base):
    __tablename__ = "sequence"
    __table_args__ = (UniqueConstraint("scenario_id", "slug"),)
    id: Mapped[int] = mapped_column(primary_key=True)
    scenario_id: Mapped[int] = mapped_column(ForeignKey("scenario.id", ondelete="CASCADE"))
    slug: Mapped[str] = mapped_column(String(64))
    position: Mapped[int] = mapped_column(Integer)
    scenario: Mapped[Scenario] = relationship(back_populates="sequences")


class User(Base):
    """Who owns tokens and, through them, submissions. Limits left empty take the settings' defaults
    (server/settings.py; 0 there or here means no limit)."""

    __tablename__ = "user_account"  # "user" is reserved in PostgreSQL
    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(100), unique=True)
    email: Mapped[str | None] = mapped_column(String(254))
    is_admin: Mapped[bool] = mapped_column(Boolean, default=False)
    created_at: Mapped[datetime] = mapped_column(DateTime, default=utcnow)
    max_active_runs: Mapped[int | None] = mapped_column(Integer)
    max_runs_per_day: Mapped[int | None] = mapped_column(Integer)
    max_writes_per_minute: Mapped[int | None] = mapped_column(Integer)
    tokens: Mapped[list[ApiToken]] = relationship(back_populates="user", order_by="ApiToken.id")


class ApiToken(Base):
    """A user's bearer token; only its HMAC-SHA256 is stored, the secret is shown once at creation.

    `scopes` (server.security.Scope): `submit` writes the user's own runs; `admin` acts for an admin user
    (users, datasets, any run, any token)."""

    __tablename__ = "api_token"
    id: Mapped[int] = mapped_column(primary_key=True)
    user_id: Mapped[int] = mapped_column(ForeignKey("user_account.id"), index=True)
    name: Mapped[str] = mapped_column(String(100))
    prefix: Mapped[str] = mapped_column(String(16))  # shown in listings so a token can be recognised
    token_hash: Mapped[str] = mapped_column(String(64), unique=True)
    scopes: Mapped[list[str]] = mapped_column(JSON, default=list)
    created_at: Mapped[datetime] = mapped_column(DateTime, default=utcnow)
    expires_at: Mapped[datetime | None] = mapped_column(DateTime)
    last_used_at: Mapped[datetime | None] = mapped_column(DateTime)
    revoked_at: Mapped[datetime | None] = mapped_column(DateTime)
    # the token that minted this one (server.security.create_token): it bounds this one's expiry and scopes, and
    # revoking it revokes this one; null for tokens an operator or an admin made
    parent_id: Mapped[int | None] = mapped_column(ForeignKey("api_token.id"), index=True)
    user: Mapped[User] = relationship(back_populates="tokens", lazy="joined")

    @property
    def is_admin(self) -> bool:
        """Admin rights need both: an admin user and a token with the `admin` scope."""
        return "admin" in self.scopes and self.user.is_admin


class Submission(Base):
    """What a user asked for: immutable after creation, but for its visibility (published later)."""

    __tablename__ = "submission"
    __table_args__ = (
        UniqueConstraint("token_id", "idempotency_key"),
        # a config's repeats on a board (server.boards.state reads them whenever one of them changes)
        Index("ix_submission_config_sha256", "config_sha256"),
    )
    id: Mapped[int] = mapped_column(primary_key=True)
    scenario_id: Mapped[int] = mapped_column(ForeignKey("scenario.id"))
    token_id: Mapped[int] = mapped_column(ForeignKey("api_token.id"))
    kind: Mapped[str] = mapped_column(String(16))  # server.schemas.SubmissionKind
    method_name: Mapped[str] = mapped_column(String(200))
    description: Mapped[str] = mapped_column(Text, default="")
    preset: Mapped[str | None] = mapped_column(String(64))
    overrides: Mapped[list[str]] = mapped_column(JSON, default=list)
    config: Mapped[dict[str, Any] | None] = mapped_column(QueryableJSON)  # the complete resolved engine config
    config_sha256: Mapped[str | None] = mapped_column(String(64))
    # engine.config.CONFIG_VERSION the config was validated in: the worker trusts a config of its own version
    config_version: Mapped[int | None] = mapped_column(Integer)
    # the ranking it competes in (a preset: docs/protocol.md) and the protocol keys its config changes against
    # that track's; any change makes it unofficial (shown, never ranked)
    track: Mapped[str] = mapped_column(String(16))
    protocol_changes: Mapped[list[str] | None] = mapped_column(JSON, default=list)
    sequence_slugs: Mapped[list[str]] = mapped_column(JSON)  # the selected sequences, in scenario order
    hardware: Mapped[str | None] = mapped_column(String(8))  # server.settings.Hardware its runs go to; None: kindless
    idempotency_key: Mapped[str | None] = mapped_column(String(200))
    request_sha256: Mapped[str] = mapped_column(String(64))  # a replayed key must carry the same request
    # who may see it (server.schemas.Visibility) and what the method's authors publish about it
    visibility: Mapped[str] = mapped_column(String(16), default="public")
    authors: Mapped[str] = mapped_column(String(500), default="")
    paper_url: Mapped[str | None] = mapped_column(String(500))
    code_url: Mapped[str | None] = mapped_column(String(500))
    created_at: Mapped[datetime] = mapped_column(DateTime, default=utcnow)
    scenario: Mapped[Scenario] = relationship()
    token: Mapped[ApiToken] = relationship()  # its owner is the token's user
    runs: Mapped[list[Run]] = relationship(back_populates="submission", order_by="Run.number")
    files: Mapped[list[SubmissionFile]] = relationship(back_populates="submission")


class SubmissionFile(Base):
    """An uploaded mesh or trajectory of an external submission."""

    __tablename__ = "submission_file"
    __table_args__ = (UniqueConstraint("submission_id", "sequence_id", "kind"),)
    id: Mapped[int] = mapped_column(primary_key=True)
    submission_id: Mapped[int] = mapped_column(ForeignKey("submission.id", ondelete="CASCADE"))
    sequence_id: Mapped[int] = mapped_column(ForeignKey("sequence.id"))
    kind: Mapped[str] = mapped_column(String(16))  # "mesh" | "trajectory"
    relpath: Mapped[str] = mapped_column(Text)
    bytes: Mapped[int] = mapped_column(Integer)
    sha256: Mapped[str] = mapped_column(String(64))
    submission: Mapped[Submission] = relationship(back_populates="files")
    sequence: Mapped[Sequence] = relationship()


class Run(Base):
    """One attempt at evaluating a submission; the leaderboard uses the current run."""

    __tablename__ = "run"
    __table_args__ = (
        UniqueConstraint("submission_id", "number"),
        Index("ix_run_current_status", "is_current", "status"),  # the leaderboard's filter
        Index("ix_run_status", "status"),  # the runs in progress (the board page's, the runs page's filter)
    )
    id: Mapped[int] = mapped_column(primary_key=True)
    submission_id: Mapped[int] = mapped_column(ForeignKey("submission.id", ondelete="CASCADE"), index=True)
    number: Mapped[int] = mapped_column(Integer)  # 1 for the first run, +1 per rerun
    is_current: Mapped[bool] = mapped_column(Boolean, default=True)
    status: Mapped[str] = mapped_column(String(16))  # server.lifecycle.RunStatus
    failure_reason: Mapped[str | None] = mapped_column(Text)
    cancel_requested: Mapped[bool] = mapped_column(Boolean, default=False)
    claim_count: Mapped[int] = mapped_column(Integer, default=0)  # claims of its sequences, all together
    queued_at: Mapped[datetime] = mapped_column(DateTime, default=utcnow)
    started_at: Mapped[datetime | None] = mapped_column(DateTime)
    finished_at: Mapped[datetime | None] = mapped_column(DateTime)
    submission: Mapped[Submission] = relationship(back_populates="runs")
    tasks: Mapped[list[SequenceTask]] = relationship(back_populates="run", order_by="SequenceTask.id")
    results: Mapped[list[SequenceResult]] = relationship(back_populates="run")
    progress: Mapped[list[Progress]] = relationship(back_populates="run")
    artifacts: Mapped[list[Artifact]] = relationship(back_populates="run")
    actions: Mapped[list[RunAction]] = relationship(back_populates="run", order_by="RunAction.id")


class SequenceTask(Base):
    """One sequence of a run as a unit of work (one broker message): who holds it (claim token, worker), until
    when (lease), how often it was claimed and when its message was last sent. server.lifecycle.TaskStatus."""

    __tablename__ = "sequence_task"
    __table_args__ = (
        UniqueConstraint("run_id", "sequence_id"),
        Index("ix_sequence_task_status_lease", "status", "lease_expires_at"),
    )
    id: Mapped[int] = mapped_column(primary_key=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("run.id", ondelete="CASCADE"))
    sequence_id: Mapped[int] = mapped_column(ForeignKey("sequence.id"))
    status: Mapped[str] = mapped_column(String(16))  # server.lifecycle.TaskStatus
    claim_count: Mapped[int] = mapped_column(Integer, default=0)
    claim_token: Mapped[str | None] = mapped_column(String(64))  # the holder of the current claim
    worker: Mapped[str | None] = mapped_column(String(200))  # the last worker that claimed it
    lease_expires_at: Mapped[datetime | None] = mapped_column(DateTime)
    enqueued_at: Mapped[datetime | None] = mapped_column(DateTime)  # last time its message was sent
    started_at: Mapped[datetime | None] = mapped_column(DateTime)
    finished_at: Mapped[datetime | None] = mapped_column(DateTime)
    run: Mapped[Run] = relationship(back_populates="tasks")
    sequence: Mapped[Sequence] = relationship()


class WorkerHeartbeat(Base):
    """A running worker as it last reported itself (worker/presence.py, every NERFSLAM_HEARTBEAT_S): its
    Celery node name, kind, device and the datasets it can read, so the API can tell a run that no live worker
    can serve (docs/deploy.md "Routing by dataset")."""

    __tablename__ = "worker_heartbeat"
    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(200), unique=True)  # celery -n, e.g. worker@host
    kind: Mapped[str | None] = mapped_column(String(8))  # server.settings.Hardware; None: a kindless worker
    device: Mapped[str] = mapped_column(String(200))  # the CPU model or the GPU's name
    datasets: Mapped[list[str]] = mapped_column(JSON, default=list)  # manifest dataset names it can read
    # plugin key -> version of the F and G plugins it has (engine.plugins.external; the built-ins are everyone's)
    plugins: Mapped[dict[str, str]] = mapped_column(JSON, default=dict)
    started_at: Mapped[datetime] = mapped_column(DateTime, default=utcnow)
    last_seen: Mapped[datetime] = mapped_column(DateTime, default=utcnow)


class WorkerPlugin(Base):
    """A plugin (engine.plugins.plugin_key, e.g. field:kplanes) some worker has reported, kept when the worker
    leaves: a submission may name only a plugin reported here (server.plugins.check_reported)."""

    __tablename__ = "worker_plugin"
    key: Mapped[str] = mapped_column(String(80), primary_key=True)
    version: Mapped[str] = mapped_column(String(80))  # the version last reported
    last_seen: Mapped[datetime] = mapped_column(DateTime, default=utcnow)


class BoardEpoch(Base):
    """One row whose counter the database itself advances (triggers of migration 0006) whenever a run enters or
    leaves the set the boards read (current and finished: succeeded or partial) and whenever a run action
    (cancel, rerun, publish) is recorded: the boards' cache key, read by primary key."""

    __tablename__ = "board_epoch"
    id: Mapped[int] = mapped_column(primary_key=True)
    n: Mapped[int] = mapped_column(Integer, default=0)  # no row but id 1


class Board(Base):
    """A board the service keeps (server.boards.state): a scenario's (sequence "") or one of its sequences' on one
    track."""

    __tablename__ = "board"
    __table_args__ = (UniqueConstraint("scenario_id", "sequence", "track"),)
    id: Mapped[int] = mapped_column(primary_key=True)
    scenario_id: Mapped[int] = mapped_column(ForeignKey("scenario.id", ondelete="CASCADE"))
    sequence: Mapped[str] = mapped_column(String(64))  # "" for the scenario's board
    track: Mapped[str] = mapped_column(String(16))
    rebuilt: Mapped[int] = mapped_column(Integer, default=0)  # the board epoch of its last full rebuild


class BoardRow(Base):
    """One row of a board as server.boards.view groups it (a config's repeats, or one run), kept in the
    transaction of every change to its runs: what ranking, ordering and filtering read, so a board is read in
    time that does not grow with the runs stored. `n` = 0: the row left the board at `version` (kept so every
    API process learns it left)."""

    __tablename__ = "board_row"
    __table_args__ = (
        UniqueConstraint("board_id", "key"),
        Index("ix_board_row_board_version", "board_id", "version"),
        Index("ix_board_row_board_order", "board_id", "order_key"),  # the board's one order
    )
    id: Mapped[int] = mapped_column(primary_key=True)
    board_id: Mapped[int] = mapped_column(ForeignKey("board.id", ondelete="CASCADE"))
    key: Mapped[str] = mapped_column(Text)  # server.boards.state.group_key
    version: Mapped[int] = mapped_column(Integer)  # the board epoch of its last change
    n: Mapped[int] = mapped_column(Integer)
    run_ids: Mapped[list[int]] = mapped_column(JSON)  # oldest first
    official: Mapped[bool] = mapped_column(Boolean)
    complete: Mapped[bool] = mapped_column(Boolean)
    hardware: Mapped[str] = mapped_column(String(300))
    kind: Mapped[str] = mapped_column(String(16))
    # the lead run's labels as the page's filters read them (null: an external result)
    renderer: Mapped[str | None] = mapped_column(String(100))
    field: Mapped[str | None] = mapped_column(String(100))
    structure: Mapped[str | None] = mapped_column(String(100))
    order_key: Mapped[bytes] = mapped_column(LargeBinary)  # server.boards.view.row_order, as sortable bytes
    # per catalog metric, the row's mean (the value it ranks by; null where it has none)
    locals().update({key: mapped_column(Float) for key in METRICS})


class BoardMember(Base):
    """Which row of a board holds a run (a run leaves no row behind when it is deleted: kept without a foreign
    key)."""

    __tablename__ = "board_member"
    run_id: Mapped[int] = mapped_column(Integer, primary_key=True)
    board_id: Mapped[int] = mapped_column(ForeignKey("board.id", ondelete="CASCADE"), primary_key=True)
    row_id: Mapped[int] = mapped_column(ForeignKey("board_row.id", ondelete="CASCADE"), index=True)


class BoardDirty(Base):
    """Runs whose board rows are due: triggers of migration 0011 add them in the transaction that changes a
    run, its results or its visibility, and server.boards.state drains them before that transaction commits."""

    __tablename__ = "board_dirty"
    id: Mapped[int] = mapped_column(primary_key=True)
    run_id: Mapped[int] = mapped_column(Integer)


class RunAction(Base):
    """A cancel, rerun or publish someone asked for: who (the user and the token), when, and whether it was an
    admin acting on another user's run (the owner check lives in server/lifecycle.py)."""

    __tablename__ = "run_action"
    id: Mapped[int] = mapped_column(primary_key=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("run.id", ondelete="CASCADE"), index=True)
    user_id: Mapped[int] = mapped_column(ForeignKey("user_account.id"))
    token_id: Mapped[int] = mapped_column(ForeignKey("api_token.id"))
    action: Mapped[str] = mapped_column(String(16))  # server.lifecycle.Action
    detail: Mapped[str | None] = mapped_column(String(100))  # e.g. "private -> public"
    as_admin: Mapped[bool] = mapped_column(Boolean, default=False)
    at: Mapped[datetime] = mapped_column(DateTime, default=utcnow)
    run: Mapped[Run] = relationship(back_populates="actions")
    user: Mapped[User] = relationship()


class WriteRequest(Base):
    """One write a user sent under /api in the last minute: the per-minute limit counts these rows, so it holds
    across API processes (server/quotas.py deletes rows older than the window)."""

    __tablename__ = "write_request"
    __table_args__ = (Index("ix_write_request_user_at", "user_id", "at"),)
    id: Mapped[int] = mapped_column(primary_key=True)
    user_id: Mapped[int] = mapped_column(ForeignKey("user_account.id", ondelete="CASCADE"))
    at: Mapped[datetime] = mapped_column(DateTime, default=utcnow)


class SequenceResult(Base):
    __tablename__ = "sequence_result"
    __table_args__ = (UniqueConstraint("run_id", "sequence_id"),)
    id: Mapped[int] = mapped_column(primary_key=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("run.id", ondelete="CASCADE"))
    sequence_id: Mapped[int] = mapped_column(ForeignKey("sequence.id"))
    status: Mapped[str] = mapped_column(String(16))  # server.lifecycle.STORED_SEQUENCE
    error: Mapped[str | None] = mapped_column(Text)
    metrics: Mapped[SequenceSummary] = mapped_column(SummaryJSON)
    created_at: Mapped[datetime] = mapped_column(DateTime, default=utcnow)
    run: Mapped[Run] = relationship(back_populates="results")
    sequence: Mapped[Sequence] = relationship()
    # What the boards read, copied out of `metrics` whenever a result is written (result_scores): the evaluation
    # protocol, the hardware label and every catalog metric as a column of its own (null where the summary has
    # none), so a board of 10,000 runs is read as numbers, not parsed out of 20,000 JSON documents. Migration
    # 0006 added them; a metric added to engine.metrics.catalog needs a migration adding its column.
    protocol: Mapped[str | None] = mapped_column(String(32))
    hardware: Mapped[str | None] = mapped_column(String(300))
    # the frames the result covers and the sequence's frames (migration 0007): fewer makes the run unofficial
    frames: Mapped[int | None] = mapped_column(Integer)
    frames_total: Mapped[int | None] = mapped_column(Integer)
    # the plugins from other packages it ran with, "field:kplanes 0.1.0" (migration 0010): part of its board row
    plugins: Mapped[str | None] = mapped_column(String(300))
    locals().update({key: mapped_column(Float) for key in METRICS})


def result_scores(summary: SequenceSummary | None) -> dict[str, Any]:
    """The columns of a sequence_result the boards read, from its summary."""
    stored = {} if summary is None else summary.model_dump()
    scores: dict[str, Any] = {key: finite_or_none(stored.get(key)) for key in METRICS}
    scores["protocol"] = None if summary is None else summary.protocol
    scores["hardware"] = None if summary is None or summary.provenance is None else summary.provenance.hardware()
    scores["plugins"] = None if summary is None or summary.provenance is None else summary.provenance.plugins_label()
    scores["frames"] = None if summary is None else summary.frames
    scores["frames_total"] = None if summary is None else summary.frames_total
    return scores


@event.listens_for(SequenceResult, "before_insert")
@event.listens_for(SequenceResult, "before_update")
def _copy_scores(_mapper, _connection, result: SequenceResult) -> None:
    for key, value in result_scores(result.metrics).items():
        setattr(result, key, value)


class Progress(Base):
    """The latest progress of one sequence of a run (upserted per frame)."""

    __tablename__ = "progress"
    __table_args__ = (UniqueConstraint("run_id", "sequence_id"),)
    id: Mapped[int] = mapped_column(primary_key=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("run.id", ondelete="CASCADE"))
    sequence_id: Mapped[int] = mapped_column(ForeignKey("sequence.id"))
    frames_done: Mapped[int] = mapped_column(Integer, default=0)  # engine.results.Progress.frames_done: 1..total
    total: Mapped[int] = mapped_column(Integer, default=0)
    stage: Mapped[str] = mapped_column(String(32), default=Stage.INIT)  # engine.results.Stage
    loss: Mapped[float | None] = mapped_column(Float)
    ate_cm: Mapped[float | None] = mapped_column(Float)
    updated_at: Mapped[datetime] = mapped_column(DateTime, default=utcnow)
    run: Mapped[Run] = relationship(back_populates="progress")
    sequence: Mapped[Sequence] = relationship()


class Artifact(Base):
    """A file a run produced, addressed by (run, sequence, kind); relpath is relative to the artifact root."""

    __tablename__ = "artifact"
    __table_args__ = (UniqueConstraint("run_id", "sequence_id", "kind"),)
    id: Mapped[int] = mapped_column(primary_key=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("run.id", ondelete="CASCADE"))
    sequence_id: Mapped[int] = mapped_column(ForeignKey("sequence.id"))
    kind: Mapped[str] = mapped_column(String(32))
    relpath: Mapped[str] = mapped_column(Text)
    bytes: Mapped[int] = mapped_column(Integer)
    sha256: Mapped[str] = mapped_column(String(64))
    content_type: Mapped[str] = mapped_column(String(100))
    run: Mapped[Run] = relationship(back_populates="artifacts")
    sequence: Mapped[Sequence] = relationship()
