"""What the service's request handlers share, built once per process by `build_services`."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from functools import cached_property
from typing import TYPE_CHECKING

from sqlalchemy.orm import Session, sessionmaker

from server import lifecycle, models
from server.db import make_engine, make_session_factory, session_scope
from server.boards.cache import BoardCache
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

    @cached_property
    def celery(self) -> Celery:
        """The Celery app that sends to the settings' broker, made on first use (one per process)."""
        from server.queues import make_celery

        return make_celery(self.settings)

    def enqueue(self, run_id: int, sequences: list[str] | None = None) -> None:
        """Send one message per queued sequence of a run (or the given ones) to the broker, after the run's rows
        committed, and note when each went."""
        from server.plugins import needed
        from server.queues import SEQUENCE_TASK, plugin_queue, queue_for

        with session_scope(self.factory) as s:
            submission = s.get_one(models.Run, run_id).submission
            hardware, spec = submission.hardware, self.manifest.get(submission.scenario.slug)
            plugins = needed(submission.config or {}) if spec else []
        # the queue of the worker kind the submission resolved (server.runs.resolve_hardware; rows stored before
        # submissions had one: the deployment's default) for its dataset and the plugins its config names: only
        # workers that read it and have them consume it
        queue = plugin_queue(
            queue_for(hardware or self.settings.default_hardware, spec.dataset if spec else None), plugins
        )
        for sequence in lifecycle.queued_tasks(self.factory, run_id) if sequences is None else sequences:
            self.celery.send_task(SEQUENCE_TASK, args=[run_id, sequence], queue=queue)
            lifecycle.mark_sent(self.factory, run_id, sequence)

    def try_enqueue(self, run_id: int, sequences: list[str] | None = None) -> None:
        """enqueue, where a broker outage is logged, not raised: the sweeper re-sends unsent sequences."""
        try:
            self.enqueue(run_id, sequences)
        except Exception:
            log.exception("run %s: could not reach the broker; the sweeper will send it", run_id)


def build_services(settings: Settings) -> Services:
    settings.ensure_dirs()
    factory = make_session_factory(make_engine(settings.resolved_database_url))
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
