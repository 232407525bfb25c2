"""The one owner of a run's lifecycle: its status values and every transition between them.

    queued  --claim-->   running --finish--> succeeded | partial | failed | cancelled
    queued  --cancel-->  cancelled           (a running run gets the flag; its worker finishes it)
    running --requeue--> queued | failed | cancelled   (its lease expired: the worker is gone)
    any finished run --rerun--> a new queued run of the same submission

The API (server/routers), the worker (worker/pipeline.py) and the sweeper (worker/sweeper.py) change a
run's status only through the functions here. Each is one compare-and-set: an UPDATE whose WHERE clause
names the state it expects (status, claim token, lease), so of two racing callers exactly one wins and the
other sees a row count of 0 and backs off. A worker's right to write is its claim token; the lease it
extends while it runs is what the sweeper checks. Results are stored once per (run, sequence) by the table's
unique key (server/models.py), after `hold` has locked the run row and checked the claim.
"""

from __future__ import annotations

import threading
import uuid
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from datetime import datetime, timedelta
from enum import StrEnum
from typing import Any

from sqlalchemy import func, or_, select, update
from sqlalchemy.orm import Session, sessionmaker

from engine.results import SequenceStatus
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


class SequenceActivity(StrEnum):
    """Where a sequence of a run stands before it has a stored result."""

    PENDING = "pending"
    RUNNING = "running"


class ClaimLost(Exception):
    """Another worker holds the run now (the sweeper requeued it); this one must stop writing."""


@dataclass
class Claim:
    """A worker's right to process a run: valid while the row's claim token is `token`."""

    run_id: int
    token: str
    worker: str
    lost: threading.Event = field(default_factory=threading.Event)


# ------------------------------------------------------------------------------------------- the API side


def new_run(number: int) -> models.Run:
    """A run row as it starts: queued and current (its submission's runs list takes it)."""
    return models.Run(number=number, status=RunStatus.QUEUED, is_current=True)


def mark_sent(factory: sessionmaker[Session], run_id: int) -> None:
    """Note that the run's message went to the broker (the sweeper re-sends runs that were never sent)."""
    with session_scope(factory) as s:
        s.execute(update(models.Run).where(models.Run.id == run_id).values(enqueued_at=utcnow()))


def cancel(session: Session, run_id: int) -> None:
    """A queued run is cancelled at once; a running one gets the flag its worker reads between frames.

    Conflict when the run already finished; the two updates cover a claim that lands between them.
    """
    now = utcnow()
    run = models.Run
    cancelled_now = (
        update(run)
        .where(run.id == run_id, run.status == RunStatus.QUEUED)
        .values(
            status=RunStatus.CANCELLED,
            cancel_requested=True,
            finished_at=now,
            failure_reason="cancelled before it started",
        )
    )
    if changed(session, cancelled_now) == 1:
        return
    flagged = update(run).where(run.id == run_id, run.status == RunStatus.RUNNING).values(cancel_requested=True)
    if changed(session, flagged) == 1:
        return
    status = session.scalar(select(run.status).where(run.id == run_id))
    if status is None:
        raise NotFound(f"no run {run_id}")
    raise Conflict(f"run {run_id} is already {status}")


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
    new = new_run(max(r.number for r in submission.runs) + 1)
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


def claim(factory: sessionmaker[Session], run_id: int, worker: str, lease_s: float) -> Claim | None:
    """queued -> running under a new claim token; None if the run is not claimable (held, finished, cancelled)."""
    token, now = uuid.uuid4().hex, utcnow()
    with session_scope(factory) as s:
        claimed = changed(
            s,
            update(models.Run)
            .where(
                models.Run.id == run_id, models.Run.status == RunStatus.QUEUED, models.Run.cancel_requested.is_(False)
            )
            .values(
                status=RunStatus.RUNNING,
                claim_token=token,
                worker=worker,
                claim_count=models.Run.claim_count + 1,
                lease_expires_at=now + timedelta(seconds=lease_s),
                started_at=func.coalesce(models.Run.started_at, now),
            ),
        )
    return Claim(run_id, token, worker) if claimed == 1 else None


