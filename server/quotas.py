"""Per-user quotas and rate limits, kept in the database so they hold across API processes (docs/rest.md,
"Quotas and rate limits"): queued + running runs, runs started in 24 hours, write requests a minute.

Each check of a limit the user has locks the user's row (PostgreSQL: SELECT ... FOR UPDATE; SQLite serialises
writers), so two processes cannot both take the last place; a user without such limits (0: none) takes no lock and
nothing is counted for them. A refusal raises TooManyRequests and its transaction stores nothing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from datetime import datetime, timedelta

from sqlalchemy import delete, func, select
from sqlalchemy.orm import Session

from server import models
from server.db import utcnow
from server.errors import TooManyRequests
from server.lifecycle import ACTIVE
from server.settings import Settings

MINUTE = timedelta(minutes=1)
DAY = timedelta(days=1)
ACTIVE_RETRY_S = 60  # no time is known at which a run finishes: look again in a minute


@dataclass(frozen=True)
class Limits:
    """A user's limits: their own values where set, else the settings'; 0 means no limit."""

    max_active_runs: int
    max_runs_per_day: int
    max_writes_per_minute: int


def limits_of(settings: Settings, user: models.User) -> Limits:
    def pick(own: int | None, default: int) -> int:
        return default if own is None else own

    return Limits(
        pick(user.max_active_runs, settings.max_active_runs),
        pick(user.max_runs_per_day, settings.max_runs_per_day),
        pick(user.max_writes_per_minute, settings.max_writes_per_minute),
    )


def _lock(session: Session, user_id: int) -> models.User:
    user = session.scalar(
        select(models.User)
        .where(models.User.id == user_id)
        .with_for_update()
        .execution_options(populate_existing=True)  # the row as locked, not as the session loaded it before
    )
    assert user is not None, "a token's user is never deleted"
    return user


def _seconds_until(moment: datetime, now: datetime) -> int:
    return math.ceil((moment - now).total_seconds())


def admit_write(session: Session, settings: Settings, user: models.User, now: datetime | None = None) -> None:
    """Count one write request of the user (as their token loaded them), or refuse it when the last minute
    already holds the limit."""
    if not limits_of(settings, user).max_writes_per_minute:
        return
    now = now or utcnow()
    user_id = user.id
    user = _lock(session, user_id)  # the limit as of the lock
    limit = limits_of(settings, user).max_writes_per_minute
    window = now - MINUTE
    session.execute(
        delete(models.WriteRequest).where(models.WriteRequest.user_id == user_id, models.WriteRequest.at <= window)
    )
    if limit:
        count, oldest = session.execute(
            select(func.count(models.WriteRequest.id), func.min(models.WriteRequest.at)).where(
                models.WriteRequest.user_id == user_id
            )
        ).one()
        if count >= limit:
            raise TooManyRequests(
                f"rate limit: user {user.name!r} may send {limit} write requests a minute (max_writes_per_minute); "
                "wait for Retry-After seconds or ask an admin to raise the limit",
                _seconds_until(oldest + MINUTE, now),
            )
    session.add(models.WriteRequest(user_id=user_id, at=now))


def _user_runs(user_id: int):
    return (
        select(models.Run.id)
        .join(models.Submission)
        .join(models.ApiToken, models.ApiToken.id == models.Submission.token_id)
        .where(models.ApiToken.user_id == user_id)
    )


def check_new_run(session: Session, settings: Settings, user: models.User, now: datetime | None = None) -> None:
    """Refuse a new run (a submission or a rerun) of the user (as their token loaded them) when it would pass
    one of their run quotas."""
    limits = limits_of(settings, user)
    if not (limits.max_active_runs or limits.max_runs_per_day):
        return
    now = now or utcnow()
    user_id = user.id
    user = _lock(session, user_id)  # the quotas as of the lock
    limits = limits_of(settings, user)
    if limits.max_active_runs:
        active = session.scalar(
            select(func.count()).select_from(_user_runs(user_id).where(models.Run.status.in_(ACTIVE)).subquery())
        )
        if (active or 0) >= limits.max_active_runs:
            raise TooManyRequests(
                f"quota: user {user.name!r} may have {limits.max_active_runs} runs queued or running at once "
                f"(max_active_runs) and has {active}; retry when one finishes, or cancel one",
                ACTIVE_RETRY_S,
            )
    if limits.max_runs_per_day:
        started = _user_runs(user_id).where(models.Run.queued_at > now - DAY).subquery()
        count, oldest = session.execute(
            select(func.count(), func.min(models.Run.queued_at)).join(started, started.c.id == models.Run.id)
        ).one()
        if count >= limits.max_runs_per_day:
            raise TooManyRequests(
                f"quota: user {user.name!r} may start {limits.max_runs_per_day} runs in 24 hours (max_runs_per_day); "
                "wait for Retry-After seconds or ask an admin to raise the quota",
                _seconds_until(oldest + DAY, now),
            )
