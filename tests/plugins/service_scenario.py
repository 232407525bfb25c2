"""The service with two real workers, one with the example plugins installed (this venv's python) and one
without (the project's python, NERFSLAM_TEST_PLAIN_PYTHON). Not collected by itself: it needs the example
plugins in the interpreter that runs it, and tests/plugins/test_examples.py runs it in their venv."""

from __future__ import annotations

import os
import time
from pathlib import Path

from fastapi.testclient import TestClient
from sqlalchemy import select

from server import models
from server.db import session_scope, upgrade_database
from server.embedded import start_worker, stop_workers
from tests.support.service import TINY_ENGINE, Api, make_settings, write_tiny_dataset

PLAIN_PYTHON = os.environ["NERFSLAM_TEST_PLAIN_PYTHON"]


def _wait(predicate, timeout_s: float, what: str, workers) -> object:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        for worker in workers:
            assert worker.poll() is None, f"a worker exited with {worker.returncode} while waiting for {what}"
        time.sleep(0.3)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


def test_a_run_naming_a_plugin_goes_only_to_the_worker_that_has_it(tmp_path: Path):
    root = write_tiny_dataset(tmp_path / "tiny")
    settings = make_settings(tmp_path / "data", eval_samples=20_000)
    upgrade_database(settings.resolved_database_url)
    api = Api(settings)

    def submit(*overrides: str, protocol: list[str] = TINY_ENGINE):
        body = {
            "method_name": "kp",
            "scenario": "tiny",
            "preset": "quick",
            "track": "tiny",  # the cut-down protocol of TINY_ENGINE: its runs are ranked there
            "overrides": [*protocol, *overrides],
        }
        return api.client.post("/api/v1/runs", json=body, headers=api.auth)

    def heartbeat(prefix: str) -> models.WorkerHeartbeat | None:
        with session_scope(api.services.factory) as s:
            row = s.scalar(select(models.WorkerHeartbeat).where(models.WorkerHeartbeat.name.like(f"{prefix}@%")))
            if row is not None:
                s.expunge(row)
            return row

    with TestClient(api.app):
        api.register_tiny(root)
        before = api.counts()
        refused = submit("field.type=kplanes")
        assert refused.status_code == 422, refused.text
        (entry,) = refused.json()["detail"]
        assert entry["field"] == "config.field.type"
        assert entry["msg"].startswith("no worker has reported plugin field:kplanes")
        raising = submit("field.type=raises", protocol=[])  # its config has none of the grids' keys
        assert raising.status_code == 422, raising.text
        assert raising.json()["detail"][0]["field"] == "config.field.type"
        assert "field.type 'raises' (nerfslam-raises 0.2.0): its builder raised ValueError" in raising.text
        assert api.counts() == before  # nothing stored

        without = start_worker(settings, log_file=tmp_path / "without.log", name="without", python=PLAIN_PYTHON)
        with_plugin = start_worker(settings, log_file=tmp_path / "with.log", name="with")
        workers = [without, with_plugin]
        try:
            seen_without = _wait(lambda: heartbeat("without"), 180, "the plain worker's heartbeat", workers)
            seen_with = _wait(lambda: heartbeat("with"), 180, "the plugin worker's heartbeat", workers)
            assert seen_without.plugins == {}
            assert seen_with.plugins == {
                "field:kplanes": "0.1.0",
                "field:raises": "0.2.0",
                "renderer:occupancy": "0.1.0",
            }
            accepted = submit("field.type=kplanes")
            assert accepted.status_code == 202, accepted.text
            run_id = accepted.json()["id"]
            done = _wait(
                lambda: (
                    (r := api.client.get(f"/api/v1/runs/{run_id}").json())["status"] not in ("queued", "running") and r
                ),
                900,
                "the plugin run to finish",
                workers,
            )
            log = (tmp_path / "with.log").read_text()
            assert done["status"] == "succeeded", f"{done}\n{log[-3000:]}"
            with session_scope(api.services.factory) as s:
                tasks = s.scalars(select(models.SequenceTask).where(models.SequenceTask.run_id == run_id)).all()
                assert len(tasks) == 2 and all(t.worker.startswith("with@") for t in tasks), [t.worker for t in tasks]
                results = s.scalars(select(models.SequenceResult).where(models.SequenceResult.run_id == run_id)).all()
                assert [r.metrics.provenance.plugins for r in results] == [{"field:kplanes": "0.1.0"}] * 2
                assert all(r.metrics.ate_cm is not None for r in results)
            page = api.client.get(f"/runs/{run_id}").text
            assert '<th class="text">Plugins</th>' in page and "field:kplanes 0.1.0" in page
            # its board row: the plugin's own label, and the version its results ran with
            (row,) = api.client.get("/api/v1/leaderboards/tiny", params={"track": "tiny"}).json()["rows"]
            assert row["run_id"] == run_id and row["official"]
            assert row["labels"]["representation"] == "K-Planes" and row["plugins"] == {"field:kplanes": "0.1.0"}
            board_page = api.client.get("/scenarios/tiny", params={"track": "tiny"}).text
            assert '<span class="badge plugin" data-plugin="field:kplanes"' in board_page
            assert ">kplanes 0.1.0</span>" in board_page and "K-Planes" in board_page
            # a built-in run goes to either; with the plugin worker gone, a plugin run waits and says for what
            stop_workers([with_plugin])
            waiting = submit("field.type=kplanes")
            assert waiting.status_code == 202, waiting.text  # reported once: accepted, and it waits
            waiting_id = waiting.json()["id"]
            time.sleep(4 * settings.heartbeat_s)  # a few beats of the plain worker: it must not take the run
            run = api.client.get(f"/api/v1/runs/{waiting_id}").json()
            assert run["status"] == "queued" and run["claim_count"] == 0
            assert run["waiting_for"] == "waiting for a worker with plugin field:kplanes"
        finally:
            stop_workers(workers)
        assert "field:kplanes" not in (tmp_path / "without.log").read_text()