def extend_lease(factory: sessionmaker[Session], claim: Claim, lease_s: float) -> bool:
    """Extend the lease if the claim is still ours; False (and claim.lost set) otherwise."""
    with session_scope(factory) as s:
        held = changed(
            s,
            update(models.Run)
            .where(
                models.Run.id == claim.run_id,
                models.Run.claim_token == claim.token,
                models.Run.status == RunStatus.RUNNING,
            )
            .values(lease_expires_at=utcnow() + timedelta(seconds=lease_s)),
        )
    if held != 1:
        claim.lost.set()
    return held == 1


def poll(factory: sessionmaker[Session], claim: Claim) -> bool:
    """Whether a cancel was requested; sets claim.lost when the claim token changed hands."""
    with session_scope(factory) as s:
        row = s.execute(
            select(models.Run.cancel_requested, models.Run.claim_token).where(models.Run.id == claim.run_id)
        ).one()
    if row.claim_token != claim.token:
        claim.lost.set()
    return bool(row.cancel_requested)


def hold(session: Session, claim: Claim) -> models.Run:
    """The run row, locked for this transaction, if the claim still holds; else ClaimLost (and claim.lost)."""
    run = session.scalar(select(models.Run).where(models.Run.id == claim.run_id).with_for_update())
    if run is None or run.claim_token != claim.token or run.status != RunStatus.RUNNING:
        claim.lost.set()
        raise ClaimLost(f"run {claim.run_id} was given to another worker")
    return run


def finish(
    factory: sessionmaker[Session], claim: Claim, status: RunStatus | None = None, reason: str | None = None
) -> RunStatus | None:
    """running -> the final status (given, or from the results) if the claim holds; returns it (None if lost)."""
    with session_scope(factory) as s:
        try:
            run = hold(s, claim)
        except ClaimLost:
            return None
        if status is None:
            status, reason = final_status(run.submission.sequence_slugs, {r.sequence.slug: r for r in run.results})
        run.status, run.failure_reason, run.finished_at, run.lease_expires_at = status, reason, utcnow(), None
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


# --------------------------------------------------------------------------------------- the sweeper side


@dataclass(frozen=True)
class StaleRun:
    """A running run whose lease expired: its worker died or lost the database."""

    run_id: int
    claims: int
    cancel_requested: bool
    worker: str | None
    lease_expires_at: datetime | None


def stale_runs(factory: sessionmaker[Session], now: datetime) -> list[StaleRun]:
    with session_scope(factory) as s:
        rows = s.execute(
            select(
                models.Run.id,
                models.Run.claim_count,
                models.Run.cancel_requested,
                models.Run.worker,
                models.Run.lease_expires_at,
            ).where(models.Run.status == RunStatus.RUNNING, models.Run.lease_expires_at < now)
        ).all()
    return [StaleRun(*row) for row in rows]


def requeue(factory: sessionmaker[Session], stale: StaleRun, max_claims: int, now: datetime) -> RunStatus | None:
    """A stale run -> queued while its claims are under the cap, else failed; cancelled if that was asked.

    Compare-and-set on the status and the very lease that expired, so a worker that came back (and extended
    it) or another sweeper that got there first leaves it alone: None then.
    """
    if stale.cancel_requested:
        status, reason = RunStatus.CANCELLED, f"cancelled; its worker {stale.worker} stopped answering"
    elif stale.claims >= max_claims:
        status = RunStatus.FAILED
        reason = (
            f"worker lost {stale.claims} times (last: {stale.worker}); giving up after NERFSLAM_MAX_CLAIMS={max_claims}"
        )
    else:
        status, reason = RunStatus.QUEUED, None
    values: dict[str, Any] = {"status": status, "claim_token": None, "lease_expires_at": None, "failure_reason": reason}
    if status in TERMINAL:
        values["finished_at"] = now
    with session_scope(factory) as s:
        won = changed(
            s,
            update(models.Run)
            .where(
                models.Run.id == stale.run_id,
                models.Run.status == RunStatus.RUNNING,
                models.Run.lease_expires_at == stale.lease_expires_at,
            )
            .values(**values),
        )
    return status if won == 1 else None


def unsent_runs(factory: sessionmaker[Session], now: datetime, resend_after_s: float) -> list[int]:
    """Queued runs whose message was never sent, or sent longer than `resend_after_s` ago."""
    with session_scope(factory) as s:
        return list(
            s.scalars(
                select(models.Run.id).where(
                    models.Run.status == RunStatus.QUEUED,
                    or_(
                        models.Run.enqueued_at.is_(None),
                        models.Run.enqueued_at < now - timedelta(seconds=resend_after_s),
                    ),
                )
            ).all()
        )
