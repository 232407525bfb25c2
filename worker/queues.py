"""Queue names (docs/deploy.md "Routing"): one per worker kind, dataset and set of plugins, so a sequence reaches
only a worker of its run's kind that can read its dataset and has the F and G plugins its config names."""

from __future__ import annotations

from collections.abc import Iterable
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
