"""Queue names (docs/deploy.md "Routing"): one per worker kind and dataset, so a sequence reaches only a worker of
its run's kind that can read its dataset."""

from __future__ import annotations

from typing import Any, get_args

from server.settings import Hardware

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


def worker_queues(kind: str | None, datasets: list[str]) -> list[str]:
    """What a worker of `kind` that can read `datasets` consumes: its base queue and each dataset's."""
    return [queue_for(kind), *(queue_for(kind, dataset) for dataset in datasets)]


def follows_datasets(app: Any) -> bool:
    """Whether a Celery app's worker follows its datasets' queues (prepare_worker: no -Q on its command line)."""
    return bool(app.conf.get(FOLLOWS_DATASETS))
