"""The Celery app, configured from Settings. Start a worker with:

    NERFSLAM_WORKER_KIND=cpu celery -A worker.celery_app worker -c 1      # evaluation.cpu.<each readable dataset>

Queues (docs/deploy.md, server/queues.py): a sequence goes to the queue of its run's kind and its dataset,
`evaluation.<kind>.<dataset>` (kindless: `evaluation.<dataset>`). A worker of kind `cpu` or `cuda`
(NERFSLAM_WORKER_KIND; none: the kindless queues, as the embedded mode's worker) consumes those of its kind for
the datasets it can read, and follows them as datasets are registered (worker/presence.py). A `-Q` on the
command line wins.

The app itself, its reliability settings and the queue names are the API's and the worker's shared contract,
server/queues.py.
"""

from __future__ import annotations

import os
import sys
import time
from typing import Any

from celery import Celery
from celery.signals import celeryd_init
from sqlalchemy.exc import IntegrityError

from engine.plugins import external_versions
from server.queues import FOLLOWS_DATASETS, make_celery, worker_queues
from server.settings import Settings
from worker.presence import PresenceStep, presence_factory, readable_datasets


def worker_threads(settings: Settings) -> int:
    """torch CPU threads of a worker's runs: NERFSLAM_WORKER_THREADS, else the cores it is given (the
    engine's default: affinity capped by the container's CPU quota)."""
    from engine.process import default_threads

    return settings.worker_threads or default_threads()


def _require_cuda() -> None:
    # NVML answers without creating a CUDA context, which the pool's forked children could not use
    os.environ.setdefault("PYTORCH_NVML_BASED_CUDA_CHECK", "1")
    import torch

    if not torch.cuda.is_available():
        raise RuntimeError(
            f"NERFSLAM_WORKER_KIND=cuda but torch {torch.__version__} sees no CUDA device (CUDA build:"
            f" {torch.version.cuda or 'no'}, NVIDIA_VISIBLE_DEVICES={os.environ.get('NVIDIA_VISIBLE_DEVICES', '')!r});"
            " it would run and time GPU runs on the CPU"
        )


def prepare_worker(settings: Settings, app: Celery, datasets: list[str], cli_queues: Any = None) -> str:
    """A worker's start, before its pool forks: check its kind, hide GPUs from a CPU worker, size the OpenMP
    threads, and consume the queues of its kind for the datasets it can read (`datasets`; worker/presence.py
    follows them afterwards) unless -Q named queues. Returns the line it logs."""
    kind = settings.worker_kind
    if kind == "cuda":
        _require_cuda()
    elif kind == "cpu":
        # a CPU worker on a GPU host must not let the engine pick the GPU: its runs are timed as CPU runs
        os.environ["CUDA_VISIBLE_DEVICES"] = ""
    threads = worker_threads(settings)
    os.environ["OMP_NUM_THREADS"] = os.environ["MKL_NUM_THREADS"] = str(threads)
    app.conf[FOLLOWS_DATASETS] = not cli_queues
    if not cli_queues:
        consumed = worker_queues(kind, datasets, external_versions())
        for queue in consumed:
            app.amqp.queues.select_add(queue)  # declared if a dataset (or plugin) is new to this process's manifest
        app.amqp.queues.select(consumed)
    queues = ", ".join(sorted(app.amqp.queues.consume_from))
    return f"nerfslam worker: kind {kind or 'none'}, queues {queues}, {threads} torch threads"


def declare_queues(app: Celery, attempts: int = 5) -> None:
    """Declare every queue of the app on the broker, before the consumer does.

    kombu's SQLAlchemy transport (the embedded broker) creates a queue's row by a look-up and then an insert,
    so of two workers started together both can miss the row, and the second insert's unique-constraint
    error kills that worker at start. Here the loser retries and finds the row. Other brokers declare
    idempotently; a broker that cannot be reached is left to the consumer's own retrying connect.
    """
    for attempt in range(attempts):
        try:
            with app.connection_for_write() as connection:
                channel = connection.default_channel
                for queue in app.amqp.queues.values():
                    queue.bind(channel).declare()
            return
        except IntegrityError:  # another process created the same queue row between our look-up and insert
            if attempt == attempts - 1:
                raise
            time.sleep(0.1 * (attempt + 1))


@celeryd_init.connect
def _on_worker_start(sender: Any = None, instance: Any = None, options: Any = None, **_: Any) -> None:
    settings = Settings()
    try:
        readable = readable_datasets(settings, presence_factory(settings))
    except Exception as exc:  # no database, or one not migrated: nothing could be claimed anyway
        raise SystemExit(f"worker not started: cannot read the registered datasets: {exc}") from exc
    try:
        line = prepare_worker(settings, instance.app, readable, (options or {}).get("queues"))
    except (RuntimeError, ValueError) as exc:
        # Celery logs and swallows a signal handler's exceptions; SystemExit stops the worker instead
        raise SystemExit(f"worker not started: {exc}") from exc
    declare_queues(instance.app)
    print(line, file=sys.stderr, flush=True)


app = make_celery(Settings(), include=["worker.tasks"])
app.steps["consumer"].add(PresenceStep)  # the heartbeat row and the dataset queues (worker/presence.py)
