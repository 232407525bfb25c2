"""The Celery app, configured from Settings. Start a worker with:

    celery -A worker.celery_app worker -Q evaluation -c 1

Reliability settings (see docs/rest.md "Operations"): late acks with reject on worker loss (a killed worker's
message goes back), prefetch 1 (one long run per worker slot), soft time limit 0.9x the hard one, Redis
visibility timeout 1.1x the hard limit, no result backend (the database is the source of truth), and no
Celery-level retries: the sweeper (worker/sweeper.py) owns recovery and caps it by claims in the database.
"""

from __future__ import annotations

from celery import Celery
from kombu import Queue

from server.settings import Settings

EVALUATION_QUEUE = "evaluation"
RUN_TASK = "worker.tasks.run_evaluation"


def make_celery(settings: Settings) -> Celery:
    """A Celery app for the settings' broker."""
    app = Celery("nerfslam", broker=settings.resolved_broker_url, include=["worker.tasks"])
    hard = settings.run_time_limit_s
    # Redis redelivers unacked messages after the visibility timeout: longer than any run may take.
    # (The SQLAlchemy transport hands its options to create_engine, so it must get none.)
    redis_broker = settings.resolved_broker_url.startswith(("redis://", "rediss://"))
    app.conf.update(
        task_acks_late=True,
        task_reject_on_worker_lost=True,
        worker_prefetch_multiplier=1,
        worker_concurrency=1,
        worker_max_tasks_per_child=20,  # releases GPU memory fragmentation now and then
        task_time_limit=hard,
        task_soft_time_limit=int(hard * 0.9),
        broker_transport_options={"visibility_timeout": int(hard * 1.1)} if redis_broker else {},
        task_ignore_result=True,
        task_queues=[Queue(EVALUATION_QUEUE)],
        task_default_queue=EVALUATION_QUEUE,
        task_create_missing_queues=False,
        task_routes={RUN_TASK: {"queue": EVALUATION_QUEUE}},
        broker_connection_retry_on_startup=True,
        worker_hijack_root_logger=False,
        task_serializer="json",
        accept_content=["json"],
    )
    return app


app = make_celery(Settings())
