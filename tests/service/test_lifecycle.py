"""server/lifecycle.py's transitions as the API, the worker and the sweeper use them; frames_done end to end;
the one board cache; the one error handler (JSON under /api, the error page elsewhere)."""

from __future__ import annotations

from pathlib import Path

import pytest

from engine.artifacts import ARTIFACTS
from engine.results import Progress, SequenceStatus, Stage
from server import lifecycle, models
from server.db import session_scope
from server.errors import Conflict, NotFound
from server.lifecycle import RunStatus
from tests.support.service import Api
from worker import pipeline

RUN = {"method_name": "m", "scenario": "tiny", "preset": "quick"}


def _submit(api: Api, tiny_root: Path, **body) -> int:
    api.register_tiny(tiny_root)
    resp = api.client.post("/api/v1/runs", json={**RUN, **body}, headers=api.auth)
    assert resp.status_code == 202, resp.text
    return resp.json()["id"]


def _status(api: Api, run_id: int) -> str:
    with session_scope(api.services.factory) as s:
        return s.get(models.Run, run_id).status


def test_cancel_of_a_claimed_run_only_flags_it_and_a_cancelled_run_cannot_be_claimed(api: Api, tiny_root: Path):
    factory = api.services.factory
    running = _submit(api, tiny_root)
    claim = lifecycle.claim(factory, running, "plane-a", "w1", lease_s=30)
    with session_scope(factory) as s:
        lifecycle.cancel(s, running)
    assert _status(api, running) == RunStatus.RUNNING  # the worker stops between frames and finishes it
    assert lifecycle.poll(factory, claim) is True and not claim.lost.is_set()
    assert lifecycle.claim(factory, running, "plane-b", "w2", lease_s=30) is None  # no new sequence starts
    assert pipeline.release_cancelled(factory, claim) == RunStatus.CANCELLED
    with pytest.raises(Conflict, match="already cancelled"), session_scope(factory) as s:
        lifecycle.cancel(s, running)
    with pytest.raises(NotFound), session_scope(factory) as s:
        lifecycle.cancel(s, 999)
    queued = _submit(api, tiny_root, method_name="other")
    with session_scope(factory) as s:
        lifecycle.cancel(s, queued)
    assert _status(api, queued) == RunStatus.CANCELLED
    assert lifecycle.claim(factory, queued, "plane-a", "w1", lease_s=30) is None


def test_rerun_needs_a_finished_current_run(api: Api, tiny_root: Path):
    run_id = _submit(api, tiny_root)
    assert api.client.post(f"/api/v1/runs/{run_id}/cancel", headers=api.auth).status_code == 202
    first = api.client.post(f"/api/v1/runs/{run_id}/rerun", headers=api.auth)
    assert first.status_code == 202 and first.json()["status"] == RunStatus.QUEUED
    # the old run is no longer current; rerunning it again refers to the new, still queued one
    again = api.client.post(f"/api/v1/runs/{run_id}/rerun", headers=api.auth)
    assert again.status_code == 409 and f"run {first.json()['id']}" in again.json()["detail"]


def test_progress_counts_frames_done_and_never_passes_the_total(api: Api, tiny_root: Path):
    run_id = _submit(api, tiny_root)
    claim = lifecycle.claim(api.services.factory, run_id, "plane-a", "w1", lease_s=30)
    monitor = pipeline.RunMonitor(api.services.factory, claim, claim.sequence_id)
    monitor.on_progress(Progress(frames_done=8, total=8, loss=0.1, ate_cm=None, stage=Stage.EVALUATING))
    (first, second) = api.client.get(f"/api/v1/runs/{run_id}").json()["sequences"]
    assert (first["status"], first["frames_done"], first["total"], first["stage"]) == ("running", 8, 8, "evaluating")
    assert second["status"] == "pending" and second["frames_done"] is None


def test_a_failed_sequence_is_stored_as_a_complete_summary(api: Api, tiny_root: Path):
    factory, store = api.services.factory, api.services.store
    run_id = _submit(api, tiny_root, sequences=["plane-a"])
    claim = lifecycle.claim(factory, run_id, "plane-a", "w1", lease_s=30)
    log = store.path(f"runs/{run_id}/plane-a/{claim.token[:12]}/{ARTIFACTS['log'].filename}")
    log.parent.mkdir(parents=True)
    log.write_text("Traceback ...\n")
    failed = pipeline.failed_result("plane-a", "OSError: disk", {"log": log})
    assert pipeline.store_sequence_result(factory, store, claim, failed) == RunStatus.FAILED  # its only sequence
    (result,) = api.client.get(f"/api/v1/runs/{run_id}/results").json()
    assert result["status"] == SequenceStatus.FAILED and result["error"] == "OSError: disk"
    metrics = result["metrics"]
    assert (metrics["sequence"], metrics["status"], metrics["error"]) == ("plane-a", "failed", "OSError: disk")
    assert metrics["ate_cm"] is None and [a["kind"] for a in result["artifacts"]] == ["log"]


def test_the_api_and_the_pages_share_one_board_cache(api: Api, tiny_root: Path):
    assert api.client.get("/scenarios/tiny").status_code == 200
    assert api.client.get("/api/v1/leaderboards/tiny").status_code == 200
    assert api.client.get("/api/v1/leaderboards/tiny?format=csv").status_code == 200
    # the board read once, by the page; the API's JSON and CSV come from the same mirror
    assert api.services.boards.loads == 1


@pytest.mark.parametrize(
    ("path", "status", "says"),
    [
        ("/api/v1/nowhere", 404, "Not Found"),
        ("/api/v1/runs?status=done", 422, "query.status"),
        ("/api/v1/runs/0", 422, "path.run_id"),
        ("/api/v1/runs/12345", 404, "no run 12345"),
    ],
)
def test_api_errors_are_json(api: Api, path: str, status: int, says: str):
    resp = api.client.get(path)
    assert resp.status_code == status and resp.headers["content-type"] == "application/json"
    assert says in resp.text


@pytest.mark.parametrize(
    ("path", "status", "says"),
    [
        ("/nowhere", 404, "Not Found"),
        ("/runs/abc", 422, "path.run_id: Input should be a valid integer"),
        ("/runs?page=0", 422, "query.page"),
        ("/runs/12345", 404, "There is no run 12345"),
    ],
)
def test_page_errors_are_the_error_page(api: Api, path: str, status: int, says: str):
    resp = api.client.get(path)
    assert resp.status_code == status and resp.headers["content-type"].startswith("text/html")
    assert 'id="error"' in resp.text and says in resp.text
