"""Celery tasks: thin wrappers around worker/pipeline.py."""

from __future__ import annotations

import sys
from functools import lru_cache

from worker.celery_app import RUN_TASK, app


@lru_cache(maxsize=1)
def _context():
    """Settings, session factory and manifest, built once per worker process."""
    from server.db import make_engine, make_session_factory
    from server.scenarios import load_manifest
    from server.settings import Settings

    settings = Settings()
    if settings.worker_kind == "cuda":
        # named here, in the pool's process: asking in the parent would create a CUDA context before the fork
        import torch

        print(f"nerfslam worker: runs on {torch.cuda.get_device_name(0)}", file=sys.stderr, flush=True)
    factory = make_session_factory(make_engine(settings.resolved_database_url))
    return settings, factory, load_manifest(settings.scenarios_file)


@app.task(name=RUN_TASK, acks_late=True, reject_on_worker_lost=True)
def run_evaluation(run_id: int) -> str:
    """Claim and process one run; a run that is not claimable is acknowledged and left alone."""
    from worker.pipeline import execute_run

    settings, factory, manifest = _context()
    return execute_run(settings, factory, manifest, run_id)
