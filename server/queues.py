"""The queue contract between the API and the workers: the queue names (docs/deploy.md "Routing"), one per worker
kind, dataset and set of F / G plugins, so a sequence reaches only a worker of its run's kind that can read its
dataset and has the plugins its config names; the sequence
task's name; and the Celery app for the settings' broker, which the API sends with and the worker
(worker/celery_app.py) consumes with.

Reliability settings (see docs/rest.md "Operations"): late acks with reject on worker loss (a killed worker's
message goes back), prefetch 1 (one long run per worker slot), soft time limit 0.9x the hard one, Redis
visibility timeout 1.1x the hard limit, no result backend (the database is the source of truth), and no
Celery-level retries: the sweeper (server/sweeper.py) owns recovery and caps it by claims in the database.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import TYPE_CHECKING, Any, get_args

from server.settings import Hardware, Settings

if TYPE_CHECKING:
    from celery import Celery

# one sequence of a run: args [run_id, sequence slug, sequence task id] (the slug for the logs, the id to claim)
SEQUENCE_TASK = "worker.tasks.evaluate_sequence"

EVALUATION_QUEUE = "evaluation"
WORKER_KINDS: tuple[str, ...] = get_args(Hardware)
FOLLOWS_DATASETS = "nerfslam_follows_datasets"  # app.conf key: the worker picks its queues (no -Q)


def queue_for(kind: str | None, dataset: str | None = None) -> str:
    """The queue of a worker kind's sequences on a dataset: evaluation.cpu.replica, evaluation.cuda.replica,
    the kindless evaluation.replica; without a dataset the kind's base queue (evaluation.cpu, evaluation), where
    a sequence whose scenario left the manifest goes to be failed with that reason."""
    if kind is not None and kind not in WORKER_KINDS:
        raise ValueError(f"unknown worker kind {kind!r}; expected one of {', '.join(WORKER_KINDS)}")
    if dataset in WORKER_KINDS:
        raise ValueError(f"a dataset may not be named {dataset!r}: its queue would be the {dataset} workers' one")
    return ".".join([EVALUATION_QUEUE, *filter(None, [kind, dataset])])


def plugin_queue(queue: str, plugins: Iterable[str]) -> str:
    """The queue of a run that needs `plugins` (engine.plugins.plugin_key: 'field:kplanes'), beside the kind's and
    dataset's: evaluation.cpu.replica+field:kplanes. Only a worker that reported them consumes it."""
    return "+".join([queue, *sorted(plugins)])


def plugin_sets(plugins: Iterable[str]) -> list[tuple[str, ...]]:
    """What a worker with these plugins can serve: no plugin, or at most one F and one G of them (a config has
    one field and one renderer)."""
    fields = [None, *sorted(p for p in plugins if p.startswith("field:"))]
    renderers = [None, *sorted(p for p in plugins if p.startswith("renderer:"))]
    return [tuple(p for p in (f, r) if p) for f in fields for r in renderers]


def worker_queues(kind: str | None, datasets: list[str], plugins: Iterable[str] = ()) -> list[str]:
    """What a worker of `kind` that can read `datasets` and has `plugins` consumes: its base queue, and each
    dataset's for each set of its plugins a run can need (plugin_sets)."""
    sets = plugin_sets(plugins)
    return [queue_for(kind), *(plugin_queue(queue_for(kind, d), needed) for d in datasets for needed in sets)]


def follows_datasets(app: Any) -> bool:
    """Whether a Celery app's worker follows its datasets' queues (prepare_worker: no -Q on its command line)."""
    return bool(app.conf.get(FOLLOWS_DATASETS))


def all_queues(settings: Settings) -> list[str]:
    """Every queue of every kind: the base ones and one per dataset of the manifest and set of the plugins
    installed here (the API sends only configs naming plugins it has: it validated them)."""
    from engine.plugins import external_versions
    from server.scenarios import load_manifest

    names = sorted({spec.dataset for spec in load_manifest(settings.scenarios_file).scenarios})
    plugins = external_versions()
    return [queue for kind in (None, *WORKER_KINDS) for queue in worker_queues(kind, names, plugins)]


def make_celery(settings: Settings, include: Sequence[str] = ()) -> Celery:
    """A Celery app for the settings' broker; `include` names the task modules a worker imports."""
    from celery import Celery
    from kombu import Queue

    app = Celery("nerfslam", broker=settings.resolved_broker_url, include=list(include))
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
        # every queue is declared, so the API can send to any kind and dataset; a worker consumes those of its
        # kind and readable datasets (worker/celery_app.py prepare_worker). Each binds on its own name (the
        # default key is the default queue's), so a publish by key reaches one queue
        task_queues=[Queue(name, routing_key=name) for name in all_queues(settings)],
        task_default_queue=EVALUATION_QUEUE,
        task_create_missing_queues=False,
        broker_connection_retry_on_startup=True,
        worker_hijack_root_logger=False,
        task_serializer="json",
        accept_content=["json"],
    )
    return app
