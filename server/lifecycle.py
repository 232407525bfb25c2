"""The one owner of a run's lifecycle: its status values and every transition between them.

    queued  --first sequence claimed-->  running  --last sequence settled-->  succeeded | partial | failed | cancelled
    queued  --cancel-->  cancelled           (a running run gets the flag; its workers stop between frames)
    any finished run --rerun--> a new queued run of the same submission

A run fans out into one task per selected sequence (models.SequenceTask, one broker message each), so N
workers share one run. Each task moves

    queued --claim--> running --release--> done (its result stored) | cancelled
    running --requeue--> queued | done (a failed result, at the claim cap) | cancelled   (its lease expired)

and the transaction that settles a run's last open task also finishes the run (`settle`): succeeded,
partial or failed from the stored results, or cancelled when that was asked.

The API (server/routers), the worker (worker/pipeline.py) and the sweeper (server/sweeper.py) change a
run's or a task's status only through the functions here. Each is a compare-and-set: an UPDATE whose WHERE
clause names the state it expects (status, claim token, lease), so of two racing callers exactly one wins
and the other sees a row count of 0 and backs off. A transaction that changes a run's tasks locks the run
row first (`_lock_run`), so the settling of its last two sequences is serialised on PostgreSQL (SQLite
serialises every write). A worker's right to write is its task's claim token; the lease it extends while it
runs is what the sweeper checks. Results are stored once per (run, sequence) by the table's unique key
(server/models.py), in the transaction whose compare-and-set marks the task done.
"""

from __future__ import annotations

import threading
import uuid
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from datetime import datetime, timedelta
from enum import StrEnum

from sqlalchemy import func, or_, select, update
from sqlalchemy.orm import Session, sessionmaker

from engine.results import SequenceStatus, SequenceSummary
from server import models
from server.db import changed, session_scope, utcnow
from server.errors import Conflict, Forbidden, NotFound


class RunStatus(StrEnum):
    """The status column of a run row."""

    QUEUED = "queued"
    RUNNING = "running"
    SUCCEEDED = "succeeded"
    PARTIAL = "partial"  # some sequence failed or diverged; the others have numbers
    FAILED = "failed"
    CANCELLED = "cancelled"


ACTIVE = frozenset({RunStatus.QUEUED, RunStatus.RUNNING})
TERMINAL = frozenset({RunStatus.SUCCEEDED, RunStatus.PARTIAL, RunStatus.FAILED, RunStatus.CANCELLED})
RANKED = frozenset({RunStatus.SUCCEEDED, RunStatus.PARTIAL})  # the runs a leaderboard may hold

# What a stored sequence result can be; a cancelled sequence leaves no row (it is run again on a rerun).
STORED_SEQUENCE = (SequenceStatus.SUCCEEDED, SequenceStatus.DIVERGED, SequenceStatus.FAILED)
WITH_NUMBERS = frozenset({SequenceStatus.SUCCEEDED, SequenceStatus.DIVERGED})  # a diverged one keeps its numbers


class TaskStatus(StrEnum):
    """The status column of a sequence task: one sequence of a run as a unit of work."""

    QUEUED = "queued"
    RUNNING = "running"
    DONE = "done"  # its result row is stored
    CANCELLED = "cancelled"  # its run was cancelled before it stored a result


OPEN_TASK = (TaskStatus.QUEUED, TaskStatus.RUNNING)


class SequenceActivity(StrEnum):
    """Where a sequence of a run stands before it has a stored result."""

    PENDING = "pending"
    RUNNING = "running"


class ClaimLost(Exception):
    """Another worker holds the sequence now (the sweeper requeued it); this one must stop writing."""


@dataclass
class Claim:
    """A worker's right to process one sequence of a run: valid while its task's claim token is `token`."""

    run_id: int
    sequence: str  # the sequence's slug
    sequence_id: int
    task_id: int
    token: str
    worker: str
    lost: threading.Event = field(default_factory=threading.Event)


