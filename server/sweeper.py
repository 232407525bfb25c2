"""Recovery of sequences whose worker died, and of queued sequences whose broker message was lost.

- a running sequence task with an expired lease: back to queued (and re-sent) while its claims are below the
  cap; at the cap it is done with a failed result naming the reason; where its run's cancel was requested it
  is cancelled instead. Either of the last two settles the run when it was its last open sequence.
- a queued task not sent for `requeue_after_s` (the API died between commit and send, or a broker lost the
  message): sent again. A duplicate message is harmless: only one claim can win.
Every change is server.lifecycle.requeue, a compare-and-set on the task's status and lease, so concurrent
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
from server.lifecycle import TaskStatus
from server.settings import Settings

log = logging.getLogger(__name__)

RunSequence = tuple[int, str]  # (run id, sequence slug): one sequence task


@dataclass
class SweepReport:
    requeued: list[RunSequence] = field(default_factory=list)  # stale running sequences put back in the queue
    failed: list[RunSequence] = field(default_factory=list)  # stale sequences at the claim cap
    cancelled: list[RunSequence] = field(default_factory=list)  # stale sequences whose run's cancel was requested
    resent: list[RunSequence] = field(default_factory=list)  # every sequence whose message was (re)sent


def sweep(
    factory: sessionmaker[Session],
    settings: Settings,
    send: Callable[[int, list[str]], None],
    now: datetime | None = None,
) -> SweepReport:
    """One sweep; `send(run_id, sequences)` publishes the messages of a run's sequences (called after the state
    change commits)."""
    now = now or utcnow()
    report = SweepReport()
    buckets = {
        TaskStatus.QUEUED: report.requeued,
        TaskStatus.DONE: report.failed,
        TaskStatus.CANCELLED: report.cancelled,
    }
    for stale in lifecycle.stale_tasks(factory, now):
        status = lifecycle.requeue(factory, stale, settings.max_claims, now)
        if status is not None:
            buckets[status].append((stale.run_id, stale.sequence))
            log.warning(
                "run %s, sequence %s: lease expired (worker %s) -> %s",
                stale.run_id,
                stale.sequence,
                stale.worker,
                status,
            )
    unsent = lifecycle.unsent_tasks(factory, now, settings.requeue_after_s)
    by_run: dict[int, list[str]] = {}
    for run_id, sequence in sorted(set(unsent) | set(report.requeued)):
        by_run.setdefault(run_id, []).append(sequence)
    for run_id, sequences in by_run.items():
        send(run_id, sequences)
        report.resent += [(run_id, sequence) for sequence in sequences]
    return report
