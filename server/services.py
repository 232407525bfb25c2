"""What the service's request handlers share, built once per process by `build_services`."""

from __future__ import annotations

import asyncio
import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from dataclasses import dataclass, field
from functools import cached_property
from typing import TYPE_CHECKING

from sqlalchemy import Engine
from sqlalchemy.orm import Session, sessionmaker

from server import lifecycle, models
from server.db import make_engine, make_session_factory, session_scope
from server.boards.cache import BoardCache
from server.boards.state import keep_boards
from server.scenarios import Manifest, load_manifest, sync_scenarios
from server.settings import Settings
from server.storage import ArtifactStore

if TYPE_CHECKING:
    from celery import Celery

log = logging.getLogger(__name__)


@dataclass
class Services:
    """Settings, database, manifest, artifact store, broker and the board cache the API and the pages share."""

    settings: Settings
    factory: sessionmaker[Session]
    manifest: Manifest
    store: ArtifactStore
    secret_key: bytes
    boards: BoardCache = field(default_factory=BoardCache)
    _turns: tuple[asyncio.AbstractEventLoop, asyncio.Semaphore] | None = field(default=None, init=False, repr=False)

    @property
    def engine(self) -> Engine:
        return self.factory.kw["bind"]

    @asynccontextmanager
    async def write_turn(self) -> AsyncIterator[None]:
        """Writes take turns (NERFSLAM_CONCURRENT_WRITES at once) around their database work: a submission is CPU
        work under the GIL, the reads of this process (boards, pages) wait for the GIL behind every write running
        at once, and the database serialises the writes anyway. A turn is taken after authentication and after
        the body is read (server.deps.write_session), so no client can hold one by sending slowly. One semaphore
        per event loop (a semaphore belongs to the loop it first waited on; tests start several)."""
        loop = asyncio.get_running_loop()
        if self._turns is None or self._turns[0] is not loop:
            self._turns = (loop, asyncio.Semaphore(self.settings.concurrent_writes))
        async with self._turns[1]:
            yield

    @cached_property
    def celery(self) -> Celery:
        """The Celery app that sends to the settings' broker, made on first use (one per process)."""
        from server.queues import make_celery

        return make_celery(self.settings)

    def enqueue(
        self, session: Session, run_id: int, sequences: list[str] | None = None, created: models.Run | None = None
    ) -> None:
        """Send one message per queued sequence of a run (or the given ones) to the broker, after the run's rows
        committed, and note in `session` (committed here) when they went. A crash between the two re-sends
        them (the sweeper): a redelivered task finds its claim taken (server.lifecycle). `created`: the run as
        `session` just committed it, every task queued and unsent (a new submission's), so its tasks are not
        read back."""
        from server.plugins import needed
        from server.queues import SEQUENCE_TASK, plugin_queue, queue_for

        submission = (created or session.get_one(models.Run, run_id)).submission
        hardware, spec = submission.hardware, self.manifest.get(submission.scenario.slug)
        plugins = needed(submission.config or {}) if spec else []
        # the queue of the worker kind the submission resolved (server.runs.resolve_hardware; rows stored before
        # submissions had one: the deployment's default) for its dataset and the plugins its config names: only
        # workers that read it and have them consume it
        queue = plugin_queue(
            queue_for(hardware or self.settings.default_hardware, spec.dataset if spec else None), plugins
        )
        if created is not None and sequences is None:  # its tasks in scenario order (lifecycle.new_run)
            wanted = [(task.sequence.slug, task.id) for task in created.tasks]
        else:
            wanted = lifecycle.to_send(session, run_id, sequences)
        for sequence, task_id in wanted:
            self.celery.send_task(SEQUENCE_TASK, args=[run_id, sequence, task_id], queue=queue)
        lifecycle.mark_sent(session, [task_id for _, task_id in wanted])
        session.commit()

    def try_enqueue(
        self,
        run_id: int,
        sequences: list[str] | None = None,
        session: Session | None = None,
        created: models.Run | None = None,
    ) -> None:
        """enqueue (in `session`, else one of its own), where a broker outage is logged, not raised: the sweeper
        re-sends unsent sequences."""
        try:
            if session is not None:
                self.enqueue(session, run_id, sequences, created)
            else:
                with session_scope(self.factory) as own:
                    self.enqueue(own, run_id, sequences)
        except Exception:
            if session is not None:
                session.rollback()
            log.exception("run %s: could not reach the broker; the sweeper will send it", run_id)


def build_services(settings: Settings) -> Services:
    settings.ensure_dirs()
    # every session keeps the boards in the transaction that changes their runs (server.boards.state)
    factory = keep_boards(make_session_factory(make_engine(settings.resolved_database_url)))
    manifest = load_manifest(settings.scenarios_file)
    with session_scope(factory) as s:
        sync_scenarios(s, manifest)
    return Services(
        settings=settings,
        factory=factory,
        manifest=manifest,
        store=ArtifactStore.from_settings(settings),
        secret_key=settings.secret_key(),
    )