def _lock_run(session: Session, run_id: int) -> models.Run | None:
    """The run row, locked for this transaction on PostgreSQL: every change to a run's tasks takes this lock
    first, so two of them (the settling of its last two sequences, a claim and a cancel) are serialised."""
    return session.scalar(select(models.Run).where(models.Run.id == run_id).with_for_update())


def settle(session: Session, run: models.Run) -> RunStatus | None:
    """Finish a running run whose tasks are all closed (call with the run locked, after the task's change);
    its final status, or None while a sequence is still queued or running."""
    open_tasks = session.scalar(
        select(func.count())
        .select_from(models.SequenceTask)
        .where(models.SequenceTask.run_id == run.id, models.SequenceTask.status.in_(OPEN_TASK))
    )
    if open_tasks or run.status != RunStatus.RUNNING:
        return None
    reason: str | None = "cancelled by request"
    if run.cancel_requested:
        status = RunStatus.CANCELLED
    else:
        results = session.scalars(select(models.SequenceResult).where(models.SequenceResult.run_id == run.id)).all()
        status, reason = final_status(run.submission.sequence_slugs, {r.sequence.slug: r for r in results})
    run.status, run.failure_reason, run.finished_at = status, reason, utcnow()
    return status


def final_status(wanted: Sequence[str], results: Mapping[str, models.SequenceResult]) -> tuple[RunStatus, str | None]:
    """succeeded: every sequence succeeded; partial: some have numbers; failed: none has."""
    bad = [
        f"{slug}: {results[slug].status}" + (f" ({results[slug].error})" if results[slug].error else "")
        for slug in wanted
        if results[slug].status != SequenceStatus.SUCCEEDED
    ]
    if not bad:
        return RunStatus.SUCCEEDED, None
    with_numbers = [slug for slug in wanted if results[slug].status in WITH_NUMBERS]
    return (RunStatus.PARTIAL if with_numbers else RunStatus.FAILED), "; ".join(bad)


# ------------------------------------------------------------------------------------------- the API side


def new_run(number: int, sequences: Sequence[models.Sequence]) -> models.Run:
    """A run row as it starts: queued and current (its submission's runs list takes it), with one queued task
    per selected sequence."""
    run = models.Run(number=number, status=RunStatus.QUEUED, is_current=True, results=[], progress=[], actions=[])
    run.tasks = [models.SequenceTask(sequence=seq, status=TaskStatus.QUEUED) for seq in sequences]
    return run


def selected_sequences(submission: models.Submission) -> list[models.Sequence]:
    """The Sequence rows of a submission's selected sequences, in scenario order."""
    wanted = set(submission.sequence_slugs)
    return [seq for seq in submission.scenario.sequences if seq.slug in wanted]


def queued_tasks(factory: sessionmaker[Session], run_id: int) -> list[str]:
    """The slugs of a run's queued sequences (the ones its messages are for), in scenario order."""
    with session_scope(factory) as s:
        return [slug for slug, _ in to_send(s, run_id)]


def to_send(session: Session, run_id: int, sequences: list[str] | None = None) -> list[tuple[str, int]]:
    """(sequence slug, task id) of the run's queued sequence tasks (of `sequences` only, when given), in the
    scenario's order: what a message names (server.queues.SEQUENCE_TASK)."""
    query = (
        select(models.Sequence.slug, models.SequenceTask.id)
        .join(models.SequenceTask.sequence)
        .where(models.SequenceTask.run_id == run_id, models.SequenceTask.status == TaskStatus.QUEUED)
        .order_by(models.Sequence.position)
    )
    if sequences is not None:
        query = query.where(models.Sequence.slug.in_(sequences))
    return [(slug, task_id) for slug, task_id in session.execute(query)]


def mark_sent(session: Session, task_ids: list[int]) -> None:
    """Note that these sequence tasks' messages went to the broker (the sweeper re-sends tasks never sent)."""
    session.execute(
        update(models.SequenceTask).where(models.SequenceTask.id.in_(task_ids)).values(enqueued_at=utcnow())
    )


