"""What the service's request handlers share, built once per process by `build_services`."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

from sqlalchemy.orm import Session, sessionmaker

from server import lifecycle
from server.db import make_engine, make_session_factory, session_scope
from server.leaderboard import BoardCache
from server.scenarios import Manifest, load_manifest, sync_scenarios
from server.settings import Settings
from server.storage import ArtifactStore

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

    def enqueue(self, run_id: int) -> None:
        """Send a run's message to the broker (after its row committed) and note when."""
        from worker.celery_app import RUN_TASK, make_celery, queue_for

        celery = self.__dict__.setdefault("_celery", make_celery(self.settings))
        # the queue of the kind of worker runs go to (NERFSLAM_DEFAULT_HARDWARE; docs/deploy.md)
        celery.send_task(RUN_TASK, args=[run_id], queue=queue_for(self.settings.default_hardware))
        lifecycle.mark_sent(self.factory, run_id)

    def try_enqueue(self, run_id: int) -> None:
        """enqueue, where a broker outage is logged, not raised: the sweeper re-sends unsent runs."""
        try:
            self.enqueue(run_id)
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
        store=ArtifactStore(settings.artifact_root),
        secret_key=settings.secret_key(),
    )
