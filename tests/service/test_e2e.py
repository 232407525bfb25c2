"""End to end with real worker processes: a three-sequence run fans out over two workers (one Celery task per
sequence), one worker is SIGKILLed in the middle of its second sequence, the other takes that sequence over
after its lease expires and the sweeper requeues it, and the run ends succeeded with exactly one result per
sequence, both workers' results among them, and its metrics on the leaderboard. Once on PostgreSQL + Redis,
once on the embedded default (SQLite database + SQLite broker, as `nerfslam serve` runs them).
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
from server.embedded import start_worker, stop_workers
from server.db import session_scope, upgrade_database
from tests.support.service import TINY_ENGINE, Api, make_settings, write_tiny_dataset

THREE = ("plane-a", "plane-b", "plane-c")  # the first worker done takes the third, and is killed in it


@pytest.fixture(scope="module")
def three_tiny_root(tmp_path_factory) -> Path:
    """The tiny dataset with three sequences of 16 frames: a window in which to kill a worker mid-sequence (the
    kill comes at its second frame; 8 frames finish before the test's polling can see them on a fast machine)."""
    return write_tiny_dataset(tmp_path_factory.mktemp("three-tiny-dataset"), frames=16, scenes=THREE)


def _wait(predicate, timeout_s: float, what: str, workers=()):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        for worker in workers:
            if worker.poll() is not None:
                pytest.fail(f"a worker exited with {worker.returncode} while waiting for {what}")
        time.sleep(0.3)
    pytest.fail(f"timed out after {timeout_s} s waiting for {what}")


def _e2e_settings(data_dir: Path, **overrides):
    """A short lease (so the killed worker's sequence is swept within seconds) with slack for a loaded CI machine
    (the engine can hold the GIL for a while), and fewer eval samples."""
    return make_settings(data_dir, THREE, heartbeat_s=1.5, lease_s=10.0, eval_samples=20_000, **overrides)


def _tasks(api: Api, run_id: int) -> dict[str, tuple[str, str | None, int]]:
    """sequence -> (task status, the node name of its last worker, claims)."""
    with session_scope(api.services.factory) as s:
        rows = s.execute(
            select(
                models.Sequence.slug,
                models.SequenceTask.status,
                models.SequenceTask.worker,
                models.SequenceTask.claim_count,
            )
            .join(models.SequenceTask.sequence)
            .where(models.SequenceTask.run_id == run_id)
        ).all()
    return {slug: (status, worker and worker.split("@")[0], claims) for slug, status, worker, claims in rows}


def _fan_out_and_recover(settings, tiny_root: Path, tmp_path: Path) -> None:
    upgrade_database(settings.resolved_database_url)
    api = Api(settings)
    with TestClient(api.app):  # runs the lifespan: the sweeper every 0.5 s
        api.register_tiny(tiny_root)
        body = {
            "method_name": "dense tiny",
            "scenario": "tiny",
            "preset": "quick",
            "overrides": TINY_ENGINE,
            "track": "tiny",  # the protocol of TINY_ENGINE: an official run, ranked on the tiny track
        }
        run = api.client.post("/api/v1/runs", json=body, headers=api.auth).json()
        workers = {name: start_worker(settings, log_file=tmp_path / f"{name}.log", name=name) for name in ("a", "b")}
        busy = set()  # the largest set of sequences seen running at once, by their progress rows

        def second_sequence_running():
            """(worker, sequence) once a worker that stored a sequence runs frames of another one."""
            view = api.client.get(f"/api/v1/runs/{run['id']}").json()["sequences"]
            frames = {q["sequence"]: q["frames_done"] or 0 for q in view if q["status"] == "running"}
            if len(frames) > len(busy):
                busy.clear()
                busy.update(frames)
            tasks = _tasks(api, run["id"])
            stored = {worker for status, worker, _ in tasks.values() if status == "done"}
            for slug, (status, worker, _) in tasks.items():
                if status == "running" and worker in stored and frames.get(slug, 0) >= 2:
                    return worker, slug
            return None

        try:
            # beside three other test runs and a benchmark on two cores, one sequence took minutes
            victim, killed = _wait(second_sequence_running, 900, "a worker's second sequence", workers.values())
        except BaseException:  # no victim chosen: stop both, or they outlive the test
            stop_workers(list(workers.values()))
            raise
        os.killpg(workers[victim].pid, signal.SIGKILL)  # the whole worker: main process and its pool child
        workers[victim].wait()
        (survivor,) = set(workers) - {victim}
        assert _tasks(api, run["id"])[killed][0] == "running"  # nobody told the database
        try:
            done = _wait(
                lambda: (
                    (r := api.client.get(f"/api/v1/runs/{run['id']}").json())["status"]
                    in ("succeeded", "partial", "failed", "cancelled")
                    and r
                ),
                # the killed sequence, once its lease expires
                1200,
                "the run to finish",
                [workers[survivor]],
            )
        finally:
            stop_workers([workers[survivor]])
        log = (tmp_path / f"{survivor}.log").read_text()
        assert done["status"] == "succeeded", f"{done}\n{log[-3000:]}"
        assert len(busy) == 2, f"the two workers never ran sequences at the same time: {busy}"
        tasks = _tasks(api, run["id"])
        assert {slug: status for slug, (status, _, _) in tasks.items()} == dict.fromkeys(THREE, "done")
        assert {worker for _, worker, _ in tasks.values()} == {"a", "b"}  # both stored sequences
        assert tasks[killed][1:] == (survivor, 2)  # claimed by the killed worker, swept, claimed by the other
        assert done["claim_count"] == sum(claims for _, _, claims in tasks.values()) >= 4
        with session_scope(api.services.factory) as s:
            per_sequence = s.execute(
                select(models.Sequence.slug, func.count())
                .join(models.SequenceResult.sequence)
                .group_by(models.Sequence.slug)
            ).all()
        assert sorted(per_sequence) == [(slug, 1) for slug in THREE]
        board = api.client.get("/api/v1/leaderboards/tiny?track=tiny").json()
        (row,) = board["rows"]
        assert row["run_id"] == run["id"] and row["labels"]["renderer"] == "SDF(direct)"
        results = api.client.get(f"/api/v1/runs/{run['id']}/results").json()
        ate = [r["metrics"]["ate_cm"] for r in results]
        assert len(ate) == 3 and row["cells"]["ate_cm"]["value"] == pytest.approx(sum(ate) / 3)
        assert row["cells"]["tracking_ms"]["value"] > 0 and row["cells"]["procedural_psnr"]["value"] > 0
        mesh = api.client.get(f"/api/v1/runs/{run['id']}/artifacts/{killed}/mesh")
        assert mesh.status_code == 200 and mesh.content.startswith(b"ply")


@pytest.mark.services
@pytest.mark.slow
def test_fan_out_kill_and_recover_on_postgresql_and_redis(pg_url, redis_url, three_tiny_root, tmp_path):
    settings = _e2e_settings(tmp_path / "data", database_url=pg_url, broker_url=redis_url)
    _fan_out_and_recover(settings, three_tiny_root, tmp_path)


@pytest.mark.slow
def test_fan_out_kill_and_recover_on_the_embedded_default(three_tiny_root, tmp_path):
    _fan_out_and_recover(_e2e_settings(tmp_path / "data"), three_tiny_root, tmp_path)