def cancel(session: Session, run_id: int) -> None:
    """A queued run is cancelled at once; a running one gets the flag its workers read between frames, its
    queued sequences are cancelled, and it finishes as cancelled once no sequence is running.

    Conflict when the run already finished; the two updates cover a claim that lands between them (SQLite).
    """
    run = _lock_run(session, run_id)
    if run is None:
        raise NotFound(f"no run {run_id}")
    now = utcnow()
    cancelled_now = (
        update(models.Run)
        .where(models.Run.id == run_id, models.Run.status == RunStatus.QUEUED)
        .values(
            status=RunStatus.CANCELLED,
            cancel_requested=True,
            finished_at=now,
            failure_reason="cancelled before it started",
        )
    )
    flagged = (
        update(models.Run)
        .where(models.Run.id == run_id, models.Run.status == RunStatus.RUNNING)
        .values(cancel_requested=True)
    )
    if changed(session, cancelled_now) == 0 and changed(session, flagged) == 0:
        session.refresh(run)
        raise Conflict(f"run {run_id} is already {run.status}")
    session.execute(
        update(models.SequenceTask)
        .where(models.SequenceTask.run_id == run_id, models.SequenceTask.status == TaskStatus.QUEUED)
        .values(status=TaskStatus.CANCELLED, finished_at=now)
    )
    session.refresh(run)
    settle(session, run)


def rerun(session: Session, run: models.Run) -> models.Run:
    """A new current run of the run's submission; the old run and its results are kept.

    Conflict while the current run is still queued or running (cancel it first).
    """
    submission = run.submission
    current = next(r for r in submission.runs if r.is_current)
    left = changed(
        session,
        update(models.Run)
        .where(models.Run.id == current.id, models.Run.is_current.is_(True), models.Run.status.in_(TERMINAL))
        .values(is_current=False),
    )
    if left != 1:
        raise Conflict(f"run {current.id} of submission {submission.id} is still {current.status}; cancel it first")
    session.flush()  # the old row leaves "current" before the new one joins
    new = new_run(max(r.number for r in submission.runs) + 1, selected_sequences(submission))
    submission.runs.append(new)
    session.flush()
    return new


class Visibility(StrEnum):
    """Who sees a submission's runs: its owner and admins only, everyone, or everyone without the submitter's
    name (double-blind review). Publishing only ever moves it towards public."""

    PRIVATE = "private"
    ANONYMOUS = "anonymous"
    PUBLIC = "public"


ON_BOARDS = (Visibility.PUBLIC, Visibility.ANONYMOUS)  # private runs stay off the boards until published
_OPENNESS = {Visibility.PRIVATE: 0, Visibility.ANONYMOUS: 1, Visibility.PUBLIC: 2}


class Action(StrEnum):
    """What a user may ask of a run they own (an admin: of any run); each ask is a run_action row."""

    CANCEL = "cancel"
    RERUN = "rerun"
    PUBLISH = "publish"


def owns(run: models.Run, actor: models.ApiToken) -> bool:
    """Whether the run belongs to the actor's user (the user of the token that submitted it)."""
    return run.submission.token.user_id == actor.user_id


def act(
    session: Session, run_id: int, actor: models.ApiToken, action: Action, visibility: Visibility | None = None
) -> models.Run:
    """Check that `actor` may cancel, rerun or publish (to `visibility`) the run, do it and record who did it;
    returns the run acted on (the new run for a rerun). NotFound without the run, Forbidden for another user's
    run (unless admin), Conflict for a publish that would not make the run more public."""
    run = session.get(models.Run, run_id)
    if run is None:
        raise NotFound(f"no run {run_id}")
    owner = owns(run, actor)
    if not owner and not actor.is_admin:
        raise Forbidden(f"run {run_id} belongs to another user; only its owner or an admin token may {action} it")
    result, detail = run, None
    if action is Action.CANCEL:
        cancel(session, run_id)
    elif action is Action.RERUN:
        result = rerun(session, run)
    else:
        target = visibility or Visibility.PUBLIC
        current = Visibility(run.submission.visibility)
        if _OPENNESS[target] <= _OPENNESS[current]:
            raise Conflict(
                f"run {run_id} is {current}; publishing moves it to a more public visibility only "
                f"(private -> anonymous -> public)"
            )
        run.submission.visibility = target
        detail = f"{current} -> {target}"
    session.add(
        models.RunAction(
            run_id=run_id,
            user_id=actor.user_id,
            token_id=actor.id,
            action=action,
            detail=detail,
            as_admin=not owner,
            at=utcnow(),
        )
    )
    return result


