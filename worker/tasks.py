"""Celery tasks: thin wrappers around worker/pipeline.py."""

from __future__ import annotations

import os
import sys
from functools import lru_cache

from server.queues import SEQUENCE_TASK
from worker.celery_app import app


@lru_cache(maxsize=1)
def _context():
    """Settings, session factory and manifest, built once per worker process."""
    from server.boards.state import keep_boards
    from server.db import make_engine, make_session_factory
    from server.scenarios import load_manifest
    from server.settings import Settings

    settings = Settings()
    if settings.worker_kind == "cuda":
        # named here, in the pool's process: asking in the parent would create a CUDA context before the fork
        import torch

        print(f"nerfslam worker: runs on {torch.cuda.get_device_name(0)}", file=sys.stderr, flush=True)
    factory = keep_boards(make_session_factory(make_engine(settings.resolved_database_url)))
    return settings, factory, load_manifest(settings.scenarios_file)


@app.task(name=SEQUENCE_TASK, bind=True, acks_late=True, reject_on_worker_lost=True)
def evaluate_sequence(self, run_id: int, sequence: str, task_id: int | None = None) -> str:
    """Claim and process one sequence of a run; one that is not claimable is acknowledged and left alone.
    `task_id` is None in a message sent before messages named their task."""
    from worker.pipeline import execute_sequence

    settings, factory, manifest = _context()
    # the worker's node name (celery -n) and the pool process: which worker of a host ran which sequence
    worker = f"{self.request.hostname}:{os.getpid()}"
    return execute_sequence(settings, factory, manifest, run_id, sequence, worker, task_id)
