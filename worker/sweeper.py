"""Recovery of runs whose worker died, and of queued runs whose broker message was lost.

- running with an expired lease: back to queued (and re-sent) while its claims are below the cap; at the
  cap it fails with the reason; a run whose cancel was requested becomes cancelled instead.
- queued and not sent for `requeue_after_s` (the API died between commit and send, or a broker lost the
  message): sent again. A duplicate message is harmless: only one claim can win.
Every change is server.lifecycle.requeue, a compare-and-set on the row's status and lease, so concurrent
sweepers cannot clash.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import datetime

from sqlalchemy.orm import Session, sessionmaker

from server import lifecycle
from server.db import utcnow
from server.lifecycle import RunStatus
from server.settings import Settings

log = logging.getLogger(__name__)


@dataclass
class SweepReport:
    requeued: list[int] = field(default_factory=list)  # stale running runs put back in the queue
    failed: list[int] = field(default_factory=list)  # stale runs at the claim cap
    cancelled: list[int] = field(default_factory=list)  # stale runs whose cancel was requested
    resent: list[int] = field(default_factory=list)  # every run whose message was (re)sent


def sweep(
    factory: sessionmaker[Session], settings: Settings, send: Callable[[int], None], now: datetime | None = None
) -> SweepReport:
    """One sweep; `send(run_id)` publishes a run's message (called after the state change commits)."""
    now = now or utcnow()
    report = SweepReport()
    buckets = {
        RunStatus.QUEUED: report.requeued,
        RunStatus.FAILED: report.failed,
        RunStatus.CANCELLED: report.cancelled,
    }
    for stale in lifecycle.stale_runs(factory, now):
        status = lifecycle.requeue(factory, stale, settings.max_claims, now)
        if status is not None:
            buckets[status].append(stale.run_id)
            log.warning("run %s: lease expired (worker %s) -> %s", stale.run_id, stale.worker, status)
    unsent = lifecycle.unsent_runs(factory, now, settings.requeue_after_s)
    for run_id in sorted(set(unsent) | set(report.requeued)):
        send(run_id)
        report.resent.append(run_id)
    return report