# ---------------------------------------------------------------------------------------- the worker side


def _task_of(session: Session, run_id: int, sequence: str) -> models.SequenceTask | None:
    return session.scalar(
        select(models.SequenceTask)
        .join(models.SequenceTask.sequence)
        .where(models.SequenceTask.run_id == run_id, models.Sequence.slug == sequence)
    )


def claim(
    factory: sessionmaker[Session], run_id: int, sequence: str, worker: str, lease_s: float, task_id: int | None = None
) -> Claim | None:
    """A queued sequence task -> running under a new claim token (and its run -> running); None if it is not
    claimable (held elsewhere, done, cancelled, or its run finished or asked to cancel). `task_id`: the task the
    message names, read by its key (a message sent before messages named it: found by run and sequence)."""
    token, now = uuid.uuid4().hex, utcnow()
    with session_scope(factory) as s:
        run = _lock_run(s, run_id)
        task = _task_of(s, run_id, sequence) if task_id is None else s.get(models.SequenceTask, task_id)
        if task is not None and task.run_id != run_id:
            return None  # a message whose task belongs to another run: nothing of this run to claim
        if run is None or task is None or run.status not in ACTIVE or run.cancel_requested:
            return None
        claimed = changed(
            s,
            update(models.SequenceTask)
            .where(models.SequenceTask.id == task.id, models.SequenceTask.status == TaskStatus.QUEUED)
            .values(
                status=TaskStatus.RUNNING,
                claim_token=token,
                worker=worker,
                claim_count=models.SequenceTask.claim_count + 1,
                lease_expires_at=now + timedelta(seconds=lease_s),
                started_at=func.coalesce(models.SequenceTask.started_at, now),
            ),
        )
        if claimed != 1:
            return None
        s.execute(
            update(models.Run)
            .where(models.Run.id == run_id, models.Run.status.in_(ACTIVE))
            .values(
                status=RunStatus.RUNNING,
                claim_count=models.Run.claim_count + 1,
                started_at=func.coalesce(models.Run.started_at, now),
            )
        )
        return Claim(run_id, sequence, task.sequence_id, task.id, token, worker)


def _held(claim: Claim):
    """The WHERE clause of a task still held by `claim`."""
    task = models.SequenceTask
    return (task.id == claim.task_id, task.claim_token == claim.token, task.status == TaskStatus.RUNNING)


def extend_lease(factory: sessionmaker[Session], claim: Claim, lease_s: float) -> bool:
    """Extend the lease if the claim is still ours; False (and claim.lost set) otherwise."""
    with session_scope(factory) as s:
        held = changed(
            s,
            update(models.SequenceTask)
            .where(*_held(claim))
            .values(lease_expires_at=utcnow() + timedelta(seconds=lease_s)),
        )
    if held != 1:
        claim.lost.set()
    return held == 1


def poll(factory: sessionmaker[Session], claim: Claim) -> bool:
    """Whether a cancel of the run was requested; sets claim.lost when the task's claim token changed hands."""
    with session_scope(factory) as s:
        cancel_requested = s.scalar(select(models.Run.cancel_requested).where(models.Run.id == claim.run_id))
        token = s.scalar(select(models.SequenceTask.claim_token).where(models.SequenceTask.id == claim.task_id))
    if token != claim.token:
        claim.lost.set()
    return bool(cancel_requested)


