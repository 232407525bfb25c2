"""Recovery of runs whose worker died, and of queued runs whose broker message was lost.

- running with an expired lease: back to queued (and re-sent) while its claims are below the cap; at the
  cap it fails with the reason; a run whose cancel was requested becomes cancelled instead.
- queued and not sent for `requeue_after_s` (the API died between commit and send, or a broker lost the
  message): sent again. A duplicate message is harmless: only one claim can win.
Every change is a compare-and-set on the row's status and lease, so concurrent sweepers cannot clash.
"""
from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import datetime, timedelta

from sqlalchemy import or_, select, update
from sqlalchemy.orm import Session, sessionmaker

from server import models
from server.db import session_scope, utcnow
from server.settings import Settings

log = logging.getLogger(__name__)


@dataclass
class SweepReport:
    requeued: list[int] = field(default_factory=list)  # stale running runs put back in the queue
    failed: list[int] = field(default_factory=list)  # stale runs at the claim cap
    cancelled: list[int] = field(default_factory=list)  # stale runs whose cancel was requested
    resent: list[int] = field(default_factory=list)  # every run whose message was (re)sent


def sweep(factory: sessionmaker[Session], settings: Settings, send: Callable[[int], None],
          now: datetime | None = None) -> SweepReport:
    """One sweep; `send(run_id)` publishes a run's message (called after the state change commits)."""
    now = now or utcnow()
    report = SweepReport()
    with session_scope(factory) as s:
        stale = s.execute(
            select(models.Run.id, models.Run.claim_count, models.Run.cancel_requested, models.Run.worker,
                   models.Run.lease_expires_at)
            .where(models.Run.status == "running", models.Run.lease_expires_at < now)
        ).all()
    for run_id, claims, cancel_requested, worker, lease in stale:
        if cancel_requested:
            status, reason, bucket = "cancelled", f"cancelled; its worker {worker} stopped answering", report.cancelled
        elif claims >= settings.max_claims:
            status, bucket = "failed", report.failed
            reason = f"worker lost {claims} times (last: {worker}); giving up after NERFSLAM_MAX_CLAIMS={settings.max_claims}"
        else:
            status, reason, bucket = "queued", None, report.requeued
        values = {"status": status, "claim_token": None, "lease_expires_at": None, "failure_reason": reason}
        if status != "queued":
            values["finished_at"] = now
        with session_scope(factory) as s:
            changed = s.execute(
                update(models.Run)
                .where(models.Run.id == run_id, models.Run.status == "running", models.Run.lease_expires_at == lease)
                .values(**values)
            ).rowcount
        if changed == 1:
            bucket.append(run_id)
            log.warning("run %s: lease expired (worker %s) -> %s", run_id, worker, status)
    with session_scope(factory) as s:
        unsent = s.scalars(
            select(models.Run.id).where(
                models.Run.status == "queued",
                or_(models.Run.enqueued_at.is_(None),
                    models.Run.enqueued_at < now - timedelta(seconds=settings.requeue_after_s)),
            )
        ).all()
    for run_id in sorted(set(unsent) | set(report.requeued)):
        send(run_id)
        report.resent.append(run_id)
    return report
