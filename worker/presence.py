"""A worker's presence: which datasets it can read, the queues it consumes for them, and its heartbeat row.

At start (celery_app's celeryd_init hook) a worker reads the registered datasets and consumes the queue of
each one it can read (server.datasets.readable; queue names: celery_app.queue_for). Then, every
NERFSLAM_HEARTBEAT_S, the `PresenceStep` of its consumer writes its worker_heartbeat row (name, kind, device,
datasets, last seen) and follows the datasets: it starts consuming the queue of one registered (or mounted)
since, and stops consuming one it can no longer read. A run whose dataset no live worker reads stays queued,
and server.runs.waiting_for says so on its page and in the API.
"""

from __future__ import annotations

import shutil
import subprocess
import threading
from typing import Any

from celery import bootsteps
from celery.utils.log import get_logger
from sqlalchemy import delete, update
from sqlalchemy.orm import Session, sessionmaker

from server import datasets, models
from server.db import changed, make_engine, make_session_factory, session_scope, utcnow
from server.scenarios import load_manifest
from server.settings import Settings
from server.queues import follows_datasets, worker_queues

log = get_logger(__name__)  # under celery's logger: the worker's log shows it


def presence_factory(settings: Settings) -> sessionmaker[Session]:
    """Sessions of the worker's main process: no pooled connection, so none is shared with a forked child."""
    return make_session_factory(make_engine(settings.resolved_database_url, pooled=False))


def readable_datasets(settings: Settings, factory: sessionmaker[Session]) -> list[str]:
    with session_scope(factory) as s:
        return datasets.readable(s, settings, load_manifest(settings.scenarios_file))


def device_name(kind: str | None) -> str:
    """What the worker runs on, without creating a CUDA context in the process its pool forks from."""
    if kind == "cuda" and shutil.which("nvidia-smi"):
        try:
            out = subprocess.run(
                ["nvidia-smi", "--query-gpu=name", "--format=csv,noheader", "-i", "0"],
                capture_output=True,
                text=True,
                timeout=10,
                check=True,
            )
            return out.stdout.strip() or "cuda"
        except (OSError, subprocess.SubprocessError):
            return "cuda"
    if kind == "cuda":
        return "cuda"
    from engine.provenance import cpu_model

    return cpu_model()


def record(factory: sessionmaker[Session], name: str, kind: str | None, device: str, readable: list[str]) -> None:
    """Upsert the worker's heartbeat row."""
    now = utcnow()
    values = {"kind": kind, "device": device, "datasets": readable, "last_seen": now}
    with session_scope(factory) as s:
        row = models.WorkerHeartbeat
        if changed(s, update(row).where(row.name == name).values(**values)) == 0:
            s.add(row(name=name, started_at=now, **values))


def forget(factory: sessionmaker[Session], name: str) -> None:
    with session_scope(factory) as s:
        s.execute(delete(models.WorkerHeartbeat).where(models.WorkerHeartbeat.name == name))


class PresenceStep(bootsteps.StartStopStep):
    """A consumer step: the heartbeat row and the dataset queues, every NERFSLAM_HEARTBEAT_S."""

    requires = ("celery.worker.consumer.tasks:Tasks",)

    def __init__(self, parent: Any, **kwargs: Any) -> None:
        super().__init__(parent, **kwargs)
        self.settings = Settings()
        self.factory = presence_factory(self.settings)
        self.device = device_name(self.settings.worker_kind)
        self.timer_ref: Any = None
        # beats run on the consumer's timer, which may be a thread of its own (the SQL broker's): a beat in
        # flight at shutdown must not write the row back after shutdown removed it
        self._beating = threading.Lock()
        self._stopped = False

    def start(self, c: Any) -> None:
        self.beat(c)
        self.timer_ref = c.timer.call_repeatedly(self.settings.heartbeat_s, self.beat, (c,))

    def stop(self, c: Any) -> None:
        if self.timer_ref is not None:
            self.timer_ref.cancel()
            self.timer_ref = None

    def shutdown(self, c: Any) -> None:
        self.stop(c)
        with self._beating:
            self._stopped = True
        try:
            forget(self.factory, c.hostname)
        except Exception:  # the database is gone too: the row ages out of the live window
            log.exception("could not remove the heartbeat row of %s", c.hostname)

    def beat(self, c: Any) -> None:
        kind = self.settings.worker_kind
        try:
            with self._beating:
                if self._stopped:
                    return
                readable = readable_datasets(self.settings, self.factory)
                record(self.factory, c.hostname, kind, self.device, readable)
        except Exception:  # a database hiccup: the next beat tries again; the live window has slack for it
            log.exception("worker heartbeat failed")
            return
        if not follows_datasets(c.app):
            return  # -Q named the queues
        wanted = set(worker_queues(kind, readable))
        consumed = set(c.app.amqp.queues.consume_from)
        for queue in sorted(wanted - consumed):
            log.info("dataset queue %s: readable now; consuming it", queue)
            c.call_soon(c.add_task_queue, queue)
        for queue in sorted(consumed - wanted):
            log.info("dataset queue %s: no longer readable; leaving it", queue)
            c.call_soon(c.cancel_task_queue, queue)