def release(session: Session, claim: Claim, status: TaskStatus) -> models.Run:
    """Close the claimed task as done (the caller stores its result in this transaction) or cancelled; the run
    row, locked. ClaimLost (and claim.lost) if another worker holds the task now."""
    run = _lock_run(session, claim.run_id)
    released = changed(
        session,
        update(models.SequenceTask)
        .where(*_held(claim))
        .values(status=status, claim_token=None, lease_expires_at=None, finished_at=utcnow()),
    )
    if run is None or released != 1:
        claim.lost.set()
        raise ClaimLost(f"run {claim.run_id}, sequence {claim.sequence} was given to another worker")
    return run


def failed_summary(sequence: str, error: str) -> SequenceSummary:
    """The stored summary of a sequence that ended without numbers: its status and error only."""
    return SequenceSummary(sequence=sequence, status=SequenceStatus.FAILED, error=error)


# --------------------------------------------------------------------------------------- the sweeper side


@dataclass(frozen=True)
class StaleTask:
    """A running sequence task whose lease expired: its worker died or lost the database."""

    task_id: int
    run_id: int
    sequence: str
    sequence_id: int
    claims: int
    worker: str | None
    lease_expires_at: datetime | None


def stale_tasks(factory: sessionmaker[Session], now: datetime) -> list[StaleTask]:
    task = models.SequenceTask
    with session_scope(factory) as s:
        rows = s.execute(
            select(
                task.id,
                task.run_id,
                models.Sequence.slug,
                task.sequence_id,
                task.claim_count,
                task.worker,
                task.lease_expires_at,
            )
            .join(task.sequence)
            .where(task.status == TaskStatus.RUNNING, task.lease_expires_at < now)
            .order_by(task.id)
        ).all()
    return [StaleTask(*row) for row in rows]


def requeue(factory: sessionmaker[Session], stale: StaleTask, max_claims: int, now: datetime) -> TaskStatus | None:
    """A stale task -> queued while its claims are under the cap; at the cap -> done with a failed result;
    cancelled if its run's cancel was asked. Settles the run where that closed its last task.

    Compare-and-set on the status and the very lease that expired, so a worker that came back (and extended
    it) or another sweeper that got there first leaves it alone: None then.
    """
    with session_scope(factory) as s:
        run = _lock_run(s, stale.run_id)
        if run is None:
            return None
        if run.cancel_requested:
            status = TaskStatus.CANCELLED
        elif stale.claims >= max_claims:
            status = TaskStatus.DONE
        else:
            status = TaskStatus.QUEUED
        won = changed(
            s,
            update(models.SequenceTask)
            .where(
                models.SequenceTask.id == stale.task_id,
                models.SequenceTask.status == TaskStatus.RUNNING,
                models.SequenceTask.lease_expires_at == stale.lease_expires_at,
            )
            .values(
                status=status,
                claim_token=None,
                lease_expires_at=None,
                finished_at=None if status == TaskStatus.QUEUED else now,
            ),
        )
        if won != 1:
            return None
        if status == TaskStatus.DONE:
            reason = f"worker lost {stale.claims} times (last: {stale.worker}); giving up after NERFSLAM_MAX_CLAIMS={max_claims}"
            s.add(
                models.SequenceResult(
                    run_id=stale.run_id,
                    sequence_id=stale.sequence_id,
                    status=SequenceStatus.FAILED,
                    error=reason,
                    metrics=failed_summary(stale.sequence, reason),
                )
            )
            s.flush()
        settle(s, run)
        return status


def unsent_tasks(factory: sessionmaker[Session], now: datetime, resend_after_s: float) -> list[tuple[int, str]]:
    """(run, sequence) of queued tasks whose message was never sent, or sent longer than `resend_after_s` ago."""
    task = models.SequenceTask
    with session_scope(factory) as s:
        rows = s.execute(
            select(task.run_id, models.Sequence.slug)
            .join(task.sequence)
            .where(
                task.status == TaskStatus.QUEUED,
                or_(task.enqueued_at.is_(None), task.enqueued_at < now - timedelta(seconds=resend_after_s)),
            )
            .order_by(task.run_id, models.Sequence.position)
        ).all()
    return [(run_id, slug) for run_id, slug in rows]
