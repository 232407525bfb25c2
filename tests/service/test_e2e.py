"""End to end with real worker processes: a submission runs the SLAM engine on the tiny scenario, its worker is
SIGKILLed mid-run, a new worker takes over after the sweeper requeues it, and the run ends succeeded with
exactly one result per sequence and its metrics on the leaderboard. Once on PostgreSQL + Redis, once on the
embedded default (SQLite database + SQLite broker).
"""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import func, select

from server import models
from server.embedded import start_worker, stop_worker
from server.db import session_scope, upgrade_database
from tests.support.service import TINY_ENGINE, Api, make_settings, write_tiny_dataset


@pytest.fixture(scope="module")
def long_tiny_root(tmp_path_factory) -> Path:
    """The tiny dataset with 40 frames per sequence: a window of seconds in which to kill the worker mid-run
    (8 frames finish before the test's polling can see them running on a fast machine)."""
    return write_tiny_dataset(tmp_path_factory.mktemp("long-tiny-dataset"), frames=40)


def _wait(predicate, timeout_s: float, what: str, worker=None):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        if worker is not None and worker.poll() is not None:
            pytest.fail(f"the worker exited with {worker.returncode} while waiting for {what}")
        time.sleep(0.3)
    pytest.fail(f"timed out after {timeout_s} s waiting for {what}")


def _e2e_settings(data_dir: Path, **overrides):
    """A lease with slack for a loaded CI machine (the engine can hold the GIL for seconds) and fewer eval samples."""
    return make_settings(data_dir, heartbeat_s=2.0, lease_s=20.0, eval_samples=20_000, **overrides)


def _kill_then_recover(settings, tiny_root: Path, tmp_path: Path) -> None:
    upgrade_database(settings.resolved_database_url)
    api = Api(settings)
    with TestClient(api.app):  # runs the lifespan: the sweeper every 0.5 s
        api.register_tiny(tiny_root)
        body = {"method_name": "dense tiny", "scenario": "tiny", "preset": "quick", "overrides": TINY_ENGINE}
        run = api.client.post("/api/v1/runs", json=body, headers=api.auth).json()
        first = start_worker(settings, log_file=tmp_path / "worker1.log")
        try:

            def running_frame():
                seqs = api.client.get(f"/api/v1/runs/{run['id']}").json()["sequences"]
                return any(q["status"] == "running" and q["frames_done"] >= 2 for q in seqs)

            _wait(running_frame, 120, "the first worker to run frames", first)
        finally:
            os.killpg(first.pid, signal.SIGKILL)  # the whole worker: main process and its pool child
            first.wait()
        assert api.client.get(f"/api/v1/runs/{run['id']}").json()["status"] == "running"  # nobody told the DB
        second = start_worker(settings, log_file=tmp_path / "worker2.log")
        try:
            done = _wait(
                lambda: (
                    (r := api.client.get(f"/api/v1/runs/{run['id']}").json())["status"]
                    in ("succeeded", "partial", "failed", "cancelled")
                    and r
                ),
                # 80 frames at 30 tracking steps take minutes; beside a benchmark on the same cores, 5 min ran out
                900,
                "the run to finish",
                second,
            )
        finally:
            stop_worker(second)
        log = (tmp_path / "worker2.log").read_text()
        assert done["status"] == "succeeded", f"{done}\n{log[-3000:]}"
        assert done["claim_count"] == 2  # claimed by the killed worker, swept, claimed by the new one
        with session_scope(api.services.factory) as s:
            per_sequence = s.execute(
                select(models.Sequence.slug, func.count())
                .join(models.SequenceResult.sequence)
                .group_by(models.Sequence.slug)
            ).all()
        assert sorted(per_sequence) == [("plane-a", 1), ("plane-b", 1)]
        board = api.client.get("/api/v1/leaderboards/tiny").json()
        (row,) = board["rows"]
        assert row["run_id"] == run["id"] and row["labels"]["renderer"] == "SDF(direct)"
        results = api.client.get(f"/api/v1/runs/{run['id']}/results").json()
        ate = [r["metrics"]["ate_cm"] for r in results]
        assert row["cells"]["ate_cm"]["value"] == pytest.approx(sum(ate) / 2)
        assert row["cells"]["tracking_ms"]["value"] > 0 and row["cells"]["procedural_psnr"]["value"] > 0
        mesh = api.client.get(f"/api/v1/runs/{run['id']}/artifacts/plane-a/mesh")
        assert mesh.status_code == 200 and mesh.content.startswith(b"ply")


@pytest.mark.services
def test_kill_and_recover_on_postgresql_and_redis(pg_url, redis_url, long_tiny_root, tmp_path):
    settings = _e2e_settings(tmp_path / "data", database_url=pg_url, broker_url=redis_url)
    _kill_then_recover(settings, long_tiny_root, tmp_path)


def test_kill_and_recover_on_the_embedded_default(long_tiny_root, tmp_path):
    _kill_then_recover(_e2e_settings(tmp_path / "data"), long_tiny_root, tmp_path)
