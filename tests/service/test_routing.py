"""Routing by dataset: a worker consumes the queues of the datasets it can read and reports itself in
worker_heartbeat; a run whose dataset no live worker reads stays queued and says what it waits for, until a
worker can read it (here: the same worker, once the dataset's folder is back)."""

from __future__ import annotations

import shutil
import time

import pytest
from datetime import timedelta
from pathlib import Path

from fastapi.testclient import TestClient
from sqlalchemy import select

from server import datasets, models
from server.db import session_scope, upgrade_database, utcnow
from server.embedded import start_worker, stop_workers
from tests.support.service import TINY_ENGINE, Api, make_settings, write_tiny_dataset
from worker.presence import forget, record


def test_readable_datasets_are_the_registered_roots_that_exist_and_the_synthetic_ones(api: Api, tiny_root: Path):
    svc = api.services
    with session_scope(svc.factory) as s:
        before = datasets.readable(s, svc.settings, svc.manifest)
    assert before == ["demo-lab", "demo-practical"]  # synthetic: generated where it runs
    api.register_tiny(tiny_root)
    with session_scope(svc.factory) as s:
        assert "tiny" in datasets.readable(s, svc.settings, svc.manifest)
        s.scalar(select(models.Dataset).where(models.Dataset.name == "tiny")).root = str(tiny_root / "gone")
    with session_scope(svc.factory) as s:
        assert "tiny" not in datasets.readable(s, svc.settings, svc.manifest)


def test_a_run_says_which_worker_it_waits_for(api: Api, tiny_root: Path):
    svc = api.services
    run_id = api.queue_tiny_run(tiny_root, hardware="cpu")
    waiting = "waiting for a cpu worker that can read dataset 'tiny'"

    def says() -> str | None:
        return api.client.get(f"/api/v1/runs/{run_id}").json()["waiting_for"]

    assert says() == waiting  # no worker at all
    record(svc.factory, "gpu@host", "cuda", "H100", ["tiny"])
    record(svc.factory, "cpu@host", "cpu", "Xeon", ["replica"])
    assert says() == waiting  # one of another kind, one without the dataset
    page = api.client.get(f"/runs/{run_id}").text
    assert waiting.replace("'", "&#39;") in page and 'id="run-waiting"' in page
    record(svc.factory, "cpu@host", "cpu", "Xeon", ["replica", "tiny"])
    assert says() is None and 'id="run-waiting"' not in api.client.get(f"/runs/{run_id}").text
    with session_scope(svc.factory) as s:  # a worker silent for longer than a lease is not live
        row = s.scalar(select(models.WorkerHeartbeat).where(models.WorkerHeartbeat.name == "cpu@host"))
        row.last_seen = utcnow() - timedelta(seconds=svc.settings.lease_s + 1)
    assert says() == waiting
    forget(svc.factory, "cpu@host")
    with session_scope(svc.factory) as s:
        assert s.scalars(select(models.WorkerHeartbeat.name)).all() == ["gpu@host"]


def _wait(predicate, timeout_s: float, what: str, worker) -> object:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        assert worker.poll() is None, f"the worker exited with {worker.returncode} while waiting for {what}"
        time.sleep(0.3)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


@pytest.mark.slow
def test_a_worker_takes_a_dataset_once_it_can_read_it(tmp_path: Path):
    """The embedded worker starts while the tiny dataset's folder is away: the run stays queued (not failed) and
    waits; the folder comes back, the worker's next heartbeat consumes its queue, and the run succeeds."""
    root = write_tiny_dataset(tmp_path / "tiny")
    settings = make_settings(tmp_path / "data", eval_samples=20_000)
    upgrade_database(settings.resolved_database_url)
    api = Api(settings)
    with TestClient(api.app):
        run_id = api.queue_tiny_run(root, overrides=TINY_ENGINE, sequences=["plane-a"])
        away = root.rename(tmp_path / "unmounted")
        worker = start_worker(settings, log_file=tmp_path / "worker.log", name="router")
        try:

            def reported() -> list[str] | None:
                with session_scope(api.services.factory) as s:
                    row = s.scalar(select(models.WorkerHeartbeat).where(models.WorkerHeartbeat.name.like("router@%")))
                    return row.datasets if row else None

            seen = _wait(reported, 120, "the worker's heartbeat row", worker)
            assert "tiny" not in seen and "demo-lab" in seen
            time.sleep(3 * settings.heartbeat_s)  # a few beats: nothing may pick the run up
            run = api.client.get(f"/api/v1/runs/{run_id}").json()
            assert run["status"] == "queued" and run["claim_count"] == 0
            assert run["waiting_for"] == "waiting for a worker that can read dataset 'tiny'"
            away.rename(root)
            _wait(lambda: "tiny" in (reported() or []), 60, "the worker to read the dataset again", worker)
            done = _wait(
                lambda: (
                    (r := api.client.get(f"/api/v1/runs/{run_id}").json())["status"] not in ("queued", "running") and r
                ),
                600,
                "the run to finish",
                worker,
            )
        finally:
            stop_workers([worker])
        log = (tmp_path / "worker.log").read_text()
        assert done["status"] == "succeeded", f"{done}\n{log[-3000:]}"
        assert done["waiting_for"] is None
        assert "evaluation.tiny: readable now; consuming it" in log
    with session_scope(api.services.factory) as s:  # a warm shutdown removes the worker's row
        assert s.scalars(select(models.WorkerHeartbeat.name)).all() == []
    shutil.rmtree(root)
